"""The geometry bench's verdicts (pipeline.bench.geometry): an effect's cost (_cost), where the
ratios of the errors and of the velocity fit's noise against the sparse rig on the same clips
are judged and the stated totals shown beside them; and each writer's worst errors against the
issue's targets (_verdicts)."""

from __future__ import annotations

import re

from pipeline.bench.geometry import Case, Row, _cost


def _row(rig, seed, v_rel, v_unc, v_unc_fit, scale=1.0):
    return Row(Case(rig, "attitude1", seed, "ffv1"), "camera model", 1e-4 * scale, 1e-4 * scale, v_rel, (1e-5 * scale,),
               0.1, pos_sys=1e-4 * scale, v_unc=v_unc, dq_unc_joints=(1e-5,), t_unc=0.3, v_unc_fit=v_unc_fit)


def _figure(line, name):
    return float(re.search(rf"{name} x([0-9.]+)", line).group(1))


def test_the_cost_is_judged_on_errors_and_the_fit_noise():
    base = [_row("sparse", s, 1e-3, 6e-4, 5e-4) for s in (1, 2)]
    # the stated total rises x1.6 with a noisy window term, the fit's noise and the errors x1.3
    worse = [_row("defocus", s, 1.3e-3, 9.6e-4, 6.5e-4) for s in (1, 2)]
    line = _cost(base + worse, "defocus", "ffv1")
    assert "target x1.5: ok" in line
    assert _figure(line, "velocity fit noise") == 1.3 and _figure(line, "u\\(v\\)") == 1.6
    noisy = [_row("defocus", s, 1.3e-3, 9.6e-4, 8e-4) for s in (1, 2)]  # the fit's noise x1.6
    assert "target x1.5: MISSED" in _cost(base + noisy, "defocus", "ffv1")
    wrong = [_row("defocus", s, 1.6e-3, 6e-4, 5e-4) for s in (1, 2)]  # the velocity error x1.6
    assert "target x1.5: MISSED" in _cost(base + wrong, "defocus", "ffv1")
    assert _cost(base, "glint", "ffv1") is None  # no clips of the effect


def test_lossless_clips_get_their_own_verdict_against_the_targets():
    """A lossless clip's worst error is judged against the issue's targets on its own line (an
    effect's velocity over 0.2 % there was silent while only the MPEG-4 clips were judged)."""
    from pipeline.bench.geometry import _verdicts

    rows = [_row("sparse", s, 1e-3, 6e-4, 5e-4) for s in (1, 2)] + [_row("flicker", 1, 2.1e-3, 3e-3, 6e-4)]
    lines = _verdicts(rows)
    flicker = [x for x in lines if x.startswith("flicker (ffv1):")]
    assert len(flicker) == 1 and ": MISSED;" in flicker[0] and "velocity 0.210 %" in flicker[0]
    sparse = [x for x in lines if x.startswith("sparse (ffv1):")]
    assert len(sparse) == 1 and ": ok;" in sparse[0]
    # ... beside the velocity's rms and the fits' own noise over the clips: the rms and the
    # mean, not the worst (errors +0.03 and -0.04 %, fit noise 0.04 and 0.06 %)
    assert "velocity rms 0.210 % over 1 clips, their fits' noise 0.060 % (mean)" in flicker[0]
    mixed = _verdicts([_row("sparse", 1, 3e-4, 6e-4, 4e-4), _row("sparse", 2, -4e-4, 6e-4, 6e-4)])
    (line,) = [x for x in mixed if x.startswith("sparse (ffv1):")]
    assert "velocity 0.040 %" in line and "velocity rms 0.035 % over 2 clips, their fits' noise 0.050 % (mean)" in line


def test_other_cameras_get_their_own_verdict_and_stay_out_of_the_rig_s():
    """Clips through another camera are judged on their own line per camera against the
    targets, and neither the bench camera's verdicts nor an effect's cost count them."""
    from dataclasses import replace

    from pipeline.bench.geometry import _verdicts

    rows = [_row("sparse", s, 1e-3, 6e-4, 5e-4) for s in (1, 2)]
    low = [replace(_row("sparse", s, v, 6e-4, 5e-4), case=Case("sparse", "attitude1", s, "ffv1", None, "low"))
           for s, v in ((1, 2.5e-3), (2, 1e-3))]
    hd = [replace(_row("sparse", 1, 5e-4, 6e-4, 5e-4), case=Case("sparse", "attitude1", 1, "ffv1", None, "hd"))]
    lines = _verdicts(rows + low + hd)
    (line,) = [x for x in lines if x.startswith("sparse through camera low:")]
    assert "ffv1 (2 clips)" in line and "velocity 0.250 %" in line and line.endswith("MISSED")
    (line,) = [x for x in lines if x.startswith("sparse through camera hd:")]
    assert "velocity 0.050 %" in line and line.endswith(": ok")
    (line,) = [x for x in lines if x.startswith("sparse (ffv1):")]
    assert "velocity 0.100 %" in line and "over 2 clips" in line  # the bench camera's two only
    assert Case("sparse", "attitude1", 1, "ffv1", None, "low").name() == "sparse-attitude1-s1-ffv1-low"


