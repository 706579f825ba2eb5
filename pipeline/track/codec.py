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
nothing decoded: OpenCV's FFmpeg back-end in raw-stream mode for the codecs it names, PyAV for
the rest); ``inter_offset`` measures the offset from them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["CURVE_MIN_KEYFRAMES", "UNMEASURED_PX", "Coding", "Offset", "coding", "inter_offset", "offset_curve"]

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


#: The codecs OpenCV's FFmpeg back-end names by their FourCC (lower case): FFmpeg's codec name
#: and whether it is lossy and inter-frame (AV_CODEC_PROP_LOSSY and not INTRA_ONLY, as PyAV
#: reports them). A FourCC not listed here is looked up through PyAV.
FOURCCS = {
    **dict.fromkeys(("fmp4", "mp4v", "xvid", "divx", "dx50", "m4s2"), ("mpeg4", True)),
    **dict.fromkeys(("h264", "avc1", "x264", "davc"), ("h264", True)),
    **dict.fromkeys(("hevc", "hvc1", "hev1", "h265"), ("hevc", True)),
    **dict.fromkeys(("vp08", "vp80"), ("vp8", True)),
    **dict.fromkeys(("vp09", "vp90"), ("vp9", True)),
    **dict.fromkeys(("av01",), ("av1", True)),
    **dict.fromkeys(("mpg1",), ("mpeg1video", True)),
    **dict.fromkeys(("mpg2", "mp2v"), ("mpeg2video", True)),
    **dict.fromkeys(("ffv1",), ("ffv1", False)),
    **dict.fromkeys(("mjpg", "jpeg"), ("mjpeg", False)),
    **dict.fromkeys(("hfyu", "ffvh"), ("huffyuv", False)),
    **dict.fromkeys(("png ", "mpng"), ("png", False)),
}


def coding(path: str | Path) -> Coding | None:
    """The :class:`Coding` of a video file from its container's packets, or None where it
    cannot be read (a frame folder, a camera file, not a video). A codec that is lossless
    (FFV1, lossless H.264 aside) or codes every frame on its own changes no position. OpenCV
    reads the packets of the codecs in :data:`FOURCCS` (cv2 is loaded anyway, PyAV costs 0.1 s
    to import); PyAV the others."""
    found = _coding_opencv(path)
    return found if found is not None else _coding_pyav(path)


def _coding_opencv(path: str | Path) -> Coding | None:
    """:func:`coding` through OpenCV's FFmpeg back-end in raw-stream mode (``CAP_PROP_FORMAT``
    -1: packets, not pictures): each packet's key flag, put in presentation order by its time
    stamp (decode order differs where there are B-frames). None where the back-end cannot open
    the file raw or does not name a codec of :data:`FOURCCS`."""
    import cv2

    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG, [cv2.CAP_PROP_FORMAT, -1])
        try:
            if not cap.isOpened():
                return None
            fourcc = int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode("latin-1").lower()
            if fourcc not in FOURCCS:
                return None
            packets = []
            while cap.grab():
                packets.append((cap.get(cv2.CAP_PROP_PTS), cap.get(cv2.CAP_PROP_LRF_HAS_KEY_FRAME) > 0))
        finally:
            cap.release()
    finally:
        cv2.utils.logging.setLogLevel(level)
    name, lossy = FOURCCS[fourcc]
    pts = np.array([p for p, _ in packets], float)
    order = np.argsort(pts, kind="stable")
    key = np.array([k for _, k in packets], bool)[order] if packets else None
    return Coding(name, lossy, key)


