"""Track stage: frame sources, marker corners, rigid fits, events, joint angles, the whole
clip against truth, and bad input.

Tolerances on rendered clips are the issue's targets (twice them on the degraded clip); the
figures behind them are printed by ``pipeline bench track`` (whole clips) and
``python -m pipeline.track.benchmark corners`` (corner accuracy). Rendered clips are made
once per session (about 20-50 s each); the committed sample is used when it is there.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline import rig
from pipeline.errors import InputError, PipelineError
from pipeline.model import dynamics
from pipeline.render import quads as synth
from pipeline.track import detect, events, frames, joints, poses
from pipeline.bench.track import DEGRADED, SAMPLE, TARGETS
from pipeline.track.record import SIGNAL_FILE, TRACK_FILE, write_record
from pipeline.workflow.job import make_test
from pipeline.workflow.stages import run_track


def track_file(video, *, sidecar=None, fps=None, out_dir=None, model=None, progress=False):
    """Track ``video`` the way ``pipeline track`` does (one Test, the track stage, the record
    written to ``out_dir`` if given)."""
    test = make_test(video, out=Path(video).parent, fps=fps, model=model, sidecar=sidecar)
    result = run_track(test, progress)
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        write_record(Path(out_dir), result)
    return result


def messages(result) -> list[str]:
    return [f.message for f in result.findings]

ROOT = Path(__file__).resolve().parents[2]


# --------------------------------------------------------------------------------------------
# a small synthetic clip: the arm at attitude1 riding the rail rigidly (no joint motion)


# The clip is drawn with this test's own geometry, read from the declared file formats
# (markers/layout.toml, markers/camera.toml) as their comments define them: it shares no code
# with the tracker, so a convention error on either side (a heading sign, a corner order, a
# marker height) shows as a measurement error instead of cancelling out.


def _files():
    import tomllib

    layout = tomllib.loads((ROOT / "markers" / "layout.toml").read_text())
    camera = tomllib.loads((ROOT / "markers" / "camera.toml").read_text())
    return layout, camera


def _height(layout: dict, entry: dict, group: str | None) -> float:
    """A marker face's height (m): its own, else its group's ([height_mm]), else the plane's."""
    groups = layout.get("height_mm", {})
    h = entry.get("height_mm", groups.get(group if group else "references", layout["plane_height_mm"]))
    return h / 1000.0


def _corners(centre, angle_deg, side):
    """(4, 2) corners in ArUco order: centre + R(a) (side/2) [(-1,-1), (1,-1), (1,1), (-1,1)],
    R(a) = [[cos a, sin a], [-sin a, cos a]] (the layout file's definition)."""
    a = math.radians(angle_deg)
    R = np.array([[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]])
    k = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float) * side / 2
    return np.asarray(centre, float) + (R @ k.T).T


def _pixels(camera: dict, xyz: np.ndarray) -> np.ndarray:
    """Pinhole with Brown-Conrady distortion, world (N, 3) m -> px (N, 2), written out here."""
    it, d, pose = camera["intrinsics"], camera["distortion"], camera["pose"]
    R = cv2.Rodrigues(np.array(pose["rvec_rad"], float))[0]
    c = xyz @ R.T + np.array(pose["tvec_mm"], float) / 1000.0
    x, y = c[:, 0] / c[:, 2], c[:, 1] / c[:, 2]
    r2 = x * x + y * y
    radial = 1 + d["k1"] * r2 + d["k2"] * r2 ** 2 + d["k3"] * r2 ** 3
    xd = x * radial + 2 * d["p1"] * x * y + d["p2"] * (r2 + 2 * x * x)
    yd = y * radial + d["p1"] * (r2 + 2 * y * y) + 2 * d["p2"] * x * y
    return np.column_stack([it["fx_px"] * xd + it["cx_px"], it["fy_px"] * yd + it["cy_px"]])


def _quads(files, poses: dict, ids=None):
    """Image corners of every marker for group poses {group: (X, Z, phi)} (references too)."""
    layout, camera = files
    side = layout["marker_side_mm"] / 1000.0
    out = {}
    for r in layout["reference"]:
        xz = _corners(np.array(r["world_mm"]) / 1000.0, r.get("angle_deg", 0.0), side)
        out[r["id"]] = _pixels(camera, np.column_stack([xz[:, 0], np.full(4, _height(layout, r, None)), xz[:, 1]]))
    for m in layout["marker"]:
        X, Z, phi = poses[m["body"]]
        uw = _corners(np.array(m["position_mm"]) / 1000.0, m.get("angle_deg", 0.0), side)
        c, s_ = math.cos(phi), math.sin(phi)
        x, z = X + c * uw[:, 0] + s_ * uw[:, 1], Z - s_ * uw[:, 0] + c * uw[:, 1]
        out[m["id"]] = _pixels(camera, np.column_stack([x, np.full(4, _height(layout, m, m["body"])), z]))
    return {i: q for i, q in out.items() if ids is None or i in ids}


def _group_poses(am, q) -> dict:
    """Each rigid group's planar pose (X, Z, phi) at rest, from the model alone."""
    first = [g[0] for g in am.arm.rigid_groups()]
    P = dynamics.body_poses(am, dynamics.configuration(q), dynamics.reference_axes(am, q))[first]
    return {am.arm.bodies[b].name: P[k] for k, b in enumerate(first)}


