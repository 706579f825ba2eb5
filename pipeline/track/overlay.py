"""Footage you can check by eye: the detected markers, the fitted body frames, the chain and
the event times drawn over the frames the track stage measured.

Pure drawing on the track stage's typed result (:class:`pipeline.track.TrackResult`, with its
``markers`` (image corners per decoded frame), ``plane`` (the image -> table mapping per
frame, which also maps the fitted poses back into the image), ``tracks`` and ``measured``):

- :func:`draw_frame` one annotated frame (BGR uint8);
- :func:`write_overlay` ``pipeline track --overlay FILE.mp4``: the whole clip annotated;
- :func:`contact_sheet` four annotated frames (rest, push start, separation, end) in a 2 x 2
  sheet for the report.

Colours: detected markers green (dot: corner 0), body frames u axis red and w axis blue
(``AXIS`` long, at the group's marker height), the chain through the group origins yellow.
Times are on the tracks' clock (push start at 0, see :func:`event_times`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import cv2
import numpy as np

from pipeline.errors import PipelineError

__all__ = ["AXIS", "OverlayData", "contact_sheet", "draw_frame", "event_times", "overlay_data", "sheet_frames",
           "write_overlay"]

AXIS = 0.30  # length of the drawn body-frame axes (m)
GREEN, RED, BLUE, YELLOW, WHITE = (0, 220, 0), (40, 40, 255), (255, 120, 0), (0, 230, 255), (255, 255, 255)
ORANGE = (0, 140, 255)  # a reference left out of the mapping


@dataclass(frozen=True)
class OverlayData:
    """What the drawing needs, per decoded frame: ``t`` (F,) s on the tracks' clock, group
    ``names`` (G,), fitted ``poses`` (F, G, 3) (x m, z m, heading rad; NaN: none), whether each
    was gap-filled ``filled`` (F, G), the events name -> t (s), the mapping's name."""

    t: np.ndarray
    names: tuple[str, ...]
    poses: np.ndarray
    filled: np.ndarray
    events: dict
    kind: str


def event_times(measured: dict) -> dict:
    """Event name -> time (s) on the tracks' clock from ``measured``: "push start" (the
    measured start when it is near the clock's zero, i.e. the clock is the sidecar's; else the
    tables were shifted to put it at 0), "separation" (``ejection_time_s``), "stable"
    (``stable_time_s``, when reached)."""
    t0 = measured.get("push_start_s")
    out = {"push start": float(t0) if t0 is not None and abs(t0) < 0.01 else 0.0}
    if measured.get("ejection_time_s") is not None:
        out["separation"] = float(measured["ejection_time_s"])
    if measured.get("stable_time_s") is not None:
        out["stable"] = float(measured["stable_time_s"])
    return out


def overlay_data(result) -> OverlayData:
    """:class:`OverlayData` from a :class:`pipeline.track.TrackResult`."""
    tr = result.tracks
    F = int(tr["frame"].max()) + 1 if len(tr) else 0
    names = tuple(dict.fromkeys(tr["body"]))
    poses = np.full((F, len(names), 3), np.nan)
    filled = np.zeros((F, len(names)), bool)
    t = np.full(F, np.nan)
    f = tr["frame"].to_numpy(int)
    g = np.array([names.index(b) for b in tr["body"]], int)
    poses[f, g] = tr[["x_m", "z_m", "heading_rad"]].to_numpy(float)
    filled[f, g] = tr["filled"].to_numpy(bool)
    t[f] = tr["t_s"].to_numpy(float)
    kind = getattr(result.plane, "kind", "") if result.plane is not None else ""
    return OverlayData(t, names, poses, filled, event_times(result.measured), kind)


def _pt(p) -> tuple[int, int]:
    return int(round(float(p[0]))), int(round(float(p[1])))


def _finite(p) -> bool:
    return bool(np.all(np.isfinite(p)))


def _draw_markers(img: np.ndarray, ids, corners: np.ndarray, scale: float, unused=()) -> None:
    """Each detected marker's outline, corner 0 and id; references left out of the mapping
    (``unused`` ids) in orange, marked "not used"."""
    for mid, c in zip(ids, corners):
        if not _finite(c):
            continue
        colour = ORANGE if mid in unused else GREEN
        cv2.polylines(img, [np.rint(c).astype(np.int32)], True, colour, 1, cv2.LINE_AA)
        cv2.circle(img, _pt(c[0]), 2, colour, -1, cv2.LINE_AA)
        label = f"{mid} not used" if mid in unused else str(mid)
        cv2.putText(img, label, _pt(c.min(axis=0) - [0, 3]), cv2.FONT_HERSHEY_SIMPLEX, 0.35 * scale, colour, 1,
                    cv2.LINE_AA)


def _draw_bodies(img: np.ndarray, plane, data: OverlayData, i: int, scale: float) -> None:
    heights = dict(plane.group_heights)
    origins = []
    for g, name in enumerate(data.names):
        X, Z, phi = data.poses[i, g]
        if not (math.isfinite(X) and math.isfinite(phi)):
            origins.append(None)
            continue
        c, s = math.cos(phi), math.sin(phi)
        pts = np.array([[X, Z], [X + AXIS * c, Z - AXIS * s], [X + AXIS * s, Z + AXIS * c]])
        px = plane.to_image(i, pts, np.full(3, heights.get(name, 0.0)))
        if not _finite(px):
            origins.append(None)
            continue
        origins.append(px[0])
        cv2.arrowedLine(img, _pt(px[0]), _pt(px[1]), RED, 2, cv2.LINE_AA, tipLength=0.2)
        cv2.arrowedLine(img, _pt(px[0]), _pt(px[2]), BLUE, 2, cv2.LINE_AA, tipLength=0.2)
        label = name + (" (filled)" if data.filled[i, g] else "")
        cv2.putText(img, label, _pt(px[0] + [6, -6]), cv2.FONT_HERSHEY_SIMPLEX, 0.45 * scale, YELLOW, 1, cv2.LINE_AA)
    chain = [p for p in origins if p is not None]
    for a, b in zip(chain, chain[1:]):
        cv2.line(img, _pt(a), _pt(b), YELLOW, 1, cv2.LINE_AA)


