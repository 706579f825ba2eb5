"""Marker corners through a clip: the tracking loop (decode in a background thread, search in
predicted windows, template fit), the corners' image -> table mapping (camera model or
homography, :mod:`pipeline.track.plane`) and what it implies, and the group fits.

Array form: ``corners`` (F, M, 4, 2) px for the layout's M marker ids in a fixed order, NaN
where a marker was not found in a frame.
"""

from __future__ import annotations

import math
import queue
import threading
from dataclasses import dataclass, field, replace
from typing import Iterable

import cv2
import numpy as np

from pipeline.rig import Camera, Layout
from pipeline.track import detect as dt
from pipeline.track import plane as pl

__all__ = ["GroupPoses", "MAPPINGS", "MISFIT_WARN_PX", "MappingInfo", "MarkerTracks", "OUTLIER_HALF", "OUTLIER_RATIO",
           "PlanePoints", "SHAKE_EVIDENT", "ShakeChoice", "choose_mapping", "choose_shake", "fit_groups", "mapping_info",
           "reference_misfit", "steadiness", "to_plane", "track_markers"]


@dataclass(frozen=True)
class MarkerTracks:
    """Image corners of every layout marker in every frame: ``ids`` (M,), ``corners``
    (F, M, 4, 2) px (NaN: not found), ``unknown``: ids seen that the layout does not know,
    ``change`` (F,): mean absolute grey difference to the previous frame on a sparse grid
    (NaN for the first; near zero for a frame the recorder repeated)."""

    ids: tuple[int, ...]
    corners: np.ndarray
    unknown: frozenset[int]
    change: np.ndarray

    @property
    def n_frames(self) -> int:
        return len(self.corners)


def _background(frames: Iterable[np.ndarray], depth: int = 16):
    """Iterate ``frames`` in a thread (decoding overlaps the tracking); errors re-raised. The
    thread starts at once (the consumer can prepare while the first frame is decoded); close
    the iterator returned if it is not run to its end."""
    q: queue.Queue = queue.Queue(maxsize=depth)
    done = object()
    stop = threading.Event()

    def run():
        try:
            for f in frames:
                if stop.is_set():
                    return
                q.put(f)
            q.put(done)
        except BaseException as exc:  # handed to the consumer
            q.put(exc)

    def consume():
        try:
            while True:
                item = q.get()
                if item is done:
                    return
                if isinstance(item, BaseException):
                    raise item
                yield item
        finally:
            stop.set()
            while th.is_alive():
                try:
                    q.get_nowait()
                except queue.Empty:
                    th.join(0.01)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return consume()


def _with_change(frames: Iterable[np.ndarray]):
    """Pairs (frame, change) for ``frames`` (grey (H, W) uint8): the mean absolute grey
    difference to the previous frame on a sparse grid (every 8th pixel of every 8th row; NaN
    for the first). Run in the decoding thread (:func:`_background`), where the frame is
    still in cache and the core has time to spare; the tracking loop has none."""
    previous = None
    for gray in frames:
        sparse = np.ascontiguousarray(gray[::8, ::8])
        yield gray, (math.nan if previous is None else cv2.norm(sparse, previous, cv2.NORM_L1) / sparse.size)
        previous = sparse


def _predict(last: np.ndarray | None, prev: np.ndarray | None) -> np.ndarray | None:
    """Corners (M, 4, 2) expected in the next frame from the last two frames' (M, 4, 2) (NaN:
    not found): constant velocity where a marker was found in both, else where it was last
    found, NaN where it was not found in the last frame."""
    if last is None:
        return None
    if prev is None:
        return last
    return np.where(np.isfinite(prev), 2 * last - prev, last)


def track_markers(frames: Iterable[np.ndarray], layout: Layout, *, refine: str = "template",
                  progress: bool = True, total: int | None = None, desc: str = "tracking",
                  camera: Camera | None = None, mapping: str = "auto") -> MarkerTracks:
    """Corners of the layout's markers in every frame of ``frames`` (grey (H, W) uint8).

    ``refine``: "template" (the batched template fit, detect.fit_batch), or a detector
    refinement ("none", "subpix", "contour") alone. With ``camera``, the ``mapping`` asked for
    is checked before the first frame (:func:`to_plane` maps the corners afterwards, all frames
    at once). Raises ValueError if there are no frames; InputError if the camera model is asked
    for and the camera has no pose.
    """
    from tqdm import tqdm

    ids = tuple(sorted(layout.ids()))
    det = dt.detector(layout.dictionary, "contour" if refine == "template" else refine)
    finder = dt.Finder(det, layout.dictionary, frozenset(ids), templates=refine == "template")
    assert finder.order == ids
    none = np.full((len(ids), 4, 2), np.nan)
    if camera is not None:
        choose_mapping(camera, mapping)  # a camera model asked of a camera without a pose: say so now
    rows, unknown, change, last, prev = [], set(), [], None, None
    bar = tqdm(total=total, desc=desc, unit="frame", disable=not progress, leave=False)
    threads = cv2.getNumThreads()
    # one OpenCV thread here: the other core decodes (frames come from a background thread), and
    # OpenCV's parallel loops over the small template maps cost more CPU time than they save
    cv2.setNumThreads(1)
    source = _background(_with_change(frames))
    try:
        if refine == "template":
            finder.prepare()  # the templates, while the first frame is decoded
        for gray, changed in source:
            pred = _predict(last, prev)
            found, unk = finder.find_rows(gray, none if pred is None else pred)
            unknown |= unk
            rows.append(found)
            change.append(changed)
            prev, last = last, found
            bar.update()
    finally:
        source.close()
        cv2.setNumThreads(threads)
        bar.close()
    if not rows:
        raise ValueError("no frames")
    return MarkerTracks(ids, np.stack(rows), frozenset(unknown), np.array(change))


