"""Marker corners through a clip: the tracking loop (decode in a background thread, search in
predicted windows, template fit), and the corners' image -> marker-plane mapping.

Array form: ``corners`` (F, M, 4, 2) px for the layout's M marker ids in a fixed order, NaN
where a marker was not found in a frame.
"""

from __future__ import annotations

import math
import queue
import threading
from dataclasses import dataclass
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
    (NaN for the first; near zero for a frame the recorder repeated)."""

    ids: tuple[int, ...]
    corners: np.ndarray
    unknown: frozenset[int]
    change: np.ndarray

    @property
    def n_frames(self) -> int:
        return len(self.corners)


def _background(frames: Iterable[np.ndarray], depth: int = 16):
    """Iterate ``frames`` in a thread (decoding overlaps the tracking); errors re-raised."""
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

    th = threading.Thread(target=run, daemon=True)
    th.start()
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


def _predict(history: list[dict[int, np.ndarray]], mid: int) -> np.ndarray | None:
    """Corners of ``mid`` expected in the next frame from the last two frames (constant
    velocity), or from the last one."""
    last = history[-1].get(mid)
    if last is None:
        return None
    prev = history[-2].get(mid) if len(history) > 1 else None
    return last if prev is None else 2 * last - prev


def track_markers(frames: Iterable[np.ndarray], layout: Layout, *, refine: str = "template",
                  progress: bool = True, total: int | None = None, desc: str = "tracking") -> MarkerTracks:
    """Corners of the layout's markers in every frame of ``frames`` (grey (H, W) uint8).

    ``refine``: "template" (the batched template fit, detect.fit_batch), or a detector
    refinement ("none", "subpix", "contour") alone. Raises ValueError if there are no frames.
    """
    from tqdm import tqdm

    ids = tuple(sorted(layout.ids()))
    index = {m: i for i, m in enumerate(ids)}
    det = dt.detector(layout.dictionary, "contour" if refine == "template" else refine)
    finder = dt.Finder(det, layout.dictionary, frozenset(ids), templates=refine == "template")
    rows, unknown, history, change, previous = [], set(), [], [], None
    bar = tqdm(total=total, desc=desc, unit="frame", disable=not progress, leave=False)
    for gray in _background(frames):
        pred = {m: p for m in ids if history and (p := _predict(history, m)) is not None}
        found, unk = finder.find(gray, pred)
        unknown |= unk
        row = np.full((len(ids), 4, 2), np.nan)
        for m, c in found.items():
            row[index[m]] = c
        rows.append(row)
        sparse = gray[::8, ::8]
        change.append(math.nan if previous is None else float(cv2.absdiff(sparse, previous).mean()))
        previous = sparse.copy()
        history = (history + [found])[-2:]
        bar.update()
    bar.close()
    if not rows:
        raise ValueError("no frames")
    return MarkerTracks(ids, np.stack(rows), frozenset(unknown), np.array(change))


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


def to_plane(tracks: MarkerTracks, layout: Layout, camera: Camera, min_references: int = 2) -> PlanePoints:
    """Map body-marker corners to the marker plane through each frame's homography from its
    reference markers. Raises ValueError if no frame shows ``min_references`` references."""
    refs = {r.id: (r.position, r.angle) for r in layout.references}
    ref_cols = [i for i, m in enumerate(tracks.ids) if m in refs]
    body_ids = tuple(m.id for m in layout.markers)
    body_cols = [tracks.ids.index(m) for m in body_ids]
    C = tracks.corners
    F = len(C)
    seen = np.all(np.isfinite(C[:, ref_cols]), axis=(2, 3))  # (F, R)
    n_refs = seen.sum(axis=1)
    good = np.flatnonzero(n_refs >= min_references)
    if len(good) == 0:
        raise ValueError(f"no frame shows {min_references} of the reference markers")
    ref_plane = {m: square_corners(p, a, layout.side) for m, (p, a) in refs.items()}
    und = pl.undistort(C.reshape(-1, 2), camera).reshape(C.shape)
    und[~np.isfinite(C)] = np.nan
    out = np.full((F, len(body_cols), 4, 2), np.nan)
    res = np.full(F, np.nan)
    for f in good:
        cols = [c for k, c in enumerate(ref_cols) if seen[f, k]]
        img = np.concatenate([und[f, c] for c in cols])
        world = np.concatenate([ref_plane[tracks.ids[c]] for c in cols])
        H, res[f] = pl.fit_homography(img, world)
        pts = und[f, body_cols].reshape(-1, 2)
        ok = np.all(np.isfinite(pts), axis=1)
        mapped = np.full_like(pts, np.nan)
        if ok.any():
            mapped[ok] = pl.apply(H, pts[ok])
        out[f] = mapped.reshape(len(body_cols), 4, 2)
    return PlanePoints(body_ids, out, res, n_refs)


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
