"""Geometry benchmark (issue 14): ``pipeline bench geometry``.

Clips are rendered with a rig harder than the sample's and tracked twice, through the camera
model and through the one-plane homography, against the render stage's truth:

- ``sparse``: the rig camera tilted 2.2 deg, with its lens distortion, and four reference
  markers of which two sit close together on the ESD bracket (the arm leaves their hull);
- ``heights``: the same camera, the sample's six references, marker faces at their own
  heights (base 400 mm, upper arm 300, forearm 330, wrist 280, references 250: up to 150 mm
  apart);
- ``harsh``: ``sparse`` with mains flicker at 100 and 120 Hz, vignetting, slight defocus and a
  specular glint crossing a base marker; ``flicker``, ``vignetting``, ``defocus``, ``glint``:
  each alone (one attitude), to say which costs what;
- ``...-ffv1``: ``sparse`` and each single effect written lossless (the others go through the
  render stage's default MPEG-4 writer, a keyframe every 300 frames): an effect's own cost
  apart from what it does to a lossy codec (camera model only);
- ``...-h264``: ``sparse``, ``harsh`` and ``defocus`` through H.264 (libx264 at its default
  quality, crf 23, the scene's keyframe interval): the codec whose slow errors on soft markers
  are largest; ``...-h264-q18`` the same at crf 18, the quality a lab would keep footage at
  (camera model only). The two tell the geometry's error from the codec's: against the
  lossless clip of the same seed, a marker's centre is 0.023 px off at rest (one keyframe's
  quantisation, carried through the predicted frames) and scatters 0.034 px per frame in motion
  at crf 23 (about 0.15 and 0.23 mm on the table); 0.013 and 0.024 px at crf 18.

- ``...-tilt6``, ``...-hd``, ``...-low``: ``sparse`` (and ``heights`` once) through other
  cameras (:data:`CAMERAS`): the rig camera tilted 6 deg; a wide HD sensor with stronger
  distortion and tangential terms; a camera 4.6 m over the table with a short lens (k1 =
  -0.22), where marker heights weigh 1.6 times as much. Each gets its own verdict against the
  absolute targets. (They found faults the bench's own camera could not show: the
  distortion inverted in five fixed steps, 1.6 mm off through the short lens, where the render
  stage's shake was wrong the same way; and a reference 10 px from the frame's top edge never
  detected.)

- ``located``: some clips tracked a third time through the camera model with the camera's pose
  located from the clip itself (``pipeline camera locate``: the intrinsics from the camera
  file, the pose from the reference markers), as a lab must, where the other rows use the
  render's own pose: :data:`LOCATED_SEEDS` of ``sparse`` lossless through each camera, and the
  ``heights`` rig's three. Their verdict lines give the located centre's error beside the
  uncertainty ``locate`` states for it.

- ``calibrated``: the same clips once more, through a camera file calibrated (``pipeline camera
  calibrate``) from a board clip rendered through the clip's camera (30 views, the clip's
  seed) and then located from the clip: the lab's whole chain, with its own draw of a
  calibration's error, which the record carries from the file's stated covariance
  (:mod:`pipeline.track.camera_error`). Their verdict lines say whether the worst position
  lies within twice the stated position uncertainty.

Every clip has camera shake after the push (``SHAKE_PX``), which the camera model takes out
as a small turn of the camera per frame.

Per clip and mapping: the position error on the table of every body marker's centre in the
footage (the tracked group pose against the true one, at the layout's marker positions; a
marker on a face the attitude turns down is not on the arm, and its layout position lies off
the link, so it is left out): "sys", the worst
of its 21-frame running mean (the mapping's error where the arm is, frame noise averaged
out), "max" the worst single frame, "rms" over all frames (mm); the ejection velocity error
(%) and the uncertainty the tracker states for it; the worst joint-change error at separation
(deg) and its stated uncertainty; the ejection-time error (frames); the mapping's own
accuracy statement (:class:`pipeline.track.markers.MappingInfo`). Targets (issue): camera
model 0.5 mm, 0.2 %, 0.02 deg. The cost of an effect (target at most x1.5) compares the
harder rig with ``sparse`` on the same attitude 1 clips, :data:`SEEDS` of them
(:data:`LOSSLESS_SEEDS` written lossless, :data:`H264_SEEDS` through H.264; one clip's
velocity or joint-change error is one draw of the tracker's noise, so a ratio of two single
draws says little): the ratio of the rms over the seeds of each error (position sys and rms,
velocity, every joint's change; the separation instant's is shown beside them; the velocity's
and the joint changes' with the 90 % interval of the ratio that the draws leave) and of the mean
stated uncertainty of velocity and joint changes. Each writer's verdict line also gives the
velocity's rms over its clips beside the mean of their fits' own noise (the budget's ``fit``
line): with eight draws, a worst error near twice that noise is the footage's, not a bias. The
bench also counts the camera model's values within twice their stated uncertainty.

The rig files (declared formats: layout, camera) are written to the cache folder; the render
stage and the track stage share nothing else.
"""