# --------------------------------------------------------------------------------------------
# image -> table


#: The mappings (see pipeline.track.plane); "auto": the camera model when the camera file
#: carries a pose, else the homography.
MAPPINGS = ("auto", "camera model", "homography")


def choose_mapping(camera: Camera, mapping: str = "auto") -> str:
    """"camera model" or "homography" for ``mapping`` (one of MAPPINGS; "camera" means
    "camera model"). InputError (one line) if the camera model is asked for and the camera
    file has no pose; ValueError for an unknown name."""
    from pipeline.rig.camera import require_pose

    name = "camera model" if mapping == "camera" else mapping
    if name not in MAPPINGS:
        raise ValueError(f"mapping must be one of {', '.join(MAPPINGS)}, got {mapping!r}")
    if name == "auto":
        return "camera model" if camera.located else "homography"
    if name == "camera model":
        require_pose(camera)
    return name


@dataclass(frozen=True)
class PlanePoints:
    """Body-marker corners on the table: ``ids`` (Mb,), ``points`` (F, Mb, 4, 2) world (x, z) m
    of each corner at its marker's height (camera model) or in the references' plane
    (homography); NaN where not seen or where the frame had too few reference markers. Per
    frame (F,): the mapping fit's rms residual (m on the table; the camera model's pixel
    residual scaled by the references' depth), the reference markers used; ``params`` (F, 9):
    the shake rotation (3 rad, then zeros) or the homography (row-major, undistorted px -> m);
    ``kind``: "camera model" or "homography"; ``excluded``: references left out (ids)."""

    ids: tuple[int, ...]
    points: np.ndarray
    residual: np.ndarray
    n_references: np.ndarray
    kind: str = "homography"
    params: np.ndarray | None = field(default=None, repr=False, compare=False)
    camera: Camera | None = field(default=None, repr=False, compare=False)
    group_heights: tuple[tuple[str, float], ...] = ()
    excluded: tuple[int, ...] = ()  # references left out of the mapping (ids)
    shake: "ShakeChoice | None" = None  # how the camera model took the shake (None: homography)
    #: ``points`` with the shake taken the other way (held / per frame) where the choice was not
    #: evident (None: evident, or the homography): what the record's u(v) allows for
    other: np.ndarray | None = field(default=None, repr=False, compare=False)

    def to_image(self, frame: int, xz: np.ndarray, heights: np.ndarray) -> np.ndarray:
        """Image points (N, 2) px of world (x, z) points ``xz`` (N, 2) m at ``heights`` (N,)
        (world y, m) in decoded frame ``frame``, through the mapping that frame used (the
        inverse of the homography ignores the heights); NaN where the frame had none."""
        xz = np.asarray(xz, float).reshape(-1, 2)
        p = self.params[frame]
        if self.camera is None or not np.all(np.isfinite(p)):
            return np.full((len(xz), 2), np.nan)
        K, dist = self.camera.K, self.camera.dist
        if self.kind == "camera model":
            pose = pl.shaken(pl.CameraPose.of(self.camera), p[:3])
            world = np.column_stack([xz[:, 0], np.asarray(heights, float) * np.ones(len(xz)), xz[:, 1]])
            P = world @ pose.R.T + pose.t
        else:
            und = pl.apply(np.linalg.inv(p.reshape(3, 3)), xz)  # undistorted px
            P = np.column_stack([und, np.ones(len(und))]) @ np.linalg.inv(K).T
        px, _ = cv2.projectPoints(P.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, dist)
        return px.reshape(-1, 2)


#: A shake varying this far beyond the references' own scatter (:func:`plane.shake_evidence`;
#: for the homography :func:`_common_motion`) is taken frame by frame whatever the bodies show:
#: the references' noise alone gives 0.1-3 on the benches' clips, a camera shaken by a pixel
#: 160-20000.
SHAKE_EVIDENT = 10.0


@dataclass(frozen=True)
class ShakeChoice:
    """How the mapping took the camera's motion (``what``): the camera model's shake, each
    frame's fitted rotation (``per_frame``) or its mean over the clip (per set of references
    seen); the homography, each frame's or one fitted to all frames' references.
    ``evidence``: of the references most frames see, :func:`plane.shake_evidence` (camera
    model) or :func:`_common_motion` (homography), about 1 for their noise alone;
    ``steadiness`` (m): the body markers' frame-to-frame noise with the per-frame mapping and
    with it held (:func:`steadiness`)."""

    per_frame: bool
    evidence: float
    steadiness: tuple[float, float]
    what: str = "camera shake"  # or "homography" (the mapping without a camera model)

    @property
    def evident(self) -> bool:
        """The shake is plainly real (evidence above SHAKE_EVIDENT): no doubt about the choice."""
        return math.isfinite(self.evidence) and self.evidence > SHAKE_EVIDENT

    def message(self, rate_change: float | None = None) -> str:
        """One line for the report; ``rate_change`` (m/s): how far the ejection velocity moves
        with the shake taken the other way (None: not looked at)."""
        fit, held = (1e6 * s for s in self.steadiness)
        how = "fitted frame by frame" if self.per_frame else "held for the clip"
        text = (f"{self.what} {how}: the references vary {self.evidence:.3g} times as their own scatter explains "
                f"(taken as real above {SHAKE_EVIDENT:g}); the markers' frame-to-frame noise {fit:.1f} um frame by "
                f"frame, {held:.1f} um held")
        if rate_change is not None and math.isfinite(rate_change):
            text += (f"; the other way the ejection velocity moves by {rate_change * 1e3:+.3f} mm/s, which its "
                     "u holds (slow errors the frame-to-frame noise cannot show)")
        elif rate_change is not None:
            text += "; the other way the travel does not reach the spring's stroke (nothing added to u)"
        return text

    def finding(self, rate_change: float | None = None):
        """The same as a :class:`pipeline.common.Finding` (code ``camera_shake``, info; value:
        the evidence)."""
        from pipeline.common import Finding

        return Finding("camera_shake", self.message(rate_change), "info", None, float(self.evidence), "")


