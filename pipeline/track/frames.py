"""Frame sources: a video file (decoded through OpenCV) or a folder of image frames, behind
one small interface.

High-speed footage is saved at a playback rate, so neither the container's frame rate nor its
frame count is trusted: frames are counted by decoding, and the capture rate comes from the
sidecar or ``--fps``. What the container claims is kept only to be reported.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Protocol

import numpy as np

from pipeline.errors import InputError

IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".bmp", ".jpg", ".jpeg", ".pgm")


class FrameSource(Protocol):
    """Anything that yields grey frames (H, W) uint8 in order, and says what it claims."""

    path: Path

    def claimed(self) -> tuple[float | None, int | None]:
        """(frame rate Hz, frame count) as the container claims them; None if it does not."""

    def __iter__(self) -> Iterator[np.ndarray]:
        """Grey frames (H, W) uint8, in order."""


@dataclass
class VideoFrames:
    """A video file decoded with OpenCV (``cv2.VideoCapture``); ``threads``: the decoder's
    threads when iterating (None: the backend's default, one per core)."""

    path: Path
    threads: int | None = None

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
        import cv2

        cap = self._open()
        fps, n = cap.get(cv2.CAP_PROP_FPS), cap.get(cv2.CAP_PROP_FRAME_COUNT)
        cap.release()
        return (float(fps) if fps > 0 else None), (int(n) if n > 0 else None)

    def __iter__(self) -> Iterator[np.ndarray]:
        import cv2

        raw = self._luma_ok()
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
        """True if the decoder hands out its luma plane unconverted (CAP_PROP_CONVERT_RGB off)
        and it matches the grey of the converted first frame (up to gain and offset, which
        the tracker ignores): it saves two whole-frame colour conversions per frame."""
        import cv2

        level = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
        try:
            cap = self._open()
            ok, bgr = cap.read()
            cap.release()
            cap = self._open()
            cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
            ok2, raw = cap.read()
            cap.release()
        finally:
            cv2.utils.logging.setLogLevel(level)
        if not (ok and ok2) or raw.ndim != 2 or raw.shape != bgr.shape[:2]:
            return False
        grey = bgr if bgr.ndim == 2 else cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
        # every other pixel of every other row: a quarter of the work, the same verdict
        a, b = grey[::2, ::2].astype(float).ravel(), raw[::2, ::2].astype(float).ravel()
        if a.std() == 0 or b.std() == 0:
            return False
        return float(np.corrcoef(a, b)[0, 1]) > 0.999


@dataclass
class FolderFrames:
    """A folder of image files, one frame each, in file-name order."""

    path: Path

    def files(self) -> list[Path]:
        return sorted(p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)

    def claimed(self) -> tuple[float | None, int | None]:
        return None, len(self.files())

    def __iter__(self) -> Iterator[np.ndarray]:
        import cv2

        for f in self.files():
            img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise InputError(f, "", "cannot read as an image frame")
            yield img


def open_frames(path: str | Path) -> FrameSource:
    """The frame source for ``path``: a folder of images or a video file."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "", "file not found")
    if path.is_dir():
        src = FolderFrames(path)
        if not src.files():
            raise InputError(path, "", f"folder holds no image frames ({', '.join(IMAGE_SUFFIXES)})")
        return src
    return VideoFrames(path)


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
    cap = source._open()
    while cap.read()[0]:
        n += 1
    cap.release()
    return n
