"""SI conversion factors for the edges: values inside the project are SI; files and the
terminal use millimetres and degrees, always with the unit in the name (``d_mm``, ``q_deg``)."""

from __future__ import annotations

import math

__all__ = ["MM", "DEG"]

#: metres per millimetre
MM = 1e-3
#: radians per degree
DEG = math.pi / 180.0