from __future__ import annotations

import json
import math
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.common import DEG, MM

__all__ = ["CACHE", "CAMERAS", "CRF18_COST_SEEDS", "Case", "H264_SEEDS", "HEIGHTS_MM", "LOCATED_SEEDS",
           "LOSSLESS_SEEDS", "SEEDS", "SPARSE_REFERENCES_MM", "TARGETS", "bench", "default_cases", "realism_of", "tilted_camera", "write_layout", "write_rig"]

CACHE = Path(tempfile.gettempdir()) / "pipeline-geometry-bench"

#: Four references (world x, z mm): two close together on the ESD bracket, two posts.
SPARSE_REFERENCES_MM = ((-250.0, -705.0), (250.0, -705.0), (-3900.0, -1050.0), (3650.0, 1500.0))
#: Marker-face heights per group (mm, world y), up to 150 mm apart.
HEIGHTS_MM = {"base": 400.0, "link2": 300.0, "link4": 330.0, "link6": 280.0, "references": 250.0}
#: Issue 14 targets for the camera model.
TARGETS = dict(position_mm=0.5, v_pct=0.2, dq_deg=0.02, realism_factor=1.5)
#: The glint crosses this base marker.
GLINT_MARKER = 12
#: Camera shake after the push in every clip (px at the principal point).
SHAKE_PX = 1.5
#: The rigs with a single effect on top of ``sparse``.
SINGLE = ("flicker", "vignetting", "defocus", "glint")
#: Seeds of the attitude 1 clips an effect's cost is measured on (the first also at attitudes 4
#: and 5). Eight: on lossless footage the velocity errors are about 0.05 % rms, so over four
#: clips one draw far out (a seed whose fit the tension rule narrows) made an effect's ratio
#: x2 or x1 by itself.
SEEDS = (41, 51, 52, 53, 54, 55, 56, 57)
#: ... and those written lossless: sixteen. There the velocity errors are smallest (about 0.05 %
#: rms) and one draw weighs most: flicker's cost on seeds 41-57 read x1.60, on seeds 58-65 x0.99
#: (session 13; its fit's noise x1.22 and x1.13).
LOSSLESS_SEEDS = SEEDS + (58, 59, 60, 61, 62, 63, 64, 65)
#: ... and those written through H.264 as well, at its default quality and at crf 18: sixteen
#: too (four until session 14, eight until session 21): defocus's velocity cost at crf 18 read
#: x1.75 on eight clips and x1.55 on sixteen, its fits' noise x1.12 and x1.14 (the sparse rig's
#: eight crf-18 draws fell below their own noise, rms 0.068 % against 0.11); an rms over n draws
#: is uncertain by about 1/sqrt(2n), a ratio of two by 1/sqrt(n): 35 % at eight, 25 % at sixteen.
H264_SEEDS = LOSSLESS_SEEDS
#: ... and sixteen more for ``sparse`` and ``defocus`` at crf 18, where defocus's cost on sixteen
#: could be told neither over nor under x1.5 (x1.55, 90 % 1.02-2.37); on thirty-two it reads
#: x1.67 (1.24-2.24), a cost over x1 at the 90 % level (session 23).
CRF18_COST_SEEDS = H264_SEEDS + tuple(range(66, 82))
#: Cameras besides the bench's own ("tilt": the rig camera tilted 2.2 deg), as (intrinsics fx,
#: fy, cx, cy px; distortion k1, k2, p1, p2, k3; size px; tilt deg; height of the centre m;
#: turn about the optical axis deg). The centre stays over the rig camera's (x, z).
CAMERAS = {
    "tilt6": ((1020.0, 1020.0, 641.3, 509.2), (-0.035, 0.008, 0.0, 0.0, 0.0), (1280, 1024), 6.0, 7.25, 0.0),
    "hd": ((1180.0, 1180.0, 965.0, 530.0), (-0.12, 0.025, 0.0008, -0.0005, 0.0), (1920, 1080), 3.5, 7.25, -4.0),
    "low": ((650.0, 655.0, 652.0, 498.0), (-0.22, 0.05, 0.0, 0.0, -0.004), (1280, 1024), 2.2, 4.6, 0.0),
}
#: Seeds of the other cameras' clips (lossless; the first also through MPEG-4).
CAMERA_SEEDS = (41, 51)
#: Lossless sparse-rig seeds (through the bench's camera; the other cameras: CAMERA_SEEDS)
#: also tracked with the camera located from the clip (mapping "located").
LOCATED_SEEDS = (41, 51, 52, 53)
#: Board views of each calibration behind a "calibrated" row (the calibrate tests' count).
CALIBRATION_VIEWS = 30


