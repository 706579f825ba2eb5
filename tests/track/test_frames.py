"""Frame sources (pipeline.track.frames): numbered sequences, cine and mraw records, PyAV, and
one-line errors for damaged records."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.render import writer as wr
from pipeline.track import frames as fr

SIZE = (32, 24)


def picture(k: int) -> np.ndarray:
    f = np.full((SIZE[1], SIZE[0]), 40, np.uint8)
    f[4:12, k % 20:k % 20 + 8] = 220
    return f


def record(tmp_path: Path, writer: str, n: int = 6) -> Path:
    out = wr.output_path(tmp_path / f"clip-{writer}.mp4", writer)
    w = wr.Writer(out, wr.WriterOptions(writer), 500.0, SIZE, 12, list(range(n)), list(range(n)),
                  (np.arange(n) - 2) / 500.0)
    for k in range(n):
        w.put(picture(k))
    w.close()
    return out


def test_numbered_sequence_reads_in_number_order_with_gaps(tmp_path):
    for k in (7, 8, 10, 9, 12):  # 11 lost
        cv2.imwrite(str(tmp_path / f"img{k}.png"), picture(k))
    src = fr.open_frames(tmp_path)
    assert isinstance(src, fr.FolderFrames)
    st = src.timestamps()
    assert st.capture.tolist() == [0, 1, 2, 3, 5] and st.time is None
    assert np.array_equal(list(src)[2], picture(9))


def test_unnumbered_folder_knows_no_capture_times(tmp_path):
    for name in ("a.png", "b.png", "c.png"):
        cv2.imwrite(str(tmp_path / name), picture(0))
    assert fr.open_frames(tmp_path).timestamps() is None


def test_16_bit_tiff_frames_come_out_as_8_bit(tmp_path):
    import tifffile

    tifffile.imwrite(tmp_path / "f_0001.tif", (picture(0).astype(np.uint16) << 8))
    (frame,) = list(fr.open_frames(tmp_path))
    assert frame.dtype == np.uint8 and np.array_equal(frame, picture(0))


@pytest.mark.slow  # pims / pyMRAW imports
def test_cine_source_gives_times_from_the_trigger(tmp_path):
    src = fr.open_frames(record(tmp_path, "cine"))
    assert isinstance(src, fr.CineFrames)
    assert src.claimed() == (500.0, 6)
    st = src.timestamps()
    assert np.allclose(st.time, (np.arange(6) - 2) / 500.0, atol=1e-6) and st.capture is None


@pytest.mark.slow  # pims / pyMRAW imports
def test_truncated_cine_names_the_missing_images_and_the_fix(tmp_path):
    path = record(tmp_path, "cine")
    data = path.read_bytes()
    path.write_bytes(data[:len(data) - 2 * (8 + SIZE[0] * SIZE[1])])
    with pytest.raises(InputError, match=r"images 2\.\.3 of -2\.\.3 are missing.*re-export") as err:
        list(fr.open_frames(path))
    assert str(path) in str(err.value) and "\n" not in str(err.value)


@pytest.mark.slow  # pims / pyMRAW imports
def test_mraw_source_and_its_truncation(tmp_path):
    path = record(tmp_path, "mraw")
    src = fr.open_frames(path.with_suffix(".mraw"))
    assert isinstance(src, fr.MrawFrames) and src.claimed() == (500.0, 6)
    assert src.timestamps().capture.tolist() == list(range(6))
    assert np.array_equal(list(src)[3], picture(3))
    raw = path.with_suffix(".mraw")
    raw.write_bytes(raw.read_bytes()[:-SIZE[0] * SIZE[1]])
    with pytest.raises(InputError, match="holds 5 of the 6 frames"):
        list(fr.open_frames(path))


def test_pyav_decoder_and_decode_only(tmp_path):
    path = record(tmp_path, "ffv1")
    av_frames = list(fr.open_frames(path, decoder="pyav"))
    assert len(av_frames) == 6 and np.array_equal(av_frames[4], picture(4))
    assert fr.decode_only(path) == 6
    assert fr.decode_only(record(tmp_path, "png")) == 6


def test_decoding_alone_imports_no_table_library():
    """The speed target's baseline (frames.decode_only in a fresh process) must not carry the
    track stage's own imports: importing the frame sources leaves pandas and pinocchio out."""
    import subprocess
    import sys

    code = ("import sys; from pipeline.track.frames import decode_only; "
            "print(sorted(m for m in ('pandas', 'pinocchio', 'av') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "pandas" not in out and "pinocchio" not in out


@pytest.mark.parametrize("known", [True, False])
def test_a_video_is_read_as_its_luma_plane_where_that_is_the_grey_picture(tmp_path, monkeypatch, known):
    """A tinted grey MPEG-4 video written here by OpenCV (yuv420p; markers on a table are
    grey): its frames come out as the raw luma plane, the grey of the colour frames up to gain
    and offset, whether the pixel format vouches for it (I420) or the first frame is compared
    (the format not known)."""
    if not known:
        monkeypatch.setattr(fr, "LUMA_FORMATS", frozenset())
    path = tmp_path / "colour.mp4"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 100.0, (64, 48))
    rng = np.random.default_rng(1)
    for _ in range(3):
        g = cv2.GaussianBlur(rng.integers(0, 255, (48, 64)).astype(np.float32), (0, 0), 2.0)
        w.write(np.clip(g[..., None] * np.array([0.9, 1.0, 1.05]), 0, 255).astype(np.uint8))
    w.release()
    src = fr.open_frames(path)
    assert src.first_decodes()
    grey = list(src)
    cap = cv2.VideoCapture(str(path))
    for g in grey:
        _, bgr = cap.read()
        ref = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
        assert g.shape == ref.shape and np.corrcoef(g.ravel().astype(float), ref.ravel().astype(float))[0, 1] > 0.999
    assert src._luma