def _draw_text(img: np.ndarray, data: OverlayData, i: int, scale: float) -> None:
    t = data.t[i]
    dt = float(np.nanmedian(np.diff(data.t))) if np.sum(np.isfinite(data.t)) > 1 else 0.0
    now = [n for n, te in data.events.items() if math.isfinite(t) and abs(t - te) <= 0.5 * abs(dt)]
    head = f"frame {i}   t = {t * 1e3:+.1f} ms" if math.isfinite(t) else f"frame {i}"
    head += f"   mapping: {data.kind}" if data.kind else ""
    if now:
        head += "   << " + ", ".join(now).upper()
    cv2.putText(img, head, (10, int(22 * scale)), cv2.FONT_HERSHEY_SIMPLEX, 0.6 * scale, WHITE, 1, cv2.LINE_AA)
    events = "   ".join(f"{n} {te * 1e3:.1f} ms" for n, te in data.events.items())
    cv2.putText(img, events, (10, img.shape[0] - int(10 * scale)), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * scale, WHITE, 1,
                cv2.LINE_AA)


def draw_frame(gray: np.ndarray, i: int, result, data: OverlayData | None = None) -> np.ndarray:
    """Decoded frame ``i`` (``gray`` (H, W) uint8) with the track stage's ``result`` drawn on
    it -> BGR (H, W, 3) uint8. ``data``: :func:`overlay_data` of ``result`` (pass it when
    drawing many frames)."""
    data = overlay_data(result) if data is None else data
    img = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR) if gray.ndim == 2 else gray.copy()
    scale = max(1.0, img.shape[0] / 1024)
    if result.markers is not None and i < result.markers.n_frames:
        _draw_markers(img, result.markers.ids, result.markers.corners[i], scale,
                      getattr(result.plane, "excluded", ()))
    if result.plane is not None and i < len(data.t):
        _draw_bodies(img, result.plane, data, i, scale)
    if i < len(data.t):
        _draw_text(img, data, i, scale)
    return img


def write_overlay(frames: Iterable[np.ndarray], result, out_path: str | Path, fps: float = 30.0) -> Path:
    """Write ``frames`` (the clip's decoded grey frames, in order) annotated (:func:`draw_frame`)
    to ``out_path`` (.mp4, mp4v, played at ``fps`` frames/s); returns the path. PipelineError
    if the file cannot be written."""
    out_path = Path(out_path)
    if out_path.suffix.lower() != ".mp4":
        raise PipelineError(f"{out_path}: the overlay is an .mp4 file")
    out_path.parent.mkdir(parents=True, exist_ok=True)
    data = overlay_data(result)
    vw = None
    try:
        for i, gray in enumerate(frames):
            img = draw_frame(gray, i, result, data)
            if vw is None:
                vw = cv2.VideoWriter(str(out_path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps),
                                     (img.shape[1], img.shape[0]))
                if not vw.isOpened():
                    raise PipelineError(f"{out_path}: cannot open an mp4v video writer")
            vw.write(img)
    finally:
        if vw is not None:
            vw.release()
    if vw is None:
        raise PipelineError(f"{out_path}: no frames to write")
    return out_path


def sheet_frames(frames: dict, data: OverlayData) -> list[tuple[str, int]]:
    """(label, decoded index) of the four contact-sheet moments - rest (the first frame),
    push start, separation, end (the last) - each the nearest of the kept ``frames``."""
    kept = np.array(sorted(frames))
    if not len(kept):
        return []
    t = data.t

    def nearest(te: float) -> int:
        tk = t[np.minimum(kept, len(t) - 1)]
        return int(kept[int(np.nanargmin(np.abs(tk - te)))]) if np.any(np.isfinite(tk)) else int(kept[0])

    out = [("rest", int(kept[0]))]
    for name in ("push start", "separation"):
        if name in data.events:
            out.append((name, nearest(data.events[name])))
    out.append(("end", int(kept[-1])))
    return out


def contact_sheet(frames: dict, result, width: int = 1280) -> np.ndarray:
    """Four annotated frames (rest, push start, separation, end; :func:`sheet_frames`) as a
    2 x 2 sheet, BGR uint8, ``width`` px wide. ``frames``: decoded index -> grey frame (H, W)
    uint8, e.g. ``result.frames`` (the frames the track stage kept). PipelineError if empty."""
    data = overlay_data(result)
    picks = sheet_frames(frames, data)
    if not picks:
        raise PipelineError("no frames for the contact sheet")
    tiles = []
    for label, i in picks:
        img = draw_frame(frames[i], i, result, data)
        h, w = img.shape[:2]
        tile = cv2.resize(img, (width // 2, int(round(h * (width // 2) / w))), interpolation=cv2.INTER_AREA)
        cv2.rectangle(tile, (0, 0), (tile.shape[1] - 1, tile.shape[0] - 1), WHITE, 1)
        cv2.putText(tile, label, (8, tile.shape[0] - 28), cv2.FONT_HERSHEY_SIMPLEX, 0.8, YELLOW, 2, cv2.LINE_AA)
        tiles.append(tile)
    while len(tiles) < 4:
        tiles.append(np.zeros_like(tiles[0]))
    return np.vstack([np.hstack(tiles[:2]), np.hstack(tiles[2:4])])
