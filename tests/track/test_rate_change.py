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


def test_rate_change_is_nan_where_the_other_reading_never_crosses():
    t = np.arange(0.0, 0.3, 1e-3)
    y = 0.2 * t
    assert math.isnan(ms.rate_change(t, y, -0.2 * t, 0.03, 0.06))  # the other reading stays at zero


def test_the_shake_finding_says_what_the_other_reading_did():
    from pipeline.track.markers import ShakeChoice

    c = ShakeChoice(False, 1.2, (2e-5, 1e-5))
    assert "moves by +0.250 mm/s" in c.finding(2.5e-4).message
    assert "does not reach the spring's stroke" in c.finding(math.nan).message
    assert "moves by" not in c.finding(None).message