@dataclass(frozen=True)
class Case:
    """One clip: ``rig`` ("sparse", "heights", "harsh" or one of SINGLE), attitude name, seed
    and the render stage's ``writer`` (mp4v: lossy MPEG-4 with few keyframes; ffv1: lossless;
    h264) at ``quality`` (crf or qscale; None: the writer's default), through ``camera``."""

    rig: str
    attitude: str
    seed: int
    writer: str = "mp4v"
    quality: float | None = None  # the writer's crf / qscale (None: its default)
    camera: str = "tilt"  # "tilt" (the bench's) or a name in CAMERAS

    def name(self) -> str:
        return (f"{self.rig}-{self.attitude}-s{self.seed}" + ("" if self.writer == "mp4v" else f"-{self.writer}")
                + ("" if self.quality is None else f"-q{self.quality:g}")
                + ("" if self.camera == "tilt" else f"-{self.camera}"))

    @property
    def coding(self) -> str:
        """The writer and its quality, as the verdicts name them ("h264", "h264 crf 18")."""
        return self.writer if self.quality is None else f"{self.writer} crf {self.quality:g}"


@dataclass(frozen=True)
class Row:
    """Errors of one clip through one mapping (SI: m, relative, rad, frames), with the
    tracker's stated uncertainties; ``dq_joints``/``dq_unc_joints`` per plane joint."""

    case: Case
    mapping: str
    pos_max: float
    pos_rms: float
    v_rel: float
    dq_joints: tuple[float, ...]
    t_frames: float
    info: object = field(default=None, compare=False)
    pos_sys: float = math.nan
    v_unc: float = math.nan
    dq_unc_joints: tuple[float, ...] = ()
    t_unc: float = math.nan
    v_unc_fit: float = math.nan
    located_off: float = math.nan  # m: the located camera centre's distance from the render's
    located_unc: float = math.nan  # m: the largest per-axis standard uncertainty locate stated
    camera_pos_unc: float = math.nan  # m: the camera file's stated uncertainty at the arm (record's camera_file)

    @property
    def dq(self) -> float:
        """The worst joint's change error (rad)."""
        return max(abs(e) for e in self.dq_joints)

    @property
    def dq_unc(self) -> float:
        """The largest stated joint-change uncertainty (rad)."""
        return max(self.dq_unc_joints, default=math.nan)


def default_cases() -> list[Case]:
    """sparse, heights and harsh with attitudes 1, 4 and 5 (two arm reaches, and the attitude whose
    joints stick nearest separation); sparse, harsh and
    each single effect with attitude 1 and every seed of :data:`SEEDS`; sparse and each single
    effect once more written lossless (FFV1, :data:`LOSSLESS_SEEDS`), which tells an effect's
    own cost from what it does to a lossy codec; sparse, harsh and defocus through H.264 at its
    default quality and at crf 18 (:data:`H264_SEEDS`; sparse and defocus at crf 18
    :data:`CRF18_COST_SEEDS`); ``sparse`` through each of
    :data:`CAMERAS` (:data:`CAMERA_SEEDS` lossless, the first also through MPEG-4) and
    ``heights`` through the short lens."""
    first = [Case(r, a, s) for r in ("sparse", "heights", "harsh")
             for a, s in (("attitude1", SEEDS[0]), ("attitude4", 44), ("attitude5", 45))]
    seeded = [Case(r, "attitude1", s) for r in ("sparse", "harsh") + SINGLE for s in SEEDS]
    lossless = [Case(r, "attitude1", s, "ffv1") for r in ("sparse",) + SINGLE for s in LOSSLESS_SEEDS]
    h264 = [Case(r, "attitude1", s, "h264", q) for q in (None, 18.0) for r in ("sparse", "harsh", "defocus")
            for s in H264_SEEDS]
    h264 += [Case(r, "attitude1", s, "h264", 18.0) for r in ("sparse", "defocus") for s in CRF18_COST_SEEDS]
    cameras = [Case("sparse", "attitude1", s, w, None, c) for c in CAMERAS
               for s, w in [(s, "ffv1") for s in CAMERA_SEEDS] + [(CAMERA_SEEDS[0], "mp4v")]]
    cameras.append(Case("heights", "attitude1", CAMERA_SEEDS[0], "ffv1", None, "low"))
    return list(dict.fromkeys(first + seeded + lossless + h264 + cameras))


