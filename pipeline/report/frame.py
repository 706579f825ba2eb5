"""The report's annotated frame: one frame of the footage with the tracked poses drawn on it
through the camera (layout markers at the tracked body poses, the bodies' chain, the reference
markers, the rail and the world axes)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from pipeline.rig import Camera, Layout, planar_to_world

__all__ = ["annotate", "nearest_frame"]


def nearest_frame(frames: dict, tracks: pd.DataFrame, t: float) -> int | None:
    """The kept frame (decoded index) whose capture time is nearest ``t`` (s), or None."""
    if not frames:
        return None
    times = tracks.groupby("frame")["t_s"].first()
    have = [i for i in frames if i in times.index]
    if not have:
        return None
    return min(have, key=lambda i: abs(times[i] - t))


def annotate(image: np.ndarray, frame: int, tracks: pd.DataFrame, layout: Layout, camera: Camera,
             stroke: float) -> tuple[np.ndarray, str]:
    """RGB picture (H, W, 3) of grey ``image`` (decoded frame ``frame``) with the poses of
    ``tracks`` (SI columns frame, t_s, body, x_m, z_m, heading_rad) drawn, and its caption;
    ``stroke`` the ESD stroke (m) drawn along the rail."""
    import cv2

    img = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB) if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    y = layout.plane_height

    def px(xz, height=y):
        xz = np.atleast_2d(xz)
        return camera.project(np.column_stack([xz[:, 0], np.full(len(xz), height), xz[:, 1]]))

    lw = max(1, img.shape[1] // 500)
    rows = tracks[tracks["frame"] == frame]
    origins = []
    for r in rows.itertuples():
        pose = np.array([r.x_m, r.z_m, r.heading_rad])
        if not np.all(np.isfinite(pose)):
            continue
        origins.append(pose[:2])
        for mk in layout.on_body(str(r.body)):
            sq = layout.corners_of(mk)
            cv2.polylines(img, [px(planar_to_world(pose, sq)).astype(np.int32)], True, (0, 200, 0), lw)
        cv2.putText(img, str(r.body), tuple(px(pose[:2])[0].astype(int) + 5), cv2.FONT_HERSHEY_SIMPLEX,
                    0.4 * lw, (255, 140, 0), lw)
    if len(origins) > 1:
        cv2.polylines(img, [px(np.array(origins)).astype(np.int32)], False, (255, 140, 0), lw + 1)
    for ref in layout.references:
        c = px(np.array(ref.position))[0].astype(int)
        cv2.circle(img, tuple(int(v) for v in c), 4 * lw, (255, 220, 0), lw)
    rail = np.array([[0.0, -0.15], [0.0, stroke + 0.15]])
    cv2.line(img, *[tuple(int(v) for v in p) for p in px(rail, 0.0).astype(int)], (220, 0, 0), lw + 1)
    o, ax_x, ax_z = px(np.array([[0, 0], [0.1, 0], [0, 0.1]]), 0.0).astype(int)
    cv2.arrowedLine(img, tuple(int(v) for v in o), tuple(int(v) for v in ax_x), (255, 0, 0), lw + 1)
    cv2.arrowedLine(img, tuple(int(v) for v in o), tuple(int(v) for v in ax_z), (0, 0, 255), lw + 1)
    cv2.putText(img, "x", tuple(int(v) for v in ax_x + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * lw, (255, 0, 0), lw)
    cv2.putText(img, "z (rail)", tuple(int(v) for v in ax_z + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * lw, (0, 0, 255), lw)
    t = float(rows["t_s"].iloc[0]) if len(rows) else math.nan
    return img, (f"frame {frame} (t = {t:.3f} s): layout markers at the tracked body poses (green), body chain "
                 "(orange), reference markers (yellow), rail (red), world x (red) and z (blue) axes, projected "
                 "with the camera")
