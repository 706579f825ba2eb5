"""Track-stage benchmark: accuracy against the render stage's truth, and speed against
decoding alone, on the committed sample and on freshly rendered clips.

``pipeline bench track`` prints one table row per clip: the separation instant (error in
frames), the base ejection velocity (error in %), the joint changes at separation (worst
error in deg), the angular velocity (error against the truth at the clip's end, see below)
and the time of tracking / decoding alone (same file, same run; the minimum of ``repeats``).

Angular velocity. The truth file's value is the simulation's L / I at its *final* state (the
stable instant, or its t_max when the joints are still sliding then). A clip that ends while
joints still slide cannot see that configuration, so the tracker reports L / I at the last
configuration it sees (or at the stable instant when the clip reaches it); the benchmark
compares it with the simulation's L / I at the same instant ("w truth@end") and prints the
truth file's value beside it.
"""

from __future__ import annotations

import json
import math
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.common import PROJECT_ROOT

SAMPLE = PROJECT_ROOT / "videos" / "attitude1.mp4"
CACHE = Path(tempfile.gettempdir()) / "pipeline-track-bench"

#: The degraded case of the issue: sensor noise doubled (scene default 1.5 grey), one base
#: marker hidden for 50 ms around separation, camera shake 1.5 px.
DEGRADED = dict(noise=3.0, occlusions=("12:0.24:0.29",), shake_px=1.5)

#: Accuracy targets (issue) for the plain clips; the degraded ones get twice these.
TARGETS = dict(t_frames=1.0, v_pct=0.5, dq_deg=0.05, w_deg_s=0.1)


@dataclass(frozen=True)
class Case:
    """One benchmark clip: attitude, seed, and render options (empty: the scene's defaults)."""

    attitude: str
    seed: int
    options: dict

    @property
    def degraded(self) -> bool:
        return bool(self.options)

    def name(self) -> str:
        return f"{self.attitude}-s{self.seed}" + ("-degraded" if self.degraded else "")


def default_cases() -> list[Case]:
    """Attitudes 2-5 with seeds other than the sample's, attitude 1 and 3 degraded."""
    return ([Case(f"attitude{k}", 10 + k, {}) for k in range(2, 6)]
            + [Case("attitude1", 21, DEGRADED), Case("attitude3", 23, DEGRADED)])


def render_case(case: Case, folder: Path = CACHE) -> Path:
    """The clip for ``case`` (rendered once into ``folder``, reused afterwards)."""
    from pipeline import render

    folder.mkdir(parents=True, exist_ok=True)
    out = folder / f"{case.name()}.mp4"
    if not (out.exists() and out.with_suffix(".truth.json").exists()):
        render.render(case.attitude, out_path=out, seed=case.seed, progress=False, **case.options)
    return out


def truth_at_end(video: Path) -> float:
    """The simulation's L / I (rad/s) at the time of the clip's last frame."""
    from pipeline import rig
    from pipeline.model import dynamics, simulate
    from pipeline.model.data import load_manipulator

    sc = rig.load_sidecar(video.with_suffix(".toml"))
    arm = load_manipulator(sc.model)
    if sc.true_damping is not None:
        arm = arm.with_damping(sc.true_damping)
    am = dynamics.build(arm)
    sim = simulate.simulate(am, np.array(sc.joints))
    t_end = sc.start_time + (sc.frames - 1) / sc.capture_fps
    st = sim.characteristics.stable_time
    t = min(t_end, st) if st is not None else t_end
    s = sim.sample(np.array([t]))
    c = dynamics.centroidal(am, s.q[0], s.v[0])
    return c.angular_momentum / dynamics.centroidal(am, s.q[0], np.zeros(am.nv)).inertia


