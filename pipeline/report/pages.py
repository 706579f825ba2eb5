"""The report's pages: tables and figures into HTML (jinja2 templates in
``pipeline/report/templates/``) and the same HTML into PDF (WeasyPrint)."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.errors import PipelineError

__all__ = ["TEMPLATES", "Table", "environment", "render_html", "warm_up", "write_page", "write_pdf",
           "write_tables"]


TEMPLATES = Path(__file__).resolve().parent / "templates"


# --------------------------------------------------------------------------------------------
# HTML and PDF


@dataclass(frozen=True)
class Table:
    """A table for the page: caption, the DataFrame, decimals per column, a note."""

    name: str
    caption: str
    frame: pd.DataFrame
    digits: dict = field(default_factory=dict)
    note: str = ""

    def headers(self) -> list[str]:
        return list(self.frame.columns)

    def rows(self) -> list[list[str]]:
        out = []
        for rec in self.frame.itertuples(index=False):
            out.append([_cell(v, self.digits.get(c, 3)) for c, v in zip(self.frame.columns, rec)])
        return out


def _cell(v, digits: int) -> str:
    if v is None:
        return "-"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (float, np.floating)):
        return "-" if math.isnan(v) else f"{v:.{digits}f}"
    return str(v)


def environment():
    import jinja2

    return jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES),
                              autoescape=jinja2.select_autoescape(["html", "j2"]),
                              undefined=jinja2.StrictUndefined)


def render_html(template: str, **context) -> str:
    return environment().get_template(template).render(**context)


_WARM = None


def warm_up() -> None:
    """Import matplotlib's Agg canvas and WeasyPrint and lay out a one-line page (fontconfig
    loads its fonts on the first layout), so that the first report of a run starts warm."""
    global _WARM
    if _WARM is not None:
        return
    _WARM = True
    import matplotlib.backends.backend_agg  # noqa: F401  (the canvas figures draw on)
    import matplotlib.figure  # noqa: F401

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from weasyprint import HTML

        HTML(string="<p>warm</p>").render()


def write_pdf(html: str, path: Path, base_url: Path) -> None:
    import logging

    logging.getLogger("weasyprint").setLevel(logging.ERROR)
    logging.getLogger("fontTools").setLevel(logging.ERROR)
    with warnings.catch_warnings():
        # WeasyPrint's own advice about optional system libraries (at import and while
        # writing) is not the user's business
        warnings.simplefilter("ignore")
        from weasyprint import HTML

        HTML(string=html, base_url=str(base_url)).write_pdf(str(path))


def write_tables(folder: Path, tables: list[Table]) -> None:
    for t in tables:
        t.frame.to_csv(folder / f"{t.name}.csv", index=False)


def write_page(folder: Path, template: str, stem: str, **context) -> tuple[Path, Path]:
    """Render ``template`` to ``stem``.html and the same content to ``stem``.pdf in ``folder``."""
    html = render_html(template, **context)
    page = folder / f"{stem}.html"
    page.write_text(html)
    pdf = folder / f"{stem}.pdf"
    try:
        write_pdf(html, pdf, folder)
    except Exception as exc:  # WeasyPrint failure is ours, not the user's input
        raise PipelineError(f"{pdf}: PDF rendering failed ({type(exc).__name__}: {exc})") from exc
    return page, pdf