def steadiness(points: np.ndarray) -> float:
    """Frame-to-frame noise (m) of body-marker centres ``points`` (F, Mb, 4, 2) m on the table:
    the median over markers and axes of each series' white-noise level (events.noise_level);
    NaN if no marker has enough frames."""
    from pipeline.track.events import noise_level

    c = np.mean(points, axis=2)  # (F, Mb, 2); a corner missing makes the centre NaN
    levels = [noise_level(c[:, m, a]) for m in range(c.shape[1]) for a in range(2)]
    levels = [x for x in levels if math.isfinite(x)]
    return float(np.median(levels)) if levels else math.nan


def _common_motion(offsets: np.ndarray) -> float:
    """How far the references move together beyond their own scatter: ``offsets`` (F, K, 2) m,
    each reference's centre on the table (under a mapping held for the clip) minus where the
    layout puts it. The variance over frames of their mean offset, against what each one's
    scatter about that mean implies for it (its variance / K, with K / (K - 1) for the mean
    taken out), per axis, averaged: about 1 for noise alone. NaN with fewer than two
    references or ten frames."""
    F, K = offsets.shape[:2]
    if K < 2 or F < 10:
        return math.nan
    common = offsets.mean(axis=1)  # (F, 2)
    own = offsets - common[:, None, :]
    own -= own.mean(axis=0)  # a reference's steady offset (its survey) is not scatter
    noise = np.mean(own**2, axis=(0, 1)) * K / (K - 1) / K  # (2,) the mean's variance from scatter alone
    return float(np.mean(np.var(common, axis=0) / np.maximum(noise, 1e-300)))


def choose_shake(evidence: float, steady_fit: float, steady_held: float) -> ShakeChoice:
    """Take the per-frame shake if it is evidently real (``evidence`` > SHAKE_EVIDENT) or if it
    makes the bodies steadier (``steady_fit`` < ``steady_held``, m); else hold it. A shake fitted
    to the references' noise adds that noise to every body marker (flicker or a codec moving two
    clustered references together reads as a turn of the camera); a real one takes out motion
    every marker shares. Held where the bodies cannot say (NaN) only if the evidence says no."""
    if math.isfinite(evidence) and evidence > SHAKE_EVIDENT:
        per_frame = True
    elif math.isfinite(steady_fit) and math.isfinite(steady_held):
        per_frame = steady_fit < steady_held
    else:
        per_frame = not (math.isfinite(evidence) and evidence <= SHAKE_EVIDENT)
    return ShakeChoice(per_frame, evidence, (steady_fit, steady_held))


@dataclass(frozen=True)
class _FrameMap:
    """One frame's mapping: body corners (Mb, 4, 2) m, rms residual (m), references used, the
    parameters (9,), and (with ``detail``) the standard uncertainty (m) of each seen body
    corner's table position due to the fit (Mb * 4,) and the fit's rms in px."""

    points: np.ndarray
    residual: float
    n_refs: int
    params: np.ndarray
    unc: np.ndarray | None = None
    rms_px: float = math.nan
    #: (with ``detail``, camera model) the reference corners' residuals (4 K, 2) px about the
    #: fitted mapping and which corners they are ((reference id, corner), ...)
    ref_residual_px: np.ndarray | None = None
    ref_corners: tuple[tuple[int, int], ...] = ()


