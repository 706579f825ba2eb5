"""Frame sources: a video file (decoded through OpenCV, or PyAV), a folder of image frames (a
numbered sequence: gaps in the numbering are lost captures), a Phantom .cine (through pims) or
a Photron .cih/.mraw record (through pyMRAW), behind one small interface.

High-speed footage is saved at a playback rate, so neither the container's frame rate nor its
frame count is trusted: frames are counted by decoding, and the capture rate comes from the
sidecar or ``--fps``. What the container claims is kept only to be reported. A source that
knows when each frame was captured says so (:meth:`FrameSource.timestamps`): the capture index
of each decoded frame and/or its time; a plain video knows neither.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Protocol

import numpy as np

from pipeline.errors import InputError

__all__ = ["IMAGE_SUFFIXES", "FrameSource", "SourceTimes", "VideoFrames", "AVFrames", "FolderFrames", "CineFrames",
           "MrawFrames", "open_frames", "decode_only"]

IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".bmp", ".jpg", ".jpeg", ".pgm")
_NUMBERED = re.compile(r"^(.*?)(\d+)$")


@dataclass(frozen=True)
class SourceTimes:
    """What a source records of its frames' capture (per decoded frame, (F,)): ``capture``
    integer capture index (the camera's image number; None if unknown), ``time`` (s, on the
    camera's clock, e.g. from its trigger; None if unknown), ``rate`` the capture rate the
    file states (1/s) or None, ``what``: where they come from (for the record)."""

    capture: np.ndarray | None
    time: np.ndarray | None
    rate: float | None
    what: str


class FrameSource(Protocol):
    """Anything that yields grey frames (H, W) uint8 in order, and says what it claims."""

    path: Path

    def claimed(self) -> tuple[float | None, int | None]:
        """(frame rate Hz, frame count) as the container claims them; None if it does not."""

    def timestamps(self) -> SourceTimes | None:
        """The capture index / time of every frame if the file records them, else None."""

    def __iter__(self) -> Iterator[np.ndarray]:
        """Grey frames (H, W) uint8, in order."""


def _to_grey8(frame: np.ndarray, bits: int = 8) -> np.ndarray:
    """A frame as grey uint8: colour averaged by OpenCV's rule, more than 8 bits shifted down."""
    if frame.ndim == 3:
        import cv2

        frame = cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY)
    if frame.dtype != np.uint8:
        frame = (np.asarray(frame, np.uint32) >> max(bits - 8, 0)).clip(0, 255).astype(np.uint8)
    return np.ascontiguousarray(frame)