def test_clips_through_a_located_camera_get_their_own_verdict_and_coverage():
    """Rows tracked through a camera located from the clip are judged on their own line (with
    the located centre's error beside locate's stated u) and counted apart; the render's-pose
    verdicts and coverage leave them out."""
    from dataclasses import replace

    from pipeline.bench.geometry import _mappings, _verdicts

    rows = [_row("sparse", s, 1e-3, 6e-4, 5e-4) for s in (1, 2)]
    located = [replace(r, mapping="located", pos_sys=1.4e-3, v_rel=3e-3, located_off=7.9e-3, located_unc=8.8e-3)
               for r in rows]
    lines = _verdicts(rows + located)
    (line,) = [x for x in lines if "located from the clip (2 clips)" in x]
    assert line.startswith("sparse through camera tilt") and "position 1.40 mm" in line and "MISSED" in line
    assert "off by up to 7.9 mm" in line and "u (largest axis) up to 8.8 mm" in line
    (line,) = [x for x in lines if x.startswith("sparse (ffv1):")]
    assert "velocity 0.100 %" in line and "over 2 clips" in line
    (cov,) = [x for x in lines if x.startswith("camera located from the clip")]
    assert "velocity 0/2" in cov  # 3e-3 against u 6e-4
    assert "located" in _mappings(Case("sparse", "attitude1", 41, "ffv1"))
    assert "located" not in _mappings(Case("sparse", "attitude1", 41, "h264"))


def test_clips_through_a_calibrated_camera_are_judged_against_the_stated_position_u():
    """Rows through a camera calibrated from a board clip and located get their own verdict,
    with the worst position against twice the stated position u (the camera file's at the arm
    and the per-frame fit's), and their own coverage line."""
    from dataclasses import replace
    from types import SimpleNamespace

    from pipeline.bench.geometry import _mappings, _verdicts

    rows = [_row("sparse", s, 1e-3, 6e-4, 5e-4) for s in (1, 2)]
    fit = SimpleNamespace(position_unc=0.05e-3)
    calibrated = [replace(r, mapping="calibrated", pos_sys=p, located_off=2e-3, located_unc=1e-3, camera_pos_unc=0.3e-3,
                          info=fit) for r, p in zip(rows, (0.4e-3, 0.7e-3))]
    lines = _verdicts(rows + calibrated)
    (line,) = [x for x in lines if "calibrated from a board clip and located (2 clips)" in x]
    assert "position 0.70 mm" in line and "MISSED" in line
    assert "stated position u (camera file and per-frame fit) up to 0.30 mm" in line
    assert "worst position within 2u 1/2" in line  # 0.4 < 2 x 0.304, 0.7 is not
    (cov,) = [x for x in lines if x.startswith("camera calibrated from a board clip and located")]
    assert "velocity 2/2" in cov  # 1e-3 against u 6e-4
    assert "calibrated" in _mappings(Case("sparse", "attitude1", 41, "ffv1"))


def test_the_cost_s_interval_covers_the_true_ratio_nine_times_in_ten():
    """The velocity's cost is a ratio of two rms over a few draws each: its 90 % interval
    (F(n, n) on the squared ratio) holds the true ratio in 90 % of simulated benches."""
    import numpy as np

    from pipeline.bench.geometry import _ratio_interval

    rng = np.random.default_rng(3)
    n, true, hits, trials = 16, 1.3, 0, 4000
    for _ in range(trials):
        ratio = np.sqrt(np.mean((true * rng.normal(size=n)) ** 2) / np.mean(rng.normal(size=n) ** 2))
        lo, hi = _ratio_interval(ratio, n)
        hits += lo <= true <= hi
    assert abs(hits / trials - 0.90) < 0.015
    base = [_row("sparse", s, 1e-3 * (-1) ** s, 6e-4, 5e-4) for s in range(16)]
    worse = [_row("defocus", s, 1.55e-3 * (-1) ** s, 6e-4, 5e-4) for s in range(16)]
    line = _cost(base + worse, "defocus", "ffv1")
    assert "velocity x1.55 (90 % 1.01-2.37)" in line and "target x1.5: MISSED" in line