class PlaneMap:
    """The image -> table mapping of one camera file and layout: :func:`to_plane`'s, frame by
    frame (:meth:`frame`) or for the whole clip (:meth:`frames`)."""

    def __init__(self, ids: tuple[int, ...], layout: Layout, camera: Camera, kind: str,
                 min_references: int | None = None, exclude: frozenset[int] = frozenset()):
        from pipeline.rig.layout import check_heights

        refs = {r.id: r for r in layout.references if r.id not in exclude}
        heights = layout.marker_heights()
        self.ref_cols = [i for i, m in enumerate(ids) if m in refs]
        self.ref_ids = [ids[c] for c in self.ref_cols]
        self.body_ids = tuple(m.id for m in layout.markers)
        self.body_cols = [ids.index(m) for m in self.body_ids]
        self.ref_plane = {m: layout.corners_of(r) for m, r in refs.items()}
        self.ref_world = {m: np.column_stack([c[:, 0], np.full(4, heights[m]), c[:, 1]])
                          for m, c in self.ref_plane.items()}
        self.body_heights = np.repeat([heights[m] for m in self.body_ids], 4)
        self.camera, self.kind = camera, kind
        self.pose = pl.CameraPose.of(camera) if kind == "camera model" else None
        if self.pose is not None:
            check_heights(layout, float(self.pose.centre[1]), camera.source)
            ref_depth = [float((self.pose.R @ w.mean(0) + self.pose.t)[2]) for w in self.ref_world.values()]
            self.m_per_px = float(np.mean(ref_depth)) / self.pose.f if ref_depth else math.nan
        # the camera model holds with one reference marker (8 equations, 3 unknowns)
        self.min_references = min_references or (1 if kind == "camera model" else 2)
        self._ref_cam: dict[tuple[int, ...], np.ndarray] = {}

    def _refs(self, C: np.ndarray) -> tuple[list[int], int]:
        seen = np.all(np.isfinite(C[self.ref_cols]), axis=(1, 2))
        use = np.flatnonzero(seen).tolist()
        return use, len(use)

    def frame(self, C: np.ndarray, detail: bool = False) -> _FrameMap:
        """Corners (M, 4, 2) px of one frame -> its :class:`_FrameMap`."""
        use, n_refs = self._refs(C)
        out = np.full((len(self.body_cols), 4, 2), np.nan)
        if n_refs < self.min_references:
            return _FrameMap(out, math.nan, n_refs, np.full(9, np.nan))
        pts = C[self.body_cols].reshape(-1, 2)
        ok = np.all(np.isfinite(pts), axis=1)
        ref_px = C[[self.ref_cols[k] for k in use]].reshape(-1, 2)
        if self.kind == "camera model":
            return self._camera_frame(ref_px, use, pts, ok, out, n_refs, detail)
        return self._homography_frame(ref_px, use, pts, ok, out, n_refs, detail)

    def frames(self, corners: np.ndarray) -> tuple:
        """:meth:`frame` for every frame, corners (F, M, 4, 2) px -> body corners (F, Mb, 4, 2)
        m, residuals (F,) m, references used (F,), parameters (F, 9), and (camera model) how
        the shake was taken (:class:`ShakeChoice`) and the body corners with it taken the other
        way where that was not evident (else None). The camera model fits the frames that see
        the same references together (plane.fit_shake_batch), and keeps the per-frame shake
        only where it is real (:func:`choose_shake`); else each set's mean over the clip."""
        if self.kind != "camera model":
            return self._homography_frames(corners)
        F, Mb = len(corners), len(self.body_cols)
        out = {True: np.full((F, Mb, 4, 2), np.nan), False: np.full((F, Mb, 4, 2), np.nan)}
        omegas = {True: np.full((F, 3), np.nan), False: np.full((F, 3), np.nan)}
        res = np.full(F, np.nan)
        seen = np.all(np.isfinite(corners[:, self.ref_cols]), axis=(2, 3))  # (F, R)
        n_refs = seen.sum(axis=1).astype(int)
        evidence, most = math.nan, 0
        for pattern_ in np.unique(seen, axis=0) if F else []:
            use = np.flatnonzero(pattern_).tolist()
            if len(use) < self.min_references:
                continue
            rows = np.flatnonzero(np.all(seen == pattern_, axis=1))
            ref_px = corners[np.ix_(rows, [self.ref_cols[k] for k in use])].reshape(len(rows), -1, 2)
            body_px = corners[np.ix_(rows, self.body_cols)].reshape(len(rows), -1, 2)
            px = np.concatenate([ref_px, body_px], axis=1)
            ok = np.all(np.isfinite(px), axis=2)
            norm = np.full(px.shape, np.nan)
            norm[ok] = pl.normalised(px[ok], self.camera)
            nr = ref_px.shape[1]
            P0 = self._ref_camera_points(use)
            S, omega, rms = pl.fit_shake_batch(P0, norm[:, :nr])
            mean = np.mean(omega, axis=0)
            for per_frame, (S_, om) in {True: (S, omega), False: (pl.exp_batch(mean[None]), mean[None])}.items():
                xz = pl.table_points_batch(self.pose, np.broadcast_to(S_, S.shape), norm[:, nr:], self.body_heights)
                out[per_frame][rows] = xz.reshape(len(rows), Mb, 4, 2)
                omegas[per_frame][rows] = om
            res[rows] = rms * self.pose.f * self.m_per_px
            if len(rows) > most:  # the evidence of the set most frames see
                most, evidence = len(rows), pl.shake_evidence(P0, norm[:, :nr], S, omega)
        choice = choose_shake(evidence, steadiness(out[True]), steadiness(out[False]))
        params = np.zeros((F, 9))
        params[:, :3] = omegas[choice.per_frame]
        params[~np.isfinite(params[:, 0])] = np.nan
        return out[choice.per_frame], res, n_refs, params, choice, (None if choice.evident else out[not choice.per_frame])

    def _homography_frames(self, corners: np.ndarray) -> tuple:
        """:meth:`frames` through the homography: each frame's own (fitted to its references'
        corners), or, where the camera does not evidently move, one per set of references seen,
        fitted to their corners in all its frames at once (:func:`choose_shake` decides as for
        the camera model's shake; the evidence is the references' common motion on the table
        under that held homography against their scatter about it)."""
        body, res, n_refs, params = _stack([self.frame(c) for c in corners], len(self.body_cols))
        held, held_params = np.full_like(body, np.nan), params.copy()
        seen = np.all(np.isfinite(corners[:, self.ref_cols]), axis=(2, 3))  # (F, R)
        evidence, most = math.nan, 0
        for pattern_ in np.unique(seen, axis=0) if len(corners) else []:
            use = np.flatnonzero(pattern_).tolist()
            if len(use) < self.min_references:
                continue
            rows = np.flatnonzero(np.all(seen == pattern_, axis=1))
            ref_px = corners[np.ix_(rows, [self.ref_cols[k] for k in use])]  # (n, K, 4, 2)
            world = np.concatenate([self.ref_plane[self.ref_ids[k]] for k in use])  # (4 K, 2)
            ref_img = pl.undistort(ref_px.reshape(-1, 2), self.camera)
            H, _ = pl.fit_homography(ref_img, np.tile(world, (len(rows), 1)))
            if not np.all(np.isfinite(H)):
                continue
            pts = corners[np.ix_(rows, self.body_cols)].reshape(-1, 2)
            ok = np.all(np.isfinite(pts), axis=1)
            mapped = np.full(pts.shape, np.nan)
            mapped[ok] = pl.apply(H, pl.undistort(pts[ok], self.camera))
            held[rows] = mapped.reshape(len(rows), len(self.body_cols), 4, 2)
            held_params[rows] = H.ravel()
            if len(rows) > most:
                off = pl.apply(H, ref_img).reshape(len(rows), len(use), 4, 2)
                most, evidence = len(rows), _common_motion(off.mean(axis=2) - world.reshape(len(use), 4, 2).mean(axis=1))
        choice = replace(choose_shake(evidence, steadiness(body), steadiness(held)), what="homography")
        if choice.per_frame:
            return body, res, n_refs, params, choice, (None if choice.evident else held)
        return held, res, n_refs, held_params, choice, (None if choice.evident else body)

    def _ref_camera_points(self, use: list[int]) -> np.ndarray:
        """The corners (4 K, 3) m of the references ``use`` in the unshaken camera's frame
        (the same few sets recur frame after frame: kept)."""
        key = tuple(use)
        P0 = self._ref_cam.get(key)
        if P0 is None:
            world = np.concatenate([self.ref_world[self.ref_ids[k]] for k in use])
            P0 = self._ref_cam[key] = world @ self.pose.R.T + self.pose.t
        return P0

    def _camera_frame(self, ref_px, use, pts, ok, out, n_refs, detail) -> _FrameMap:
        # one undistortion for the references and the body markers (point by point alike)
        norm = pl.normalised(np.concatenate([ref_px, pts[ok]]), self.camera)
        norm_refs = norm[:len(ref_px)]
        S, omega, rms, normal = pl.fit_shake_points(self._ref_camera_points(use), norm_refs)
        rms_px = rms * self.pose.f
        pose = pl.CameraPose(S @ self.pose.R, S @ self.pose.t, self.pose.f)
        mapped = np.full((len(pts), 2), np.nan)
        unc = None
        if ok.any():
            norm = norm[len(ref_px):]
            mapped[ok] = pl.table_points(pose, norm, self.body_heights[ok])
            if detail:
                J = pl.table_points_jacobian(pose, norm, self.body_heights[ok])
                cov = rms**2 * np.linalg.pinv(normal)  # of omega, rad^2
                unc = np.sqrt(np.einsum("nik,kl,nil->n", J, cov, J))
        params = np.concatenate([omega, np.zeros(6)])
        resid, which = None, ()
        if detail:
            P = self._ref_camera_points(use) @ S.T
            resid = (P[:, :2] / P[:, 2:] - norm_refs) * self.pose.f
            which = tuple((self.ref_ids[k], c) for k in use for c in range(4))
        return _FrameMap(mapped.reshape(out.shape), rms_px * self.m_per_px, n_refs, params, unc, rms_px,
                         resid, which)

    def _homography_frame(self, ref_px, use, pts, ok, out, n_refs, detail) -> _FrameMap:
        img = pl.undistort(ref_px, self.camera)
        world = np.concatenate([self.ref_plane[self.ref_ids[k]] for k in use])
        H, res = pl.fit_homography(img, world)
        mapped = np.full((len(pts), 2), np.nan)
        unc = None
        if ok.any() and np.all(np.isfinite(H)):
            und = pl.undistort(pts[ok], self.camera)
            mapped[ok] = pl.apply(H, und)
            if detail:
                Jr = pl.homography_jacobian(H, img).reshape(-1, 8)
                cov = res**2 * np.linalg.pinv(Jr.T @ Jr)
                J = pl.homography_jacobian(H, und)
                unc = np.sqrt(np.einsum("nik,kl,nil->n", J, cov, J))
        scale = float(np.sqrt(abs(np.linalg.det(H[:2, :2])))) if np.all(np.isfinite(H)) else math.nan
        return _FrameMap(mapped.reshape(out.shape), res, n_refs, H.ravel(), unc,
                         res / scale if scale > 0 else math.nan)


