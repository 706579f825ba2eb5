"""What the camera file's own uncertainty does to the measurement.

A calibrated camera file states the covariance of its intrinsics (``pipeline camera
calibrate``) and the standard uncertainty of its camera centre (``pipeline camera locate``).
Neither shows in the clip: the references' residuals about the mapping say how well the model
fits where the references are, not how wrong it is where the arm goes. So it is carried
through linearly: the clip's frames are mapped again through cameras moved one standard
deviation along each independent direction of that uncertainty, and what moves is taken as
the uncertainty of the table positions, of the base travel's scale over the velocity's window,
of the arm's displacement over its flight (the stable velocity's scale), of the joint changes
and of the spin.

How each direction moves the camera, as a lab's would have: intrinsics moved, the pose is
located again from the references (their median corners over the clip), since ``camera
locate`` would have found another pose through other intrinsics, and each frame's shake is
fitted as the track stage fits it; the centre moved, the turn is fitted again per frame (the
track stage holds the centre and fits only a turn). The differences are central (the camera
moved plus and minus one standard deviation), halved; a direction the references fix wholly
moves nothing at the arm, one they fix in part moves what they leave.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from pipeline.rig import Camera, Layout

__all__ = ["CameraFileEffect", "WEAK_POSITION_MM", "camera_file_effect", "directions"]

#: A camera file whose stated uncertainty puts the arm's markers this far (mm, 1-sigma) or
#: more off on the table gets a warning (the issue's target for positions is 0.5 mm).
WEAK_POSITION_MM = 2.0


@dataclass(frozen=True)
class CameraFileEffect:
    """The camera file's stated uncertainty carried to the measurement (all 1-sigma):
    ``position`` (m) the worst body-marker corner's table position over the frames sampled;
    ``scale`` (dimensionless) the relative uncertainty of the base travel over the velocity's
    window (the ejection velocity's, relative); ``joints`` joint -> the joint change's (rad),
    at separation, and ``joints_stable`` at the stable time (empty without one); ``stated``:
    what the file states ("intrinsics", "centre", both joined by " and ", or "" for nothing,
    when every value is zero); ``spin`` (rad/s) the common heading rate's over the flight
    (the groups' mean turn over it, divided by its span: from the stable time, or where the
    momentum is read from after separation, to the clip's end; None without a flight);
    ``flight_scale`` (dimensionless) the relative uncertainty of the groups' mean displacement
    from where the momentum is read to the clip's end (the stable velocity's, relative; None
    without a flight); ``joints_rest`` joint -> the rest attitude's (rad: the joint angles
    measured from the frames at rest, which the theory takes as its input)."""

    position: float
    scale: float
    joints: dict[int, float]
    stated: str
    joints_stable: dict[int, float] = field(default_factory=dict)
    spin: float | None = None
    flight_scale: float | None = None
    joints_rest: dict[int, float] = field(default_factory=dict)

    def message(self) -> str:
        if not self.stated:
            return ("the camera file states no uncertainty (no [uncertainty] table: a file from `pipeline camera "
                    "calibrate` and `pipeline camera locate` has one), so the stated uncertainties leave out "
                    "the calibration's error")
        worst = max((u for u in self.joints.values() if math.isfinite(u)), default=math.nan)
        text = (f"the camera file's stated uncertainty ({self.stated}) carried to the arm: +/-{self.position * 1e3:.2f} "
                f"mm on the table, {100 * self.scale:.3f} % of the velocity, up to {math.degrees(worst):.4f} deg on "
                "the joint changes" + ("" if self.spin is None else f", {math.degrees(self.spin):.4f} deg/s on the spin")
                + ("" if self.flight_scale is None else f", {100 * self.flight_scale:.3f} % of the stable velocity")
                + " (in their uncertainties)"
                + ("; not carried to the spin and the stable velocity: the arm is not seen in flight"
                   if self.spin is None else ""))
        unseen = [k for k, u in self.joints.items() if not math.isfinite(u)] + (
            ["the velocity"] if not math.isfinite(self.scale) else []) + (
            ["the spin"] if self.spin is not None and not math.isfinite(self.spin) else []) + (
            ["the stable velocity"] if self.flight_scale is not None and not math.isfinite(self.flight_scale) else [])
        if unseen:  # (the arm not seen whole at the moments it is judged at)
            text += f"; not carried to {', '.join(map(str, unseen))}: the arm was not seen whole where it is judged"
        if self.position * 1e3 > WEAK_POSITION_MM:
            text += (f"; over {WEAK_POSITION_MM:g} mm: calibrate the lens over the whole view and locate the camera "
                     "from references spread over it")
        return text

    def finding(self):
        """The same as a :class:`pipeline.common.Finding` (code ``camera_file``; "warning" where
        the positions' uncertainty exceeds :data:`WEAK_POSITION_MM`, else "info"), value in mm."""
        from pipeline.common import Finding

        weak = bool(self.stated) and self.position * 1e3 > WEAK_POSITION_MM
        return Finding("camera_file", self.message(), "warning" if weak else "info", None,
                       float(self.position * 1e3) if self.stated else None, "mm")

    def to_json(self) -> dict:
        return {"stated": self.stated, "position_unc_mm": self.position * 1e3, "velocity_unc_rel": self.scale,
                "joint_change_unc_deg": {str(k): math.degrees(v) for k, v in self.joints.items()},
                "angular_velocity_unc_deg_s": None if self.spin is None else math.degrees(self.spin),
                "stable_velocity_unc_rel": self.flight_scale,
                "initial_joints_unc_deg": {str(k): math.degrees(v) for k, v in self.joints_rest.items()}}


def directions(camera: Camera) -> list[tuple[str, np.ndarray]]:
    """One standard deviation along each independent direction of the file's uncertainty:
    ("intrinsics", (9,) step of :data:`pipeline.rig.camera.INTRINSICS`) for each of
    :meth:`Camera.intrinsics_steps`, then ("centre", (3,) m step) for each world axis."""
    out: list[tuple[str, np.ndarray]] = [("intrinsics", step) for step in camera.intrinsics_steps()]
    if camera.centre_unc is not None:
        out += [("centre", np.eye(3)[k] * float(camera.centre_unc[k])) for k in range(3) if camera.centre_unc[k] > 0]
    return out


def _moved_centre(camera: Camera, step: np.ndarray) -> Camera:
    R = cv2.Rodrigues(np.asarray(camera.rvec, float))[0]
    return replace(camera, tvec=-R @ (camera.centre + step))


def _poses(camera: Camera, corners: np.ndarray, ids, layout: Layout, groups, exclude) -> tuple[np.ndarray, np.ndarray]:
    """Body corners (F, Mb, 4, 2) m and group poses (F, G, 3) of ``corners`` (F, M, 4, 2) px
    through ``camera`` (the camera model, the shake fitted in each frame)."""
    from pipeline.track import markers as mk  # (markers imports nothing of this module)

    mapper = mk.PlaneMap(ids, layout, camera, "camera model", exclude=frozenset(exclude))
    maps = [mapper.frame(c) for c in corners]
    pts = np.stack([m.points for m in maps])
    pp = mk.PlanePoints(mapper.body_ids, pts, np.zeros(len(maps)), np.array([m.n_refs for m in maps]), "camera model")
    return pts, mk.fit_groups(pp, layout, groups).poses


def camera_file_effect(corners: np.ndarray, ids: tuple[int, ...], layout: Layout, camera: Camera,
                       groups: tuple[str, ...], joints: tuple[int, ...], frames: dict[str, int],
                       samples: np.ndarray, exclude=(), spin_s: float | None = None) -> CameraFileEffect:
    """The camera file's stated uncertainty carried to the measurement (module docstring).

    ``corners`` (F, M, 4, 2) px of the markers ``ids`` in the decoded frames (tracks.corners);
    ``groups`` the rigid groups' names (base first) and ``joints`` the plane joint before each
    group after the first; ``frames``: decoded frame indices "rest" (the arm at rest), "before"
    and "after" (the ends of the velocity's window), "separation", "stable" if there is a stable
    time, and "flight", "spin" and "end" if the arm is seen in flight: where the stable
    velocity's (and the momentum's) frames start, where the spin's start (the stable time or
    "flight"), ``spin_s`` (s) before the last; ``samples`` more
    frame indices over the clip where the positions are judged; ``exclude`` references left out
    of the mapping. The camera model only (the homography uses no calibration but the lens')."""
    steps = directions(camera)
    stated = " and ".join(dict.fromkeys(kind for kind, _ in steps))
    if not steps:
        return CameraFileEffect(0.0, 0.0, {k: 0.0 for k in joints}, "",
                                {k: 0.0 for k in joints} if "stable" in frames else {}, joints_rest={k: 0.0 for k in joints})
    from pipeline.track import markers as mk
    from pipeline.track.joints import wrap

    pick = np.array(sorted({*frames.values(), *np.asarray(samples, int).tolist()}))
    row = {f: i for i, f in enumerate(pick)}
    C = corners[pick]
    mapper = mk.PlaneMap(ids, layout, camera, "camera model", exclude=frozenset(exclude))
    with np.errstate(all="ignore"):  # the references stand still: their median corners (R, 4, 2)
        img = np.nanmedian(corners[:, mapper.ref_cols], axis=0)
    seen = np.all(np.isfinite(img), axis=(1, 2))
    world = np.concatenate([mapper.ref_world[m] for m, k in zip(mapper.ref_ids, seen) if k] or [np.zeros((0, 3))])
    img = img[seen].reshape(-1, 2)
    relocate = len(world) >= 6  # below that no pose: the intrinsics moved under the file's pose

    def measure(cam: Camera):
        pts, poses = _poses(cam, C, ids, layout, groups, exclude)
        travel = poses[row[frames["after"]], 0, 1] - poses[row[frames["before"]], 0, 1]
        rel = np.diff(poses[:, :, 2], axis=1)
        at = [rel[row[frames[k]]] - rel[row[frames["rest"]]] for k in ("separation", "stable") if k in frames]
        at.append(rel[row[frames["rest"]]])  # the rest attitude itself (last)
        # the spin is the headings' common slope over the flight: their mean turn over its span;
        # the stable velocity the centre of mass's, here the groups' mean displacement over it
        a, b, c = (row[frames["spin"]], row[frames["flight"]], row[frames["end"]]) if flight else (0, 0, 0)
        turn = float(np.mean(wrap(poses[c, :, 2] - poses[a, :, 2])))
        moved = np.mean(poses[c, :, :2] - poses[b, :, :2], axis=0)
        return pts, travel, np.array(at), turn, moved  # ..., (2 or 3, G - 1) rad, rad, (2,) m

    flight = all(k in frames for k in ("flight", "spin", "end")) and bool(spin_s)

    _, span, _, _, moved_by = measure(camera)
    d_pts, d_scale, d_dq, d_spin, d_flight = [], [], [], [], []
    for kind, step in steps:
        moved = []
        for sign in (1.0, -1.0):
            if kind == "intrinsics":
                cam = camera.with_intrinsics(camera.intrinsics + sign * step)
                cam = cam.refit_pose(world, img) if relocate else cam
            else:
                cam = _moved_centre(camera, sign * step)
            moved.append(measure(cam))
        d_pts.append(0.5 * (moved[0][0] - moved[1][0]))
        d_scale.append(0.5 * (moved[0][1] - moved[1][1]) / span if span else math.nan)
        d_dq.append(0.5 * wrap(moved[0][2] - moved[1][2]))
        d_spin.append(0.5 * (moved[0][3] - moved[1][3]) / spin_s if flight else 0.0)
        d_flight.append(0.5 * float(np.dot(moved[0][4] - moved[1][4], moved_by)) / float(np.dot(moved_by, moved_by))
                        if flight and np.any(moved_by) else math.nan)
    with np.errstate(all="ignore"):
        u_pts = np.sqrt(np.sum(np.sum(np.square(d_pts), axis=-1), axis=0))  # (F, Mb, 4) m
    position = float(np.nanmax(u_pts)) if np.isfinite(u_pts).any() else math.nan
    scale = float(math.sqrt(sum(s * s for s in d_scale)))
    u_dq = np.sqrt(np.sum(np.square(d_dq), axis=0))  # (2 or 3, G - 1): separation, [stable,] rest
    stable = {k: float(u) for k, u in zip(joints, u_dq[1])} if len(u_dq) > 2 else {}
    rest = {k: float(u) for k, u in zip(joints, u_dq[-1])}
    return CameraFileEffect(position, scale, {k: float(u) for k, u in zip(joints, u_dq[0])}, stated, stable,
                            float(math.sqrt(sum(w * w for w in d_spin))) if flight else None,
                            float(math.sqrt(sum(f * f for f in d_flight))) if flight else None, rest)