def _mappings(case: Case) -> tuple[str, ...]:
    """The camera model for every clip; the one-plane homography beside it for the MPEG-4
    clips of the first seed and attitudes 4 and 5 (what the camera model saves); the camera
    model through a camera located from the clip ("located") for the sparse rig's lossless
    :data:`LOCATED_SEEDS` (:data:`CAMERA_SEEDS` through the other cameras) and the heights rig
    through the bench's camera, and on those clips once more through a camera calibrated from a
    rendered board clip and then located ("calibrated")."""
    out = ("camera model", "homography") if case.writer == "mp4v" and case.seed in (SEEDS[0], 44, 45) else ("camera model",)
    located = ((case.rig == "sparse" and case.writer == "ffv1"
                and case.seed in (LOCATED_SEEDS if case.camera == "tilt" else CAMERA_SEEDS))
               or (case.rig == "heights" and case.camera == "tilt"))
    return out + ("located", "calibrated") if located else out


def realism_of(rig_: str):
    """The render options of a rig name."""
    from pipeline.render.clip import Realism

    return {"harsh": Realism.harsh(GLINT_MARKER), "flicker": Realism(flicker_hz=(100.0, 120.0)),
            "vignetting": Realism(vignetting=True), "defocus": Realism(defocus=True),
            "glint": Realism(glint=GLINT_MARKER)}.get(rig_, Realism())


def tilted_camera(tilt_deg: float = 2.2):
    """The rig camera (markers/camera.toml: intrinsics, distortion, centre) with its tilt off
    the table normal scaled to ``tilt_deg`` (deg), heading kept."""
    import cv2

    from pipeline.rig import Camera, load_camera

    cam = load_camera()
    R = cv2.Rodrigues(cam.rvec)[0]
    nadir = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # looking straight down, image y along +z
    b = cv2.Rodrigues(nadir.T @ R)[0].ravel()
    tilt = math.hypot(b[0], b[2])
    b[[0, 2]] *= tilt_deg * DEG / tilt
    R2 = nadir @ cv2.Rodrigues(b)[0]
    return Camera(cam.K, cam.dist, cam.size, cv2.Rodrigues(R2)[0].ravel(), -R2 @ cam.centre, "")


def other_camera(name: str):
    """The camera ``name`` of :data:`CAMERAS`: its intrinsics and distortion, posed as the rig
    camera tilted by its tilt (heading kept, then turned about its optical axis by its turn)
    with its centre at its height over the rig camera's (x, z)."""
    import cv2

    from pipeline.rig import Camera

    (fx, fy, cx, cy), dist, size, tilt, height, turn = CAMERAS[name]
    base = tilted_camera(tilt)
    R = cv2.Rodrigues(np.array([0.0, 0.0, turn * DEG]))[0] @ cv2.Rodrigues(base.rvec)[0]
    centre = base.centre.copy()
    centre[1] = height
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return Camera(K, np.array(dist, float), size, cv2.Rodrigues(R)[0].ravel(), -R @ centre, "")


def write_layout(path: Path, references_mm=None, heights_mm: dict | None = None) -> Path:
    """The committed layout's body markers with ``references_mm`` ((x, z), ...; None: the
    committed references) and ``heights_mm`` ({group or "references": mm}) as a layout file."""
    from pipeline.rig import load_layout

    base = load_layout()
    lines = [f'dictionary = "{base.dictionary}"', f"marker_side_mm = {base.side / MM!r}",
             f"plane_height_mm = {base.plane_height / MM!r}", 'units = "mm, deg"']
    if heights_mm:
        lines += ["[height_mm]"] + [f"{k} = {float(v)!r}" for k, v in heights_mm.items()]
    refs = ([(r.id, r.position[0] / MM, r.position[1] / MM) for r in base.references] if references_mm is None
            else [(i, x, z) for i, (x, z) in enumerate(references_mm)])
    for i, x, z in refs:
        lines += ["", "[[reference]]", f"id = {i}", f"world_mm = [{x!r}, {z!r}]"]
    for m in base.markers:
        lines += ["", "[[marker]]", f"id = {m.id}", f'body = "{m.body}"',
                  f"position_mm = [{m.position[0] / MM!r}, {m.position[1] / MM!r}]", f"angle_deg = {m.angle / DEG!r}"]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_rig(folder: Path) -> dict[str, Path]:
    """Write the benchmark's camera and layout files into ``folder``; name -> path."""
    from pipeline.rig import write_camera

    folder.mkdir(parents=True, exist_ok=True)
    camera = folder / "camera-tilt.toml"
    write_camera(tilted_camera(), camera, note="rig camera tilted 2.2 deg (bench geometry)")
    files = {"camera": camera, "camera-tilt": camera,
             "sparse": write_layout(folder / "layout-sparse.toml", SPARSE_REFERENCES_MM),
             "heights": write_layout(folder / "layout-heights.toml", None, HEIGHTS_MM)}
    for name, (_, dist, size, tilt, height, turn) in CAMERAS.items():
        path = folder / f"camera-{name}.toml"
        write_camera(other_camera(name), path, note=f"bench geometry camera {name}: {size[0]}x{size[1]} px, k1 "
                     f"{dist[0]:g}, tilted {tilt:g} deg, {height:g} m over the table, turned {turn:g} deg")
        files[f"camera-{name}"] = path
    return files