def to_plane(tracks: MarkerTracks, layout: Layout, camera: Camera, min_references: int | None = None,
             mapping: str = "auto", exclude: frozenset[int] = frozenset()) -> PlanePoints:
    """Map body-marker corners to the table, every frame (see :mod:`pipeline.track.plane`):
    ``mapping`` one of MAPPINGS, the references ``exclude`` (ids) left out. Raises ValueError
    if no frame shows ``min_references`` references (default: 1 for the camera model, 2 for
    the homography)."""
    kind = choose_mapping(camera, mapping)
    mapper = PlaneMap(tracks.ids, layout, camera, kind, min_references, frozenset(exclude))
    out, res, n_refs, params, shake, other = mapper.frames(tracks.corners)
    if not np.any(n_refs >= mapper.min_references):
        raise ValueError(f"no frame shows {mapper.min_references} of the reference markers")
    groups = tuple(dict.fromkeys(m.body for m in layout.markers))
    return PlanePoints(mapper.body_ids, out, res, n_refs, kind, params, camera,
                       tuple((g, layout.default_height(g)) for g in groups), tuple(sorted(exclude)), shake, other)


def _stack(per_frame: list[_FrameMap], n_body: int):
    if not per_frame:
        return np.full((0, n_body, 4, 2), np.nan), np.zeros(0), np.zeros(0, int), np.zeros((0, 9))
    return (np.stack([p.points for p in per_frame]), np.array([p.residual for p in per_frame], float),
            np.array([p.n_refs for p in per_frame], int), np.stack([p.params for p in per_frame]))


#: The references' systematic misfit about the camera model (px) above which the record warns.
#: Measured with the render's own camera (sparse rig, two references in the mapping): 0.016 px
#: on clean footage, 0.027 through H.264 (with defocus at crf 18 too), 0.041 on the harsh rig,
#: 0.044 through the short lens (the template fit's biases from the markers' surround; 0.018-
#: 0.068 before a common growth of the squares was taken out). The camera file's k1 off by 0.01,
#: with the pose located again from the clip, reads 0.19 px, and the arm's markers 21-22 mm off;
#: off by 0.003, 0.060 px and 6.6 mm: below this, not told apart from those biases.
MISFIT_WARN_PX = 0.1


