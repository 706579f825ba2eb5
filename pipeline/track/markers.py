"""Marker corners through a clip: the tracking loop (decode in a background thread, search in
predicted windows, template fit), and the corners' image -> marker-plane mapping.

Array form: ``corners`` (F, M, 4, 2) px for the layout's M marker ids in a fixed order, NaN
where a marker was not found in a frame.
"""

from __future__ import annotations

import math
import queue
import threading
from dataclasses import dataclass, field
from typing import Iterable

import cv2
import numpy as np

from pipeline.rig import Camera, Layout, square_corners
from pipeline.track import detect as dt
from pipeline.track import plane as pl


@dataclass(frozen=True)
class MarkerTracks:
    """Image corners of every layout marker in every frame: ``ids`` (M,), ``corners``
    (F, M, 4, 2) px (NaN: not found), ``unknown``: ids seen that the layout does not know,
    ``change`` (F,): mean absolute grey difference to the previous frame on a sparse grid
    (NaN for the first; near zero for a frame the recorder repeated). ``plane``: the
    marker-plane mapping done during tracking (see :func:`track_markers`), or None."""

    ids: tuple[int, ...]
    corners: np.ndarray
    unknown: frozenset[int]
    change: np.ndarray
    plane: tuple | None = field(default=None, repr=False, compare=False)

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
                  camera: Camera | None = None) -> MarkerTracks:
    """Corners of the layout's markers in every frame of ``frames`` (grey (H, W) uint8).

    ``refine``: "template" (the batched template fit, detect.fit_batch), or a detector
    refinement ("none", "subpix", "contour") alone. With ``camera``, each frame's corners are
    also mapped to the marker plane as they come (:func:`to_plane` then uses that work: the
    tracking loop does it while it waits for frames). Raises ValueError if there are no frames.
    """
    from tqdm import tqdm

    ids = tuple(sorted(layout.ids()))
    det = dt.detector(layout.dictionary, "contour" if refine == "template" else refine)
    finder = dt.Finder(det, layout.dictionary, frozenset(ids), templates=refine == "template")
    assert finder.order == ids
    none = np.full((len(ids), 4, 2), np.nan)
    mapper = None if camera is None else _PlaneMap(ids, layout, camera)
    rows, unknown, change, previous, last, prev, plane = [], set(), [], None, None, None, []
    bar = tqdm(total=total, desc=desc, unit="frame", disable=not progress, leave=False)
    threads = cv2.getNumThreads()
    # one OpenCV thread here: the other core decodes (frames come from a background thread), and
    # OpenCV's parallel loops over the small template maps cost more CPU time than they save
    cv2.setNumThreads(1)
    source = _background(frames)
    try:
        if refine == "template":
            finder.prepare()  # the templates, while the first frame is decoded
        for gray in source:
            pred = _predict(last, prev)
            found, unk = finder.find_rows(gray, none if pred is None else pred)
            unknown |= unk
            rows.append(found)
            # change to the previous frame: mean absolute difference on a sparse grid
            sparse = np.ascontiguousarray(gray[::8, ::8])
            change.append(math.nan if previous is None else cv2.norm(sparse, previous, cv2.NORM_L1) / sparse.size)
            previous = sparse
            prev, last = last, found
            if mapper is not None:
                plane.append(mapper.frame(found))
            bar.update()
    finally:
        source.close()
        cv2.setNumThreads(threads)
        bar.close()
    if not rows:
        raise ValueError("no frames")
    done = None
    if mapper is not None:
        points, res, n_refs = zip(*plane)
        done = (mapper.key, np.stack(points), np.array(res), np.array(n_refs))
    return MarkerTracks(ids, np.stack(rows), frozenset(unknown), np.array(change), done)


# --------------------------------------------------------------------------------------------
# image -> marker plane


@dataclass(frozen=True)
class PlanePoints:
    """Body-marker corners in the marker plane: ``ids`` (Mb,), ``points`` (F, Mb, 4, 2) m
    (NaN where not seen or where the frame had too few reference markers), the homography's
    rms residual per frame (F,) m and the reference markers used per frame (F,)."""

    ids: tuple[int, ...]
    points: np.ndarray
    residual: np.ndarray
    n_references: np.ndarray


