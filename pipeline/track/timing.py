"""The frame-time decision: which capture each decoded frame holds, and how sure that is.

Three ways, in this order of trust:

1. ``frame_times`` CSV named by the sidecar (:func:`read_frame_times`), one row per decoded
   frame (schema below);
2. the source's own record (:class:`pipeline.track.frames.SourceTimes`): cine time stamps,
   a Photron record's start frame, the numbers of a numbered image sequence;
3. inference from the tracked base travel of a plain video (:func:`infer`), which never
   invents: a lost capture is a step in the time base *that the motion after it confirms*
   (the frames after it sit one frame of motion further on); a one-frame position spike (a
   keyframe artefact) is a position outlier, not a lost capture; a repeated frame (a still
   picture in which the base did not move) is left out, and whether it replaced a capture
   or was inserted as an extra frame is decided the same way (inserted: the frames after it
   sit one frame of motion *behind*). Each place is judged by the posterior probability of
   its step from a local fit (the frame itself left out) and a prior (a lost capture is
   rare: PRIOR_LOST per frame; inserted and replaced repeats are equally likely, but in a
   lossy video, whose codec makes still pictures of its own, one in ten is inserted:
   PRIOR_INSERTED_LOSSY, fewer where the codec makes many: :func:`prior_inserted`). Where the
   motion cannot decide (at rest, or too slow against the tracking noise), the prior wins
   (frames as they come) and the decision carries an extra timing uncertainty, the rms about
   the choice taken: |step| sqrt(p) (p: the posterior of the choice not taken; for a repeat at
   rest 0.7 frame, 0.3 in lossy video). Where the motion could not have shown a lost capture
   at all (at rest, or too slow against the tracking noise: :attr:`FrameTiming.blind`),
   :func:`unconfirmed` says so and allows for captures lost unseen there (:data:`RECORDER_LOSS`
   per frame) in the separation instant, :func:`unconfirmed_velocity` in the velocity.

Frame-times CSV schema (``# ...`` comment lines allowed, header row required):

- ``frame``: decoded frame number, 0, 1, 2, ... (one row per decoded frame, in order);
- ``capture_index``: the camera's image number of the capture the frame holds (integer,
  any origin; never decreasing; the same number twice marks a repeated frame);
- ``time_s``: that capture's time (s, any origin; strictly increasing except on a repeat
  of the same capture_index);

``capture_index`` and/or ``time_s`` must be present; with both they must agree at the
capture rate. Times are put on the capture grid of the sidecar's ``capture_fps``.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.common import Finding
from pipeline.errors import InputError

__all__ = ["TimingEvent", "FrameTiming", "decide", "infer", "from_records", "read_frame_times", "unconfirmed",
           "unconfirmed_velocity", "blind_frames", "examined", "decision_velocity", "loss_rms", "prior_inserted",
           "inserted_shown_below", "lost_shown_below", "null_scale", "FRAME_TIMES_COLUMNS"]

FRAME_TIMES_COLUMNS = ("frame", "capture_index", "time_s")
#: Half-window (frames) of the local fit that tests a step in the time base.
STEP_WINDOW = 40
#: Degree of the local polynomial of that fit.
STEP_DEGREE = 4
#: Fewest usable frames before the tested one in that fit (after it: 4). With 6, a window cut
#: short by the push's onset let the polynomial follow the frames before a step: 10-20 ms into
#: the push the step test read 4-6 of its deviations on three of four lossless clips through a
#: 6 deg tilted camera (the shake estimate's error wanders over a few frames while the base
#: moves 20-60 um per frame), and took a lost capture on one (session 19; with 12 no decision on
#: the track bench changed). A wander correlated over ~5 frames (AR(1) 0.8, 15-25 um) on a
#: synthetic push fooled the test 30 ms in on 2 of 40 clips either way: see NULL_EVERY.
STEP_MIN_BEFORE = 12
#: The step test's uncertainty is scaled by the scatter of its own statistic (step over its
#: uncertainty) at frames with nothing to examine (on noisy footage: nothing decided, see
#: :func:`null_scale`), tested every NULL_EVERY frames through the motion: on a white scatter
#: of the travel that ratio is a unit normal (std 1.04 on synthetic pushes), but a wander of the shake estimate correlated over a few frames moves a local
#: contrast like the step more than the fit's residuals say (std 1.5 at AR(1) 0.8, 1.7 at 0.9:
#: the polynomial takes up part of the wander, and the residuals' correlation with it), and a
#: false lost capture 30 ms into the push read 1.02 +- 0.19 frames. The scale is the ratio's
#: robust spread (median |ratio| / 0.674), at least 1, from NULL_MIN tests or more (else 1).
NULL_EVERY = 2
NULL_MIN = 30
#: Frames either side of an examined place left out of the null tests.
NULL_CLEAR = 3
#: Posterior odds beyond which the motion decides an event (else it is undecided).
DECISIVE_ODDS = 99.0
#: A step further than this many standard uncertainties from 0 and from the likeliest other
#: option is no evidence for either (see :func:`_judge`).
FIT_SIGMAS = 3.0
#: Prior probability that a given frame of the push follows lost captures. Recorders lose a
#: few frames in a thousand at most, but the step statistic has heavier tails than a normal
#: one (a lossy codec's artefacts are not white), so the prior is set lower: a step must be
#: well confirmed to be taken (bench: no invented lost captures on 23 clips).
PRIOR_LOST = 1e-4
#: Prior probability that a repeat was inserted rather than put in place of a capture, and
#: the posterior odds it takes to move the later frames back for one (a fit that fits
#: neither model well must not).
PRIOR_INSERTED = 0.5
REPEAT_ODDS = 9.0
#: ... in a lossy inter-frame video, whose codec makes still pictures of its own (a frame coded
#: as a copy of the last where little changed: at rest, in slow motion, at a light's flicker
#: extremum) that hold their capture's slot like a replacing repeat: the plain bench clips show
#: 1-8 per clip; over 18 lossy bench clips 51 repeats were examined, about 11 of them the
#: recorder faults the bench puts in at a rate far above a real recorder's, half of those
#: inserted. So a still picture in lossy video is an inserted repeat at most one time in ten.
PRIOR_INSERTED_LOSSY = 0.1
#: Keyframe intervals it takes for the rate of a codec's still pictures at each place in the
#: interval to stand for that place (fewer: the rate over the clip, :func:`prior_inserted`).
PHASE_INTERVALS = 10
#: A place this close to the clip's last used frame that the motion cannot examine moves only
#: the times of these few frames (see :func:`_events`).
END_FRAMES = 5
#: Fewest other frames a rate of still pictures is taken over.
STILL_RATE_FRAMES = 8
#: How far (frames) a confirmed lost capture may be moved to where the frames fit it best.
LOCATE_FRAMES = 4
#: Largest number of captures one gap may lose.
MAX_GAP = 3
#: A time off the capture grid by more than this (frames) is an error in the file.
GRID_TOLERANCE = 0.25
#: Lost captures per frame allowed for where the motion could not have shown one: recorders
#: that lose frames lose a few in a thousand at most, most lose none (the timing decision takes
#: one only where the motion shows it clearly, at a prior ten times lower: PRIOR_LOST).
RECORDER_LOSS = 1e-3
#: Frames between the step tests that map where the motion could show a lost capture.
BLIND_EVERY = 4
#: Consecutive tests able to show a lost capture after which the map stops (the base only
#: speeds up in the push and keeps its speed in flight).
BLIND_SEEN = 5


def lost_shown_below() -> float:
    """The step uncertainty (frames) under which a lost capture is taken: a step of one frame
    measured exactly then has posterior odds above one against the prior PRIOR_LOST."""
    return 1.0 / math.sqrt(2.0 * math.log((1.0 - PRIOR_LOST) / PRIOR_LOST))


def prior_inserted(lossy: bool, still_rate: float = 0.0) -> float:
    """Prior probability that a repeated frame was inserted (else it replaced a capture). In a
    lossy video whose codec makes many still pictures of its own (``still_rate``: repeated
    frames per frame where this one is, :func:`_still_rates`; an encoder with B-frames copies
    the picture in the last frames before each keyframe where little changes), a given one is
    a recorder's inserted repeat at most as often as a recorder inserts one (RECORDER_LOSS x
    PRIOR_INSERTED per frame) against that rate."""
    if not lossy:
        return PRIOR_INSERTED
    if still_rate > 0:
        return min(PRIOR_INSERTED_LOSSY, RECORDER_LOSS * PRIOR_INSERTED / still_rate)
    return PRIOR_INSERTED_LOSSY


def inserted_shown_below(lossy: bool = False) -> float:
    """The step uncertainty (frames) under which an inserted repeat is taken: a step of minus
    one frame measured exactly then has posterior odds of REPEAT_ODDS against its prior
    (:func:`prior_inserted`)."""
    prior_odds = prior_inserted(lossy) / (1.0 - prior_inserted(lossy))
    return 1.0 / math.sqrt(2.0 * math.log(REPEAT_ODDS / prior_odds))


@dataclass(frozen=True)
class TimingEvent:
    """One place the time base may step: decoded ``frame``; ``kind`` "gap" (the step to it is
    too large: lost captures or a position spike) or "repeat" (a still picture);
    ``decision``: "lost" (``shift`` captures before it), "outlier" (a one-frame spike),
    "replaced" / "inserted" (a repeat), or "none"; ``step_frames`` the measured persistent
    step of the frames after it (frames of motion) with its standard uncertainty
    ``step_unc``; ``decided``: the motion was decisive (posterior odds >= DECISIVE_ODDS);
    ``u_frames``: the extra standard uncertainty (frames) it adds to every later time,
    |shift at stake| sqrt(p (1 - p)) with p the posterior probability of the other choice."""

    frame: int
    kind: str
    decision: str
    shift: int
    step_frames: float
    step_unc: float
    decided: bool
    u_frames: float

    def to_json(self) -> dict:
        return {"frame": self.frame, "kind": self.kind, "decision": self.decision, "shift": self.shift,
                "step_frames": None if not math.isfinite(self.step_frames) else round(self.step_frames, 3),
                "step_unc": None if not math.isfinite(self.step_unc) else round(self.step_unc, 3),
                "decided": self.decided, "u_frames": self.u_frames}


@dataclass(frozen=True)
class FrameTiming:
    """The decision: per decoded frame (F,) the ``capture`` index (frame 0 = 0), the ``time``
    (s, capture / fps: relative to frame 0), ``repeated`` (a picture shown before: left out)
    and ``outlier`` (a one-frame position spike); ``held`` (a codec's held picture in slow
    motion, stale; None: none); ``fps`` (1/s); ``method`` ("frame_times",
    "source" or "inferred"); ``evidence`` one line; ``events`` the places examined;
    ``u_t_extra_s``: the extra timing standard uncertainty (s) of the latest frame (all
    undecided events together; :meth:`u_between` for an interval); ``blind`` (F,) bool or
    None: frames where the motion could not have shown a lost capture (at rest, or the step
    test's uncertainty there above :func:`lost_shown_below`; inferred timing only), where
    the time base rests on the recorder losing none."""

    capture: np.ndarray
    time: np.ndarray
    repeated: np.ndarray
    outlier: np.ndarray
    fps: float
    method: str
    evidence: str
    events: tuple[TimingEvent, ...] = ()
    u_t_extra_s: float = 0.0
    held: np.ndarray | None = None
    blind: np.ndarray | None = None

    @property
    def left_out(self) -> np.ndarray:
        """Frames (F,) bool whose positions are not used: repeats, held pictures, outliers."""
        out = self.repeated | self.outlier
        return out if self.held is None else out | self.held

    @property
    def lost(self) -> int:
        """Captures missing between the first and last decoded frame."""
        return int(self.capture[-1] + 1 - len(np.unique(self.capture)))

    def frames_affected(self) -> list[int]:
        """Decoded frames where the time base steps, or a frame is left out or an outlier."""
        steps = np.flatnonzero(np.diff(self.capture) != 1) + 1
        return sorted(set(steps.tolist()) | set(np.flatnonzero(self.left_out).tolist())
                      | {e.frame for e in self.events if not e.decided})

    def u_between(self, t_a: float, t_b: float) -> float:
        """Extra standard uncertainty (s) of the interval between times ``t_a`` and ``t_b``
        (s, on this decision's clock, frame 0 at 0): the undecided events between them."""
        lo, hi = sorted((t_a, t_b))
        u2 = sum(e.u_frames**2 for e in self.events if lo < self.time[e.frame] <= hi)
        return math.sqrt(u2) / self.fps

    def to_json(self) -> dict:
        """The ``timing`` entry of measured.json."""
        return {"method": self.method, "evidence": self.evidence, "lost": self.lost,
                "repeated": int(self.repeated.sum()), "outliers": int(self.outlier.sum()),
                "held": 0 if self.held is None else int(self.held.sum()),
                "frames_affected": self.frames_affected(), "u_t_extra_s": self.u_t_extra_s,
                "events": [e.to_json() for e in self.events]}


# --------------------------------------------------------------------------------------------
# records: the sidecar's CSV and the source's own


def read_frame_times(path: str | Path) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(capture_index (F,) int or None, time_s (F,) float or None) from a frame-times CSV
    (schema in the module docstring). InputError (one line, naming the file and the fix) on a
    malformed file."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, "", f"cannot read the frame_times file ({exc})") from None
    rows = [r for r in csv.reader(line for line in text.splitlines() if line.strip() and not line.startswith("#"))]
    if not rows:
        raise InputError(path, "", "empty; expected a header 'frame,capture_index,time_s' and one row per frame")
    head = [h.strip() for h in rows[0]]
    unknown = [h for h in head if h not in FRAME_TIMES_COLUMNS]
    if unknown or "frame" not in head or not ({"capture_index", "time_s"} & set(head)):
        raise InputError(path, "header", f"got {','.join(head)!r}; expected 'frame' and 'capture_index' and/or "
                         "'time_s' (s)")
    cols: dict[str, list[float]] = {h: [] for h in head}
    for k, r in enumerate(rows[1:], start=2):
        if len(r) != len(head):
            raise InputError(path, f"line {k}", f"{len(r)} values for {len(head)} columns")
        try:
            for h, v in zip(head, r):
                cols[h].append(float(v))
        except ValueError:
            raise InputError(path, f"line {k}", f"not a number in {r!r}") from None
    frame = np.array(cols["frame"])
    if not np.array_equal(frame, np.arange(len(frame))):
        bad = int(np.flatnonzero(frame != np.arange(len(frame)))[0])
        raise InputError(path, "frame", f"row {bad + 1} says frame {frame[bad]:g}, expected {bad}: one row per "
                         "decoded frame, numbered 0, 1, 2, ...")
    ci = np.array(cols["capture_index"]) if "capture_index" in cols else None
    if ci is not None and not np.all(ci == np.round(ci)):
        raise InputError(path, "capture_index", "expected whole numbers")
    t = np.array(cols["time_s"]) if "time_s" in cols else None
    if t is not None and not np.all(np.isfinite(t)):
        raise InputError(path, "time_s", "expected finite times in s")
    return (None if ci is None else ci.astype(np.int64)), t


def from_records(capture: np.ndarray | None, time: np.ndarray | None, fps: float, n_frames: int,
                 where: str | Path, method: str, evidence: str, equal_times_repeat: bool = False) -> FrameTiming:
    """The decision from recorded capture indices and/or times (F,) of ``n_frames`` decoded
    frames at capture rate ``fps`` (1/s); ``where`` names the record in errors. A capture
    shown again is a repeated frame (``equal_times_repeat``: a time stamp recorded twice is
    one too, as in a camera's own record; a CSV must repeat the capture_index). InputError if
    the record disagrees with the decoded frame count, runs backwards, or its times do not
    fit the capture rate."""
    for name, arr in (("capture_index", capture), ("time_s", time)):
        if arr is not None and len(arr) != n_frames:
            raise InputError(where, name, f"{len(arr)} rows for {n_frames} decoded frames: the record does not "
                             "describe this clip (give one row per decoded frame)")
    idx = None
    if capture is not None:
        step = np.diff(capture)
        if np.any(step < 0):
            k = int(np.flatnonzero(step < 0)[0]) + 1
            raise InputError(where, "capture_index", f"decreases at frame {k} ({capture[k - 1]} -> {capture[k]}); "
                             "frames must be in capture order")
        idx = np.asarray(capture, np.int64) - int(capture[0])
    if time is not None:
        step = np.diff(time)
        same = step == 0
        bad = (step < 0) | (same & (np.diff(capture) != 0 if capture is not None else not equal_times_repeat))
        if np.any(bad):
            k = int(np.flatnonzero(bad)[0]) + 1
            raise InputError(where, "time_s", f"not increasing at frame {k} ({time[k - 1]!r} -> {time[k]!r} s); "
                             "times must increase (a repeated frame repeats its capture_index too)")
        grid = (time - time[0]) * fps
        from_t = np.rint(grid).astype(np.int64)
        off = float(np.max(np.abs(grid - from_t))) if len(grid) else 0.0
        if off > GRID_TOLERANCE:
            raise InputError(where, "time_s", f"times lie up to {off:.2f} frames off the {fps:g} Hz capture grid; "
                             "check capture_fps in the sidecar")
        if idx is not None and not np.array_equal(idx, from_t):
            k = int(np.flatnonzero(idx != from_t)[0])
            raise InputError(where, "time_s", f"frame {k}: capture_index and time_s disagree at {fps:g} Hz; "
                             "fix one of them or capture_fps")
        idx = from_t
    if idx is None:
        raise InputError(where, "", "neither capture indices nor times")
    repeated = np.zeros(n_frames, bool)
    repeated[1:] = np.diff(idx) == 0
    return FrameTiming(idx, idx / fps, repeated, np.zeros(n_frames, bool), float(fps), method, evidence)


# --------------------------------------------------------------------------------------------
# inference


def _neighbour_median(d: np.ndarray, k: int) -> np.ndarray:
    """Median of the finite samples among the ``k`` on either side of each (itself out), (F,)."""
    pad = np.concatenate([np.full(k, np.nan), d, np.full(k, np.nan)])
    w = np.lib.stride_tricks.sliding_window_view(pad, 2 * k + 1).copy()
    w[:, k] = np.nan
    w = np.sort(w, axis=1)  # NaN last
    cnt = np.isfinite(w).sum(axis=1)
    out = np.full(len(d), np.nan)
    ok = cnt > 0
    lo = (cnt[ok] - 1) // 2
    hi = cnt[ok] // 2
    rows = np.flatnonzero(ok)
    out[ok] = 0.5 * (w[rows, lo] + w[rows, hi])
    return out


def _robust_scale(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(1.4826 * np.median(np.abs(x - np.median(x)))) if len(x) else math.nan


def _key_column(key: np.ndarray | None, j: np.ndarray) -> list[np.ndarray]:
    """The keyframes' offset column for the frames ``j`` (none without keyframes among them):
    a lossy codec's keyframe shows the picture afresh, its predicted frames a steady offset
    from it (track/codec.py), so the keyframes share one offset."""
    if key is None or not key[j].any() or key[j].all():
        return []
    return [key[j].astype(float)]


def _step_test(x: np.ndarray, s: np.ndarray, use: np.ndarray, e: int, lo: int, hi: int,
               key: np.ndarray | None = None) -> tuple[float, float]:
    """Persistent step of the samples after frame ``e`` in a polynomial (STEP_DEGREE) of the
    frame times ``x`` through frames lo..hi-1 (``use`` marks the usable ones; frame e itself
    is left out), with one offset for the keyframes ``key`` (F,) among them, in frames of
    motion at e: (step, standard uncertainty). NaN where the window cannot tell."""
    from pipeline.track.events import correlation_factor

    j = np.arange(lo, hi)
    j = j[use[lo:hi] & (j != e)]
    if (j < e).sum() < STEP_MIN_BEFORE or (j > e).sum() < 4:
        return math.nan, math.nan
    tau = (x[j] - x[e]) / STEP_WINDOW
    cols = [tau**p for p in range(STEP_DEGREE + 1)] + _key_column(key, j)
    A = np.column_stack(cols + [(j > e).astype(float)])
    coef, *_ = np.linalg.lstsq(A, s[j], rcond=None)
    res = s[j] - A @ coef
    dof = len(j) - A.shape[1]
    if dof < 4:
        return math.nan, math.nan
    sigma2 = float(res @ res) / dof
    cov = sigma2 * correlation_factor(res, j) * np.linalg.pinv(A.T @ A)
    v = coef[1] / STEP_WINDOW  # per frame at e (the step term sits after e: the slope is before it)
    if v == 0:
        return math.nan, math.nan
    return float(coef[-1] / v), float(math.sqrt(max(cov[-1, -1], 0.0)) / abs(v))


def _sse(x: np.ndarray, s: np.ndarray, use: np.ndarray, lo: int, hi: int, key: np.ndarray | None = None) -> float:
    """Residual sum of squares of a polynomial (STEP_DEGREE) in the frame times ``x`` through
    the usable frames lo..hi-1 (with one offset for the keyframes ``key``)."""
    j = np.arange(lo, hi)
    j = j[use[lo:hi]]
    tau = (x[j] - x[(lo + hi) // 2]) / STEP_WINDOW
    A = np.column_stack([tau**p for p in range(STEP_DEGREE + 1)] + _key_column(key, j))
    coef, *_ = np.linalg.lstsq(A, s[j], rcond=None)
    res = s[j] - A @ coef
    return float(res @ res)


def _locate(shift: np.ndarray, s: np.ndarray, use: np.ndarray, stale: np.ndarray, e: int, h: int,
            onset: int, key: np.ndarray | None = None) -> int:
    """Where near ``e`` (within LOCATE_FRAMES; not on a ``stale`` frame) a step of ``h``
    captures fits the frames best (keyframes ``key`` with their own offset)."""
    F = len(s)
    lo, hi = max(onset, e - STEP_WINDOW), min(F, e + STEP_WINDOW + 1)
    a, b = max(0, e - LOCATE_FRAMES), min(F, e + LOCATE_FRAMES + 1)
    near = use.copy()
    near[a:b] = np.isfinite(s[a:b]) & ~stale[a:b]
    best, where = math.inf, e
    for c in range(max(lo + 6, a), min(hi - 4, b)):
        if stale[c]:
            continue
        trial = shift.copy()
        trial[e] -= h
        trial[c] += h
        sse = _sse(np.arange(F) + np.cumsum(trial), s, near, lo, hi, key)
        if sse < best:
            best, where = sse, c
    return where


def _judge(step: float, unc: float, options: tuple[int, ...], prior: tuple[float, ...],
           odds: float = 1.0) -> tuple[int, float, float]:
    """(chosen shift, standard uncertainty of the shift about it (frames), posterior
    probability that it is wrong) for a measured step and its standard uncertainty (frames)
    among ``options`` (0 first: the frames as they come) with their prior probabilities.
    The most probable option is taken, one other than 0 only at posterior odds of at least
    ``odds`` against 0. Without evidence the prior decides; so it does where the step lies
    over :data:`FIT_SIGMAS` standard uncertainties both from 0 and from the likeliest other
    option: it refutes the frames as they come and the alternative alike, so the test's own
    error model fails there, and a choice would rest on the tails of a normal law that the step
    statistic does not follow (bench: a glint clip's base wandering 0.1 mm in the slow start of
    the push measured a step of 2.4 +- 0.44 frames, which took a lost capture at 3.3 standard
    uncertainties against 5.6 for none). A step between 0 and the alternative is evidence, and
    its posterior's spread stays in the uncertainty."""
    h = np.array(options, float)
    logp = np.log(np.array(prior, float))
    if math.isfinite(step) and math.isfinite(unc) and unc > 0:
        fit = logp - 0.5 * ((step - h) / unc) ** 2
        alt = 1 + int(np.argmax(fit[1:]))
        if min(abs(step), abs(step - h[alt])) <= FIT_SIGMAS * unc:
            logp = fit
    p = np.exp(logp - logp.max())
    p /= p.sum()
    k = int(np.argmax(p))
    if k != 0 and p[k] < odds * p[0]:
        k = 0
    return int(h[k]), float(math.sqrt(float(p @ (h - h[k]) ** 2))), float(1.0 - p[k])


def infer(s: np.ndarray, change: np.ndarray | None, fps: float, lossy: bool = False) -> FrameTiming:
    """The decision for a plain video from the base travel ``s`` (F,) m (NaN: not seen) and the
    frame-to-frame picture ``change`` (F,) (mean absolute grey difference to the previous
    frame; NaN for the first), at capture rate ``fps`` (1/s); ``lossy``: an inter-frame
    codec's video, whose still pictures are its own more often than a recorder's
    (:func:`prior_inserted`). See the module docstring."""
    F = len(s)
    s = np.asarray(s, float)
    repeat, held = _still_frames(s, change)
    d = _steps(np.where(held, np.nan, s))  # over a held picture: the mean step across it
    d[repeat] = np.nan
    d[1:][repeat[:-1]] = np.nan  # the step after a repeat spans two captures if it replaced one
    ref = _neighbour_median(d, 7)
    dev = d - ref
    scatter = _robust_scale(dev)
    if not math.isfinite(scatter) or np.isfinite(dev).sum() < 10:
        return _as_they_come(F, fps, repeat, "too few tracked frames to examine the time base", held)
    moving = np.isfinite(ref) & (np.abs(ref) > 2 * scatter / math.sqrt(2 * STEP_WINDOW))
    gap = moving & (dev * np.sign(ref) > 0.3 * np.abs(ref))
    # a one-frame spike: up and straight back (both steps off by 3 scatters, opposite ways)
    back = np.r_[dev[1:], np.nan]
    with np.errstate(invalid="ignore"):
        spike = (dev * back < 0) & (np.minimum(np.abs(dev), np.abs(back)) > 3 * scatter)
    found = sorted([(int(i), "gap") for i in np.flatnonzero(gap)] + [(int(i), "repeat") for i in np.flatnonzero(repeat)])
    use = np.isfinite(s) & ~repeat & ~held & ~spike
    use[[c for c, _ in found]] = False
    # the push starts with a jump of the acceleration that no polynomial follows: windows start
    # after the first sustained run of visible motion
    run = np.convolve(moving.astype(float), np.ones(10), "valid") >= 10
    onset = int(np.flatnonzero(run)[0]) if run.any() else F
    # a lossy codec's keyframe shows the picture where an uncompressed frame would, its
    # predicted frames a steady offset from it (track/codec.py): the step tests give the
    # keyframes one offset (an offset per keyframe interval instead cost them most of their
    # power with 12-frame intervals, and could not tell a step at a keyframe from its offset)
    segment = _keyframes(change)
    key = None
    if segment is not None:
        key = np.zeros(F, bool)
        key[1:] = np.diff(segment) > 0
        use |= key & np.isfinite(s) & ~repeat & ~held  # a keyframe's spike is its offset, fitted
    # the base's speed about each frame (the steps' median over 15 frames either side)
    speed = np.abs(_neighbour_median(d, 15))
    p_inserted = np.array([prior_inserted(lossy, r) for r in _still_rates(repeat, key, speed)])
    shift, decisions = _decide_events(s, use, found, onset, key, p_inserted)
    # the null tests on the time base as decided, so a true lost capture does not bend them
    moved = [(c, k) for c, k in found if k == "repeat" or decisions[c][0] != 0]
    scale = null_scale(s, use, shift, onset, found, key, moved)
    if scale > 1.0:
        shift, decisions = _decide_events(s, use, found, onset, key, p_inserted, scale)
    found = _relocate(shift, decisions, found, s, use, repeat | held, onset, key)
    big = dev * np.sign(ref) > np.maximum(0.5 * np.abs(ref), 3 * scatter)
    shown = np.flatnonzero(np.isfinite(s) & ~repeat & ~held)
    events, outlier = _events(found, decisions, spike, big, int(shown[-1]) if len(shown) else -1)
    capture = np.arange(F) + np.cumsum(shift)
    u_extra = math.sqrt(sum(ev.u_frames**2 for ev in events)) / fps
    blind = _blind(s, use, shift, onset, key, scale)
    lost = int(capture[-1] + 1 - len(np.unique(capture)))
    undecided = sum(1 for ev in events if not ev.decided)
    evidence = (f"base travel examined at {len(events)} place(s): {lost} lost capture(s), "
                f"{int(repeat.sum())} repeated frame(s) ({sum(ev.decision == 'inserted' for ev in events)} inserted), "
                f"{int(outlier.sum())} one-frame position spike(s), {undecided} undecided")
    if held.any():
        evidence += f"; {int(held.sum())} held picture(s) (codec) left out"
    if scale > 1.0:
        evidence += f"; step tests' uncertainty x{scale:.2f} (their scatter where nothing happened)"
    return FrameTiming(capture, capture / fps, repeat, outlier, float(fps), "inferred", evidence, tuple(events),
                       u_extra, held, blind)


def _still_rates(repeat: np.ndarray, key: np.ndarray | None, speed: np.ndarray | None = None) -> np.ndarray:
    """The rate of still pictures (F,) that bears on a repeat at each frame: the other frames'
    (the frame itself left out) that are like it in what makes a codec copy a picture,

    - the place in the keyframe interval (frames since its keyframe; an encoder makes its
      stills at the same places in every interval: with B-frames, the last frames before a
      keyframe), where ``key`` (F,) marks :data:`PHASE_INTERVALS` keyframes or more;
    - the base's ``speed`` (F,), any unit (NaN: unknown): a codec copies the picture where
      little changes, at rest and in the slow start of the push, so the rate is over the
      frames where the base moves no faster (at least :data:`STILL_RATE_FRAMES` of them).

    Without either, the rate over the clip."""
    repeat = np.asarray(repeat, bool)
    F = len(repeat)
    group = np.zeros(F, int)
    if key is not None and key.sum() >= PHASE_INTERVALS:
        since = np.arange(F) - np.maximum.accumulate(np.where(key, np.arange(F), -1))
        group = np.where(np.cumsum(key) > 0, since + 1, 0)  # 0: before the first keyframe
    level = np.zeros(F) if speed is None else np.where(np.isfinite(speed), speed, np.inf)
    out = np.zeros(F)
    for g in np.unique(group):
        at = np.flatnonzero(group == g)
        order = at[np.argsort(level[at], kind="stable")]
        upto = np.searchsorted(level[order], level[order], side="right")  # no faster, ties in
        upto = np.minimum(np.maximum(upto, STILL_RATE_FRAMES + 1), len(order))  # at least 8 others
        reps = np.cumsum(repeat[order])[upto - 1] - repeat[order]
        out[order] = np.where(upto > 1, reps / np.maximum(upto - 1, 1), 0.0)
    return out


def null_scale(s: np.ndarray, use: np.ndarray, shift: np.ndarray, onset: int, found, key=None,
               moved=None) -> float:
    """The factor (>= 1) for the step test's uncertainty: the robust spread of step /
    uncertainty (median |ratio| / 0.674) of the step tests every :data:`NULL_EVERY` frames from
    the motion's ``onset`` on the time base ``shift``, at usable frames away (:data:`NULL_CLEAR`
    frames) from the examined places ``found``; 1 from fewer than :data:`NULL_MIN` tests.
    Where fewer are left, and ``moved`` is given (the places where the time base was moved,
    and repeats), away from those alone: on footage so noisy that a third of the frames step a
    third further than their neighbours, the places examined are mostly the noise itself, and
    keeping clear of each left fewer than NULL_MIN tests on all 96 H.264 clips of the geometry
    bench, whose scale was then 1 (session 23: one took a lost capture it does not have)."""
    F = len(s)
    x = np.arange(F) + np.cumsum(shift)

    def clear_of(places) -> np.ndarray:
        clear = np.ones(F, bool)
        for c, _ in places:
            clear[max(0, c - NULL_CLEAR):c + NULL_CLEAR + 1] = False
        return clear

    at, z = [], []
    for e in range(onset, F, NULL_EVERY):
        if not use[e]:
            continue
        step, unc = _step_test(x, s, use, e, max(onset, e - STEP_WINDOW), min(F, e + STEP_WINDOW + 1), key)
        if math.isfinite(step) and math.isfinite(unc) and unc > 0:
            at.append(e)
            z.append(step / unc)
    at, z = np.array(at, int), np.array(z)
    pick = clear_of(found)[at]
    if pick.sum() < NULL_MIN and moved is not None:
        pick = clear_of(moved)[at]
    if pick.sum() < NULL_MIN:
        return 1.0
    return max(1.0, float(np.median(np.abs(z[pick]))) / 0.6745)


def _blind(s, use, shift, onset, key=None, scale: float = 1.0) -> np.ndarray:
    """Frames (F,) where the motion could not have shown a lost capture: before the base
    moves, up to where the step tests can start (``onset``), and from there every
    :data:`BLIND_EVERY` frames while the step test's uncertainty (on the decided time base
    ``shift``) is above :func:`lost_shown_below` or unknown, until :data:`BLIND_SEEN` tests
    in a row could show one."""
    F = len(s)
    blind = np.ones(F, bool)
    x = np.arange(F) + np.cumsum(shift)
    limit, seen = lost_shown_below(), 0
    for e in range(onset, F, BLIND_EVERY):
        _, unc = _step_test(x, s, use, e, max(onset, e - STEP_WINDOW), min(F, e + STEP_WINDOW + 1), key)
        shown = bool(scale * unc < limit)  # NaN: not shown
        blind[e:e + BLIND_EVERY] = not shown
        seen = seen + 1 if shown else 0
        if seen >= BLIND_SEEN:
            blind[e:] = False
            break
    return blind


def _decide_events(s, use, found, onset, key=None, p_inserted=None, scale: float = 1.0) -> tuple[np.ndarray, dict]:
    """The shift (F,) of the time base at each examined place and each place's decision
    {frame: (shift, step, step_unc, u_frames, p_wrong)}: two passes (the second sees every
    other place's decision). ``p_inserted`` (F,): each repeat's prior of being inserted (None:
    PRIOR_INSERTED); ``scale``: the factor on the step tests' uncertainty (:func:`null_scale`)."""
    F = len(s)
    shift = np.zeros(F, int)
    decisions: dict[int, tuple] = {}
    gap_options = tuple(range(MAX_GAP + 1))
    gap_prior = tuple([1.0 - sum(PRIOR_LOST**g for g in gap_options[1:])] + [PRIOR_LOST**g for g in gap_options[1:]])
    for _ in range(2):
        for e, kind in found:
            if e in decisions:
                shift[e] -= decisions[e][0]
            x = np.arange(F) + np.cumsum(shift)
            lo = max(0, e - STEP_WINDOW) if e < onset else max(onset, e - STEP_WINDOW)
            step, unc = _step_test(x, s, use, e, lo, min(F, e + STEP_WINDOW + 1), key)
            unc *= scale
            if kind == "gap":
                applied, u, p_wrong = _judge(step, unc, gap_options, gap_prior)
            else:
                p = PRIOR_INSERTED if p_inserted is None else float(p_inserted[e])
                applied, u, p_wrong = _judge(step, unc, (0, -1), (1.0 - p, p), REPEAT_ODDS)
            shift[e] += applied
            decisions[e] = (applied, step, unc, u, p_wrong)
    return shift, decisions


def _relocate(shift, decisions, found, s, use, stale, onset, key=None) -> list[tuple[int, str]]:
    """Move each confirmed gap (in place, ``shift`` and ``decisions``) to where the frames
    around it fit it best (see :func:`_locate`); the examined places afterwards."""
    for e, kind in list(found):
        if kind == "gap" and e in decisions and decisions[e][0] > 0:
            c = _locate(shift, s, use, stale, e, decisions[e][0], onset, key)
            if c != e:
                shift[e] -= decisions[e][0]
                shift[c] += decisions[e][0]
                decisions[c] = decisions.pop(e)
                found = [(f, k) for f, k in found if f != c and f in decisions] + [(c, "gap")]
    return sorted(found)


def _events(found, decisions, spike, big, last: int) -> tuple[list[TimingEvent], np.ndarray]:
    """The examined places as TimingEvents, and the outliers (F,): one-frame spikes, and
    decided non-gaps whose step stood out (``big``). A place after the ``last`` frame whose
    position is used (a stale picture ending the clip) moves no time that is used: nothing to
    decide there; nor does one the motion could not examine with at most :data:`END_FRAMES`
    used frames after it (their times move by a frame at most, against the hundreds a slope in
    flight is read from)."""
    outlier = spike.copy()
    events = []
    for e, kind in found:
        applied, step, unc, u, p_wrong = decisions[e]
        if e > last or (last - e <= END_FRAMES and not math.isfinite(unc)):
            u, p_wrong = 0.0, 0.0
        decided = p_wrong <= 1.0 / (1.0 + DECISIVE_ODDS)
        if kind == "gap":
            outlier[e] = (outlier[e] or (decided and bool(big[e]))) and not applied
            decision = "lost" if applied else ("outlier" if outlier[e] else "none")
        else:
            decision = "inserted" if applied else "replaced"
        events.append(TimingEvent(e, kind, decision, applied, step, unc, decided, u))
    return events, outlier


def _steps(s: np.ndarray) -> np.ndarray:
    """Step per frame (F,) to each finite sample from the previous finite one, divided by the
    frames between them (NaN for the first and for missing samples)."""
    F = len(s)
    out = np.full(F, np.nan)
    idx = np.flatnonzero(np.isfinite(s))
    if len(idx) > 1:
        out[idx[1:]] = np.diff(s[idx]) / np.diff(idx)
    return out


def _still_frames(s: np.ndarray, change: np.ndarray | None,
                  moving_only: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(repeats, held) (F,) bool. A *stale* picture changed far less than the pictures around
    it (under 0.6 of their median change, or under a quarter of the clip's median) while the
    base did not move (its step under 0.3 of its neighbours' or under half the steps'
    scatter). It is a *repeat* (a recorder event, examined) where the picture is the same to
    the grey level (change under 0.05 of the neighbours' while they do change) or the motion
    shows it (the neighbours' step above 3 scatters) away from a keyframe (a codec holds the
    picture after one); else, where the base moves, it is
    *held* (a lossy codec holding a slowly changing picture: left out, no event; at rest a
    held picture shows the right position and stays). With ``moving_only`` a repeat too is
    only one where the base moves (with recorded frame times a stale picture at rest, such as
    a codec's copy of a still scene, shows the right position: nothing is lost)."""
    F = len(s)
    none = np.zeros(F, bool)
    if change is None or np.isfinite(change).sum() <= 10:
        return none, none
    change = np.asarray(change, float)
    level = float(np.nanmedian(change))
    if not level > 0:
        return none, none
    around = _neighbour_median(change, 7)
    d = np.full(F, np.nan)
    d[1:] = np.diff(s)
    ref = _neighbour_median(d, 7)
    scatter = _robust_scale(d - ref)
    segment = _keyframes(change)
    near_key = np.zeros(F, bool)
    if segment is not None:  # a keyframe or the frame after it: a codec holds its picture there
        near_key[1:] = np.diff(segment) > 0
        near_key[1:] |= near_key[:-1].copy()
    with np.errstate(invalid="ignore"):
        still = np.isfinite(change) & ((change < 0.6 * around) | (change < 0.25 * level))
        stale = still & (np.abs(d) <= np.maximum(0.3 * np.abs(ref), 0.5 * scatter))
        same = (change < 0.05 * around) & (around > 0.5 * level)
        shown = same | ((np.abs(ref) > 3 * scatter) & ~near_key)
        moving = np.abs(ref) > 2 * scatter / math.sqrt(2 * STEP_WINDOW)  # at rest a held picture is right
    repeat = stale & shown & moving if moving_only else stale & shown
    return repeat, stale & ~shown & moving


def _keyframes(change: np.ndarray | None) -> np.ndarray:
    """Segment number (F,) of each frame between the keyframes of a lossy video: a keyframe
    changes the picture by more than 2.5 times the frames around it (it shows the picture
    afresh, where the predicted frames around it carry the codec's offset)."""
    if change is None:
        return None
    change = np.asarray(change, float)
    with np.errstate(invalid="ignore"):
        key = np.isfinite(change) & (change > 2.5 * _neighbour_median(change, 7)) & (change > np.nanmedian(change))
    return np.cumsum(key) if key.sum() >= 3 else None


def _as_they_come(F: int, fps: float, repeated: np.ndarray, why: str, held=None) -> FrameTiming:
    """Frames as they come, the motion having confirmed nothing (every frame blind)."""
    idx = np.arange(F)
    return FrameTiming(idx, idx / fps, repeated, np.zeros(F, bool), float(fps), "inferred", why, (), 0.0, held,
                       np.ones(F, bool))


# --------------------------------------------------------------------------------------------
# the decision


def decide(n_frames: int, fps: float, s: np.ndarray, change: np.ndarray | None, *,
           source_times=None, frame_times: str | Path | None = None,
           source: str | Path = "", lossy: bool = False) -> tuple[FrameTiming, tuple[Finding, ...]]:
    """The frame-time decision for a clip of ``n_frames`` decoded frames at capture rate ``fps``
    (1/s), with its findings. ``s`` (F,) base travel (m) and ``change`` (F,) picture change
    (for the inference and for stale pictures in a record); ``source_times``: the source's
    :class:`~pipeline.track.frames.SourceTimes` or None; ``frame_times``: the sidecar's CSV
    (wins over the source's record); ``lossy``: the footage is a lossy inter-frame video (or
    its coding unknown), whose codec may itself repeat a picture (see :func:`_findings`).
    InputError on a record that does not fit the clip."""
    if frame_times is not None:
        ci, t = read_frame_times(frame_times)
        timing = from_records(ci, t, fps, n_frames, frame_times, "frame_times",
                              f"sidecar frame_times {Path(frame_times).name}")
    elif source_times is not None and (source_times.capture is not None or source_times.time is not None):
        timing = from_records(source_times.capture, source_times.time, fps, n_frames, source, "source",
                              source_times.what, equal_times_repeat=True)
    else:
        timing = infer(s, change, fps, lossy)
    findings = []
    if timing.method != "inferred":
        rep, held = _still_frames(np.asarray(s, float), change, moving_only=True)
        rep &= ~timing.repeated
        if rep.any() or held.any():  # a picture shown again in a capture's slot: its time is known, its content stale
            timing = FrameTiming(timing.capture, timing.time, timing.repeated | rep, timing.outlier, timing.fps,
                                 timing.method, timing.evidence + f"; {int((rep | held).sum())} stale picture(s) left out",
                                 (), 0.0, held)
        if source_times is not None and source_times.rate and abs(source_times.rate / fps - 1) > 1e-3:
            findings.append(Finding("rate_mismatch", f"the file records {source_times.rate:g} frames/s, "
                                    f"the capture rate used is {fps:g} Hz", "warning", None, source_times.rate, "1/s"))
    findings += _findings(timing, lossy)
    return timing, tuple(findings)


def unconfirmed(timing: FrameTiming, t_a: float, t_b: float) -> tuple[list[Finding], float]:
    """Where a plain video's time base rests on the recorder losing nothing: the frames
    between times ``t_a`` and ``t_b`` (s, on the decision's clock: the clock's origin or the
    push start, and the separation instant) where the motion could not have shown a lost
    capture (:attr:`FrameTiming.blind`), as a finding, and the standard
    uncertainty (s) that allows for them: each lost capture there makes the separation instant
    a frame late (:func:`loss_rms` of one frame per such frame)."""
    frames = blind_frames(timing, t_a, t_b)
    n = len(frames)
    if not n:
        return [], 0.0
    lam = n * RECORDER_LOSS
    u = loss_rms(np.ones(n)) / timing.fps
    chance = 1.0 - math.exp(-lam)
    return [Finding("timing_unconfirmed", f"the motion could not have shown a lost capture in {n} frame(s) before "
                    f"separation (frames {frames[0]}..{frames[-1]}: at rest or too slow against the tracking noise); "
                    f"at {RECORDER_LOSS * 1e3:g} lost per thousand frames there is a {100 * chance:.0f} % chance of "
                    f"one, which would make the separation instant 1 frame late: its uncertainty allows for that "
                    f"({u * 1e3:.2f} ms)", "info", (int(frames[0]), int(frames[-1])), float(n), "frames")], u


def blind_frames(timing: FrameTiming, t_a: float, t_b: float) -> np.ndarray:
    """The decoded frames (n,) with times in (``t_a``, ``t_b``] s where the motion could not
    have shown a capture lost just before them (:attr:`FrameTiming.blind`; none with
    recorded frame times)."""
    if timing.blind is None:
        return np.zeros(0, int)
    return np.flatnonzero((timing.time > t_a) & (timing.time <= t_b) & timing.blind & ~timing.left_out)


def loss_rms(effects: np.ndarray) -> float:
    """RMS error, about nothing lost, of a value that a capture lost unseen before frame b
    would move by ``effects[b]`` (n,), each place losing one independently at
    :data:`RECORDER_LOSS` (Poisson counts, effects adding): sqrt(p sum e^2 + (p sum e)^2).
    For the separation instant (one frame per place, n places, lam = n p) sqrt(lam + lam^2)."""
    e = np.asarray(effects, float)
    return math.sqrt(RECORDER_LOSS * float(e @ e) + (RECORDER_LOSS * float(e.sum())) ** 2)


def unconfirmed_velocity(frames: np.ndarray, effects: np.ndarray, v: float) -> tuple[list[Finding], float]:
    """The finding and standard uncertainty (m/s) for captures lost unseen inside the
    velocity fit's window: ``effects`` (n,) m/s the change of the velocity ``v`` (m/s) were
    one lost just before each of the decoded ``frames`` (n,) (the blind ones in the window;
    effects of 0 are places outside it)."""
    inside = np.flatnonzero(np.asarray(effects) != 0)
    if not len(inside):
        return [], 0.0
    u = loss_rms(effects)
    worst = float(np.max(np.abs(effects)))
    shown = frames[inside]
    return [Finding("velocity_unconfirmed", f"the motion could not have shown a lost capture in {len(inside)} "
                    f"frame(s) of the ejection velocity's fit window (frames {shown[0]}..{shown[-1]}); one lost "
                    f"there unseen would move the velocity by up to {100 * worst / abs(v):.2f} %: at "
                    f"{RECORDER_LOSS * 1e3:g} lost per thousand frames its uncertainty allows for that "
                    f"({u * 1e3:.2f} mm/s)", "info", (int(shown[0]), int(shown[-1])), float(len(inside)),
                    "frames")], u


def examined(timing: FrameTiming, n_frames: int) -> list[TimingEvent]:
    """The places the decision examined whose choice is in some doubt (``u_frames`` > 0) among
    the ``n_frames`` decoded frames."""
    return [e for e in timing.events if e.u_frames > 0 and 0 <= e.frame < n_frames]


def decision_velocity(events: list[TimingEvent], effects: np.ndarray) -> float:
    """Standard uncertainty (m/s) of the ejection velocity from the decision's spread at the
    examined places ``events``: each one's ``u_frames`` (its shift's posterior spread, frames)
    times ``effects`` (n,) m/s, what one capture more before it moves the velocity (0 outside
    the fit's window), root-sum-squared."""
    spread = np.array([e.u_frames for e in events], float) * np.asarray(effects, float)
    return float(np.sqrt(np.sum(spread[np.isfinite(spread)] ** 2)))


def _span(frames: list[int]) -> tuple[int, int] | None:
    return (min(frames), max(frames)) if frames else None


def _findings(timing: FrameTiming, lossy: bool = False) -> list[Finding]:
    """The decision's findings. A picture repeated exactly is a recorder's fault (a warning)
    where the footage vouches for that: recorded times, lossless frames, or a repeat that moves
    the time base (inserted) or leaves it in doubt. Else, in a lossy inter-frame video, the
    codec itself may have repeated it (a frame coded as all skipped blocks: rendered H.264 and
    MPEG-4 footage shows a few per clip at rest and in slow motion), which the pictures cannot
    tell from a recorder's repeat in place of a capture; the time base is the same either way,
    so it is recorded as information, not as a fault of the recorder."""
    out = [Finding("frame_times", f"frame times {timing.method}: {timing.evidence}", "info")]
    steps = [int(i) + 1 for i in np.flatnonzero(np.diff(timing.capture) > 1)]
    if timing.lost:
        out.append(Finding("lost_captures", f"the recorder lost {timing.lost} capture(s) before frame(s) "
                           f"{steps[:8]} (later times shifted)", "warning", _span(steps), float(timing.lost), "captures"))
    rep = np.flatnonzero(timing.repeated).tolist()
    if rep:
        inserted = [e.frame for e in timing.events if e.decision == "inserted"]
        at_stake = [e.frame for e in timing.events if e.kind == "repeat" and (e.shift or not e.decided)]
        if timing.method == "inferred" and lossy and not at_stake:
            out.append(Finding("repeated_frames", f"{len(rep)} picture(s) the same as the one before (left out) at "
                               f"{rep[:8]}: a recorder's repeat in place of a capture or the codec's skipped frame, "
                               "which lossy video cannot tell apart; the time base is the same either way", "info",
                               _span(rep), float(len(rep)), "frames"))
        elif timing.method == "inferred" and lossy:
            # only the repeats that move the time base, or may, are the recorder's for certain
            # or in doubt; the others may be the codec's as above
            undecided = [e.frame for e in timing.events if e.kind == "repeat" and not e.decided and not e.shift]
            parts = ([f"{len(inserted)} inserted by the recorder at {inserted[:8]} (later times moved back)"]
                     if inserted else []) + \
                    ([f"{len(undecided)} at {undecided[:8]} that the motion cannot tell from a recorder's insertion"]
                     if undecided else [])
            out.append(Finding("repeated_frames", f"{len(rep)} picture(s) the same as the one before (left out) at "
                               f"{rep[:8]}: " + "; ".join(parts) + "; the rest a recorder's repeat in place of a "
                               "capture or the codec's skipped frame (the time base the same either way)", "warning",
                               _span(rep), float(len(rep)), "frames"))
        else:
            out.append(Finding("repeated_frames", f"the recorder repeated {len(rep)} frame(s) (left out) at {rep[:8]}"
                               + (f" ({len(inserted)} inserted as extra frames: later times moved back)" if inserted
                                  else ""), "warning", _span(rep), float(len(rep)), "frames"))
    if timing.held is not None and timing.held.any():
        held = np.flatnonzero(timing.held).tolist()
        out.append(Finding("held_pictures", f"{len(held)} picture(s) the codec held unchanged in slow motion "
                           "(left out; not recorder repeats)", "info", _span(held), float(len(held)), "frames"))
    spikes = np.flatnonzero(timing.outlier).tolist()
    if spikes:
        out.append(Finding("position_outliers", f"one-frame base position spikes at {spikes[:8]} "
                           "(codec artefacts; not lost captures)", "info", _span(spikes), float(len(spikes)), "frames"))
    undecided = [e.frame for e in timing.events if not e.decided]
    if undecided:
        # the likelier reading is taken at each: for a gap that may be a lost capture
        taken = [e.frame for e in timing.events if not e.decided and e.shift]
        how = (f"at {taken[:8]} the likelier reading, a step of the time base, is taken"
               + (", elsewhere the frames as they come" if len(taken) < len(undecided) else "")
               if taken else "frames taken as they come")
        out.append(Finding("timing_ambiguous", f"the motion cannot decide the time base at frame(s) "
                           f"{undecided[:8]}; {how}; timing uncertainty widened by {timing.u_t_extra_s * 1e3:.2f} ms "
                           "(and the velocity's where they fall in its fit window: the budget's timing line)",
                           "degraded", _span(undecided), timing.u_t_extra_s, "s"))
    return out