@dataclass(frozen=True)
class MappingInfo:
    """Which mapping the track stage used and what it implies where the arm is.

    ``kind``: "camera model" or "homography"; ``references``: median reference markers used
    per frame; ``reference_rms_px``: median rms of the reference corners about the fitted
    mapping (px; well above the corner noise, ~0.05 px, says the camera file or the layout is
    off); ``position_unc`` (m): standard uncertainty of a body-marker corner's table position
    from the per-frame mapping fit alone, worst corner seen, median over frames (the
    homography's grows where the arm leaves the references' hull; calibration error of the
    camera file is not in it); ``one_plane_error``: the homography's relative scale error from
    marker heights unlike the references' (worst marker; None if the camera has no pose to
    say, 0 on the camera model, which projects every marker at its height);
    ``reference_misfit_px``: :func:`reference_misfit` (camera model; NaN on the homography)."""

    kind: str
    references: float
    reference_rms_px: float
    position_unc: float
    one_plane_error: float | None
    reference_misfit_px: float = math.nan

    def message(self) -> str:
        """One line for the report."""
        text = (f"image -> table through the {self.kind} ({self.references:g} reference markers per frame, "
                f"rms {self.reference_rms_px:.3f} px): +/-{self.position_unc * 1e3:.2f} mm at the arm's markers "
                f"from the per-frame fit")
        if self.kind == "homography":
            text += ("; marker heights ignored (one plane)" if self.one_plane_error is None else
                     f"; one-plane scale error up to {100 * self.one_plane_error:.2f} % from marker heights")
        return text

    def finding(self):
        """The same as a :class:`pipeline.common.Finding` (code ``mapping``; "warning" for a
        homography whose one-plane scale error exceeds 0.1 %, else "info"), value in mm."""
        from pipeline.common import Finding

        bad = self.kind == "homography" and (self.one_plane_error or 0.0) > 1e-3
        return Finding("mapping", self.message(), "warning" if bad else "info", None,
                       float(self.position_unc * 1e3), "mm")

    def misfit_finding(self):
        """A :class:`pipeline.common.Finding` (code ``reference_misfit``, warning) if the
        references' systematic misfit exceeds :data:`MISFIT_WARN_PX`; else None."""
        from pipeline.common import Finding

        if not self.reference_misfit_px > MISFIT_WARN_PX:
            return None
        return Finding("reference_misfit", f"the reference markers sit {self.reference_misfit_px:.2f} px (rms, "
                       f"steady over the clip) off the camera model, more than the {MISFIT_WARN_PX:g} px the template "
                       "fit leaves: the camera file (distortion, pose) or the references' positions in the layout "
                       "are off, and positions away from the references may be off by millimetres that no stated "
                       "uncertainty includes; check with `pipeline layout check`, calibrate and locate the camera "
                       "again", "warning", None, float(self.reference_misfit_px), "px")

    def to_json(self) -> dict:
        return {"kind": self.kind, "references": self.references, "reference_rms_px": self.reference_rms_px,
                "position_unc_mm": self.position_unc * 1e3, "one_plane_error": self.one_plane_error,
                "reference_misfit_px": (None if math.isnan(self.reference_misfit_px) else self.reference_misfit_px)}


def mapping_info(tracks: MarkerTracks, pp: PlanePoints, layout: Layout, camera: Camera,
                 samples: int = 25) -> MappingInfo:
    """:class:`MappingInfo` for ``pp`` (the mapping :func:`to_plane` made of ``tracks``), from
    up to ``samples`` frames spread over the clip that show the arm."""
    mapper = PlaneMap(tracks.ids, layout, camera, pp.kind, exclude=frozenset(pp.excluded))
    usable = np.flatnonzero((pp.n_references >= mapper.min_references)
                            & np.any(np.isfinite(pp.points[..., 0]), axis=(1, 2)))
    pick = usable[np.unique(np.linspace(0, len(usable) - 1, min(samples, len(usable))).round().astype(int))] \
        if len(usable) else usable
    worst, rms, resid, outward = [], [], {}, {}
    column = {m: i for i, m in enumerate(tracks.ids)}
    for f in pick:
        fm = mapper.frame(tracks.corners[f], detail=True)
        if fm.unc is not None and len(fm.unc):
            worst.append(float(np.max(fm.unc)))
            rms.append(fm.rms_px)
        if fm.ref_residual_px is not None:
            for (mid, c), r in zip(fm.ref_corners, fm.ref_residual_px):
                resid.setdefault((mid, c), []).append(r)
                if (mid, c) not in outward:
                    sq = tracks.corners[f, column[mid]]
                    d = sq[c] - sq.mean(axis=0)
                    outward[(mid, c)] = d / max(float(np.hypot(*d)), 1e-9)
    return MappingInfo(pp.kind, float(np.median(pp.n_references)) if len(pp.n_references) else 0.0,
                       float(np.median(rms)) if rms else math.nan, float(np.median(worst)) if worst else math.nan,
                       _one_plane_error(layout, camera, pp.kind), reference_misfit(resid, outward))