class _PlaneMap:
    """:func:`to_plane`, one frame at a time."""

    def __init__(self, ids: tuple[int, ...], layout: Layout, camera: Camera, min_references: int = 2):
        refs = {r.id: (r.position, r.angle) for r in layout.references}
        self.ref_cols = [i for i, m in enumerate(ids) if m in refs]
        self.ref_ids = [ids[c] for c in self.ref_cols]
        self.body_ids = tuple(m.id for m in layout.markers)
        self.body_cols = [ids.index(m) for m in self.body_ids]
        self.ref_plane = {m: square_corners(p, a, layout.side) for m, (p, a) in refs.items()}
        self.camera, self.min_references = camera, min_references
        self.key = (ids, layout, camera, min_references)

    def frame(self, C: np.ndarray) -> tuple[np.ndarray, float, int]:
        """Corners (M, 4, 2) px of one frame -> (body-marker plane corners (Mb, 4, 2) m, the
        homography's rms residual m, the reference markers seen)."""
        seen = np.all(np.isfinite(C[self.ref_cols]), axis=(1, 2))  # (R,)
        n_refs = int(seen.sum())
        out = np.full((len(self.body_cols), 4, 2), np.nan)
        if n_refs < self.min_references:
            return out, math.nan, n_refs
        und = pl.undistort(C.reshape(-1, 2), self.camera).reshape(C.shape)
        und[~np.isfinite(C)] = np.nan
        cols = [c for k, c in enumerate(self.ref_cols) if seen[k]]
        img = np.concatenate([und[c] for c in cols])
        world = np.concatenate([self.ref_plane[self.ref_ids[k]] for k in range(len(self.ref_cols)) if seen[k]])
        H, res = pl.fit_homography(img, world)
        pts = und[self.body_cols].reshape(-1, 2)
        ok = np.all(np.isfinite(pts), axis=1)
        mapped = np.full_like(pts, np.nan)
        if ok.any():
            mapped[ok] = pl.apply(H, pts[ok])
        return mapped.reshape(len(self.body_cols), 4, 2), res, n_refs


def to_plane(tracks: MarkerTracks, layout: Layout, camera: Camera, min_references: int = 2) -> PlanePoints:
    """Map body-marker corners to the marker plane through each frame's homography from its
    reference markers. Raises ValueError if no frame shows ``min_references`` references."""
    mapper = _PlaneMap(tracks.ids, layout, camera, min_references)
    done = tracks.plane
    if done is not None and len(done[0]) == 4 and all(a is b for a, b in zip(done[0], mapper.key)):
        out, res, n_refs = done[1:]
    else:
        per_frame = [mapper.frame(c) for c in tracks.corners]
        out = np.stack([p[0] for p in per_frame]) if per_frame else np.full((0, len(mapper.body_cols), 4, 2), np.nan)
        res = np.array([p[1] for p in per_frame], float)
        n_refs = np.array([p[2] for p in per_frame], int)
    if not np.any(n_refs >= min_references):
        raise ValueError(f"no frame shows {min_references} of the reference markers")
    return PlanePoints(mapper.body_ids, out, res, n_refs)


@dataclass(frozen=True)
class GroupPoses:
    """Planar pose of every rigid group in every frame: ``names`` (G,), ``poses`` (F, G, 3)
    (m, m, rad; NaN where no marker of the group was seen), rms fit residual (F, G) m,
    markers used (F, G)."""

    names: tuple[str, ...]
    poses: np.ndarray
    residual: np.ndarray
    n_markers: np.ndarray


def fit_groups(pp: PlanePoints, layout: Layout, names: tuple[str, ...]) -> GroupPoses:
    """Least-squares rigid fit of each group's layout corners to its measured plane corners,
    every frame (all four corners of each marker seen); frames that see the same markers of
    a group are fitted together."""
    from pipeline.track.poses import fit_rigid_batch

    F = len(pp.points)
    poses = np.full((F, len(names), 3), np.nan)
    res = np.full((F, len(names)), np.nan)
    used = np.zeros((F, len(names)), int)
    by_id = {m.id: m for m in layout.markers}
    for g, name in enumerate(names):
        cols = [i for i, m in enumerate(pp.ids) if by_id[m].body == name]
        if not cols:
            continue
        local = np.stack([square_corners(by_id[pp.ids[i]].position, by_id[pp.ids[i]].angle, layout.side)
                          for i in cols])
        seen = np.all(np.isfinite(pp.points[:, cols]), axis=(2, 3))  # (F, K)
        for pattern_ in np.unique(seen, axis=0):
            if not pattern_.any():
                continue
            frames_ = np.flatnonzero(np.all(seen == pattern_, axis=1))
            k = np.flatnonzero(pattern_)
            P = local[k].reshape(-1, 2)
            Q = pp.points[np.ix_(frames_, [cols[j] for j in k])].reshape(len(frames_), -1, 2)
            poses[frames_, g], res[frames_, g] = fit_rigid_batch(P, Q)
            used[frames_, g] = len(k)
    return GroupPoses(names, poses, res, used)
