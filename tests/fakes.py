"""Fake track-stage outputs built from the simulation (for report, run and calibrate tests
before/without the render and track stages): signals.csv, tracks.csv, measured.json, a tiny
video, a sidecar, a camera and a layout file."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.model import dynamics, simulate as sim

LAYOUT = """dictionary = "DICT_4X4_50"
marker_side_mm = 60.0
plane_height_mm = 100.0
[[marker]]
id = 0
body = "base"
position_mm = [0.0, 0.0]
[[marker]]
id = 1
body = "link2"
position_mm = [0.0, 300.0]
[[reference]]
id = 10
world_mm = [400.0, 0.0]
"""


def write_camera(path: Path, size=(320, 240)) -> None:
    import cv2

    from pipeline.rig import Camera, write_camera as wc

    R = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # looking down the table normal
    centre = np.array([0.0, 6.0, 0.8])
    rvec = cv2.Rodrigues(R)[0].ravel()
    K = np.array([[120.0, 0, size[0] / 2], [0, 120.0, size[1] / 2], [0, 0, 1]])
    wc(Camera(K, np.zeros(5), size, rvec, -R @ centre), path)


def write_video(path: Path, frames: int = 12, size=(320, 240)) -> None:
    import cv2

    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, size)
    for i in range(frames):
        img = np.full((size[1], size[0], 3), 40 + (i % 150), np.uint8)
        w.write(img)
    w.release()


def fake_track_result(arm, q0, *, B: float | None = None, fps: float = 250.0, duration: float = 1.2,
                      noise_deg: float = 0.0, seed: int = 0, velocity_noise_mm_s: float = 0.0, findings=()):
    """A TrackResult as the tracker would make it from footage of the simulated motion with
    damping ``B``, its tables built from the record's declared columns (SI), one frame kept."""
    from pipeline.track import TrackResult
    from pipeline.track.record import SIGNAL_COLUMNS, TRACK_COLUMNS

    a = arm.with_damping(B) if B is not None else arm
    am = dynamics.build(a)
    s = sim.simulate(am, q0)
    t = np.arange(0.0, duration, 1.0 / fps)
    smp = s.sample(t)
    rng = np.random.default_rng(seed)
    travel = smp.q[:, dynamics.IZ]
    sig = {"t_s": t, "base_travel_m": travel, "base_velocity_m_s": smp.v[:, dynamics.IZ]}
    for j in arm.plane_joints:
        q = smp.q[:, am.joint_index(j)] + np.radians(rng.normal(0, noise_deg, len(t)))
        sig[f"joint{j}_rad"] = q
        sig[f"joint{j}_change_rad"] = q - q0[j - 1]
        sig[f"joint{j}_rate_rad_s"] = smp.v[:, am.joint_index(j)]
    fixed = [c for c in SIGNAL_COLUMNS if "<k>" not in c]
    per = [c.replace("<k>", str(j)) for j in arm.plane_joints for c in SIGNAL_COLUMNS if "<k>" in c]
    signals = pd.DataFrame(sig)[fixed + per]
    rows = []
    for k, ti in enumerate(t):
        for g in arm.rigid_groups():
            x, z, h = smp.bodies[k, g[0]]
            rows.append({"frame": k, "t_s": ti, "body": arm.bodies[g[0]].name, "x_m": x, "z_m": z,
                         "heading_rad": h, "markers": 2, "residual_m": 1e-4, "filled": False})
    tracks = pd.DataFrame(rows)[TRACK_COLUMNS]
    m = s.characteristics.to_json()
    m["ejection_velocity_mm_s"] += rng.normal(0, velocity_noise_mm_s) if velocity_noise_mm_s else 0.0
    m["ejection_velocity_mm_s_unc"] = max(2.0, velocity_noise_mm_s)
    m["ejection_velocity_mm_s_budget"] = {"fit": m["ejection_velocity_mm_s_unc"], "codec": 0.0, "window": 0.0,
                                          "tension": 0.0, "unconfirmed": 0.0, "shake": 0.0}
    m["ejection_time_s_unc"] = 0.002
    m["joint_change_at_separation_deg_unc"] = {str(j): 0.05 for j in arm.plane_joints}
    m["angular_velocity_deg_s_unc"] = 0.2
    m["joint_change_at_stable_deg_unc"] = {str(j): 0.05 for j in arm.plane_joints}
    m["stable_time_s_unc"] = 0.01
    m["stable_velocity_mm_s_unc"] = 2.0
    m["attitude_from_frames_deg"] = [math.degrees(v) + 0.01 for v in q0]
    m["capture_rate_hz"] = fps
    m["frames"] = len(t)
    m["findings"] = [f.to_json() for f in findings]
    frame = len(t) // 3
    image = np.full((240, 320), 60, np.uint8)
    return TrackResult({c: tracks[c].to_numpy() for c in tracks.columns},
                       {c: signals[c].to_numpy() for c in signals.columns}, m, tuple(findings), len(t), None, {frame: image})


def write_test_inputs(folder: Path, name: str, attitude: str, frames: int = 300,
                      model: Path | None = None, sidecar_frames: int | None = None) -> Path:
    """A small video ``name``.mp4 with its sidecar (and camera/layout files); returns the video."""
    from pipeline.model.data import DEFAULT_ATTITUDES, DEFAULT_MODEL, load_attitudes, load_manipulator

    folder.mkdir(parents=True, exist_ok=True)
    video = folder / f"{name}.mp4"
    write_video(video, frames)
    write_camera(folder / "camera.toml")
    (folder / "layout.toml").write_text(LAYOUT)
    q = load_attitudes(DEFAULT_ATTITUDES, load_manipulator())[attitude].q_deg
    text = (f'video = "{video.name}"\ncapture_fps = 250.0\nframes = {sidecar_frames or frames}\nstart_time_s = 0.0\n'
            f'layout = "layout.toml"\ncamera = "camera.toml"\nmodel = "{model or DEFAULT_MODEL}"\n'
            f'attitude = "{attitude}"\njoints_deg = [{", ".join(repr(v) for v in q)}]\n')
    (folder / f"{name}.toml").write_text(text)
    return video


class FakeTheory:
    """Stands in for model.theory.TheoryResult while that module is being written: the
    simulation with the velocity scaled by 1.02 and the joint changes by 0.95."""

    def __init__(self, am, q0):
        from dataclasses import replace

        self._s = sim.simulate(am, q0)
        self._am = am
        self._q0 = np.asarray(q0, float)
        self.plane_joints = tuple(am.arm.plane_joints)
        ch = self._s.characteristics
        self.characteristics = replace(
            ch, ejection_velocity=1.02 * ch.ejection_velocity,
            joint_change_at_separation={j: 0.95 * v for j, v in ch.joint_change_at_separation.items()})

    def sample(self, times):
        smp = self._s.sample(times)
        q = np.column_stack([self._q0[j - 1] + 0.95 * (smp.q[:, self._am.joint_index(j)] - self._q0[j - 1])
                             for j in self.plane_joints])
        return 1.02 * smp.v[:, dynamics.IZ], q


def fake_theory_predict(am, q0, **kw):
    return FakeTheory(am, q0)


class _FakeTheoryModule:
    """Stands in for the theory module as the plane-state prediction sees it
    (``pipeline.model.predict.theory``), leaving the space state's own theory alone."""

    predict = staticmethod(fake_theory_predict)


FAKE_THEORY = _FakeTheoryModule()