def _coding_pyav(path: str | Path) -> Coding | None:
    """:func:`coding` through PyAV (FFmpeg's own codec properties); None where PyAV is missing
    or cannot read the file."""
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
    (signal units; the mean over the keyframes: the predicted frames less it stand on the
    keyframes' and still pictures' footing), its standard uncertainty ``unc``, the keyframes that
    measured it ``n`` (0: not measured, ``unc`` is then the allowance), and each keyframe's
    own measurement: ``times`` (n,) s, ``values`` (n,), with the standard deviation of one
    ``scatter``. An H.264 encoder's offset drifts over the clip by more than its scatter
    (0.07-0.28 mm within 0.3 s on rendered footage); :func:`offset_curve` follows it."""

    value: float
    unc: float
    n: int
    times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    values: np.ndarray = field(default_factory=lambda: np.zeros(0))
    scatter: float = 0.0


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
    diffs, scatter, used = [], [], []
    index = np.arange(len(y))
    for k in np.flatnonzero(key & moving):
        near = predicted & (np.abs(index - k) <= NEIGHBOURS + 1)
        if near.sum() < 8:
            continue
        used.append(k)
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
    return Offset(float(-d.mean()), per / math.sqrt(len(d)), len(d), t[used], -d, per)


#: Fewest keyframes within a bandwidth either side that let the offset follow a drift.
CURVE_MIN_KEYFRAMES = 6


def offset_curve(off: Offset, t: np.ndarray, bandwidth: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The offset at times ``t`` (F,) s: a local linear fit through the keyframes' own
    measurements with Gaussian weights of ``bandwidth`` (s), where at least
    :data:`CURVE_MIN_KEYFRAMES` keyframes lie within a bandwidth either side; elsewhere (and
    for too few keyframes) the mean. Returns (offset (F,), its rate (F,) per s, and the
    standard uncertainties of both (F,)) from the keyframes' scatter.

    Where the mean stands in, the offset may still drift (AV1 with a keyframe every 161
    frames: -0.12, -0.26, -0.10 mm 0.16 s apart); its rate there is allowed the slope of a
    straight line through the keyframes' measurements, taken together with that slope's
    standard uncertainty from their scatter (two or more keyframes; nothing with one)."""
    t = np.asarray(t, float)
    value = np.full(len(t), off.value)
    rate = np.zeros(len(t))
    u_value = np.full(len(t), off.unc)
    drift = 0.0
    if off.n >= 2:
        tc = off.times - off.times.mean()
        sxx = float(tc @ tc)
        if sxx > 0:
            slope = float(tc @ (off.values - off.values.mean())) / sxx
            drift = math.hypot(slope, off.scatter / math.sqrt(sxx))
    u_rate = np.full(len(t), drift)
    if off.n < CURVE_MIN_KEYFRAMES:
        return value, rate, u_value, u_rate
    dt = t[:, None] - off.times[None, :]  # (F, n)
    w = np.exp(-0.5 * (dt / bandwidth) ** 2)
    enough = (np.abs(dt) <= bandwidth).sum(axis=1) >= CURVE_MIN_KEYFRAMES
    s0, s1, s2 = w.sum(axis=1), (w * dt).sum(axis=1), (w * dt**2).sum(axis=1)
    det = s0 * s2 - s1**2
    ok = enough & (det > 1e-12 * np.maximum(s0 * s2, 1e-300))
    # local linear estimator: value = sum l0 * values, rate = sum l1 * values (weights l per row)
    l0 = w * (s2[:, None] - s1[:, None] * dt) / np.where(ok, det, 1.0)[:, None]
    l1 = w * (s0[:, None] * dt - s1[:, None]) / np.where(ok, det, 1.0)[:, None]
    # the rate of the offset against time is d(offset)/dt at t: the slope's sign is reversed
    # because dt = t - t_k
    value = np.where(ok, l0 @ off.values, value)
    rate = np.where(ok, -(l1 @ off.values), rate)
    u_value = np.where(ok, off.scatter * np.sqrt((l0**2).sum(axis=1)), u_value)
    u_rate = np.where(ok, off.scatter * np.sqrt((l1**2).sum(axis=1)), u_rate)
    return value, rate, u_value, u_rate