def _render(case: Case, files: dict[str, Path], folder: Path) -> Path:
    from pipeline import rig
    from pipeline.model.data import DEFAULT_MODEL
    from pipeline.render.clip import render

    video = folder / f"{case.name()}.mp4"
    sidecar = video.with_suffix(".toml")
    if not sidecar.exists() or not video.with_suffix(".truth.json").exists():
        layout = files["heights" if case.rig == "heights" else "sparse"]
        render(case.attitude, DEFAULT_MODEL, video, seed=case.seed, layout_path=layout,
               camera_path=files[f"camera-{case.camera}"],
               realism=realism_of(case.rig), shake_px=SHAKE_PX, progress=False, writer=case.writer,
               quality=case.quality)
    return rig.load_sidecar(sidecar).video  # the writer's own file name (FFV1 goes into .mkv)


def _measure(case: Case, video: Path, mapping: str) -> Row:
    """Track ``video`` through ``mapping`` and compare with its truth files."""
    import pandas as pd

    from pipeline import rig
    from pipeline.model import dynamics
    from pipeline.model.data import load_manipulator
    from pipeline.track import Clip, track
    from pipeline.track.frames import open_frames

    sc = rig.load_sidecar(video.with_suffix(".toml"))
    am = dynamics.build(load_manipulator(sc.model))
    layout = rig.load_layout(sc.layout)
    camera = rig.load_camera(sc.camera)
    located_off = located_unc = math.nan
    if mapping in ("located", "calibrated"):
        from pipeline.camera.calibrate import locate

        # the file's intrinsics (the render's, or calibrated from a board clip), the pose from the clip
        source = sc.camera if mapping == "located" else _calibrated(camera, case, video.parent)
        loc = locate(video, sc.layout, source)
        located_off = float(np.linalg.norm(loc.camera.centre - camera.centre))
        located_unc = float(max(loc.centre_unc))
        camera = loc.camera
    clip = Clip(sc.capture_fps, sc.start_time, layout, camera, am, np.asarray(sc.joints, float), sc.frames,
                str(video), "camera model" if mapping in ("located", "calibrated") else mapping)
    r = track(open_frames(video), clip, progress=False)
    truth = json.loads(video.with_suffix(".truth.json").read_text())
    m = r.measured
    v_rel = m["ejection_velocity_mm_s"] / truth["ejection_velocity_mm_s"] - 1
    dq_joints = tuple((m["joint_change_at_separation_deg"][k] - truth["joint_change_at_separation_deg"][k]) * DEG
                      for k in truth["joint_change_at_separation_deg"])
    t_frames = (m["ejection_time_s"] - truth["ejection_time_s"]) * sc.capture_fps
    seen = {m for m, c in zip(r.markers.ids, np.moveaxis(r.markers.corners, 1, 0)) if np.isfinite(c).any()}
    err, sys_ = _position_errors(r.tracks, pd.read_csv(video.with_suffix(".truth.csv")), layout, seen)
    v_unc = m["ejection_velocity_mm_s_unc"] / m["ejection_velocity_mm_s"]
    dq_unc_joints = tuple(m["joint_change_at_separation_deg_unc"][k] * DEG for k in truth["joint_change_at_separation_deg"])
    t_unc = m["ejection_time_s_unc"] * sc.capture_fps
    v_unc_fit = m["ejection_velocity_mm_s_budget"]["fit"] / m["ejection_velocity_mm_s"]
    cam_file = (m.get("mapping") or {}).get("camera_file") or {}
    return Row(case, mapping, float(np.max(err)), float(np.sqrt(np.mean(err**2))), v_rel, dq_joints, t_frames,
               r.mapping, sys_, float(v_unc), dq_unc_joints, float(t_unc), float(v_unc_fit), located_off, located_unc,
               float(cam_file.get("position_unc_mm", math.nan)) * MM)


def _calibrated(camera, case: Case, root: Path) -> Path:
    """A camera file calibrated (``pipeline camera calibrate``) from a board clip rendered
    through ``camera``'s intrinsics (30 views, seed the clip's; cached in ``root``): its own
    draw of a calibration's error, and the covariance it states."""
    from dataclasses import replace

    from pipeline.camera.calibrate import calibrate_camera
    from pipeline.render.board import render_board_clip
    from pipeline.rig import DEFAULT_BOARD, load_board

    folder = root / f"board-{case.camera}-s{case.seed}"
    out = root / f"calibrated-{case.camera}-s{case.seed}.toml"
    if not (folder / "views.toml").exists():
        render_board_clip(replace(camera, rvec=np.zeros(3), tvec=np.zeros(3)), load_board(DEFAULT_BOARD), folder,
                          n_views=CALIBRATION_VIEWS, seed=case.seed, ss=2)
    if not out.exists():
        calibrate_camera(folder, DEFAULT_BOARD, out, progress=False)
    return out


