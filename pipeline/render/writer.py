"""How the render stage records a clip: the recorder's schedule (lost captures, repeated
frames of both kinds) and the writers that put frames into the formats other cameras and
encoders make.

Recorder faults (:func:`schedule`): captures are numbered 0.. at the capture rate; a *lost*
capture is missing from the output; a *replaced* repeat shows the previous capture again in
the slot of one that is lost; an *inserted* repeat is an extra copy of a capture written after
it (every later frame comes one frame late). ``drop_frames`` keeps the original random mix of
lost and replaced frames.

Writers (``WRITERS``):

- ``mp4v``: OpenCV's FFmpeg writer, MPEG-4 part 2 in .mp4 (the original writer);
- ``h264``, ``mpeg4``: PyAV (libx264, FFmpeg's mpeg4) in .mp4, keyframe interval, quality
  (``crf`` for H.264, default 23; ``qscale`` for mpeg4, default MPEG4_QSCALE), no B-frames
  unless asked (``bframes``);
- ``ffv1``: PyAV, lossless FFV1 in .mkv;
- ``png``, ``tiff``: numbered image sequences ``frame_<capture>.png|tif`` in a folder: the
  number is the capture index, so lost captures are gaps in the numbering;
- ``cine``: Phantom .cine (8-bit mono, uncompressed) with per-image time stamps (tagged block
  1002) and exposures (1003), image numbers counted from the trigger (the push start);
- ``mraw``: Photron .cih + .mraw (8-bit mono), ``Start Frame`` counted from the trigger.

The frame-times CSV (``PATH.frame_times.csv``, when asked for) is the camera's per-frame
record: one row per written frame, ``frame`` (0..), ``capture_index`` (the capture whose
picture the frame holds, counted from the clip's first capture), ``time_s`` (that capture's
time, s from the push start). This module writes it with its own few lines; the track stage
reads it with its own reader (the schema is the only thing they share).
"""

from __future__ import annotations

import math
import queue
import struct
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import InputError, PipelineError

__all__ = ["WRITERS", "VIDEO_WRITERS", "Faults", "WriterOptions", "Writer", "schedule", "output_path",
           "write_frame_times"]

WRITERS = ("mp4v", "h264", "mpeg4", "ffv1", "png", "tiff", "cine", "mraw")
VIDEO_WRITERS = ("mp4v", "h264", "mpeg4", "ffv1")
_SUFFIX = {"mp4v": ".mp4", "h264": ".mp4", "mpeg4": ".mp4", "ffv1": ".mkv", "png": "", "tiff": "",
           "cine": ".cine", "mraw": ".cih"}
#: mpeg4 quantiser scale when no quality is given (1 best .. 31).
MPEG4_QSCALE = 4
#: Cine trigger time written (s since 1970; any fixed instant: times are read relative to it).
CINE_TRIGGER_S = 1_767_225_600


@dataclass(frozen=True)
class Faults:
    """Recorder faults after the push starts: ``lost`` captures, ``replaced`` repeats (the
    previous picture in place of a capture), ``inserted`` repeats (an extra copy);
    ``drop_frames``: the original random mix of lost and replaced frames."""

    lost: int = 0
    replaced: int = 0
    inserted: int = 0
    drop_frames: int = 0

    def total(self) -> int:
        return self.lost + self.replaced + self.inserted + self.drop_frames