def reference_misfit(residuals: dict, outward: dict) -> float:
    """The references' systematic misfit (px): rms over the reference corners of each one's
    mean residual about the per-frame mapping, ``residuals`` (id, corner) -> [(2,) px per
    frame], less the one growth of every square alike that fits them best (``outward``: (id,
    corner) -> the unit vector (2,) from the square's centre to that corner in the image). The
    references stand still, so the corners' noise averages away over the frames and what is
    left is the camera model's (or the layout's) error where the references are. Corners, not
    centres: with two references the shake's turn fits their centres whatever the lens (k1 off
    by 0.01 read 0.002 px on centres, 0.22 on corners), and only their squares' shapes show a
    wrong distortion. Less a common growth: a template fit's bias that grows every square alike
    (a renderer's or a printer's border unlike the template's) moves no position on the table.
    NaN without residuals (the homography, or no frame with the camera model)."""
    keys = [k for k, r in residuals.items() if len(r) >= 2]
    if not keys:
        return math.nan
    R = np.array([np.mean(residuals[k], axis=0) for k in keys])
    D = np.array([outward[k] for k in keys])
    g = float(np.sum(R * D) / max(float(np.sum(D * D)), 1e-12))
    return float(np.sqrt(np.mean(np.sum((R - g * D) ** 2, axis=1))))


def _one_plane_error(layout: Layout, camera: Camera, kind: str) -> float | None:
    """Worst relative scale error (dimensionless) of taking body markers to lie in the
    references' plane, seen from the camera centre's height."""
    if kind == "camera model" or layout.one_plane():
        return 0.0
    if not camera.located:
        return None
    heights = layout.marker_heights()
    ref = float(np.mean([heights[r.id] for r in layout.references]))
    top = float(camera.centre[1])
    return max((abs(heights[m.id] - ref) / (top - heights[m.id]) for m in layout.markers), default=0.0)


@dataclass(frozen=True)
class GroupPoses:
    """Planar pose of every rigid group in every frame: ``names`` (G,), ``poses`` (F, G, 3)
    (m, m, rad; NaN where no marker of the group was seen), rms fit residual (F, G) m,
    markers used (F, G), and the markers left out of their group's fit as outliers (id -> frames)."""

    names: tuple[str, ...]
    poses: np.ndarray
    residual: np.ndarray
    n_markers: np.ndarray
    left_out: dict = field(default_factory=dict)  # marker id -> frames it was left out of its group's fit


#: A marker whose corners lie off the rigid pose of its group's other markers by more than this
#: many times the group's typical such distance (and is the worst of at least three) is left
#: out of that frame's fit: a glint across it, a partial occlusion the template fit did not
#: reject (see :func:`_outliers`).
OUTLIER_RATIO = 4.0
#: Frames either side over which a marker's offset from the others' pose is averaged for the
#: steady outlier test (a glint that crosses a marker over tens of frames).
OUTLIER_HALF = 5
#: Kept frames between two frames a marker was left out of, at most this many, in which it is
#: left out too (see :func:`_bridge`).
OUTLIER_BRIDGE = 2 * OUTLIER_HALF + 1


