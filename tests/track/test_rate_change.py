"""measure.rate_change: how far the ejection velocity moves when the travel is read otherwise
(the camera shake taken the other way). Exact on a parabola, whose local fit is exact."""

from __future__ import annotations

import math

import numpy as np

from pipeline.track import measure as ms


def test_rate_change_of_a_ramp_added_to_a_parabola():
    A, V, L, eps = -0.8, 0.35, 0.03, 2e-3  # m/s^2, m/s, m (the level), m/s (the ramp)
    t = np.arange(-0.05, 0.3, 1e-3)
    y = 0.5 * A * t**2 + V * t

    def rate_at_level(v):  # the rate where 0.5 A t^2 + v t = L (first, rising)
        tc = (-v + math.sqrt(v * v + 2 * A * L)) / A
        return A * tc + v

    got = ms.rate_change(t, y, eps * t, L, 0.06)
    assert math.isclose(got, rate_at_level(V + eps) - rate_at_level(V), rel_tol=1e-6)
    assert ms.rate_change(t, y, np.zeros_like(t), L, 0.06) == 0.0