def _position_errors(tracks, truth, layout, seen: set[int], window: int = 21) -> tuple[np.ndarray, float]:
    """Distances (m) between tracked and true world (x, z) of the centre of every body marker
    in the footage (``seen``: ids found in some frame; a layout marker on a face the attitude
    turns down is not on the arm, and its layout position lies off the link), all frames where
    its group was measured (not gap-filled), and the worst distance of the error vectors'
    running mean over ``window`` frames (m)."""
    from pipeline.rig import planar_to_world

    out, worst = [], 0.0
    for body, g in tracks.groupby("body"):
        g = g[~g["filled"].astype(bool)].dropna(subset=["x_m"])
        uw = np.array([m.position for m in layout.on_body(body) if m.id in seen]).reshape(-1, 2)
        if not len(uw) or f"{body}_x_mm" not in truth or not len(g):
            continue
        tr = truth.set_index("frame").loc[g["frame"]]
        d = np.stack([planar_to_world(np.array([x, z, a]), uw) - planar_to_world(np.array([X, Z, A]), uw)
                      for (x, z, a), (X, Z, A) in zip(g[["x_m", "z_m", "heading_rad"]].to_numpy(),
                                                      np.column_stack([tr[f"{body}_x_mm"] * MM, tr[f"{body}_z_mm"] * MM,
                                                                       tr[f"{body}_angle_deg"] * DEG]))])
        out.append(np.hypot(d[..., 0], d[..., 1]).ravel())
        if len(d) >= window:
            c = np.cumsum(np.concatenate([np.zeros((1,) + d.shape[1:]), d]), axis=0)
            mean = (c[window:] - c[:-window]) / window
            worst = max(worst, float(np.max(np.hypot(mean[..., 0], mean[..., 1]))))
    return (np.concatenate(out) if out else np.array([math.nan])), worst


def bench(cases: list[Case] | None = None, folder: str | Path | None = None) -> dict:
    """Render (cached in ``folder``), track through both mappings, print the table and the
    verdicts; returns the rows and verdicts."""
    from pipeline.common.console import table

    root = Path(folder) if folder is not None else CACHE
    files = write_rig(root)
    rows: list[Row] = []
    t0 = time.perf_counter()
    for case in cases or default_cases():
        video = _render(case, files, root)
        for mapping in _mappings(case):
            rows.append(_measure(case, video, mapping))
    print(table(["clip", "mapping", "pos sys mm", "max", "rms", "v err %", "(unc)", "dq err deg", "(unc)",
                 "t err frames", "(unc)", "mapping says"],
                [[r.case.name(), r.mapping, f"{r.pos_sys / MM:.2f}", f"{r.pos_max / MM:.2f}", f"{r.pos_rms / MM:.2f}",
                  f"{100 * r.v_rel:+.3f}", f"{100 * r.v_unc:.3f}", f"{r.dq / DEG:.4f}", f"{r.dq_unc / DEG:.4f}",
                  f"{r.t_frames:+.2f}", f"{r.t_unc:.2f}", f"+/-{r.info.position_unc / MM:.2f} mm"
                  + ("" if not r.info.one_plane_error else f", one plane {100 * r.info.one_plane_error:.1f} %")]
                 for r in rows],
                title="geometry: tilted camera with distortion, sparse references, marker heights, harsh light, "
                "other cameras"))
    verdicts = _verdicts(rows)
    for line in verdicts:
        print(line)
    print(f"({time.perf_counter() - t0:.0f} s; clips and rig files in {root})")
    return {"rows": rows, "verdicts": verdicts}


def _worst(rows: list[Row], rig_: str, mapping: str, coding: str = "mp4v", camera: str = "tilt") -> dict:
    sel = [r for r in rows if r.case.rig == rig_ and r.mapping == mapping and r.case.coding == coding
           and r.case.camera == camera]
    if not sel:
        return {}
    return {"position_mm": max(r.pos_sys for r in sel) / MM, "v_pct": max(abs(r.v_rel) for r in sel) * 100,
            "dq_deg": max(r.dq for r in sel) / DEG, "position_max_mm": max(r.pos_max for r in sel) / MM,
            "v_rms_pct": _rms(r.v_rel for r in sel) * 100, "v_fit_pct": float(np.mean([r.v_unc_fit for r in sel])) * 100,
            "n": len(sel)}