@dataclass
class VideoFrames:
    """A video file decoded with OpenCV (``cv2.VideoCapture``); ``threads``: the decoder's
    threads when iterating (None: the backend's default, one per core)."""

    path: Path
    threads: int | None = None
    # what the container claims and whether its raw luma plane is the grey picture, once found
    # out (each costs opening the file; the luma check decodes the first frame twice): kept by
    # dataclasses.replace, so the copy the track stage iterates does not find out again
    _claimed: tuple | None = field(default=None, repr=False, compare=False)
    _luma: bool | None = field(default=None, repr=False, compare=False)
    _first_ok: bool = field(default=True, repr=False, compare=False)

    def _open(self, threads: int | None = None):
        import cv2

        cap = None
        if threads is not None:
            cap = cv2.VideoCapture(str(self.path), cv2.CAP_ANY, [cv2.CAP_PROP_N_THREADS, int(threads)])
            if not cap.isOpened():
                cap = None
        if cap is None:
            cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise InputError(self.path, "", "cannot open as a video (unreadable or not a video file)")
        return cap

    def claimed(self) -> tuple[float | None, int | None]:
        if self._claimed is None:
            cap = self._open()
            self._claim(cap)
            cap.release()
        return self._claimed

    def _claim(self, cap) -> None:
        import cv2

        fps, n = cap.get(cv2.CAP_PROP_FPS), cap.get(cv2.CAP_PROP_FRAME_COUNT)
        self._claimed = (float(fps) if fps > 0 else None), (int(n) if n > 0 else None)

    def first_decodes(self) -> bool:
        """Whether the first frame decodes (a truncated container often fails there); finds
        out what the container claims and whether its luma plane is the grey picture on the
        way (two opens in all, not four)."""
        if self._luma is None:
            self._luma = self._luma_ok()
        return self._first_ok

    def timestamps(self) -> SourceTimes | None:
        """None: a video's time stamps are its playback rate's, not the capture's."""
        return None

    def __iter__(self) -> Iterator[np.ndarray]:
        import cv2

        if self._luma is None:
            self._luma = self._luma_ok()
        raw = self._luma
        cap = self._open(self.threads)
        level = cv2.utils.logging.getLogLevel()
        if raw:
            cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
            cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)  # "treated as 8UC1"
        try:
            while True:
                ok, frame = cap.read()
                if not ok:
                    return
                yield frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        finally:
            cv2.utils.logging.setLogLevel(level)
            cap.release()

    def _luma_ok(self) -> bool:
        """True if the decoder hands out its luma plane unconverted (CAP_PROP_CONVERT_RGB off):
        it saves two whole-frame colour conversions per frame. Known where the codec's pixel
        format is an 8-bit planar YUV or grey one (:data:`LUMA_FORMATS`); otherwise the raw
        first frame must match the grey of the converted one (up to gain and offset, which the
        tracker ignores)."""
        import cv2

        level = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
        try:
            cap = self._open()
            if self._claimed is None:
                self._claim(cap)
            fmt = int(cap.get(cv2.CAP_PROP_CODEC_PIXEL_FORMAT)) if hasattr(cv2, "CAP_PROP_CODEC_PIXEL_FORMAT") else 0
            cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
            ok, raw = cap.read()
            cap.release()
            self._first_ok = bool(ok)
            if not ok or raw.ndim != 2:
                return False
            if fmt.to_bytes(4, "little") in LUMA_FORMATS:
                return True
            cap = self._open()
            ok2, bgr = cap.read()
            cap.release()
        finally:
            cv2.utils.logging.setLogLevel(level)
        if not ok2 or raw.shape != bgr.shape[:2]:
            return False
        grey = bgr if bgr.ndim == 2 else cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
        # every other pixel of every other row: a quarter of the work, the same verdict
        a, b = grey[::2, ::2].astype(float).ravel(), raw[::2, ::2].astype(float).ravel()
        if a.std() == 0 or b.std() == 0:
            return False
        return float(np.corrcoef(a, b)[0, 1]) > 0.999


#: Codec pixel formats (OpenCV's CAP_PROP_CODEC_PIXEL_FORMAT FourCCs) whose first plane, as the
#: FFmpeg back-end hands it out with CAP_PROP_CONVERT_RGB off, is the 8-bit grey picture:
#: planar YUV 4:2:0, 4:2:2, 4:4:4, and grey.
LUMA_FORMATS = frozenset({b"I420", b"IYUV", b"YV12", b"NV12", b"NV21", b"Y42B", b"422P", b"444P", b"Y800",
                          b"GREY"})


@dataclass(frozen=True)
class AVFrames:
    """A video file decoded with PyAV (FFmpeg): for containers or codecs the installed OpenCV
    does not read. Its time stamps are the playback rate's, so it knows no capture times."""

    path: Path

    def _open(self):
        import av

        try:
            return av.open(str(self.path))
        except Exception as exc:  # PyAV raises its own error classes per FFmpeg error
            raise InputError(self.path, "", f"cannot open as a video ({exc})") from None

    def claimed(self) -> tuple[float | None, int | None]:
        with self._open() as box:
            st = box.streams.video[0]
            rate = float(st.average_rate) if st.average_rate else None
            return rate, (int(st.frames) if st.frames else None)

    def timestamps(self) -> SourceTimes | None:
        return None

    def __iter__(self) -> Iterator[np.ndarray]:
        with self._open() as box:
            for frame in box.decode(video=0):
                yield frame.to_ndarray(format="gray")


