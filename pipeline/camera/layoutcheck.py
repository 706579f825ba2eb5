"""Layout check: the layout's predicted markers over a clip's first frame, beside what is seen.

Predicted corners come from the rig files: reference markers from their world (x, z) in the
marker plane; body markers from their group's pose at rest, i.e. the sidecar attitude
(``joints_deg``, or its named ``attitude``) through ``dynamics.reference_axes`` /
``dynamics.body_poses`` and ``rig.planar_to_world``; all projected with the located camera.
Detected corners are OpenCV's ArUco detector's on the first frame, template-fitted as the
track stage does (pipeline.track.detect.refine_ecc).

Heights. Every marker is predicted at its own height (the layout's ``height_mm``). A marker
whose face stands higher than the layout says appears farther from the camera's nadir (the
image of the point straight below the camera), by r dh / (D - h) px at r px from the nadir
with the camera D above the origin: the check splits each detected-minus-predicted centre
offset into its radial part (along the ray from the nadir) and the rest, and turns the radial
part into the height error it implies, dh = radial (D - h) / r (where r > NADIR_PX).

Pose rule (what the track stage needs): a body's pose takes 2 markers seen, or 1 marker whose
4 corners are used - the track stage fits all 4 corners of every marker, so one marker gives a
pose, but its heading lever arm is only the marker side. Bodies with fewer than 2 markers seen
are listed; bodies with none seen have no pose at all and fail the check.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from pipeline.camera.calibrate import detect_markers
from pipeline.errors import InputError, PipelineError
from pipeline.rig import Camera, Layout, load_camera, load_layout, planar_to_world
from pipeline.rig.camera import require_pose
from pipeline.rig.layout import check_heights

__all__ = ["HEIGHT_FLAG", "LayoutCheck", "MIN_MARKERS", "NADIR_PX", "check_layout", "draw", "predicted_corners",
           "radial_offsets", "rest_joints"]

MIN_MARKERS = 2  # markers a body's pose needs (1 will do when its 4 corners are used)
NADIR_PX = 80.0  # markers nearer the nadir than this (px) give no height reading
HEIGHT_FLAG = 0.010  # implied height errors larger than this (m) are listed


@dataclass(frozen=True)
class LayoutCheck:
    """The check's findings. ``picture``: the PNG written; ``seen``: ids detected; ``unknown``:
    seen but not in the layout; ``missing``: in the layout, never seen; ``bodies``: (name,
    markers in the layout, markers seen) per rigid group; ``short``: the groups with fewer than
    MIN_MARKERS seen; ``offsets_px``: id -> largest predicted-vs-detected corner distance (px);
    ``references_seen``: how many reference markers were seen; ``radial``: id -> (radial
    offset px, across offset px, implied height error m or None) of the detected centre
    against the predicted one (see the module doc)."""

    picture: str
    seen: tuple[int, ...]
    unknown: tuple[int, ...]
    missing: tuple[int, ...]
    bodies: tuple[tuple[str, int, int], ...]
    short: tuple[str, ...]
    offsets_px: dict
    references_seen: int
    radial: dict = None

    @property
    def ok(self) -> bool:
        """No unknown ids, a reference seen, and every body with at least one marker seen."""
        return not self.unknown and self.references_seen > 0 and all(n > 0 for _, _, n in self.bodies)

    def lines(self) -> list[str]:
        worst = max(self.offsets_px.items(), key=lambda kv: kv[1]) if self.offsets_px else None
        out = [f"wrote {self.picture}",
               f"seen: {_ids(self.seen)}",
               f"seen but not in the layout: {_ids(self.unknown)}",
               f"in the layout but never seen: {_ids(self.missing)}"]
        for name, n_layout, n_seen in self.bodies:
            flag = ("" if n_seen >= MIN_MARKERS else
                    "  <- 1 marker: pose from its 4 corners only" if n_seen == 1 else "  <- no pose")
            out.append(f"body {name}: {n_layout} markers in the layout, {n_seen} seen{flag}")
        if worst:
            out.append(f"predicted vs detected corners: worst {worst[1]:.1f} px (id {worst[0]}), "
                       f"median {np.median(list(self.offsets_px.values())):.1f} px")
        out += self.height_lines()
        out.append(f"rule: a body's pose needs {MIN_MARKERS} markers, or 1 marker with its 4 corners used")
        out.append("layout check: " + ("ok" if self.ok else "PROBLEMS (see above)"))
        return out


    def height_lines(self) -> list[str]:
        """The height check: the worst implied height error, and each one over HEIGHT_FLAG."""
        known = {i: v for i, v in (self.radial or {}).items() if v[2] is not None}
        if not known:
            return ["heights: no marker far enough from the camera's nadir to check"]
        worst = max(known, key=lambda i: abs(known[i][2]))
        out = [f"heights (radial offsets from the camera's nadir): worst id {worst}, radial {known[worst][0]:+.2f} px "
               f"(across {known[worst][1]:+.2f} px) -> face {known[worst][2] * 1e3:+.0f} mm from its height_mm"]
        for i, (rad, across, dh) in sorted(known.items()):
            if abs(dh) > HEIGHT_FLAG and i != worst:
                out.append(f"  id {i}: radial {rad:+.2f} px (across {across:+.2f} px) -> {dh * 1e3:+.0f} mm")
        return out


def _ids(ids) -> str:
    return ", ".join(map(str, ids)) if ids else "none"


def rest_joints(video: Path) -> tuple[np.ndarray, Path]:
    """Joint variables q (n,) rad of the attitude at rest and the model file, from the clip's
    sidecar (the one sidecar reader and attitude resolver)."""
    from pipeline.model.data import load_manipulator, resolve_attitude
    from pipeline.rig import load_sidecar, sidecar_path

    path = sidecar_path(video)
    if not path.exists():
        raise InputError(path, "", f"no sidecar beside {video.name}: write {path.name} with joints_deg = [...] "
                                   f"(see docs/rig-setup.md)")
    sc = load_sidecar(path, video)
    att = resolve_attitude(sc.attitude, sc.joints, load_manipulator(sc.model), path)
    return np.asarray(att.q, float), sc.model


def predicted_corners(layout: Layout, camera: Camera, q: np.ndarray, model: Path) -> tuple[dict, dict]:
    """(id -> predicted image corners (4, 2) px of every layout marker, group name -> world
    pose (X, Z, phi) at rest) for joint variables ``q`` (n,) rad of the arm in ``model``."""
    from pipeline.model import dynamics
    from pipeline.model.data import load_manipulator

    arm = load_manipulator(model)
    if len(q) != arm.n_joints:
        raise PipelineError(f"the sidecar's joints_deg has {len(q)} values; {arm.name} has {arm.n_joints} joints")
    am = dynamics.build(arm)
    poses = dynamics.body_poses(am, dynamics.configuration(q), dynamics.reference_axes(am, q))
    names = [b.name for b in arm.bodies]
    group_pose = {}
    out = {}
    for m in layout.markers:
        if m.body not in names:
            raise InputError(layout.source, f"marker id {m.id}",
                             f"body {m.body!r} is not a body of {arm.name} ({', '.join(names)})")
        pose = poses[names.index(m.body)]
        group_pose[m.body] = pose
        xz = planar_to_world(pose, layout.corners_of(m))
        world = np.column_stack([xz[:, 0], np.full(4, layout.height_of(m)), xz[:, 1]])
        out[m.id] = camera.project(world)
    for r in layout.references:
        xz = layout.corners_of(r)
        out[r.id] = camera.project(np.column_stack([xz[:, 0], np.full(4, layout.height_of(r)), xz[:, 1]]))
    return out, group_pose


def radial_offsets(predicted: dict, detected: dict, layout: Layout, camera: Camera) -> dict:
    """id -> (radial px, across px, implied height error m or None) for every marker both
    predicted and detected: the detected-minus-predicted centre offset split along and across
    the ray from the camera's nadir (projected at the marker's height) to the predicted centre."""
    C = camera.centre
    heights = layout.marker_heights()
    out = {}
    for mid in sorted(set(predicted) & set(detected)):
        h = heights.get(mid, layout.plane_height)
        nadir = camera.project(np.array([[C[0], h, C[2]]]))[0]
        p = predicted[mid].mean(axis=0)
        d = detected[mid].mean(axis=0) - p
        r = float(np.hypot(*(p - nadir)))
        if r < 1e-6:
            continue
        e = (p - nadir) / r
        rad, across = float(d @ e), float(d[0] * -e[1] + d[1] * e[0])
        out[mid] = (rad, across, rad * (C[1] - h) / r if r > NADIR_PX else None)
    return out


def draw(gray: np.ndarray, predicted: dict, detected: dict, layout: Layout, radial: dict | None = None) -> np.ndarray:
    """BGR picture: ``gray`` frame, predicted markers (magenta, thin, "id" below) and their
    bodies (lines between a body's marker centres, name at the first), detected markers
    (green, with id above), the radial part of each centre offset 20 times enlarged (orange
    arrow, with the implied height error in mm); a legend at the top."""
    img = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    h = img.shape[0]
    scale = max(0.4, h / 1400)
    mag, green, cyan = (255, 0, 255), (0, 220, 0), (255, 200, 0)
    for body in sorted({m.body for m in layout.markers}):
        centres = [predicted[m.id].mean(axis=0) for m in layout.on_body(body)]
        for a, b in zip(centres, centres[1:]):
            cv2.line(img, tuple(np.rint(a).astype(int)), tuple(np.rint(b).astype(int)), cyan, 1, cv2.LINE_AA)
        p = np.rint(centres[0]).astype(int)
        cv2.putText(img, body, (int(p[0]) + 8, int(p[1]) - 8), cv2.FONT_HERSHEY_SIMPLEX, scale, cyan, 1, cv2.LINE_AA)
    for mid, c in predicted.items():
        cv2.polylines(img, [np.rint(c).astype(np.int32)], True, mag, 1, cv2.LINE_AA)
        lo = np.rint(c.max(axis=0)).astype(int)
        cv2.putText(img, str(mid), (int(c[:, 0].min()), int(lo[1]) + int(14 * scale)), cv2.FONT_HERSHEY_SIMPLEX,
                    scale * 0.8, mag, 1, cv2.LINE_AA)
    for mid, c in detected.items():
        cv2.polylines(img, [np.rint(c).astype(np.int32)], True, green, 2, cv2.LINE_AA)
        cv2.circle(img, tuple(np.rint(c[0]).astype(int)), 3, green, -1, cv2.LINE_AA)
        cv2.putText(img, str(mid), (int(c[:, 0].min()), int(c[:, 1].min()) - 4), cv2.FONT_HERSHEY_SIMPLEX,
                    scale * 0.8, green, 1, cv2.LINE_AA)
    orange = (0, 140, 255)
    for mid, (rad, _, dh) in (radial or {}).items():
        p = predicted[mid].mean(axis=0)
        d = detected[mid].mean(axis=0) - p
        n = float(np.hypot(*d))
        if n > 0:
            tip = p + 20 * d * (abs(rad) / n)
            cv2.arrowedLine(img, tuple(np.rint(p).astype(int)), tuple(np.rint(tip).astype(int)), orange, 2,
                            cv2.LINE_AA, tipLength=0.3)
        if dh is not None and abs(dh) > HEIGHT_FLAG:
            cv2.putText(img, f"{dh * 1e3:+.0f} mm", tuple(np.rint(p + [8, 16]).astype(int)), cv2.FONT_HERSHEY_SIMPLEX,
                        scale * 0.8, orange, 1, cv2.LINE_AA)
    cv2.putText(img, "green: detected (dot = corner 0)   magenta: predicted from layout + camera + sidecar"
                "   orange: radial offset x20 (height error)",
                (10, int(24 * scale) + 6), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def check_layout(video: str | Path, layout_path: str | Path, camera_path: str | Path,
                 out_png: str | Path) -> LayoutCheck:
    """Check ``layout_path`` against the first frame of ``video``: write the picture
    ``out_png`` and return what was seen, missing, unknown and short (see module doc)."""
    from pipeline.track.frames import open_frames

    video, out_png = Path(video), Path(out_png)
    layout = load_layout(layout_path)
    camera = load_camera(camera_path)
    require_pose(camera, "the layout check")
    check_heights(layout, float(camera.centre[1]), camera.source)
    q, model = rest_joints(video)
    first = next(iter(open_frames(video)), None)
    if first is None:
        raise InputError(video, "", "holds no frames")
    predicted, _ = predicted_corners(layout, camera, q, model)
    from pipeline.track.detect import Templates, detector

    detected = detect_markers(first, detector(layout.dictionary, "subpix"), Templates(layout.dictionary))
    radial = radial_offsets(predicted, detected, layout, camera)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out_png), draw(first, predicted, detected, layout, radial)):
        raise PipelineError(f"{out_png}: cannot write the picture (use a .png name in a writable folder)")
    known = layout.ids()
    bodies = []
    for name in dict.fromkeys(m.body for m in layout.markers):
        on = [m.id for m in layout.on_body(name)]
        bodies.append((name, len(on), sum(1 for i in on if i in detected)))
    offsets = {i: float(np.max(np.linalg.norm(detected[i] - predicted[i], axis=1)))
               for i in sorted(detected) if i in predicted}
    return LayoutCheck(str(out_png), tuple(sorted(detected)), tuple(sorted(set(detected) - known)),
                       tuple(sorted(known - set(detected))), tuple(bodies),
                       tuple(n for n, _, s in bodies if s < MIN_MARKERS), offsets,
                       sum(1 for r in layout.references if r.id in detected), radial)