def make_clip(folder: Path, am, attitude, *, fps=500.0, omega=5.8, duration=0.36, extra_ids=(),
              drop_bodies=(), seed=0) -> dict:
    """A folder of PNG frames: the arm at ``attitude`` pushed along the rail by the spring law
    s = l (1 - cos(omega t)) until s = l, then coasting; 20 ms at rest first. Markers of the
    ``drop_bodies`` groups are left out, markers ``extra_ids`` (not in the layout) are drawn
    near the table's corner. Returns the truth (t0, t_r, v_r)."""
    files = _files()
    layout, camera = files
    width, height = camera["intrinsics"]["width_px"], camera["intrinsics"]["height_px"]
    l = am.arm.esd.compression
    rest = _group_poses(am, attitude.q)
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    t0, t_r = 0.020, 0.5 * math.pi / omega + 0.020
    n = int(round(duration * fps))
    keep = {m["id"] for m in layout["marker"] if m["body"] not in drop_bodies} | {r["id"] for r in layout["reference"]}
    unseen = set()
    for i in range(n):
        t = i / fps
        tau = max(t - t0, 0.0)
        s = l * (1 - math.cos(omega * tau)) if t < t_r else l + l * omega * (t - t_r)
        quads = _quads(files, {g: p + np.array([0.0, s, 0.0]) for g, p in rest.items()}, keep)
        quads = {k: q for k, q in quads.items() if q.min() > 5 and q[:, 0].max() < width - 6
                 and q[:, 1].max() < height - 6}
        if i == 0:
            unseen = keep - quads.keys()
        for j, e in enumerate(extra_ids):
            quads[e] = np.array([[60, 480], [88, 480], [88, 508], [60, 508]], float) + [0, 40 * j]
        img = synth.draw_markers((height, width), quads, layout["dictionary"], rng)
        cv2.imwrite(str(folder / f"frame_{i:05d}.png"), img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    return dict(t0=t0, t_r=t_r, ejection_time=t_r - t0, v=l * omega, n=n, fps=fps, unseen=unseen)


@pytest.fixture(scope="session")
def synthetic(tmp_path_factory, am, attitudes):
    folder = tmp_path_factory.mktemp("synthetic") / "clip"
    truth = make_clip(folder, am, attitudes["attitude1"], extra_ids=(45,))  # 45: not in the layout
    return folder, truth


# --------------------------------------------------------------------------------------------
# frame sources


@pytest.mark.slow
def test_folder_source_counts_frames(synthetic):
    folder, truth = synthetic
    src = frames.open_frames(folder)
    assert src.claimed() == (None, truth["n"])
    assert frames.decode_only(folder) == truth["n"]


def test_unreadable_video_is_one_line_error(tmp_path):
    bad = tmp_path / "clip.mp4"
    bad.write_bytes(b"this is not a video" * 100)
    with pytest.raises(InputError, match="clip.mp4") as e:
        track_file(bad, fps=1000.0, progress=False)
    assert "\n" not in str(e.value)


def test_empty_folder_and_empty_file(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no image frames"):
        track_file(tmp_path / "empty", fps=1000.0, progress=False)
    (tmp_path / "zero.mp4").write_bytes(b"")
    with pytest.raises(InputError, match="zero.mp4"):
        track_file(tmp_path / "zero.mp4", fps=1000.0, progress=False)


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="not found"):
        track_file(tmp_path / "nothing.mp4", fps=1000.0, progress=False)


@pytest.mark.slow
def test_no_sidecar_and_no_fps(synthetic):
    folder, _ = synthetic
    with pytest.raises(InputError, match="--fps"):
        track_file(folder, progress=False)


@pytest.mark.slow
@pytest.mark.parametrize("fps", [0.0, -5.0, math.nan])
def test_bad_fps(synthetic, fps):
    with pytest.raises(InputError, match="--fps"):
        track_file(synthetic[0], fps=fps, progress=False)


# --------------------------------------------------------------------------------------------
# corners


def test_template_fit_corner_accuracy():
    # benchmark corners: detector alone 0.3-0.5 px, template fit ~0.01-0.02 px rms on these frames
    rng = np.random.default_rng(3)
    quads = synth.random_quads(rng, 12, (480, 640))
    img = synth.draw_markers((480, 640), quads, "DICT_4X4_50", rng, blur=0.8, noise=1.5)
    found = detect.detect(img, detect.detector("DICT_4X4_50"))
    assert set(found) == set(quads)
    ids = sorted(quads)
    st = detect.stack([detect.pattern("DICT_4X4_50", i) for i in ids])
    out, rho = detect.fit_batch(img, np.stack([found[i] for i in ids]), st, iterations=6)
    err = out - np.stack([quads[i] for i in ids])
    assert np.sqrt(np.mean(err**2)) < 0.04
    assert rho.min() > 0.95
    raw = np.concatenate([(found[i] - quads[i]).ravel() for i in ids])
    assert np.sqrt(np.mean(err**2)) < 0.25 * np.sqrt(np.mean(raw**2))


def test_template_fit_flags_hidden_marker():
    rng = np.random.default_rng(4)
    quads = synth.random_quads(rng, 3, (240, 320))
    img = synth.draw_markers((240, 320), quads, "DICT_4X4_50", rng)
    x0, y0 = np.floor(quads[1].min(axis=0)).astype(int)
    x1, y1 = np.ceil(quads[1].max(axis=0)).astype(int)
    img[y0:y1, x0:x1] = 128  # covered by a grey card
    ids = [0, 1, 2]
    st = detect.stack([detect.pattern("DICT_4X4_50", i) for i in ids])
    _, rho = detect.fit_batch(img, np.stack([quads[i] for i in ids]), st)
    assert rho[0] > 0.95 and rho[2] > 0.95
    assert rho[1] < detect.MIN_CORRELATION


# --------------------------------------------------------------------------------------------
# rigid fits and gaps


def test_rigid_fit_recovers_pose_and_covariance():
    rng = np.random.default_rng(0)
    P = rng.normal(0, 0.3, (12, 2))
    pose = np.array([0.3, -1.2, 2.5])
    fits = [poses.fit_rigid(P, rig.planar_to_world(pose, P) + rng.normal(0, 1e-4, P.shape)) for _ in range(400)]
    est = np.array([f[0] for f in fits])
    predicted = np.mean([np.sqrt(np.diag(f[2])) for f in fits], axis=0)
    assert np.allclose(est.mean(axis=0), pose, atol=2e-5)
    # the covariance from the residual predicts the scatter (400 samples: ~4 % sampling error)
    assert np.allclose(est.std(axis=0), predicted, rtol=0.15)
    assert 0.9e-4 < np.mean([f[1] for f in fits]) < 1.1e-4
    batch, _ = poses.fit_rigid_batch(P, rig.planar_to_world(pose, P)[None])
    assert np.allclose(batch[0], pose)


def test_fill_gaps_short_filled_long_reported():
    t = np.linspace(0, 1, 101)
    v = np.column_stack([t**2, np.sin(t)])
    holed = v.copy()
    holed[20:23] = np.nan
    holed[50:70] = np.nan
    filled, flag, long_gaps = poses.fill_gaps(holed, 5)
    assert flag[20:23].all() and not flag[:20].any() and not flag[50:70].any()
    assert np.allclose(filled[20:23], v[20:23], atol=1e-6)
    assert long_gaps == [(50, 69)]
    assert np.isnan(filled[50:70]).all()


# --------------------------------------------------------------------------------------------
# events on an analytic spring push


def test_start_and_separation_on_spring_signal():
    rng = np.random.default_rng(1)
    fps, l, w, t0 = 1000.0, 0.086, 5.8, 0.0213
    t = np.arange(-0.03, 0.55, 1 / fps)
    tau = np.maximum(t - t0, 0)
    t_sep = math.pi / 2 / w
    s = np.where(tau < t_sep, l * (1 - np.cos(w * tau)), l + l * w * (tau - t_sep))
    z = s + 0.5 + rng.normal(0, 4e-5, len(t))  # 0.04 mm noise, an offset rest position
    st = events.motion_start(t, z, l)
    assert abs(st.t0 - t0) < 3 * st.t0_unc + 1e-4
    c = events.crossing(t, z - st.s0, l, 0.1, st.s0_unc)
    assert abs(c.t - (t0 + t_sep)) < 2e-4
    assert abs(c.rate / (l * w) - 1) < 0.002
    assert abs(c.rate - l * w) < 4 * c.rate_unc


def test_acceleration_jump_prior_at_separation():
    """A push whose acceleration jumps by -0.25 m/s^2 at separation (the rail letting go):
    with the jump known to 10 % the crossing's rate is nearer the truth and its u smaller than
    from the samples alone (rms error and u both about 0.45-0.55 times, 20 draws); a prior of
    no weight (u huge) leaves the fit as it was."""
    rng = np.random.default_rng(3)
    fps, l, w, jump = 1000.0, 0.086, 5.8, -0.25
    t = np.arange(0.0, 0.5, 1 / fps)
    t_sep = math.pi / 2 / w
    tau = t - t_sep
    s = np.where(tau < 0, l * (1 - np.cos(w * t)), l + l * w * tau + 0.5 * jump * tau**2)
    errors = {"free": [], "prior": []}
    for _ in range(20):
        z = s + rng.normal(0, 3e-5, len(t))
        free = events.crossing(t, z, l, 0.1)
        prior = events.crossing(t, z, l, 0.1, jump=(jump, 0.1 * abs(jump)))
        none = events.crossing(t, z, l, 0.1, jump=(0.0, 1e6))
        assert none.rate == pytest.approx(free.rate, rel=1e-9)
        assert prior.rate_unc < 0.6 * free.rate_unc
        errors["free"].append(free.rate - l * w)
        errors["prior"].append(prior.rate - l * w)
        assert abs(prior.rate - l * w) < 3 * prior.rate_unc
    rms = {k: math.sqrt(np.mean(np.square(v))) for k, v in errors.items()}
    assert rms["prior"] < 0.6 * rms["free"]


def test_a_joint_stick_after_separation_is_a_kink_of_its_own():
    """A push whose acceleration jumps by -0.21 m/s^2 at separation (the spring's force
    falling linearly to zero before it: a cubic), and 12 ms after separation a joint sticks:
    the acceleration jumps again, by +0.17 m/s^2 (attitude 5's joint 2). Noise-free, over
    +-0.1 s: with the second kink as a knot (its jump known to 12 %) the crossing's rate is
    exact to 1e-6 and the fit follows the signal beyond the knot; without it the cubic absorbs
    the kink and the rate is off by more than 0.03 %; with the knot placed 5 ms late, in
    between."""
    fps, l, w, jump, stick, j2 = 1000.0, 0.086, 5.8, -0.21, 0.012, 0.17
    t = np.arange(0.0, 0.6, 1 / fps)
    t_sep = math.pi / 2 / w
    tau = t - t_sep
    s = np.where(tau < 0, l + l * w * tau + l * w**3 * tau**3 / 6,
                 l + l * w * tau + 0.5 * jump * tau**2 + 0.5 * j2 * np.maximum(tau - stick, 0.0) ** 2)
    s = s + np.random.default_rng(4).normal(0, 1e-9, len(t))  # residuals not exactly zero
    prior = (jump, 0.12 * abs(jump))
    knot = ((t_sep + stick, j2, 0.12 * j2),)
    with_knot = events.crossing(t, s, l, 0.1, jump=prior, knots=knot)
    without = events.crossing(t, s, l, 0.1, jump=prior)
    late = events.crossing(t, s, l, 0.1, jump=prior, knots=((t_sep + stick + 0.005, j2, 0.12 * j2),))
    v = l * w
    assert abs(with_knot.rate / v - 1) < 1e-6
    assert abs(without.rate / v - 1) > 3e-4
    assert abs(with_knot.rate / v - 1) < abs(late.rate / v - 1) < abs(without.rate / v - 1)
    assert with_knot.fit.knots == (t_sep + stick,)
    i = int(np.argmin(np.abs(t - (t_sep + 0.08))))
    assert with_knot.fit.at(t[i])[0] == pytest.approx(s[i], abs=1e-8)
    assert with_knot.fit.at(t[i], 2)[0] == pytest.approx(jump + j2, abs=1e-4)
    # a knot with too few samples beyond it in the window is left out
    edge = events.crossing(t, s, l, 0.1, jump=prior, knots=((t_sep + 0.098, j2, 0.12 * j2),))
    assert edge.fit.knots == ()


def test_the_push_bend_and_a_stick_s_jerk_are_terms_of_their_own():
    """A push whose acceleration bends before separation (fourth and fifth derivatives -6 and
    +480 m/s^4, /s^5: attitude 1's), whose jerk is +3 m/s^3 after separation until a joint
    sticks 31 ms later and zero from then on (the acceleration jumping by +0.13 m/s^2 there),
    and where another joint sticks 9 ms before separation (+0.055 m/s^2, +0.2 m/s^3; attitude
    5's joint 6). Noise-free, over +-0.1 s: with the bend and both knots' jerks as priors (at
    their values, 30 % and 25 %) the travel's own jump of the acceleration at separation is
    exact to 2e-5 m/s^2 (6e-6), the crossing to 1e-8 s and the rate to 3e-7 (9e-8); without
    them the jump is misread by more than 0.03 m/s^2 (0.061). (The knots' cubic terms beside the kink's own are why the fit is solved in
    scaled columns.)"""
    fps, l, v, jump = 1000.0, 0.086, 0.5, -0.21
    a0, j0, c4, c5 = 0.1, -17.0, -6.0 / 24, 480.0 / 120
    s1, k1, r1 = 0.031, 0.13, -3.0  # after separation: acceleration and jerk jumps at the stick
    s0, k0, r0 = -0.009, 0.055, 0.2  # before it
    t = np.arange(0.0, 0.6, 1 / fps)
    t_sep = 0.273
    tau = t - t_sep
    m = np.minimum(tau, 0.0)
    after = np.maximum(tau - s1, 0.0)
    before = np.minimum(tau - s0, 0.0)
    z = (l + v * tau + 0.5 * a0 * m**2 + j0 * m**3 / 6 + c4 * m**4 + c5 * m**5
         + np.where(tau > 0, 0.5 * (a0 + jump) * tau**2 + 3.0 * tau**3 / 6, 0.0)
         + 0.5 * k1 * after**2 + r1 * after**3 / 6 - 0.5 * k0 * before**2 - r0 * before**3 / 6)
    z = z + np.random.default_rng(5).normal(0, 1e-9, len(t))
    bend = (c4, 0.3 * abs(c4), c5, 0.3 * abs(c5))
    knots = ((t_sep + s1, k1, 0.12 * k1, r1, 0.25 * abs(r1)), (t_sep + s0, k0, 0.12 * k0, r0, 0.25 * abs(r0)))
    full = events.crossing(t, z, l, 0.1, knots=knots, bend=bend)
    assert full.t == pytest.approx(t_sep, abs=1e-8)
    assert full.rate == pytest.approx(v, rel=3e-7)
    assert -2 * full.fit.coef[full.fit.degree + 1] == pytest.approx(jump, abs=2e-5)
    assert full.fit.bend and full.fit.knot_jerks == (t_sep + s1, t_sep + s0)
    plain = events.crossing(t, z, l, 0.1, knots=tuple(k[:3] for k in knots))
    assert abs(-2 * plain.fit.coef[plain.fit.degree + 1] - jump) > 0.03


def test_start_needs_a_push():
    t = np.arange(0, 0.2, 1e-3)
    with pytest.raises(ValueError, match="never travels"):
        events.motion_start(t, np.zeros_like(t), 0.086)


# --------------------------------------------------------------------------------------------
# joint angles from relative headings


def test_attitude_from_rest_headings(am, attitudes):
    for att in attitudes.values():
        g = joints.groups_at(am, att.q)
        P = dynamics.body_poses(am, dynamics.configuration(att.q), g.axes)[list(g.first)]
        q = joints.attitude_from_rest(g, np.diff(P[:, 2]), am)
        assert np.allclose(q, np.array(att.q)[[k - 1 for k in g.joints]], atol=1e-9)
        full, _ = joints.attitude_from_poses(am, P)
        assert np.allclose(joints.wrap(full - np.array(att.q)), 0, atol=1e-6)


def test_joint_changes_follow_the_axis_sign(am, attitudes):
    for att in attitudes.values():
        g = joints.groups_at(am, att.q)
        dq = np.array([0.01, -0.02, 0.03])
        q1 = np.array(att.q)
        q1[[k - 1 for k in g.joints]] += dq
        P0 = dynamics.body_poses(am, dynamics.configuration(att.q), g.axes)[list(g.first)]
        P1 = dynamics.body_poses(am, dynamics.configuration(q1), g.axes)[list(g.first)]
        got = joints.joint_changes(P1[None, :, 2], g, np.diff(P0[:, 2]))[0]
        assert np.allclose(got, dq, atol=1e-12)


# --------------------------------------------------------------------------------------------
# whole synthetic clip: known push, arm rigid


def _sidecar(folder: Path, truth: dict, attitude, **change) -> Path:
    from pipeline.model.data import DEFAULT_MODEL

    fields = dict(video=folder, capture_fps=truth["fps"], frames=truth["n"], start_time=-truth["t0"],
                  layout=rig.DEFAULT_LAYOUT, camera=rig.DEFAULT_CAMERA, model=DEFAULT_MODEL,
                  attitude=attitude.name, joints=attitude.q)
    fields.update(change)
    path = folder.parent / f"sidecar-{len(change)}-{abs(hash(tuple(sorted(change))))}.toml"
    rig.write_sidecar(rig.Sidecar(**fields), path)
    return path


@pytest.mark.slow
def test_synthetic_clip_measured(synthetic, tmp_path, attitudes):
    folder, truth = synthetic
    r = track_file(folder, fps=truth["fps"], out_dir=tmp_path, progress=False)
    # the one finding: the marker the layout does not know
    said = [f.message for f in r.findings if f.severity != "info" or f.code == "unknown_markers"]
    assert len(said) == 1 and "[45]" in said[0] and "not in the layout" in said[0]
    assert json.loads((tmp_path / "measured.json").read_text())["findings"][0]["code"] == "unknown_markers"
    m = r.measured
    # one frame is 2 ms here; the start fit is good to a fraction of it
    assert abs(m["ejection_time_s"] - truth["ejection_time"]) < 0.5 / truth["fps"]
    assert abs(m["ejection_velocity_mm_s"] / (truth["v"] * 1e3) - 1) < TARGETS["v_pct"] / 100
    for j, v in m["joint_change_at_separation_deg"].items():
        assert abs(v) < TARGETS["dq_deg"]
    assert abs(m["angular_velocity_deg_s"]) < TARGETS["w_deg_s"]
    # the velocity's u is the root sum square of its budget, the shake's line included
    budget = m["ejection_velocity_mm_s_budget"]
    assert set(budget) == {"fit", "codec", "window", "tension", "slow", "stick", "unconfirmed", "timing", "shake"}
    # the slow line is said in the record where it holds anything (and where it could not be read)
    assert ("velocity_slow_error" in [f.code for f in r.findings]) == (budget["slow"] > 0)
    # ... and the stick line where a stick is fitted as a kink
    assert ("velocity_stick_kink" in [f.code for f in r.findings]) == (budget["stick"] > 0)
    assert np.isclose(np.sqrt(sum(u**2 for u in budget.values())), m["ejection_velocity_mm_s_unc"], rtol=1e-9)
    assert [f.code for f in r.findings].count("camera_shake") == 1
    assert set(json.loads((tmp_path / "measured.json").read_text())) == set(m)
    tracks_csv = (tmp_path / "tracks.csv").read_text().splitlines()
    assert tracks_csv[0] == ",".join(TRACK_FILE)
    assert len(tracks_csv) == 1 + 4 * truth["n"]
    sig = (tmp_path / "signals.csv").read_text().splitlines()[0].split(",")
    assert sig[:3] == SIGNAL_FILE[:3] == ["t_s", "base_travel_mm", "base_velocity_mm_s"]
    assert {"joint2_deg", "joint2_change_deg", "joint4_rate_deg_s", "joint6_deg"} <= set(sig)
    for key in ("ejection_time_s", "ejection_velocity_mm_s", "joint_change_at_separation_deg",
                "stable_time_s", "joint_change_at_stable_deg", "angular_velocity_deg_s"):
        assert key in m and key + "_unc" in m
    # no sidecar: the attitude is measured from the frames alone
    q = np.radians(m["attitude_from_frames_deg"]) - np.array(attitudes["attitude1"].q)
    assert np.allclose(np.degrees(joints.wrap(q)), 0, atol=0.02)
    assert m["initial_joints_sidecar_deg"] is None


@pytest.mark.slow
def test_a_stale_last_picture_loses_nothing(synthetic, tmp_path):
    """The clip ends on a picture the same as the one before (a codec's or recorder's repeat):
    it is left out, and no group is reported unseen at the clip's end for it."""
    import shutil

    folder, truth = synthetic
    copy = tmp_path / "clip"
    shutil.copytree(folder, copy)
    last = sorted(copy.glob("frame_*.png"))[-1]
    shutil.copy(last, copy / f"frame_{truth['n']:05d}.png")  # the next capture shows the same picture
    r = track_file(copy, fps=truth["fps"], out_dir=tmp_path / "out", progress=False)
    assert r.n_frames == truth["n"] + 1 and r.measured["timing"]["repeated"] == 1
    assert [f.code for f in r.findings if f.severity == "degraded"] == []
    assert abs(r.measured["ejection_time_s"] - truth["ejection_time"]) < 0.5 / truth["fps"]


def _tracked(*args, **kwargs):
    """The track stage's result and its findings' messages."""
    r = track_file(*args, progress=False, **kwargs)
    return r, messages(r)


@pytest.mark.slow
def test_sidecar_attitude_and_frame_count(synthetic, attitudes):
    folder, truth = synthetic
    att = attitudes["attitude1"]
    good = _sidecar(folder, truth, att)
    r, said = _tracked(folder, sidecar=good)
    assert [f.code for f in r.findings if f.severity != "info"] == []  # nothing but notes
    for j, v in r.measured["initial_joints_measured_deg"].items():
        assert abs(v - math.degrees(att.q[int(j) - 1])) < 0.02
    assert r.measured["initial_joints_sidecar_deg"]["4"] == pytest.approx(math.degrees(att.q[3]))
    # on the sidecar's clock (it starts at the push) the ejection time is the separation instant
    assert abs(r.measured["ejection_time_s"] - truth["ejection_time"]) < 0.5 / truth["fps"]
    _, said = _tracked(folder, sidecar=_sidecar(folder, truth, att, start_time=0.0))
    assert any("on the sidecar's clock" in w for w in said)  # the push is 20 ms in
    _, said = _tracked(folder, sidecar=_sidecar(folder, truth, att, frames=truth["n"] + 7))
    assert any("truncated" in w for w in said)
    with pytest.raises(InputError, match="frames"):
        _tracked(folder, sidecar=_sidecar(folder, truth, att, frames=truth["n"] - 7))


@pytest.mark.slow
def test_the_camera_file_s_stated_uncertainty_reaches_the_record(synthetic, attitudes, tmp_path):
    """The same clip through the camera file with an [uncertainty] table: the record's
    camera_file finding, velocity budget line and mapping block carry it, the joint changes',
    the separation instant's, the stable velocity's, the spin's and the rest attitude's u grow
    by it and the values stay; without one, an info line says it is left out."""
    from dataclasses import replace

    folder, truth = synthetic
    att = attitudes["attitude1"]
    plain, _ = _tracked(folder, sidecar=_sidecar(folder, truth, att))
    (said,) = [f for f in plain.findings if f.code == "camera_file"]
    assert said.severity == "info" and "states no uncertainty" in said.message
    assert plain.measured["mapping"]["camera_file"]["stated"] == ""
    camera = rig.load_camera(rig.DEFAULT_CAMERA)
    cov = np.diag(np.array([1.0, 1.0, 1.0, 1.0, 1e-3, 4e-3, 2e-4, 2e-4, 1e-2]) ** 2)
    stated = tmp_path / "camera.toml"
    rig.write_camera(replace(camera, intrinsics_cov=cov, centre_unc=np.array([1e-3, 5e-4, 1e-3])), stated)
    r, _ = _tracked(folder, sidecar=_sidecar(folder, truth, att, camera=stated))
    (f,) = [f for f in r.findings if f.code == "camera_file"]
    block = r.measured["mapping"]["camera_file"]
    assert block["stated"] == "intrinsics and centre" and block["position_unc_mm"] > 0
    assert f.value == pytest.approx(block["position_unc_mm"])
    m, m0 = r.measured, plain.measured
    budget = m["ejection_velocity_mm_s_budget"]
    assert budget["camera_file"] == pytest.approx(block["velocity_unc_rel"] * m["ejection_velocity_mm_s"])
    assert np.isclose(np.sqrt(sum(u**2 for u in budget.values())), m["ejection_velocity_mm_s_unc"], rtol=1e-9)
    assert m["ejection_velocity_mm_s"] == m0["ejection_velocity_mm_s"]
    for k, u in m["joint_change_at_separation_deg_unc"].items():
        assert u == pytest.approx(math.hypot(m0["joint_change_at_separation_deg_unc"][k],
                                             block["joint_change_unc_deg"][k]))
    assert m["ejection_time_s_unc"] > m0["ejection_time_s_unc"]
    # the flight's: the stable velocity's scale and the spin's (slope or momentum) alike
    assert block["stable_velocity_unc_rel"] > 0 and block["angular_velocity_unc_deg_s"] > 0
    assert m["stable_velocity_mm_s_unc"] == pytest.approx(math.hypot(
        m0["stable_velocity_mm_s_unc"], block["stable_velocity_unc_rel"] * m["stable_velocity_mm_s"]))
    assert m["angular_velocity_deg_s_unc"] == pytest.approx(math.hypot(
        m0["angular_velocity_deg_s_unc"], block["angular_velocity_unc_deg_s"]))
    for k, u in m["initial_joints_measured_deg_unc"].items():  # the rest attitude, the theory's input
        assert u == pytest.approx(math.hypot(m0["initial_joints_measured_deg_unc"][k], block["initial_joints_unc_deg"][k]))
        assert block["initial_joints_unc_deg"][k] > 0
    # calibrated, not located: the homography, which carries none of it, and says so
    unlocated = tmp_path / "unlocated.toml"
    rig.write_camera(replace(camera, rvec=np.zeros(3), tvec=np.zeros(3), intrinsics_cov=cov), unlocated)
    h, _ = _tracked(folder, sidecar=_sidecar(folder, truth, att, camera=unlocated))
    (f,) = [f for f in h.findings if f.code == "camera_file"]
    assert "not carried through the homography" in f.message and h.measured["mapping"]["camera_file"] is None


@pytest.mark.slow
def test_base_markers_never_found(tmp_path, am, attitudes):
    folder = tmp_path / "clip"
    make_clip(folder, am, attitudes["attitude1"], drop_bodies=("base",), duration=0.04)
    with pytest.raises(InputError, match="base markers"):
        track_file(folder, fps=500.0, progress=False)


@pytest.mark.slow
def test_no_push_in_clip(tmp_path, am, attitudes):
    folder = tmp_path / "clip"
    make_clip(folder, am, attitudes["attitude1"], duration=0.03)
    with pytest.raises(PipelineError, match=r"the clip ends at 0.03 s before the base has travelled the 86 mm stroke"):
        track_file(folder, fps=500.0, progress=False)


# --------------------------------------------------------------------------------------------
# rendered clips against their truth (targets of the issue; bench: pipeline bench track)


def _rendered(tmp_path_factory, name, attitude="attitude1", **options):
    from pipeline import render

    out = tmp_path_factory.mktemp(name) / f"{name}.mp4"
    render.render(attitude, out_path=out, progress=False, **options)
    return out


@pytest.fixture(scope="session")
def sample_clip(tmp_path_factory):
    if SAMPLE.exists() and SAMPLE.with_suffix(".truth.json").exists():
        return SAMPLE
    return _rendered(tmp_path_factory, "sample", seed=0)


@pytest.fixture(scope="session")
def degraded_clip(tmp_path_factory):
    # 120 ms of flight after separation is enough for the angular momentum (keeps the test short);
    # the recorder also loses or repeats two frames
    return _rendered(tmp_path_factory, "degraded", seed=21, duration=0.03 + 0.273 + 0.12, drop_frames=2, **DEGRADED)


@pytest.fixture(scope="session")
def other_clip(tmp_path_factory):
    # another attitude and a seed the bench does not use (attitude2: the largest ejection
    # velocity, the bench's worst velocity error before the bicubic template fit); 120 ms of
    # flight after separation keeps the render short
    return _rendered(tmp_path_factory, "attitude2", "attitude2", seed=42, duration=0.03 + 0.228 + 0.12)


def _check_against_truth(video: Path, k: float, tmp_path: Path):
    from pipeline.bench.track import truth_at_end

    truth = json.loads(video.with_suffix(".truth.json").read_text())
    r = track_file(video, out_dir=tmp_path, progress=False)
    m = r.measured
    fps = r.measured["capture_rate_hz"]
    assert abs(m["ejection_time_s"] - truth["ejection_time_s"]) * fps <= k * TARGETS["t_frames"]
    assert abs(m["ejection_velocity_mm_s"] / truth["ejection_velocity_mm_s"] - 1) <= k * TARGETS["v_pct"] / 100
    for j, v in truth["joint_change_at_separation_deg"].items():
        assert abs(m["joint_change_at_separation_deg"][j] - v) <= k * TARGETS["dq_deg"]
    assert abs(m["angular_velocity_deg_s"] - math.degrees(truth_at_end(video))) <= k * TARGETS["w_deg_s"]
    # the stated uncertainties are of the size of the errors, not far off
    assert 0 < m["ejection_velocity_mm_s_unc"] < 0.005 * m["ejection_velocity_mm_s"]
    for j in ("2", "4", "6"):
        assert abs(m["initial_joints_measured_deg"][j] - m["initial_joints_sidecar_deg"][j]) < 0.05
    assert abs(m["push_start_s"]) < 2.0 / fps  # the sidecar's clock starts at the push
    return r


@pytest.mark.slow
def test_sample_clip_against_truth(sample_clip, tmp_path):
    _check_against_truth(sample_clip, 1.0, tmp_path)


@pytest.mark.slow
def test_other_attitude_against_truth(other_clip, tmp_path):
    r = _check_against_truth(other_clip, 1.0, tmp_path)
    assert not [f for f in r.findings if f.severity != "info"]


@pytest.mark.slow
def test_without_a_start_time_the_push_start_is_measured(sample_clip, tmp_path):
    """A sidecar without start_time_s (no trigger): times count from the measured push start."""
    from dataclasses import replace

    side = rig.load_sidecar(sample_clip.with_suffix(".toml"))
    video = tmp_path / "clip.mp4"
    video.write_bytes(sample_clip.read_bytes())
    rig.write_sidecar(replace(side, video=video, start_time=None), video.with_suffix(".toml"))
    assert "start_time_s" not in video.with_suffix(".toml").read_text()
    truth = json.loads(sample_clip.with_suffix(".truth.json").read_text())
    r = track_file(video, out_dir=tmp_path / "out", progress=False)
    fps = r.measured["capture_rate_hz"]
    # the push-start fit adds its own error (up to 1.6 frames on the bench's attitude 5)
    assert abs(r.measured["ejection_time_s"] - truth["ejection_time_s"]) * fps <= 2 * TARGETS["t_frames"]
    assert abs(r.measured["ejection_velocity_mm_s"] / truth["ejection_velocity_mm_s"] - 1) <= TARGETS["v_pct"] / 100
    assert abs(r.signals.t_s.iloc[30]) < 2.0 / fps  # the tables are on the push clock too


@pytest.mark.slow
def test_degraded_clip_against_truth(degraded_clip, tmp_path):
    r = _check_against_truth(degraded_clip, 2.0, tmp_path)
    # the recorder's dropped/repeated frames are found and recorded (the timing decision itself is
    # checked in tests/track/test_timing.py)
    assert {f.code for f in r.findings} & {"repeated_frames", "lost_captures", "held_pictures"}
    tracks = r.tracks
    # marker 12 (on the base) hidden for 50 ms: the base is still measured from the other three
    base = tracks[tracks.body == "base"]
    hidden = (base.t_s >= 0.245) & (base.t_s <= 0.285)
    assert (base.markers[hidden] == 3).all()
    assert base.x_m.notna().all()


@pytest.mark.slow
def test_truncated_video_is_refused_in_one_line(sample_clip, tmp_path):
    """The sample cut to two thirds of its bytes loses the mp4 index (written at the end of the
    file): one line naming the file, no measurement of what could be half a clip."""
    data = sample_clip.read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: len(data) * 2 // 3])
    side = rig.load_sidecar(sample_clip.with_suffix(".toml"))
    rig.write_sidecar(rig.Sidecar(cut, side.capture_fps, side.frames, side.start_time, side.layout,
                                  side.camera, side.model, side.attitude, side.joints), cut.with_suffix(".toml"))
    with pytest.raises(InputError, match=r"cut\.mp4: cannot open as a video") as e:
        track_file(cut)
    assert "\n" not in str(e.value)


def test_a_stick_fitted_as_a_kink_is_said():
    """Each joint stick the velocity's fit carries as a kink is one information finding naming
    the joint, its instant from separation and the model's jump."""
    from types import SimpleNamespace

    from pipeline.track import _correction_findings
    from pipeline.track.measure import StickKnot

    knot = StickKnot(2, 0.3020, 0.005, 0.1297, 0.0156)
    extra = {"stick_knots": (knot,), "separation": (0.2730, 1e-4)}
    said = [f for f in _correction_findings(SimpleNamespace(extra=extra), None) if f.code == "velocity_stick_kink"]
    assert len(said) == 1 and said[0].severity == "info"
    assert "joint 2 sticks +29.0 +- 5.0 ms" in said[0].message and "+0.130 +- 0.016 m/s^2" in said[0].message


def test_a_push_too_short_for_the_slow_error_is_said():
    """Where the push is too short to read the tracker's slow error (slow_wander NaN), the record
    warns that u(v) holds no allowance for it; where it was read, it says what u(v) holds."""
    from types import SimpleNamespace

    from pipeline.track import _correction_findings

    vel = SimpleNamespace(other=None, budget={"slow": 2e-4})
    short = _correction_findings(SimpleNamespace(extra={"velocity_fit": vel, "slow_wander": math.nan}), None)
    said = [f for f in short if f.code == "velocity_slow_error"]
    assert len(said) == 1 and said[0].severity == "warning" and "no allowance" in said[0].message
    read = _correction_findings(SimpleNamespace(extra={"velocity_fit": vel, "slow_wander": 3e-5}), None)
    said = [f for f in read if f.code == "velocity_slow_error"]
    assert len(said) == 1 and said[0].severity == "info" and "30 um" in said[0].message and "0.20 mm/s" in said[0].message


@pytest.mark.parametrize("weight, severity", [(0.0, "info"), (0.3, "info"), (0.5, "warning"), (1.0, "warning")])
def test_the_tension_rules_weight_sets_the_findings_severity(weight, severity):
    """The separation_jump finding gives the tension rule's weight and what u(v) holds for it
    wherever the weight is above 0; it is a warning from weight 0.5 (the travel more likely
    than not in disagreement with the model), information below."""
    from types import SimpleNamespace

    from pipeline.track import _correction_findings

    vel = SimpleNamespace(other=None, budget={"slow": 0.0}, weight=weight)
    extra = {"velocity_fit": vel, "slow_wander": 0.0, "separation_jump": (-1.2, 0.15),
             "separation_jump_samples": (-0.7, 0.2), "separation_jump_tension": (2.0 * weight + 1.0, weight * 4e-4),
             "velocity_window": 0.1 * (1 - 0.4 * weight)}
    said = [f for f in _correction_findings(SimpleNamespace(extra=extra), None) if f.code == "separation_jump"]
    assert len(said) == 1 and said[0].severity == severity
    assert ("weighing that at" in said[0].message) == (weight > 0)
    if weight > 0:
        assert f"at {weight:.2f}" in said[0].message and f"{weight * 0.4:.2f} mm/s" in said[0].message