def _fit_seen(local: np.ndarray, Q: np.ndarray, seen: np.ndarray,
              weight: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rigid fits of markers' layout corners ``local`` (K, 4, 2) m to their plane corners
    ``Q`` (F, K, 4, 2) m in the frames that see them (``seen`` (F, K)), frames with the same
    markers together, each marker's corner offsets from its centre taken at its ``weight``
    (K,) (:func:`pipeline.track.detect.corner_weight`): poses (F, 3), rms residuals (F,) m of
    the corners themselves, markers used (F,)."""
    from pipeline.track.poses import fit_rigid_batch

    w = weight[:, None, None]
    lc, Qc = local.mean(axis=1, keepdims=True), Q.mean(axis=2, keepdims=True)
    local_w, Q_w = lc + w * (local - lc), Qc + w * (Q - Qc)
    F = len(Q)
    poses, res, used = np.full((F, 3), np.nan), np.full(F, np.nan), np.zeros(F, int)
    for pattern_ in np.unique(seen, axis=0):
        if not pattern_.any():
            continue
        frames_ = np.flatnonzero(np.all(seen == pattern_, axis=1))
        k = np.flatnonzero(pattern_)
        poses[frames_], _ = fit_rigid_batch(local_w[k].reshape(-1, 2), Q_w[np.ix_(frames_, k)].reshape(len(frames_), -1, 2))
        rms, _ = _offsets(local[k], Q[np.ix_(frames_, k)], poses[frames_])
        res[frames_] = np.sqrt(4 * np.sum(rms**2, axis=1) / (8 * len(k) - 3))  # as fit_rigid's, 2N - 3 dof
        used[frames_] = len(k)
    return poses, res, used


def _offsets(local: np.ndarray, Q: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where markers lie against their group's poses (F, 3): the rms distance (F, K) m of
    each one's plane corners ``Q`` (F, K, 4, 2) from its layout corners ``local`` (K, 4, 2)
    placed by the pose, and the offset (F, K, 2) m of its centre."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    R = np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)  # (F, 2, 2): plane.rot per frame
    d = Q - (np.einsum("fij,kcj->fkci", R, local) + poses[:, None, None, :2])
    return np.sqrt(np.mean(np.sum(d**2, axis=-1), axis=-1)), d.mean(axis=2)


def _left_out_offsets(local: np.ndarray, Q: np.ndarray, seen: np.ndarray,
                      weight: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_offsets` of each marker against the rigid pose fitted to the other markers of
    its group seen in the frame (NaN where it is not seen or fewer than two others are). An
    outlier cannot pull that pose towards itself, as it does the fit it is part of (with four
    markers, that fit takes up about a quarter of its shift)."""
    F, K = seen.shape
    rms, offset = np.full((F, K), np.nan), np.full((F, K, 2), np.nan)
    for k in range(K):
        others = seen.copy()
        others[:, k] = False
        rows = np.flatnonzero(seen[:, k] & (others.sum(axis=1) >= 2))
        if len(rows):
            p, _, _ = _fit_seen(local, Q[rows], others[rows], weight)
            r_, o_ = _offsets(local[k:k + 1], Q[rows][:, k:k + 1], p)
            rms[rows, k], offset[rows, k] = r_[:, 0], o_[:, 0]
    return rms, offset


def _running_mean(x: np.ndarray, half: int) -> np.ndarray:
    """Mean over the frames within ``half`` of each frame of ``x`` (F, ...) (NaN left out;
    NaN where a frame's value is NaN)."""
    ok = np.isfinite(x)
    c = np.cumsum(np.concatenate([np.zeros((1,) + x.shape[1:]), np.where(ok, x, 0.0)]), axis=0)
    n = np.cumsum(np.concatenate([np.zeros((1,) + x.shape[1:]), ok.astype(float)]), axis=0)
    F = len(x)
    lo, hi = np.clip(np.arange(F) - half, 0, F), np.clip(np.arange(F) + half + 1, 0, F)
    with np.errstate(invalid="ignore"):
        out = (c[hi] - c[lo]) / (n[hi] - n[lo])
    return np.where(ok, out, np.nan)


def _outliers(inside: tuple[np.ndarray, np.ndarray], alone: tuple[np.ndarray, np.ndarray],
              seen: np.ndarray) -> np.ndarray:
    """(F, K) bool: in each frame that sees three or more markers, the one marker to leave out
    of its group's fit, if any. Two tests, each on (rms, offset) pairs from :func:`_offsets`:
    in that frame (a brief fault) and on the centre's offset averaged over
    :data:`OUTLIER_HALF` frames either side (a glint crossing a marker for tens of frames,
    which the noise of single frames hides). The candidate is the marker that lies furthest off
    the fit it is part of (``inside``: a marker beside a faulty one lies off the pose of the
    others, fault included, too); it is left out if it lies off the pose of the others
    (``alone``) by over :data:`OUTLIER_RATIO` times the group's typical such distance."""
    F = len(seen)
    bad = np.zeros_like(seen)

    def steady(offset):
        m = _running_mean(offset, OUTLIER_HALF)
        return np.hypot(m[..., 0], m[..., 1])

    # the steady test first: it names the marker a glint is on
    for pick, test in ((steady(inside[1]), steady(alone[1])), (inside[0], alone[0])):
        if not np.isfinite(test).any():
            continue
        typical = float(np.nanmedian(test))
        worst = np.argmax(np.where(np.isfinite(pick), pick, -np.inf), axis=1)
        value = test[np.arange(F), worst]
        rows = np.flatnonzero((seen.sum(axis=1) >= 3) & (value > OUTLIER_RATIO * typical) & ~bad.any(axis=1))
        bad[rows, worst[rows]] = True
    return _bridge(bad & seen, seen)


def _bridge(bad: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """``bad`` (F, K) with each marker also left out in the runs of up to
    :data:`OUTLIER_BRIDGE` frames between two frames it was left out of, where it is seen, the
    frame sees three markers or more and leaves out no other. A glint crossing a marker for tens
    of frames does not leave it for a few: its offset dips below the test's threshold as the
    glint crosses the marker's middle (bench: a glint at 3-4 times the typical corner distance
    for 50 frames, below it for 7 in the middle); a marker that goes in and out of the fit moves
    the pose by steps, which the frame-time decision would read as lost captures."""
    out = bad.copy()
    three = seen.sum(axis=1) >= 3
    for k in range(bad.shape[1]):
        idx = np.flatnonzero(bad[:, k])
        for a, b in zip(idx[:-1], idx[1:]):
            if 1 < b - a <= OUTLIER_BRIDGE + 1:
                rows = np.arange(a + 1, b)
                rows = rows[three[rows] & seen[rows, k] & ~out[rows].any(axis=1)]
                out[rows, k] = True
    return out


def fit_groups(pp: PlanePoints, layout: Layout, names: tuple[str, ...]) -> GroupPoses:
    """Least-squares rigid fit of each group's layout corners to its measured plane corners,
    every frame (all four corners of each marker seen), each marker's turn weighed as its
    template fit determines it (:func:`pipeline.track.detect.corner_weight`: its corners'
    offsets from its centre shrunk by about half); frames that see the same markers of
    a group are fitted together. In a frame where one of three or more markers lies off the
    others' rigid pose (:data:`OUTLIER_RATIO`; its distance from the pose fitted to the others
    alone), the group is fitted again without it
    (``left_out`` counts those frames per marker id)."""
    F = len(pp.points)
    poses = np.full((F, len(names), 3), np.nan)
    res = np.full((F, len(names)), np.nan)
    used = np.zeros((F, len(names)), int)
    left_out: dict[int, int] = {}
    by_id = {m.id: m for m in layout.markers}
    for g, name in enumerate(names):
        cols = [i for i, m in enumerate(pp.ids) if by_id[m].body == name]
        if not cols:
            continue
        local = np.stack([layout.corners_of(by_id[pp.ids[i]])
                          for i in cols])
        weight = np.array([dt.corner_weight(layout.dictionary, pp.ids[i]) for i in cols])
        Q = pp.points[:, cols]
        seen = np.all(np.isfinite(Q), axis=(2, 3))  # (F, K)
        poses[:, g], res[:, g], used[:, g] = _fit_seen(local, Q, seen, weight)
        if len(cols) < 3:
            continue
        bad = _outliers(_offsets(local, Q, poses[:, g]), _left_out_offsets(local, Q, seen, weight), seen)
        rows = np.flatnonzero(bad.any(axis=1))
        if rows.size:
            p2, r2, u2 = _fit_seen(local, Q[rows], seen[rows] & ~bad[rows], weight)
            poses[rows, g], res[rows, g], used[rows, g] = p2, r2, u2
            for k in np.flatnonzero(bad.any(axis=0)):
                left_out[pp.ids[cols[k]]] = int(bad[:, k].sum())
    return GroupPoses(names, poses, res, used, left_out)
