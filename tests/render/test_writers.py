"""The render stage's recorder (pipeline.render.writer): fault schedules, the frame-times CSV
and every writer, read back through the track stage's frame sources (the file formats are
all the two stages share)."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.render import writer as wr
from pipeline.track import timing as tm
from pipeline.track.frames import open_frames

SIZE = (64, 48)  # W, H
FPS = 1000.0


def frames(n: int, seed: int = 0) -> list[np.ndarray]:
    """Distinct grey frames: a bright square moving one pixel per frame on a noisy floor."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        f = (60 + 8 * rng.standard_normal((SIZE[1], SIZE[0]))).clip(0, 255).astype(np.uint8)
        f[10:30, 5 + k % 30:25 + k % 30] = 200
        out.append(f)
    return out


def write(tmp_path, name: str, writer: str, order: list[int], slots: list[int] | None = None, **opts):
    out = wr.output_path(tmp_path / f"{name}.mp4", writer)
    times = (np.arange(max(order) + 1) - 5) / FPS
    pics = frames(max(order) + 1)
    w = wr.Writer(out, wr.WriterOptions(writer, **opts), FPS, SIZE, 12, order, slots or order, times)
    for c in order:
        w.put(pics[c])
    w.close()
    return out, pics, times


def test_schedule_places_each_fault_kind():
    rng = np.random.default_rng(1)
    shown, slots = wr.schedule(100, 10, wr.Faults(lost=2, replaced=3, inserted=4), rng)
    assert len(shown) == 100 - 2 - 3 + 3 + 4 - 3 + 3  # lost and replaced cost a capture, inserted adds a frame
    repeats = np.flatnonzero(np.diff(shown) == 0) + 1
    assert len(repeats) == 3 + 4
    assert sum(slots[r] == slots[r - 1] for r in repeats) == 4  # inserted: same slot
    assert len(set(range(100)) - set(slots)) == 2  # lost captures leave no slot
    assert all(c >= 10 for c in set(range(100)) - set(shown))


def test_drop_frames_keeps_its_old_schedule():
    """The original mix of lost and replaced frames, for the same seed (old clips stay valid)."""
    def old(n, first, k, rng):
        cand = np.arange(max(first, 1), n - 1)
        chosen = set(int(c) for c in rng.choice(cand, k, replace=False))
        kinds = {c: ("drop" if rng.random() < 0.5 else "dup") for c in sorted(chosen)}
        out = []
        for i in range(n):
            if kinds.get(i) == "drop":
                continue
            out.append(out[-1] if kinds.get(i) == "dup" and out else i)
        return out

    shown, _ = wr.schedule(300, 30, wr.Faults(drop_frames=6), np.random.default_rng(21))
    assert shown == old(300, 30, 6, np.random.default_rng(21))


def test_frame_times_csv_round_trip(tmp_path):
    order = [0, 1, 2, 4, 4, 5]
    times = (np.arange(6) - 30) / FPS
    wr.write_frame_times(tmp_path / "c.frame_times.csv", order, times)
    ci, t = tm.read_frame_times(tmp_path / "c.frame_times.csv")
    assert ci.tolist() == order and np.allclose(t, times[order])
    timing = tm.from_records(ci, t, FPS, 6, "c", "frame_times", "")
    assert timing.repeated.tolist() == [False] * 4 + [True, False] and timing.lost == 1


@pytest.mark.parametrize("opts, match", [
    (dict(writer="divx"), "expected one of"),
    (dict(writer="h264", keyframe_interval=0), "whole number of frames"),
    (dict(writer="h264", quality=99), "0..51"),
    (dict(writer="h264", bframes=-1), "B-frames 0..16"),
    (dict(writer="mp4v", bframes=2), "need the h264 or mpeg4 writer"),
])
def test_bad_writer_options(opts, match):
    with pytest.raises(InputError, match=match):
        wr.WriterOptions(**opts).check()


def test_formats_that_name_each_capture_refuse_what_they_cannot_hold(tmp_path):
    with pytest.raises(InputError, match="inserted repeats"):
        write(tmp_path, "p", "png", [0, 1, 1, 2], [0, 1, 1, 2])
    with pytest.raises(InputError, match="lost captures"):
        write(tmp_path, "m", "mraw", [0, 1, 3])


SLOW = pytest.mark.slow  # pims / pyMRAW (numba) imports take 1-3 s


@pytest.mark.parametrize("writer", ["png", "tiff", "ffv1", pytest.param("cine", marks=SLOW),
                                    pytest.param("mraw", marks=SLOW)])
def test_lossless_writers_read_back_exactly(tmp_path, writer):
    order = list(range(8))
    out, pics, _ = write(tmp_path, writer, writer, order)
    got = list(open_frames(out))
    assert len(got) == len(order)
    for g, c in zip(got, order):
        assert np.array_equal(g, pics[c])


@pytest.mark.parametrize("writer, k", [("mp4v", 12), ("h264", 12), ("h264", 250), ("mpeg4", 12)])
def test_lossy_writers_decode_every_frame(tmp_path, writer, k):
    order = list(range(30))
    out, pics, _ = write(tmp_path, f"{writer}{k}", writer, order, keyframe_interval=k, quality=18 if writer == "h264" else None)
    got = list(open_frames(out))
    assert len(got) == 30
    assert max(float(np.abs(g.astype(float) - pics[c]).mean()) for g, c in zip(got, order)) < 12.0  # noise 8 grey
    assert open_frames(out).timestamps() is None  # a plain video knows no capture times


@pytest.mark.parametrize("writer", ["h264", "mpeg4"])
def test_b_frames_are_written_and_decode_in_capture_order(tmp_path, writer):
    import av

    order = list(range(30))
    out, pics, _ = write(tmp_path, f"{writer}-b", writer, order, keyframe_interval=12, bframes=3)
    got = list(open_frames(out))
    assert len(got) == 30
    # each decoded frame is nearest its own capture's picture (B-frames put back in order)
    for i, g in enumerate(got):
        d = [float(np.abs(g.astype(float) - pics[c]).mean()) for c in order]
        assert int(np.argmin(d)) == i
    with av.open(str(out)) as box:
        kinds = {str(f.pict_type).split(".")[-1] for f in box.decode(box.streams.video[0])}
    assert kinds & {"B", "3"}, kinds


def test_numbered_sequence_records_lost_captures_and_replaced_repeats(tmp_path):
    out, _, _ = write(tmp_path, "s", "png", [0, 1, 1, 4, 5], [0, 1, 2, 4, 5])  # 2 replaced by 1's picture, 3 lost
    st = open_frames(out).timestamps()
    assert st.capture.tolist() == [0, 1, 2, 4, 5] and st.time is None


@SLOW
def test_cine_records_lost_captures_and_inserted_repeats(tmp_path):
    order = [0, 1, 2, 4, 5, 5, 6]  # capture 3 lost, 5 inserted again
    out, _, times = write(tmp_path, "c", "cine", order)
    st = open_frames(out).timestamps()
    assert np.allclose(st.time, times[order], atol=1e-6) and st.rate == FPS
    timing = tm.from_records(st.capture, st.time, FPS, len(order), out, "source", st.what, equal_times_repeat=True)
    assert timing.capture.tolist() == [0, 1, 2, 4, 5, 5, 6] and timing.repeated[5]
