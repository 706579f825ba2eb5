"""The paper's published Tables III and IV (model/paper.toml), as references only.

Reports and benchmarks print them beside our own figures with the difference; nothing is
computed from them.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pipeline.common import PROJECT_ROOT, read_toml

__all__ = ["PAPER_FILE", "table_iii", "table_iv"]

PAPER_FILE = PROJECT_ROOT / "model" / "paper.toml"


@lru_cache(maxsize=None)
def _tables(path: str) -> dict:
    return read_toml(Path(path))


def table_iii(path: Path = PAPER_FILE) -> dict:
    """attitude -> {"t": (theory, simulation) s, "v": (theory, simulation) mm/s, "w": deg/s,
    "j2"/"j4": (theory, simulation) deg, "mass_kg": {space, plane, joint4_free}}."""
    out = {}
    for name, row in _tables(str(path))["table_iii"].items():
        out[name] = {k: (v["theory"], v["simulation"]) if isinstance(v, dict) and "theory" in v else v
                     for k, v in row.items()}
    return out


def table_iv(path: Path = PAPER_FILE) -> dict:
    """attitude -> {quantity: {"theory": f, "test": f[, "note": str]}} (mm/s, deg)."""
    return _tables(str(path))["table_iv"]