@dataclass(frozen=True)
class FolderFrames:
    """A folder of image files, one frame each. A numbered sequence (one common name with a
    frame number, e.g. ``frame_000123.tif``) is read in number order and its numbers are the
    capture indices (a gap is a lost capture); other names are read in name order."""

    path: Path

    def files(self) -> list[Path]:
        found = sorted(p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        numbers = self._numbers(found)
        if numbers is None:
            return found
        return [f for _, f in sorted(zip(numbers, found))]

    @staticmethod
    def _numbers(files: list[Path]) -> list[int] | None:
        """The frame numbers of a numbered sequence (one stem prefix, one suffix), else None."""
        stems = [_NUMBERED.match(f.stem) for f in files]
        if not files or any(m is None for m in stems):
            return None
        if len({m.group(1) for m in stems}) != 1 or len({f.suffix.lower() for f in files}) != 1:
            return None
        return [int(m.group(2)) for m in stems]

    def claimed(self) -> tuple[float | None, int | None]:
        return None, len(self.files())

    def missing(self) -> list[str]:
        """The file names a numbered sequence lacks between its first and last number (each a
        lost capture), in the sequence's own naming; [] for other folders."""
        files = self.files()
        numbers = self._numbers(files)
        if numbers is None:
            return []
        m = _NUMBERED.match(files[0].stem)
        width = len(m.group(2))
        have = set(numbers)
        return [f"{m.group(1)}{k:0{width}d}{files[0].suffix}" for k in range(min(have), max(have) + 1)
                if k not in have]

    def timestamps(self) -> SourceTimes | None:
        files = self.files()
        numbers = self._numbers(files)
        if numbers is None:
            return None
        n = np.array(numbers)
        if len(np.unique(n)) != len(n):
            raise InputError(self.path, "", "two frame files carry the same number; keep one file per capture")
        return SourceTimes(n - n[0], None, None, f"file numbers {files[0].name}..{files[-1].name}")

    def __iter__(self) -> Iterator[np.ndarray]:
        import cv2

        for f in self.files():
            img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise InputError(f, "", "cannot read as an image frame")
            bits = 16 if img.dtype == np.uint16 else 8
            yield _to_grey8(img if img.ndim == 2 else img[..., ::-1][..., :3], bits)


@dataclass(frozen=True)
class CineFrames:
    """A Phantom .cine file (uncompressed grey, 8 to 16 bits), read with pims. Its per-image
    time stamps (relative to the trigger) give the capture times; the image numbers
    (``first_image_no`` on) the capture indices."""

    path: Path

    def _open(self):
        import pims

        try:
            cine = pims.Cine(str(self.path))
        except Exception as exc:  # a struct or key error on a damaged header
            raise InputError(self.path, "", f"cannot read as a Phantom cine ({type(exc).__name__}: {exc}); "
                             "re-export it from Phantom PCC") from None
        self._check(cine)
        return cine

    def _check(self, cine) -> None:
        """InputError if the header promises images the file does not hold."""
        n = int(cine.image_count)
        size = self.path.stat().st_size
        offsets = getattr(cine, "image_locations", None)
        if offsets is None or len(offsets) < n:
            have = 0 if offsets is None else len(offsets)
            raise InputError(self.path, "", f"the header lists {n} images but the file holds offsets for {have} "
                             "(truncated); re-export the full cine, or its frame range, from Phantom PCC")
        frame_bytes = int(cine.bitmapinfo_dict["bi_image_size"]) or cine._pixel_count
        bad = [k for k, off in enumerate(offsets[:n]) if off + 8 + frame_bytes > size]
        if bad:
            first = int(cine.header_dict["first_image_no"])
            raise InputError(self.path, "", f"images {first + bad[0]}..{first + bad[-1]} of {first}.."
                             f"{first + n - 1} are missing (file ends at {size} bytes); re-export the full range "
                             "from Phantom PCC or save the range that was recorded")
        stamps = cine.frame_time_stamps
        if stamps is None or len(stamps) < n:
            raise InputError(self.path, "image time stamps", f"{0 if stamps is None else len(stamps)} stamps for {n} "
                             "images; re-export the cine with its time stamps (tagged block 1002)")

    def claimed(self) -> tuple[float | None, int | None]:
        cine = self._open()
        try:
            return float(cine.frame_rate), int(cine.image_count)
        finally:
            cine.close()

    def timestamps(self) -> SourceTimes | None:
        cine = self._open()
        try:
            n = int(cine.image_count)
            t = np.array([s[0].timestamp() + s[1] for s in cine.frame_time_stamps[:n]]) - float(
                cine.trigger_time["datetime"].timestamp() + cine.trigger_time["second_fraction"])
            rate = float(cine.frame_rate) or None
            return SourceTimes(None, t, rate, "cine image time stamps (tagged block 1002), s from the trigger")
        finally:
            cine.close()

    def __iter__(self) -> Iterator[np.ndarray]:
        cine = self._open()
        try:
            bits = int(cine.setup_fields_dict.get("real_bpp") or 8)
            for k in range(int(cine.image_count)):
                yield _to_grey8(np.asarray(cine.get_frame(k)), bits)
        finally:
            cine.close()


@dataclass(frozen=True)
class MrawFrames:
    """A Photron record: ``NAME.cih`` (header, read with pyMRAW) and ``NAME.mraw`` (8 or 16
    bit grey frames). The frames are consecutive captures from ``Start Frame`` (counted from
    the trigger) at ``Record Rate(fps)``."""

    path: Path

    def _cih(self) -> dict:
        import pyMRAW

        try:
            cih = pyMRAW.get_cih(str(self.path))
            n, h, w, bits = (int(cih[k]) for k in ("Total Frame", "Image Height", "Image Width", "Color Bit"))
        except (KeyError, ValueError, TypeError, OSError) as exc:
            raise InputError(self.path, "", f"cannot read as a Photron .cih header ({exc})") from None
        if bits not in (8, 16):
            raise InputError(self.path, "Color Bit", f"{bits}-bit records are not read; save it as 8 or 16 bit in PFV")
        raw = self.path.with_suffix(".mraw")
        if not raw.exists():
            raise InputError(raw, "", "not found: the .mraw frames must sit beside the .cih header")
        need = n * h * w * bits // 8
        if raw.stat().st_size < need:
            have = raw.stat().st_size // (h * w * bits // 8)
            raise InputError(raw, "", f"holds {have} of the {n} frames the .cih declares (truncated); save the "
                             "record again from PFV")
        return {"n": n, "h": h, "w": w, "bits": bits, "rate": float(cih.get("Record Rate(fps)", 0)) or None,
                "start": int(cih.get("Start Frame", 0)), "raw": raw}

    def claimed(self) -> tuple[float | None, int | None]:
        c = self._cih()
        return c["rate"], c["n"]

    def timestamps(self) -> SourceTimes | None:
        c = self._cih()
        idx = c["start"] + np.arange(c["n"])
        t = idx / c["rate"] if c["rate"] else None
        return SourceTimes(idx - idx[0], t, c["rate"], "cih Start Frame and Record Rate (consecutive captures)")

    def __iter__(self) -> Iterator[np.ndarray]:
        c = self._cih()
        data = np.memmap(c["raw"], dtype=np.uint8 if c["bits"] == 8 else np.uint16, mode="r",
                         shape=(c["n"], c["h"], c["w"]))
        for k in range(c["n"]):
            yield _to_grey8(np.array(data[k]), 12 if c["bits"] == 16 else 8)


def open_frames(path: str | Path, decoder: str = "opencv") -> FrameSource:
    """The frame source for ``path``: a folder of images, a .cine, a .cih (+ .mraw), or a video
    file (``decoder`` "opencv" or "pyav")."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "", "file not found")
    if path.is_dir():
        src = FolderFrames(path)
        if not src.files():
            raise InputError(path, "", f"folder holds no image frames ({', '.join(IMAGE_SUFFIXES)})")
        return src
    suffix = path.suffix.lower()
    if suffix == ".cine":
        return CineFrames(path)
    if suffix in (".cih", ".mraw"):
        return MrawFrames(path.with_suffix(".cih"))
    return AVFrames(path) if decoder == "pyav" else VideoFrames(path)


def decode_only(path: str | Path) -> int:
    """Decode every frame of ``path`` the ordinary way (``cv2.VideoCapture.read``, or
    ``cv2.imread`` for a folder) and throw it away; the frame count. The baseline the
    tracker's speed is measured against."""
    import cv2

    source = open_frames(path)
    n = 0
    if isinstance(source, FolderFrames):
        for f in source.files():
            cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
            n += 1
        return n
    if not isinstance(source, VideoFrames):
        return sum(1 for _ in source)
    cap = source._open()
    while cap.read()[0]:
        n += 1
    cap.release()
    return n