@dataclass(frozen=True)
class WriterOptions:
    """``writer`` (one of WRITERS); ``keyframe_interval`` (frames; None: the scene's);
    ``quality``: crf (h264, 0-51) or qscale (mpeg4, 1-31), None: the encoder's default;
    ``frame_times``: also write PATH.frame_times.csv; ``bframes``: B-frames between reference
    frames (h264 and mpeg4; 0: none, as the render stage writes by default; FFmpeg's x264
    preset writes 3)."""

    writer: str = "mp4v"
    keyframe_interval: int | None = None
    quality: float | None = None
    frame_times: bool = False
    bframes: int = 0

    def check(self) -> None:
        if self.writer not in WRITERS:
            raise InputError("--writer", "", f"expected one of {', '.join(WRITERS)}, got {self.writer!r}")
        k = self.keyframe_interval
        if k is not None and (not isinstance(k, int) or k < 1):
            raise InputError("--keyframe-interval", "", f"expected a whole number of frames >= 1, got {k!r}")
        q = self.quality
        if q is not None and not (isinstance(q, (int, float)) and math.isfinite(q) and 0 <= q <= 51):
            raise InputError("--quality", "", f"expected a number 0..51 (crf or qscale), got {q!r}")
        b = self.bframes
        if not isinstance(b, int) or not 0 <= b <= 16:
            raise InputError("--bframes", "", f"expected a whole number of B-frames 0..16, got {b!r}")
        if b and self.writer not in ("h264", "mpeg4"):
            raise InputError("--bframes", "", f"B-frames need the h264 or mpeg4 writer, not {self.writer!r}")


def output_path(out_path: Path, writer: str) -> Path:
    """The footage file (or folder) a writer makes for ``out_path`` (PATH.ext)."""
    suffix = _SUFFIX[writer]
    return out_path.with_suffix(suffix) if suffix else out_path.with_suffix("")


def schedule(n: int, first_moving: int, faults: Faults, rng) -> tuple[list[int], list[int]]:
    """(capture index (0..n-1) shown by each written frame, capture slot it was written in),
    with ``faults`` placed at random captures after ``first_moving`` (distinct, none on the
    first or last capture). A replaced repeat fills the slot of the capture it replaces; an
    inserted one has its original's slot."""
    if faults.total() == 0:
        return list(range(n)), list(range(n))
    candidates = np.arange(max(first_moving, 1), n - 1)
    if faults.total() > len(candidates):
        raise InputError("--drop-frames", "", f"expected at most {len(candidates)} recorder faults for this clip, "
                         f"got {faults.total()}")
    kinds: dict[int, str] = {}
    if faults.drop_frames:
        chosen = set(int(c) for c in rng.choice(candidates, faults.drop_frames, replace=False))
        kinds = {c: ("lost" if rng.random() < 0.5 else "replaced") for c in sorted(chosen)}
    rest = [("lost", faults.lost), ("replaced", faults.replaced), ("inserted", faults.inserted)]
    free = np.array([c for c in candidates if c not in kinds])
    picks = rng.choice(free, sum(k for _, k in rest), replace=False) if sum(k for _, k in rest) else []
    i = 0
    for kind, count in rest:
        for c in picks[i:i + count]:
            kinds[int(c)] = kind
        i += count
    out: list[int] = []
    slots: list[int] = []
    for c in range(n):
        kind = kinds.get(c)
        if kind == "lost":
            continue
        out.append(out[-1] if kind == "replaced" and out else c)
        slots.append(c)
        if kind == "inserted":
            out.append(c)
            slots.append(c)
    return out, slots


def write_frame_times(path: Path, order: list[int], times: np.ndarray) -> None:
    """The frame-times CSV (schema in the module docstring) for frames showing captures
    ``order`` taken at ``times`` (s from the push start, per capture)."""
    lines = ["frame,capture_index,time_s"]
    lines += [f"{i},{c},{times[c]:.9f}" for i, c in enumerate(order)]
    path.write_text("\n".join(lines) + "\n")


