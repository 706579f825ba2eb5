"""What a lossy video codec does to tracked positions, and how the clip itself measures it.

An inter-frame codec (MPEG-4 part 2, H.264) codes most frames as predictions from others:
motion compensation with sub-pixel interpolation, then a quantised residual. On rendered
footage such a prediction shows a moving marker a steady 0.01-0.03 px behind where the
uncompressed frame has it (0.07-0.2 mm on the table), while a keyframe (coded on its own) and
a still picture (blocks copied unchanged) show it where it is. The rest level of the base comes
from still pictures and its moving positions from predicted ones, so the offset enters the
travel whole: 0.15-0.4 frame of separation instant. Each keyframe while the base moves
measures it: its position against the predicted frames around it.

``coding(path)`` reads which decoded frames are keyframes from the container (packets only,
nothing decoded; PyAV); ``inter_offset`` measures the offset from them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["Coding", "Offset", "UNMEASURED_PX", "coding", "inter_offset"]

#: Standard uncertainty (px) allowed for the offset of a lossy inter-frame video whose
#: keyframes do not measure it (none while the base moves): the largest offset seen on rendered
#: H.264 and MPEG-4 footage (0.01-0.03 px).
UNMEASURED_PX = 0.03
#: Predicted frames on each side of a keyframe fitted to compare it with (the frame next to
#: it, predicted from it, is left out).
NEIGHBOURS = 8


@dataclass(frozen=True)
class Coding:
    """How a video file was coded: ``codec`` name, whether it is ``lossy``, and ``keyframe``
    (F,) bool per decoded frame in presentation order (None where the container does not say)."""

    codec: str
    lossy: bool
    keyframe: np.ndarray | None


def coding(path: str | Path) -> Coding | None:
    """The :class:`Coding` of a video file from its container's packets (PyAV), or None
    where PyAV cannot read it (a frame folder, a camera file, PyAV missing). A codec that is
    lossless (FFV1, lossless H.264 aside) or codes every frame on its own changes no position."""
    try:
        import av
    except ImportError:
        return None
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            codec = stream.codec_context.codec
            props = int(getattr(codec, "properties", 0))
            lossy = bool(props & 2) and not bool(props & 1)  # AV_CODEC_PROP_LOSSY, not INTRA_ONLY
            packets = sorted((p.pts, bool(p.is_keyframe)) for p in container.demux(stream) if p.pts is not None)
    except (OSError, ValueError, IndexError, av.error.FFmpegError):
        return None
    key = np.array([k for _, k in packets], bool) if packets else None
    return Coding(codec.name, lossy, key)


@dataclass(frozen=True)
class Offset:
    """The position offset of predicted frames against keyframes while moving: ``value``
    (signal units; add it to a still-picture level to put it on the predicted frames' footing),
    its standard uncertainty ``unc``, and the keyframes that measured it ``n`` (0: not
    measured, ``unc`` is then the allowance)."""

    value: float
    unc: float
    n: int


def inter_offset(t: np.ndarray, y: np.ndarray, key_values: np.ndarray, moving: np.ndarray,
                 allowance: float, floor: float = 0.0) -> Offset:
    """Offset of the predicted frames of a signal ``y`` (F,) (e.g. the base's rail
    coordinate, m) at times ``t`` (F,) s against its values at the keyframes ``key_values``
    (F,) (NaN at every other frame), from the keyframes among ``moving`` (F,) bool: each
    keyframe's value against a cubic fitted to the predicted frames around it
    (:data:`NEIGHBOURS` each side). The mean of their differences (sign reversed) is the
    offset; its uncertainty the scatter of a difference over the keyframes' number.
    ``allowance`` (signal units) is the uncertainty when no keyframe measures it (value 0);
    ``floor`` (signal units) the least scatter of one difference (a keyframe sits at its own
    pixel-locking phase: the locking error's amplitude)."""
    y, kv = np.asarray(y, float), np.asarray(key_values, float)
    key = np.isfinite(kv)
    predicted = ~key & np.isfinite(y)
    predicted[1:] &= ~key[:-1]  # the frame right after a keyframe is predicted from it alone
    diffs, scatter = [], []
    index = np.arange(len(y))
    for k in np.flatnonzero(key & moving):
        near = predicted & (np.abs(index - k) <= NEIGHBOURS + 1)
        if near.sum() < 8:
            continue
        tau = t[near] - t[k]
        A = np.column_stack([tau**p for p in range(4)])
        c, *_ = np.linalg.lstsq(A, y[near], rcond=None)
        res = y[near] - A @ c
        diffs.append(kv[k] - c[0])
        scatter.append(math.sqrt(float(res @ res) / (near.sum() - 4)))
    if not diffs:
        return Offset(0.0, allowance, 0)
    d = np.array(diffs)
    per = max(float(np.std(d, ddof=1)) if len(d) > 2 else 0.0, float(np.median(scatter)) * math.sqrt(2.0), floor)
    return Offset(float(-d.mean()), per / math.sqrt(len(d)), len(d))
