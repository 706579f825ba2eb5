"""Findings: what a stage noticed about its input that the record must carry.

A finding is not an error: the run goes on honestly, but every finding goes into
``measured.json`` (a list of :meth:`Finding.to_json`), into the report's data-quality box and
into the verdict. ``severity`` says how it bears on the verdict: ``"info"`` (recorded),
``"warning"`` (the result stands, with a caveat), ``"degraded"`` (data were lost or invented
around the result: the test cannot be "within uncertainty" without saying so).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["SEVERITIES", "Finding"]

SEVERITIES = ("info", "warning", "degraded")


@dataclass(frozen=True)
class Finding:
    """``code``: a stable identifier (``lost_captures``, ``group_gap``, ``rate_mismatch``...);
    ``message``: one line for a person; ``frames``: (first, last) decoded frame affected or
    None; ``value``: the figure behind it (in ``unit``) or None."""

    code: str
    message: str
    severity: str = "warning"
    frames: tuple[int, int] | None = None
    value: float | None = None
    unit: str = ""

    def __post_init__(self):
        if self.severity not in SEVERITIES:
            raise ValueError(f"severity must be one of {SEVERITIES}, got {self.severity!r}")

    def to_json(self) -> dict:
        return {"code": self.code, "severity": self.severity, "message": self.message,
                "frames": list(self.frames) if self.frames is not None else None,
                "value": self.value, "unit": self.unit}

    @classmethod
    def from_json(cls, d: dict) -> "Finding":
        frames = d.get("frames")
        return cls(d["code"], d["message"], d.get("severity", "warning"),
                   tuple(frames) if frames is not None else None, d.get("value"), d.get("unit", ""))