class Writer:
    """Frames (grey uint8 (H, W)) to ``out`` in the format of ``options.writer``, on a
    background thread. ``fps`` capture rate (1/s); ``order`` the capture index of each frame,
    ``slots`` the capture slot it fills (names of numbered files) and ``times`` (s from the
    push, per capture) for the formats that record them."""

    def __init__(self, out: Path, options: WriterOptions, fps: float, size: tuple[int, int],
                 keyframe_interval: int, order: list[int], slots: list[int], times: np.ndarray):
        self.out, self.opt, self.fps, self.size = out, options, float(fps), size
        self.gop = int(options.keyframe_interval or keyframe_interval)
        self.order, self.slots, self.times = order, slots, times
        if options.writer in ("png", "tiff", "mraw") and len(set(slots)) != len(slots):
            raise InputError("--writer", "", f"{options.writer} names each capture once: inserted repeats need a "
                             "video or cine writer")
        if options.writer == "mraw" and slots != list(range(slots[0], slots[0] + len(slots))):
            raise InputError("--writer", "", "an mraw record holds every capture: lost captures need another writer")
        self.n = 0
        self.error: BaseException | None = None
        self._close = self._open()
        self.q: queue.Queue = queue.Queue(maxsize=8)
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    # -- opening each format; returns the function that finishes the file

    def _open(self):
        w = self.opt.writer
        if w in ("png", "tiff"):
            self.out.mkdir(parents=True, exist_ok=True)
            for old in list(self.out.glob("frame_*.png")) + list(self.out.glob("frame_*.tif")):
                old.unlink()
            if w == "tiff":
                import tifffile

                self._tifffile = tifffile
            return lambda: None
        if w == "mp4v":
            return self._open_cv()
        if w in ("h264", "mpeg4", "ffv1"):
            return self._open_av()
        if w == "cine":
            return self._open_cine()
        return self._open_mraw()

    def _open_cv(self):
        import cv2

        params = [cv2.VIDEOWRITER_PROP_IS_COLOR, 0, cv2.VIDEOWRITER_PROP_GOP_SIZE, self.gop]
        vw = cv2.VideoWriter(str(self.out), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*"mp4v"), self.fps,
                             self.size, params)
        if not vw.isOpened():
            raise PipelineError(f"{self.out}: cannot open an mp4v video writer")
        self._write = vw.write
        return vw.release

    def _open_av(self):
        import av

        codec = {"h264": "libx264", "mpeg4": "mpeg4", "ffv1": "ffv1"}[self.opt.writer]
        try:
            box = av.open(str(self.out), mode="w")
            options = {"bf": str(self.opt.bframes)}
            if self.opt.writer == "h264":
                options.update({"crf": f"{self.opt.quality if self.opt.quality is not None else 23:g}",
                                "preset": "veryfast", "sc_threshold": "0",
                                "x264-params": f"keyint={self.gop}:min-keyint={self.gop}:scenecut=0"})
            stream = box.add_stream(codec, rate=int(round(self.fps)), options=options)
        except Exception as exc:
            raise PipelineError(f"{self.out}: the installed PyAV cannot write {codec} ({exc})") from None
        stream.width, stream.height = self.size
        stream.pix_fmt = "gray" if self.opt.writer == "ffv1" else "yuv420p"
        stream.codec_context.gop_size = self.gop
        if self.opt.writer == "mpeg4":  # a constant quantiser (FFmpeg's default bit rate starves 1 kHz footage)
            q = int(round(self.opt.quality if self.opt.quality is not None else MPEG4_QSCALE))
            stream.codec_context.qmin = stream.codec_context.qmax = max(1, min(q, 31))

        def write(frame):
            vf = av.VideoFrame.from_ndarray(frame, format="gray")
            for packet in stream.encode(vf):
                box.mux(packet)

        def close():
            for packet in stream.encode():
                box.mux(packet)
            box.close()

        self._write = write
        return close

    def _open_cine(self):
        from pims import cine as pc

        W, H = self.size
        N = len(self.order)
        first = int(round(self.times[0] * self.fps))  # image number of capture 0, from the trigger
        header = dict(type=b"CI", header_size=44, compression=0, version=1, first_movie_image=first,
                      total_image_count=N, first_image_no=first, image_count=N, off_image_header=44,
                      off_setup=84, off_image_offsets=0, trigger_time=CINE_TRIGGER_S << 32)
        setup_fields = pc.SETUP_FIELDS
        setup_size = struct.calcsize("<" + "".join(f for _, f in setup_fields))
        setup = {name: _zero(fmt) for name, fmt in setup_fields}
        setup.update(mark=b"ST", length=setup_size, software_version=710, frame_rate=int(round(self.fps)),
                     frame_rate_16=min(int(round(self.fps)), 65535), im_width=W, im_height=H, real_bpp=8,
                     cfa=0, white_level=255, black_level=0, shutter_ns=int(1e9 / self.fps / 2))
        stamps = []
        for c in self.order:
            t = CINE_TRIGGER_S + float(self.times[c])
            sec = math.floor(t)
            stamps.append((sec << 32) | int(round((t - sec) * 2**32)) & 0xFFFFFFFF)
        tb = struct.pack("<IHH", 8 + 8 * N, 1002, 1) + struct.pack(f"<{N}Q", *stamps)
        eb = struct.pack("<IHH", 8 + 4 * N, 1003, 0) + struct.pack(f"<{N}I", *[int(2**32 / self.fps / 2)] * N)
        header["off_image_offsets"] = 84 + setup_size + len(tb) + len(eb)
        image0 = header["off_image_offsets"] + 8 * N
        per = 8 + W * H  # annotation size word + image size word, then the pixels
        f = open(self.out, "wb")
        f.write(_pack(pc.HEADER_FIELDS, header))
        f.write(_pack(pc.BITMAP_INFO_FIELDS, dict(bi_size=40, bi_width=W, bi_height=H, bi_planes=1, bi_bit_count=8,
                                                  bi_compression=0, bi_image_size=W * H, bi_x_pels_per_meter=0,
                                                  bi_y_pels_per_meter=0, bi_clr_used=0, bi_clr_important=0)))
        f.write(_pack(setup_fields, setup))
        f.write(tb + eb)
        f.write(struct.pack(f"<{N}Q", *[image0 + k * per for k in range(N)]))

        def write(frame):
            f.write(struct.pack("<II", 8, W * H))
            f.write(np.ascontiguousarray(frame[::-1]).tobytes())  # rows stored bottom-up

        self._write = write
        return f.close

    def _open_mraw(self):
        W, H = self.size
        first = int(round(self.times[0] * self.fps))
        info = {"Record Rate(fps)": f"{int(round(self.fps))}", "Shutter Speed(s)": f"{0.5 / self.fps:.6f}",
                "Total Frame": f"{len(self.order)}", "Original Total Frame": f"{len(self.order)}",
                "Start Frame": f"{first}", "Image Width": f"{W}", "Image Height": f"{H}", "Color Type": "Mono",
                "Color Bit": "8", "File Format": "MRaw", "EffectiveBit Depth": "8",
                "Comment Text": "pipeline render", "EffectiveBit Side": "Lower"}
        self.out.write_text("#Camera Information Header\n" + "".join(f"{k} : {v}\n" for k, v in info.items()))
        f = open(self.out.with_suffix(".mraw"), "wb")
        self._write = lambda frame: f.write(np.ascontiguousarray(frame).tobytes())
        return f.close

    # -- the thread

    def _put_file(self, frame):
        c = self.slots[self.n]
        if self.opt.writer == "png":
            import cv2

            cv2.imwrite(str(self.out / f"frame_{c:06d}.png"), frame)
        else:
            self._tifffile.imwrite(self.out / f"frame_{c:06d}.tif", frame)

    def _run(self):
        while True:
            frame = self.q.get()
            if frame is None:
                return
            try:
                if self.opt.writer in ("png", "tiff"):
                    self._put_file(frame)
                else:
                    self._write(frame)
                self.n += 1
            except BaseException as exc:  # reported by close()
                self.error = exc

    def put(self, frame: np.ndarray) -> None:
        self.q.put(frame)

    def close(self) -> None:
        self.q.put(None)
        self.thread.join()
        try:
            self._close()
        except Exception as exc:
            self.error = self.error or exc
        if self.error is not None:
            raise PipelineError(f"{self.out}: writing frames failed ({self.error})")


def _zero(fmt: str):
    n = struct.calcsize("<" + fmt)
    if fmt.endswith("s") and fmt[:-1].isdigit():
        return b""
    count = len(struct.unpack("<" + fmt, bytes(n)))
    return (0,) * count if count > 1 else 0


def _pack(fields, values: dict) -> bytes:
    out = []
    for name, fmt in fields:
        v = values.get(name, _zero(fmt))
        out.append(struct.pack("<" + fmt, *(v if isinstance(v, tuple) else (v,))))
    return b"".join(out)