def measure(video: Path, repeats: int = 2) -> dict:
    """Track ``video``; its errors against its truth files and the timing (min of
    ``repeats`` runs of decoding alone and of tracking, alternated)."""
    from pipeline import track
    from pipeline.track.frames import decode_only

    truth = json.loads(video.with_suffix(".truth.json").read_text())
    t_dec, t_trk, result = [], [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        decode_only(video)
        t_dec.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", track.TrackWarning)
            result = track.track(video, progress=False)
        t_trk.append(time.perf_counter() - t0)
    m = result.measured
    fps = result.clip.fps
    dq = {j: m["joint_change_at_separation_deg"][j] - truth["joint_change_at_separation_deg"][j]
          for j in truth["joint_change_at_separation_deg"]}
    w_end = math.degrees(truth_at_end(video))
    return dict(
        t=m["ejection_time_s"], t_truth=truth["ejection_time_s"],
        t_err_frames=(m["ejection_time_s"] - truth["ejection_time_s"]) * fps,
        t_unc_frames=m["ejection_time_s_unc"] * fps,
        v=m["ejection_velocity_mm_s"], v_truth=truth["ejection_velocity_mm_s"],
        v_err_pct=100 * (m["ejection_velocity_mm_s"] / truth["ejection_velocity_mm_s"] - 1),
        v_unc_pct=100 * m["ejection_velocity_mm_s_unc"] / truth["ejection_velocity_mm_s"],
        dq_err=dq, dq_unc=m["joint_change_at_separation_deg_unc"],
        w=m["angular_velocity_deg_s"], w_unc=m["angular_velocity_deg_s_unc"], w_end=w_end,
        w_truth=truth["angular_velocity_deg_s"], w_err=m["angular_velocity_deg_s"] - w_end,
        stable=m["stable_time_s"], stable_truth=truth["stable_time_s"],
        decode_s=min(t_dec), track_s=min(t_trk), ratio=min(t_trk) / min(t_dec),
        frames=result.n_frames, warnings=result.warnings)


def bench(cases: list[Case] | None = None, sample: Path | None = SAMPLE, repeats: int = 3) -> dict:
    """Print the accuracy and speed table; returns {clip name: figures}."""
    from pipeline.common.console import table

    clips: list[tuple[str, Path, bool]] = []
    if sample is not None:
        if not Path(sample).exists():
            print(f"(no committed sample at {sample}; rendering attitude1 seed 0 instead)")
            sample = render_case(Case("attitude1", 0, {}))
        clips.append(("sample " + Path(sample).stem, Path(sample), False))
    for case in cases if cases is not None else default_cases():
        clips.append((case.name(), render_case(case), case.degraded))
    rows, out = [], {}
    for name, path, degraded in clips:
        r = measure(path, repeats)
        out[name] = r
        k = 2.0 if degraded else 1.0
        worst_dq = max(abs(v) for v in r["dq_err"].values())
        ok = (abs(r["t_err_frames"]) <= k * TARGETS["t_frames"] and abs(r["v_err_pct"]) <= k * TARGETS["v_pct"]
              and worst_dq <= k * TARGETS["dq_deg"] and abs(r["w_err"]) <= k * TARGETS["w_deg_s"])
        rows.append([name, f"{r['t']:.5f}", f"{r['t_err_frames']:+.2f} ({r['t_unc_frames']:.2f})",
                     f"{r['v']:.2f}", f"{r['v_err_pct']:+.3f} ({r['v_unc_pct']:.3f})",
                     " ".join(f"{r['dq_err'][j]:+.4f}" for j in sorted(r["dq_err"])),
                     f"{r['w']:.3f}", f"{r['w_end']:.3f}", f"{r['w_err']:+.3f} ({r['w_unc']:.3f})", f"{r['w_truth']:.3f}",
                     f"{r['decode_s']:.2f}", f"{r['track_s']:.2f}", f"{r['ratio']:.2f}",
                     _z_cell(r), ("ok" if ok else "MISS") + (" (2x)" if degraded else "")])
    print(table(["clip", "t_r s", "err frames (unc)", "v mm/s", "err % (unc)", "dq 2/4/6 err deg",
                 "w deg/s", "w truth@end", "err (unc)", "w truth file", "decode s", "track s", "ratio", "err/unc t v dq w", "targets"],
                rows, title="track stage against truth (errors: measured - truth; unc: the tracker's own standard uncertainty)"))
    print(f"\ntargets: t_r within {TARGETS['t_frames']:g} frame, v within {TARGETS['v_pct']:g} %, joint changes within "
          f"{TARGETS['dq_deg']:g} deg, w within {TARGETS['w_deg_s']:g} deg/s; degraded clips ({DEGRADED}) twice that; "
          "speed ratio (tracking / decoding alone) at most 2")
    return out


def _z_cell(r: dict) -> str:
    """Normalised errors |err| / unc of t_r, v, the worst joint change and w (honest
    uncertainties keep them mostly below 2)."""
    zt = abs(r["t_err_frames"]) / r["t_unc_frames"]
    zv = abs(r["v_err_pct"]) / r["v_unc_pct"]
    zq = max(abs(r["dq_err"][j]) / r["dq_unc"][j] for j in r["dq_err"])
    zw = abs(r["w_err"]) / r["w_unc"]
    return f"{zt:.1f} {zv:.1f} {zq:.1f} {zw:.1f}"


def bench_corners(frames: int = 5, seed: int = 0) -> dict:
    """Corner accuracy on synthetic frames (pipeline.track.synth: 25-45 px markers, blur
    0.8 px, noise 1.5 grey): the detector's refinements alone, OpenCV's ECC on top, and the
    batched template fit the tracker uses. Prints rms corner error (px) and time per marker."""
    from pipeline.common.console import table
    from pipeline.render import quads as synth
    from pipeline.track import detect

    rng = np.random.default_rng(seed)
    shape = (480, 640)
    errs: dict[str, list] = {k: [] for k in ("none", "subpix", "contour", "contour + cv2 ECC", "contour + batched fit")}
    times: dict[str, float] = {k: 0.0 for k in errs}
    count = 0
    templates = detect.Templates("DICT_4X4_50", px_per_cell=8)
    for _ in range(frames):
        quads = synth.random_quads(rng, 12, shape)
        img = synth.draw_markers(shape, quads, "DICT_4X4_50", rng)
        for name in ("none", "subpix", "contour"):
            det = detect.detector("DICT_4X4_50", name)
            t0 = time.perf_counter()
            got = detect.detect(img, det)
            times[name] += time.perf_counter() - t0
            errs[name] += [got[i] - quads[i] for i in got if i in quads]
        ids = [i for i in got if i in quads]
        count += len(ids)
        t0 = time.perf_counter()
        for i in ids:
            r = detect.refine_ecc(img, got[i], templates.get(i))
            if r is not None:
                errs["contour + cv2 ECC"].append(r - quads[i])
        times["contour + cv2 ECC"] += time.perf_counter() - t0
        st = detect.stack([detect.pattern("DICT_4X4_50", i) for i in ids])
        t0 = time.perf_counter()
        out, _ = detect.fit_batch(img, np.stack([got[i] for i in ids]), st, iterations=6)
        times["contour + batched fit"] += time.perf_counter() - t0
        errs["contour + batched fit"] += [out[k] - quads[i] for k, i in enumerate(ids)]
    rows, res = [], {}
    for name, e in errs.items():
        rms = float(np.sqrt(np.mean(np.concatenate([x.ravel() for x in e]) ** 2)))
        res[name] = rms
        extra = "" if name in ("none", "subpix", "contour") else " (on top of the detector)"
        rows.append([name, f"{rms:.4f}", f"{1e3 * times[name] / count:.3f}{extra}"])
    print(table(["corners", "rms error px", "ms per marker"], rows,
                title=f"corner accuracy on {frames} synthetic frames, {count} markers (25-45 px, blur 0.8 px, noise 1.5 grey)"))
    return res


if __name__ == "__main__":
    import sys

    bench_corners() if sys.argv[1:] == ["corners"] else bench()
