"""``pipeline track`` on the sample: the record, the overlay footage and the contact sheet."""

from __future__ import annotations

from pathlib import Path

import cv2
import pytest

from pipeline.errors import InputError
from pipeline.workflow import document
from pipeline.workflow import run as rn

SAMPLE = Path(__file__).resolve().parents[2] / "videos" / "attitude1.mp4"


@pytest.mark.slow
def test_overlay_and_contact_sheet_of_the_sample(tmp_path):
    overlay = tmp_path / "overlay.mp4"
    folder, result = rn.track_record(SAMPLE, out=tmp_path / "record", overlay=overlay, progress=False)
    assert (folder / "measured.json").is_file() and overlay.is_file()
    cap = cv2.VideoCapture(str(overlay))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == result.n_frames  # every decoded frame, annotated
    sheet, caption = document.contact_sheet(result)
    assert sheet.shape[1] == 1280 and sheet.ndim == 3 and "separation" in caption
    with pytest.raises(InputError, match="overlay.mp4: --overlay: exists; pass --force"):
        rn.track_record(SAMPLE, out=tmp_path / "record2", overlay=overlay, progress=False)
    assert not (tmp_path / "record2").exists()


def test_overlay_must_be_an_mp4(tmp_path):
    with pytest.raises(InputError, match="--overlay: expected an .mp4 file name"):
        rn.track_record(SAMPLE, out=tmp_path / "r", overlay=tmp_path / "x.avi", progress=False)