def _verdicts(rows: list[Row]) -> list[str]:
    """One line per check of the issue's targets."""
    out = []
    for rig_ in ("sparse", "heights", "harsh") + SINGLE:
        cam, hom = _worst(rows, rig_, "camera model"), _worst(rows, rig_, "homography")
        if not cam:
            continue
        ok = all(cam[k] <= TARGETS[k] for k in ("v_pct", "dq_deg")) and (
            rig_ == "heights" or cam["position_mm"] <= TARGETS["position_mm"])
        out.append(f"{rig_}: camera model worst position {cam['position_mm']:.2f} mm (target "
                   f"{TARGETS['position_mm']}; single frames {cam['position_max_mm']:.2f}), velocity "
                   f"{cam['v_pct']:.3f} % ({TARGETS['v_pct']}), joint change {cam['dq_deg']:.4f} deg "
                   f"({TARGETS['dq_deg']}): {'ok' if ok else 'MISSED'}; one-plane homography "
                   f"{hom['position_mm']:.2f} mm, {hom['v_pct']:.2f} %, {hom['dq_deg']:.4f} deg")
    for coding in ("ffv1", "h264", "h264 crf 18"):
        for rig_ in ("sparse", "harsh") + SINGLE:
            cam = _worst(rows, rig_, "camera model", coding)
            if cam:
                ok = all(cam[k] <= TARGETS[k] for k in ("v_pct", "dq_deg", "position_mm"))
                # the velocity's worst of a few clips against its fit's own noise (what one clip's
                # error scatters by at least): whether a miss is the footage's noise or a bias
                out.append(f"{rig_} ({coding}): camera model worst position {cam['position_mm']:.2f} mm, velocity "
                           f"{cam['v_pct']:.3f} %, joint change {cam['dq_deg']:.4f} deg: {'ok' if ok else 'MISSED'}; "
                           f"velocity rms {cam['v_rms_pct']:.3f} % over {cam['n']} clips, their fits' noise "
                           f"{cam['v_fit_pct']:.3f} % (mean)")
    for camera in CAMERAS:
        for rig_ in ("sparse", "heights"):
            cams = [(c, _worst(rows, rig_, "camera model", c, camera)) for c in ("ffv1", "mp4v")]
            cams = [(c, w) for c, w in cams if w]
            if not cams:
                continue
            hom = _worst(rows, rig_, "homography", "mp4v", camera)
            ok = all(w[k] <= TARGETS[k] for _, w in cams for k in ("v_pct", "dq_deg", "position_mm"))
            out.append(f"{rig_} through camera {camera}: camera model worst "
                       + "; ".join(f"{c} ({w['n']} clips) position {w['position_mm']:.2f} mm, velocity {w['v_pct']:.3f} %, "
                                   f"joint change {w['dq_deg']:.4f} deg" for c, w in cams)
                       + f": {'ok' if ok else 'MISSED'}"
                       + (f"; one-plane homography {hom['position_mm']:.2f} mm, {hom['v_pct']:.2f} %" if hom else ""))
    for mapping, how in (("located", "located from the clip"), ("calibrated", "calibrated from a board clip and located")):
        for camera in ("tilt",) + tuple(CAMERAS):
            for rig_ in ("sparse", "heights"):
                sel = [r for r in rows if r.mapping == mapping and r.case.rig == rig_ and r.case.camera == camera]
                if not sel:
                    continue
                worst = {"position_mm": max(r.pos_sys for r in sel) / MM,
                         "v_pct": max(abs(r.v_rel) for r in sel) * 100, "dq_deg": max(r.dq for r in sel) / DEG}
                ok = all(worst[k] <= TARGETS[k] for k in worst)
                stated = ""
                if mapping == "calibrated":  # the positions' stated u: the camera file's and the per-frame fit's
                    u_pos = [math.hypot(r.camera_pos_unc, r.info.position_unc) for r in sel]
                    stated = (f"; stated position u (camera file and per-frame fit) up to {max(u_pos) / MM:.2f} mm, "
                              f"worst position within 2u {sum(r.pos_sys < 2 * u for r, u in zip(sel, u_pos))}/{len(sel)}")
                out.append(f"{rig_} through camera {camera} {how} ({len(sel)} clips): worst position "
                           f"{worst['position_mm']:.2f} mm, velocity {worst['v_pct']:.3f} %, joint change "
                           f"{worst['dq_deg']:.4f} deg: {'ok' if ok else 'MISSED'}; the located centre off by up to "
                           f"{max(r.located_off for r in sel) / MM:.1f} mm, locate's stated u (largest axis) up to "
                           f"{max(r.located_unc for r in sel) / MM:.1f} mm{stated}")
    for coding in ("mp4v", "ffv1", "h264", "h264 crf 18"):
        for rig_ in ("harsh",) + SINGLE:
            line = _cost(rows, rig_, coding)
            if line:
                out.append(line)
    out.append(_coverage([r for r in rows if r.mapping == "camera model"]))
    for mapping, how in (("located", "camera located from the clip,"),
                         ("calibrated", "camera calibrated from a board clip and located,")):
        sel = [r for r in rows if r.mapping == mapping]
        if sel:
            out.append(_coverage(sel).replace("camera model,", how))
    return out


def _coverage(rows: list[Row]) -> str:
    """How many of the camera model's values lie within twice their stated uncertainty."""
    pairs = {"velocity": [(r.v_rel, r.v_unc) for r in rows],
             "joint changes": [(e, u) for r in rows for e, u in zip(r.dq_joints, r.dq_unc_joints)],
             "separation instant": [(r.t_frames, r.t_unc) for r in rows]}
    parts = [f"{k} {sum(abs(e) < 2 * u for e, u in v)}/{len(v)}" for k, v in pairs.items()]
    return "camera model, |error| < 2u (target 95 %): " + ", ".join(parts)


def _rms(values) -> float:
    v = np.asarray(list(values), float)
    return float(np.sqrt(np.mean(v**2))) if len(v) else math.nan


def _ratio_interval(ratio: float, n: int, level: float = 0.90) -> tuple[float, float]:
    """The ``level`` interval of the true ratio of two rms errors from a measured ``ratio``,
    each rms over ``n`` independent zero-mean normal draws (the squared ratio over the true
    one is then F(n, n) distributed)."""
    from scipy.stats import f

    lo, hi = f.ppf([(1 - level) / 2, (1 + level) / 2], n, n)
    return ratio / math.sqrt(hi), ratio / math.sqrt(lo)


def _cost(rows: list[Row], rig_: str, coding: str) -> str | None:
    """The verdict line of one effect's cost: its rig against ``sparse`` on the clips both
    have (attitude, seed; camera model) written the same way (``coding``, :attr:`Case.coding`):
    the ratios of the rms errors (the velocity's and the joint changes' with their 90 %
    interval, :func:`_ratio_interval`) and of the mean stated uncertainties."""
    def clips(r_):
        return {(r.case.attitude, r.case.seed): r for r in rows if r.case.rig == r_ and r.case.coding == coding
                and r.mapping == "camera model" and r.case.camera == "tilt"}

    worse, base = clips(rig_), clips("sparse")
    both = sorted(set(worse) & set(base))
    if not both:
        return None
    figures = {"position sys": lambda r: [r.pos_sys], "position rms": lambda r: [r.pos_rms],
               "velocity": lambda r: [r.v_rel], "joint changes": lambda r: list(r.dq_joints),
               "separation instant": lambda r: [r.t_frames]}
    ratios = {k: _rms(x for c in both for x in f(worse[c])) / _rms(x for c in both for x in f(base[c]))
              for k, f in figures.items()}
    # a ratio of two rms over n draws each is a draw itself: the velocity's and the joint
    # changes' (zero-mean errors; a clip's three joints counted as three draws) get the 90 %
    # interval of the ratio behind them
    spread = {k: _ratio_interval(ratios[k], len(both) * len(figures[k](base[both[0]])))
              for k in ("velocity", "joint changes")}
    # the errors of a few clips are a few draws: the velocity fit's noise (its residuals'
    # scatter over ~200 frames per clip) says what the effect costs the velocity in the mean;
    # the stated totals (shown) also hold the change with the window, itself one noisy draw
    # per clip (under noise alone about 0.8 of the fit's noise)
    ratios["velocity fit noise"] = float(np.mean([worse[c].v_unc_fit for c in both])
                                         / np.mean([base[c].v_unc_fit for c in both]))
    stated = {"u(v)": lambda r: r.v_unc, "u(joint changes)": lambda r: r.dq_unc}
    shown_only = {k: float(np.mean([f(worse[c]) for c in both]) / np.mean([f(base[c]) for c in both]))
                  for k, f in stated.items()}
    # the values are position, velocity and joint changes; the separation instant is
    # issue 10's, shown beside them
    within = all(v <= TARGETS["realism_factor"] for k, v in ratios.items() if k != "separation instant")
    shown = [k for k in ratios if k != "separation instant"]
    return (f"{rig_} / sparse ({coding}, {len(both)} clips, camera model): errors (rms) "
            + ", ".join(f"{k} x{ratios[k]:.2f}" + (f" (90 % {spread[k][0]:.2f}-{spread[k][1]:.2f})" if k in spread else "")
                        for k in shown)
            + f" (target x{TARGETS['realism_factor']}: " + ("ok" if within else "MISSED")
            + "); stated (mean, shown) " + ", ".join(f"{k} x{v:.2f}" for k, v in shown_only.items())
            + f"; separation instant x{ratios['separation instant']:.2f} (shown)")
