"""From group poses over time to signals, events and the measured characteristics.

Array core: :func:`analyse` takes frame times (F,) s and group poses (F, G, 3) (m, m, rad)
and returns a :class:`Measurement` (SI). Windows of the local fits are in seconds, so they
cover the same stretch of motion at any capture rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from pipeline.model import dynamics
from pipeline.model.dynamics import ArmModel
from pipeline.model.results import Characteristics
from pipeline.track import events as ev
from pipeline.track import joints as jt
from pipeline.track.codec import UNMEASURED_PX, inter_offset, offset_curve
from pipeline.track.poses import unwrap_headings

__all__ = [
    "HALF_JOINTS",
    "HALF_REST",
    "HALF_SEPARATION",
    "HALF_SMOOTH",
    "HALF_STICK",
    "HELD_MAX",
    "HELD_THROUGH_SMOOTH",
    "RAIL_HEADING_FRAMES",
    "HELD_REST",
    "HELD_SPAN",
    "HELD_SPAN_SLOW",
    "BEND_MODEL_REL",
    "JERK_MODEL_REL",
    "JUMP_MODEL_REL",
    "JUMP_TENSION",
    "HEADING_KEYFRAMES",
    "HEADING_MOVING_AFTER",
    "KEYFRAME_FIT_MIN",
    "REST_MARGIN",
    "SLOW_AFTER",
    "SLOW_FACTOR",
    "SLOW_KERNEL_SIGMAS",
    "SLOW_SMOOTH",
    "STABLE_CONFIRM",
    "KNOT_GAP",
    "StickKnot",
    "Measurement",
    "RestCorrections",
    "VelocityFit",
    "analyse",
    "held_change",
    "held_span",
    "held_rests",
    "rail_heading",
    "keyframe_footing",
    "lost_capture_rates",
    "rail_pixels",
    "rate_change",
    "rest_corrections",
    "separation_jump",
    "slow_push_min",
    "slow_wander",
    "stick_instants",
    "push_bend",
    "stick_knots",
    "tension_weight",
    "velocity_fit",
]

#: Half-widths of the local fits (s): at separation, at the start, for smoothing rates. The
#: base travel's at separation was 0.1 s until session 17, when its fit had no model of the
#: push's bend and the sticks' jerk; with them its bias on the simulation's own travel is within
#: 0.002 % of v at 0.13 s (`pipeline bench tension`) and the wider window averages a lossy codec's
#: errors over 30 % more frames: `pipeline bench geometry` 0.118 -> 0.067 % rms over 183 clips
#: (H.264 at crf 23 0.19-0.30 -> 0.09-0.15 % per rig), `pipeline bench track` 0.135 -> 0.126 %,
#: at the same coverage; at 0.16 s lossless clips' errors grew (172 bench clips' analyse inputs
#: replayed: the track bench's lossless 0.010 -> 0.026 %).
HALF_SEPARATION = 0.130
HALF_JOINTS = 0.050
HALF_REST = 0.060
HALF_SMOOTH = 0.015
HALF_STICK = 0.080
#: Frames within this of the push start (s; plus 3 sigma of its estimate) are not at rest.
REST_MARGIN = 0.003
#: Each local fit's window is also tried this much wider: the value's change is in its u.
WIDER = 1.5
#: Bandwidth (s) over which a lossy video's predicted-frame offset may drift (codec.offset_curve).
CODEC_BANDWIDTH = 0.100
#: The pixel-locking fit starts where the base has moved this far (px) from rest.
LOCKING_FROM_PX = 0.5
#: A joint held by friction from the push start for at least this long (s) takes its rest
#: angle from the frames of the push where it is held (a straight line's value at the start).
HELD_REST = 0.100
#: ... held meaning: its smoothed angle strays by less than this (rad) from the start; a
#: two-marker link's heading wanders by up to 0.03 deg on lossy video, a slipping joint passes
#: 0.05 deg within 30-85 ms of the push start at the paper's attitudes.
HELD_SPAN = math.radians(0.05)
#: Fewest push frames the base's rest heading is taken from (:func:`rail_heading`).
RAIL_HEADING_FRAMES = 20
#: Longest stretch of the push the held value is fitted over (s).
HELD_MAX = 0.300
#: A joint held from the push start through separation (its angle smoothed over the joint-change
#: fit's half window strays by less than HELD_SPAN until that long after separation) has its
#: change there read off a straight line over all the frames it is held for (:func:`held_change`).
#: Smoothed over +-15 ms, a held joint's heading wanders by 0.05-0.12 deg through H.264 (the
#: codec's error on two moving markers); over +-50 ms it stays within 0.05 deg through
#: separation on 158 of the 161 bench clips at attitudes 1-4 (analyse inputs replayed), where
#: joints that slip (0.9-4 deg by separation at the paper's attitudes) leave that span 35-130 ms
#: after the push start, before separation (0.23-0.37 s).
HELD_THROUGH_SMOOTH = 0.050
#: ... where the tracker's own slow error on the joint is larger, the span is this many times
#: that error (the scatter of its readings while held, :func:`held_rests`): on the short lens's
#: far link (two markers 32 px apart near the frame's edge) a held joint 6 scatters by 23 mdeg
#: and its angle smoothed over +-50 ms strays by 50 mdeg, so the fixed span read it as slipping
#: and its change came off the local fit at separation (37 mdeg off at u 31).
HELD_SPAN_SLOW = 3.0
#: Relative standard uncertainty of the model's acceleration jump at separation from its
#: inputs: model/uncertainty.toml's masses, centroids, inertias and friction (B before
#: calibration) sampled through dynamics.separation_jump at each attitude's simulated state
#: give 5-11 % (200 samples; attitude 2, the smallest jump, 11 %). What the fit itself does
#: not model (a joint sticking near separation) is the tension rule's (JUMP_TENSION).
JUMP_MODEL_REL = 0.12
#: ... and of its jump of the rail jerk where a joint sticks (dynamics.stick_jerk: joint 2's
#: deceleration in flight drives it; what the damping B's uncertainty moves most).
JERK_MODEL_REL = 0.25
#: Between these many standard deviations between the model's jump and the travel's own, the
#: tension rule's weight rises from 0 to 1: the velocity's u holds that share of the difference
#: between the fits with and without the model. (A switch at one threshold made a small effect
#: a large one: at 1.5, a flickering light took one geometry-bench clip from 1.43 to 1.77
#: deviations and its velocity from -0.09 % to -0.20 %.) Until session 16 the velocity's window
#: also narrowed by that share towards +-0.06 s; with the stick kinks in the fit the narrowing
#: only added noise: on 164 bench clips' analyse inputs, replayed, the rms velocity error went
#: 0.141 -> 0.133 % without it at the same coverage (lossless flicker 0.131 -> 0.058 %, harsh
#: rig through H.264 0.234 -> 0.162 %; attitude 5 0.194 -> 0.214 %).
JUMP_TENSION = (1.0, 2.0)
#: Fewest keyframes within the velocity's window for a fit to them alone (a cubic with the kink
#: has six coefficients; fewer keyframes leave its noise level ill-determined).
KEYFRAME_FIT_MIN = 12
#: Rest left after the last stick for the clip to count as having reached the stable state (s).
STABLE_CONFIRM = 0.080
#: Standard deviation (s) of the Gaussian smoothing that leaves the slow part of the base's
#: cross-rail wander during the push (:func:`slow_wander`): what the velocity's fit over +-0.13 s
#: cannot average out. It passes 5 Hz at 0.96 and the camera mount's 37 Hz at 0.002 (a
#: Savitzky-Golay cubic over +-35 ms, tried first, let 10-15 % of 37 Hz through its side lobes:
#: x1.72 on u(v) of the shaken rig's lossless clips for the same coverage, here x1.48).
SLOW_SMOOTH = 0.015
#: ... from this long after the push start (s): the base has left the frames at rest.
SLOW_AFTER = 0.010
#: The smoothing kernel's half width in its standard deviations; the stretch must hold two.
SLOW_KERNEL_SIGMAS = 3
#: The velocity's allowance for the tracker's slow error is this times the cross-rail wander
#: over the velocity fit's half window. The push's rail holds the base's cross-rail coordinate
#: still, so its wander there is the tracker's slow error (a lossy codec's on moving markers,
#: light and defocus effects, the shake's estimate), taken to act along the rail alike.
#: Calibrated on the track bench and 12 more H.264 clips at keyframe intervals 20-250 (50
#: values): within 2u at 45 of them with no allowance, 46 at 2-3, 48 at 4-5 (the two left:
#: H.264 every 30 frames with three B-frames at attitude 1, +0.50 and +0.59 %); 30
#: geometry-bench clips within 2u throughout. At 4 the median u(v) grows x1.27 on H.264,
#: x1.04 on the other writers and x1.48 on the geometry bench's shaken rig, lossless.
SLOW_FACTOR = 4.0


def rail_pixels(centres: np.ndarray, z: np.ndarray, stroke: float) -> np.ndarray | None:
    """Image motion of the base markers per metre of base travel along the rail (2,) px/m:
    the median over markers of the least-squares slope of each marker's image centre
    ``centres`` (F, M, 2) px against the base's rail coordinate ``z`` (F,) m, over the frames
    before the base has moved by the spring ``stroke`` (m; on the rail the base only slides).
    None where no marker was seen moving over at least a tenth of the stroke."""
    z = np.asarray(z, float)
    ok = np.isfinite(z)
    if not ok.any():
        return None
    on_rail = ok & (z - np.nanmin(z[: max(int(np.flatnonzero(ok)[0]) + 1, 1)]) < stroke)
    slopes = []
    for m in range(centres.shape[1]):
        sel = on_rail & np.all(np.isfinite(centres[:, m]), axis=1)
        if sel.sum() < 10 or np.ptp(z[sel]) < 0.1 * stroke:
            continue
        A = np.column_stack([z[sel] - z[sel].mean(), np.ones(int(sel.sum()))])
        coef, *_ = np.linalg.lstsq(A, centres[sel, m], rcond=None)
        slopes.append(coef[0])
    return np.median(np.array(slopes), axis=0) if slopes else None


@dataclass(frozen=True)
class RestCorrections:
    """The base's travel from rest after :func:`rest_corrections` (F,) m, its rest level's
    standard uncertainty ``s0_unc`` (m), the pixel-locking fits of the rail coordinate
    (``locking``) and of the base heading (``heading``), the lossy video's ``codec`` offset and
    the standard uncertainty it adds to the velocity at separation ``codec_rate_unc`` (m/s);
    None where not applied."""

    travel: np.ndarray
    s0_unc: float
    locking: object = None
    heading: object = None
    codec: object = None
    codec_rate_unc: float = 0.0


def rest_corrections(t: np.ndarray, z: np.ndarray, heading: np.ndarray, s0: float, s0_unc: float, t0: float,
                     sep, rail_px: np.ndarray | None, keyframe_z: np.ndarray | None) -> RestCorrections:
    """The base's travel from its rest level ``s0`` (m; the mean of the rest frames of its rail
    coordinate ``z`` (F,) m, push start ``t0`` s, first separation estimate ``sep``) freed of
    what is the same in every rest frame, so that averaging them does not shrink it:

    - pixel locking: at rest every frame has one draw of the tracker's periodic error; while
      the base is pushed along the rail its markers sweep across pixels, and the error shows as
      a periodic function of the travel (``rail_px`` (2,) px/m: the base markers' image motion
      per metre, :func:`rail_pixels`). Fitted there (:func:`pipeline.track.events.locking`), it
      is taken out of the rest level; the base ``heading`` (F,) rad is fitted alike, for its
      rest value.
    - a lossy video's predicted frames show the moving base off where its keyframes and still
      pictures do (``keyframe_z`` (F,) m at the keyframes, NaN elsewhere; None: every frame
      stands on its own): the predicted frames in motion are put on the keyframes' footing,
      following the offset's drift where keyframes are dense (:mod:`pipeline.track.codec`).

    Without ``rail_px`` nothing is corrected and the rest level is allowed the moving fit's
    residual rms (what the error does as the body sweeps across pixels)."""
    travel = z - s0
    if rail_px is None:
        return RestCorrections(travel, math.hypot(s0_unc, sep.fit.sigma))
    phase = travel[:, None] * np.asarray(rail_px, float)[None, :]
    push = (t > t0) & (t < sep.t) & (np.hypot(*phase.T) > LOCKING_FROM_PX)
    lock_z = ev.locking(t, z, phase, push)
    lock_h = ev.locking(t, heading, phase, push)
    s0 -= lock_z.at_zero
    travel = z - s0
    s0_unc = math.hypot(s0_unc, lock_z.at_zero_unc)
    if keyframe_z is None:
        return RestCorrections(travel, s0_unc, lock_z, lock_h)
    per_px = 1.0 / float(np.hypot(*rail_px))  # m of travel per px
    moving = (t > t0) & (travel > LOCKING_FROM_PX * per_px)
    offset = inter_offset(t, z, keyframe_z, moving, UNMEASURED_PX * per_px, floor=lock_z.amplitude)
    d, _, u_d, u_d_rate = offset_curve(offset, t, CODEC_BANDWIDTH)
    # (a keyframe the frame-time decision took for a spike was filled from its predicted
    # neighbours: its own position is the one on the keyframes' footing)
    key = moving & np.isfinite(keyframe_z)
    on_keys = np.where(moving, z - d, z)
    on_keys[key] = keyframe_z[key]
    i_sep = int(np.argmin(np.abs(t - sep.t)))
    return RestCorrections(on_keys - s0, math.hypot(s0_unc, u_d[i_sep]), lock_z, lock_h, offset,
                           float(u_d_rate[i_sep]))


def rail_heading(t: np.ndarray, heading: np.ndarray, t_from: float, t_sep: float) -> tuple[float, float] | None:
    """The base's heading (rad) while the rail holds it, from its readings ``heading`` (F,) rad
    over ``t_from`` < t < ``t_sep`` (s; the push, short of separation, where the rail lets go of
    yaw): their mean and its standard uncertainty (the readings' autocorrelation held); None
    with fewer than :data:`RAIL_HEADING_FRAMES` readings.

    At rest every frame shows one draw of the tracker's error on the base markers, the same in
    every clip of a rig (the base rests at the same pixels); pushed along the rail they sweep
    across the pixels and the error averages out. The tracker's periodic (pixel-locking) model
    of that error took out part of it: on 172 bench clips' analyse inputs joint 2 (the base
    against the upper arm) read -1.3 to -9.7 mdeg on average per rig and writer (-4.2 +- 1.1 on
    the sparse rig's lossless seeds), -0.0 to -3.7 with the push's mean (rms 8.3 -> 6.3)."""
    inside = (t > t_from) & (t < t_sep)
    if np.count_nonzero(inside & np.isfinite(heading)) < RAIL_HEADING_FRAMES:
        return None
    f = ev.local_fit(t, np.where(inside, heading, np.nan), 0.5 * (t_from + t_sep), 0.5 * (t_sep - t_from), 0)
    return f.at(f.tc)


def held_rests(t: np.ndarray, changes: np.ndarray, joints: tuple[int, ...], t0: float, hf: int,
               half: float = HALF_JOINTS) -> dict:
    """Joints that friction holds from the push start ``t0`` (s) for at least
    :data:`HELD_REST`, from their changes (F, G-1) rad (smoothed over ``hf`` frames to tell):
    joint -> (its change while held, rad: the rest value's correction; standard uncertainty;
    the scatter over the held stretch of what the joint-change fit over +-``half`` (s) reads,
    rad: see :func:`pipeline.track.events.held_scatter`).

    Such a joint keeps its rest angle while its links already move across the pixels; there
    the tracker's error (pixel locking, a codec's) averages out, where every frame at rest
    shares one draw of it. The value is a straight line's where the held stretch is first
    looked at (``hf`` frames into the push; the smoothing reaches back to rest before), over the
    first half of the stretch (a joint that starts to slip slowly bends the line)."""
    out = {}
    dt = float(t[1] - t[0])
    for i, k in enumerate(joints):
        t_from = t0 + hf * dt
        t_move = ev.held_until(t, changes[:, i], t_from, HELD_SPAN, hf)
        if t_move - t0 >= HELD_REST:
            value, unc, _ = ev.held_value(t, changes[:, i], t_from, t0 + min(0.5 * (t_move - t0), HELD_MAX))
            if math.isfinite(value):
                scatter = ev.held_scatter(t, changes[:, i], value, t_from, min(t_move, float(t[-1])), half)
                out[k] = (value, unc, scatter if math.isfinite(scatter) else 0.0)
    return out


def held_span(scatter: float) -> float:
    """The span (rad) a held joint's smoothed angle may stray by and still count as held through
    separation: :data:`HELD_SPAN`, or :data:`HELD_SPAN_SLOW` times the tracker's slow error on
    the joint (``scatter`` rad, its readings' scatter while held) where that is larger."""
    return max(HELD_SPAN, HELD_SPAN_SLOW * scatter)


def held_change(t: np.ndarray, change: np.ndarray, t0: float, t_sep: float, half: float,
                cluster: np.ndarray | None = None, span: float = HELD_SPAN) -> tuple[float, float, float, float] | None:
    """A joint's change (F,) rad at the separation instant ``t_sep`` (s) where friction holds it
    from the push start ``t0`` (s) through ``t_sep``: (change, standard uncertainty, rad; the
    end of the stretch it is held for, s; the reading's weight against the local fit's, 0-1),
    or None where it is not held so long. The weight grows from 0 for a joint held until
    ``t_sep`` to 1 for one held through ``t_sep + half`` (the local fit's half window, the
    shortest that tells the joint is held there), so that a small change of the tracks does not
    switch a joint between the two readings (bench track s55, joint 6: +0.010 deg on the line,
    +0.038 on the local fit, as its smoothed angle left the span 2 ms before or after).

    Held joints keep their angle, and the tracker's error on their links' headings (the codec's
    on moving markers, above all) is all a local fit at separation would read: a straight line
    over the whole held stretch (from ``t0``, where the joint still is at its rest angle, to
    where its angle smoothed over :data:`HELD_THROUGH_SMOOTH` leaves ``span`` rad) averages
    that error over several times the frames (up to 550 against 100 on the benches' clips), and
    its change from ``t0`` to ``t_sep`` (its slope times the time between) needs no rest value.
    Its uncertainty holds the slope's (the
    keyframe intervals' shared errors held, ``cluster``), the change of the value with the
    stretch ended at ``t_sep + half`` (the shortest that tells the joint is held), and the
    tracker's slow error that the line cannot average: its residuals' rms smoothed over
    :data:`HELD_THROUGH_SMOOTH`."""
    dt = float(t[1] - t[0])
    hl = max(3, int(round(HELD_THROUGH_SMOOTH / dt)))
    t_end = min(ev.held_until(t, change, t0 + hl * dt, span, hl), float(t[np.isfinite(change)][-1]))
    if t_end <= t_sep:
        return None
    weight = min(1.0, (t_end - t_sep) / half)
    held = np.where(t > t0, change, np.nan)

    def line(t_to: float):
        return ev.local_fit(t, held, 0.5 * (t0 + t_to), 0.5 * (t_to - t0), 1, cluster=cluster)

    f = line(t_end)
    rate, rate_unc = f.at(t_sep, 1)
    value = rate * (t_sep - t0)
    # the value's change with the stretch cut to the shortest that tells the joint is held
    # through separation (t_sep + half; for a joint seen held less long, the stretch to t_sep)
    window = line(t_sep + half if t_end > t_sep + half else t_sep).at(t_sep, 1)[0] * (t_sep - t0) - value
    inside = (t > t0) & (t <= t_end)
    residuals = np.where(inside, held - (f.coef[0] + f.coef[1] * (t - f.tc)), np.nan)
    slow = float(np.sqrt(np.nanmean(ev.smooth(t, residuals, hl)[inside] ** 2)))
    return value, math.sqrt((rate_unc * (t_sep - t0)) ** 2 + window**2 + slow**2), t_end, weight


def separation_jump(am: ArmModel, groups, t: np.ndarray, sep, Q: np.ndarray, rates: np.ndarray,
                    rate_noise: np.ndarray, rate_floor: np.ndarray) -> tuple[float, float] | None:
    """The model's jump of the base's rail acceleration at separation (m/s^2, flight minus
    rail; :func:`pipeline.model.dynamics.separation_jump`) and its standard uncertainty, at
    the state measured at the first estimate ``sep`` of the crossing: the smoothed
    coordinates ``Q`` (F, nv) and the joints' ``rates`` (F, G-1) rad/s (a joint slides where
    its rate exceeds ``rate_floor`` (G-1,)). The uncertainty takes the rates' noise
    ``rate_noise`` (G-1,) through the model and :data:`JUMP_MODEL_REL` of the value for the
    model's inputs. None where the state is not measured there."""
    i = int(np.argmin(np.abs(t - sep.t)))
    q = Q[i]
    w = rates[i]
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(w)) and math.isfinite(sep.rate)):
        return None

    def model(w_):
        v = np.zeros(am.nv)
        v[1] = sep.rate
        for k, j in enumerate(groups.joints):
            v[am.joint_index(j)] = w_[k]
        return dynamics.separation_jump(am, q, v, [j for k, j in enumerate(groups.joints) if abs(w_[k]) > rate_floor[k]])

    value = model(w)
    # the rates' noise through the model (one-sided differences; a joint near its floor may flip
    # between sliding and held, which the difference then carries as well)
    spread = [(model(w + np.eye(len(w))[k] * rate_noise[k]) - value) for k in range(len(w))]
    return value, math.hypot(JUMP_MODEL_REL * abs(value), math.sqrt(sum(d * d for d in spread)))


@dataclass(frozen=True)
class Measurement:
    """Everything measured from one clip (SI).

    ``characteristics`` in the shared schema and ``uncertainty`` beside it (same keys as
    Characteristics' fields; joint dicts by joint number); ``t0`` the push start (s, frame
    time); ``signals``: arrays (F,) keyed by name (travel m, velocity m/s, joint changes rad,
    rates rad/s); ``initial_sidecar`` / ``initial_measured`` plane joint angles (rad) with
    ``initial_measured_unc``; ``extra``: the secondary estimates (angular velocity both
    ways, ...).
    """

    characteristics: Characteristics
    uncertainty: dict
    t0: float
    signals: dict
    joints: tuple[int, ...]
    initial_sidecar: np.ndarray | None
    initial_measured: np.ndarray
    initial_measured_unc: np.ndarray
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class VelocityFit:
    """The ejection velocity read from the travel: ``sep`` the crossing of the stroke with the
    model's jump over ``half`` (s) either side, ``fit`` the one the velocity is read from (the
    same) and ``wide`` the same over a window :data:`WIDER`; ``jump_samples`` the jump of the
    acceleration the travel alone gives (m/s^2, its standard uncertainty), ``tension`` its
    difference from the model's in standard deviations, ``weight`` the tension rule's
    (:func:`tension_weight`) and ``u_tension`` (m/s) what that adds; ``budget`` the velocity's
    standard uncertainty by source (m/s: the fit's noise, the codec's offset, the change with
    the window, the tension, the tracker's slow error), ``frames`` which frames were fitted
    ("all frames", or "its N keyframes"), ``other`` the fit not taken (None: there was no
    choice)."""

    sep: ev.Crossing
    fit: ev.Crossing
    wide: ev.Crossing
    half: float
    jump_samples: tuple[float, float]
    tension: float
    weight: float
    u_tension: float
    budget: dict
    frames: str = "all frames"
    other: "VelocityFit | None" = None

    @property
    def unc(self) -> float:
        """The velocity's standard uncertainty (m/s): the root sum square of its budget."""
        return math.sqrt(sum(u**2 for u in self.budget.values()))


def velocity_fit(t: np.ndarray, travel: np.ndarray, stroke: float, half: float, s0_unc: float,
                 jump: tuple[float, float] | None, codec_rate_unc: float = 0.0,
                 cluster: np.ndarray | None = None, frames: str = "all frames",
                 weight: float | None = None, free: ev.Crossing | None = None,
                 slow: float = 0.0, sticks: tuple = (), bend: tuple | None = None) -> VelocityFit:
    """The :class:`VelocityFit` of the base ``travel`` (F,) m at times ``t`` (F,) s crossing the
    ``stroke`` (m), over ``half`` (s) either side, with the model's acceleration ``jump``
    (m/s^2, standard uncertainty; None: none) and the codec offset's share of the velocity's
    uncertainty ``codec_rate_unc`` (m/s); ``cluster``: groups of samples sharing errors
    (:func:`pipeline.track.events.local_fit`); ``weight``: the tension rule's weight
    (:func:`tension_weight`) as another fit of the same motion found it (None: this fit's own);
    ``free``: the same crossing without the jump if already fitted; ``slow`` (m): the
    tracker's slow error level (:func:`slow_wander`), whose budget line is :data:`SLOW_FACTOR`
    times it over the half window the velocity is read from; ``sticks``: the travel's kinks
    where joints stick (:class:`StickKnot`), fitted with the model's jumps as priors; the
    change of the velocity when each instant moves by its uncertainty is the budget's
    ``stick`` line; ``bend``: the push's bend before separation (:func:`push_bend`)."""
    knots = _knots(sticks)
    if free is None:
        free = ev.crossing(t, travel, stroke, half, s0_unc, cluster=cluster, knots=knots, bend=bend)
    i_kink = free.fit.degree + 1  # the kink's jump of the second derivative is -2 x this coefficient
    jump_samples = (-2 * float(free.fit.coef[i_kink]), 2 * math.sqrt(max(float(free.fit.cov[i_kink, i_kink]), 0.0)))
    sep = ev.crossing(t, travel, stroke, half, s0_unc, jump=jump, cluster=cluster, knots=knots, bend=bend)
    # where the travel itself disagrees with the model's jump, something the fit does not model
    # acts near separation (a slow error in the positions, a joint's stick the tracker did not
    # see): the velocity's u then holds (a share of) the difference between the fits with and
    # without the model
    tension = (jump_samples[0] - jump[0]) / math.hypot(jump[1], jump_samples[1]) if jump is not None else 0.0
    if weight is None:
        weight = tension_weight(tension)
    u_tension = weight * abs(sep.rate - free.rate)
    # what a local fit cannot see in its own residuals (a slow error it absorbs, its model's
    # bias where joints stick near separation) shows as a change of the value with the window:
    # each value read from a local fit carries the change when its window is widened by half
    wide = ev.crossing(t, travel, stroke, WIDER * half, s0_unc, jump=jump, cluster=cluster, knots=knots,
                       bend=bend)
    # a stick's instant is measured from the joint's angle to a few ms: the velocity's larger
    # change when each moves by its uncertainty either way
    def moved(n: int, sign: float) -> float:
        shifted = _knots(sticks, n, sign * sticks[n].at_unc)
        return ev.crossing(t, travel, stroke, half, s0_unc, jump=jump, cluster=cluster, knots=shifted,
                           bend=bend).rate - sep.rate

    u_stick = math.sqrt(sum(max(abs(moved(n, -1.0)), abs(moved(n, 1.0))) ** 2 for n in range(len(sticks))))
    budget = dict(fit=sep.rate_unc, codec=codec_rate_unc, window=abs(wide.rate - sep.rate), tension=u_tension,
                  slow=SLOW_FACTOR * slow / half, stick=u_stick)
    return VelocityFit(sep, sep, wide, half, jump_samples, float(tension), float(weight), u_tension, budget,
                       frames)


def tension_weight(tension: float) -> float:
    """The tension rule's weight (0-1) for the model's jump ``tension`` standard deviations off
    the travel's own: 0 up to the first of :data:`JUMP_TENSION`, 1 from the second, linear
    between (a weight rather than a switch, so that a small effect on the fit stays small on
    the velocity)."""
    lo, hi = JUMP_TENSION
    return float(np.clip((abs(tension) - lo) / (hi - lo), 0.0, 1.0))


#: Keyframes in motion it takes to measure the offset of a relative heading's predicted frames
#: (fewer: not corrected, and no allowance made: the track bench's joint changes at a keyframe
#: every 250 frames are within 2u without one, a held joint's +0.03-0.05 deg at 1.3-1.8 u).
HEADING_KEYFRAMES = 6
#: From how long after the push start (s) the links count as moving for that offset.
HEADING_MOVING_AFTER = 0.010


def slow_push_min() -> float:
    """The shortest push (s from its start) whose rail-held stretch :func:`slow_wander` reads."""
    return SLOW_AFTER + 2 * 2 * SLOW_KERNEL_SIGMAS * SLOW_SMOOTH


def slow_wander(t: np.ndarray, x: np.ndarray, z: np.ndarray, t_from: float, t_to: float) -> float:
    """The tracker's slow error level (m) from the base's cross-rail coordinate ``x`` (F,) m at
    times ``t`` (F,) s between ``t_from`` and ``t_to`` (s), while the rail holds it still and the
    base moves along the rail coordinate ``z`` (F,) m: the residual about a straight line in
    ``z`` (a rail not quite along the table's z axis), smoothed by a Gaussian of standard
    deviation :data:`SLOW_SMOOTH` (where the kernel lies wholly inside the stretch; gaps
    interpolated), its standard deviation less what the frames' white noise leaves through the
    smoothing. NaN where the stretch is shorter than two kernels (+-3 standard deviations).
    Over a 0.28 s push it reads 0.6-1.0 of a slow error's rms at 6-9 Hz (0.3-1.0 at 4-6 Hz,
    by phase): the line in z and the kernel take the rest, and :data:`SLOW_FACTOR` is
    calibrated on what it reads.

    Why: a local fit of the travel averages the frames' own noise, not an error that wanders
    over tens of ms (a lossy codec's on moving markers: H.264 at crf 23 3-64 um, median 14,
    MPEG-4 up to 8 um, lossless footage up to 9 um, median 1), and the travel alone cannot tell
    such an error from the motion. Across the rail the motion is known: none."""
    t, x, z = (np.asarray(a, float) for a in (t, x, z))
    sel = (t > t_from) & (t < t_to) & np.isfinite(x) & np.isfinite(z)
    dt = float(t[1] - t[0]) if len(t) > 1 else math.inf
    h = int(math.ceil(SLOW_KERNEL_SIGMAS * SLOW_SMOOTH / dt)) if math.isfinite(dt) else 0
    if h < 1 or sel.sum() < 2 * (2 * h + 1):
        return math.nan
    A = np.column_stack([np.ones(sel.sum()), z[sel]])
    res = x[sel] - A @ np.linalg.lstsq(A, x[sel], rcond=None)[0]
    idx = np.flatnonzero(sel)
    filled = np.interp(t[idx[0]:idx[-1] + 1], t[sel], res)  # a marker lost for a few frames leaves a gap
    kernel = np.exp(-0.5 * (np.arange(-h, h + 1) * dt / SLOW_SMOOTH) ** 2)
    kernel /= kernel.sum()
    smoothed = np.convolve(filled, kernel, mode="valid")
    white = ev.noise_level(res)
    # the white noise's variance through the smoothing is its own times the kernel's sum of squares
    return math.sqrt(max(float(np.var(smoothed)) - float(kernel @ kernel) * white**2, 0.0))


def keyframe_footing(t: np.ndarray, headings: np.ndarray, key_headings: np.ndarray,
                     t0: float) -> tuple[np.ndarray, list]:
    """Group headings (F, G) rad (unwrapped) with a lossy video's predicted frames in motion put
    on its keyframes' footing, as :func:`rest_corrections` does for the travel: each relative
    heading's offset in the predicted frames against the keyframes (``key_headings`` (F, G)
    rad at the keyframes, NaN elsewhere; :func:`pipeline.track.codec.inter_offset`) taken out
    of the predicted frames after the push start ``t0`` (s) + :data:`HEADING_MOVING_AFTER`,
    where :data:`HEADING_KEYFRAMES` keyframes or more measure it; the keyframes keep their own
    values. Returns the headings and the offsets (G-1,) (:class:`~pipeline.track.codec.Offset`,
    rad; None where not measured). Why: the frames at rest (a keyframe's picture copied) stand on
    the keyframes' footing and the predicted frames in motion do not (MPEG-4 k12 at 2000
    frames/s: joint 4 +0.010 deg in the predicted frames; its change +0.011 -> +0.002 deg)."""
    headings = np.array(headings, float)
    key = np.all(np.isfinite(key_headings), axis=1)
    kh = headings + jt.wrap(np.asarray(key_headings, float) - headings)  # the same unwrapping
    rel, key_rel = np.diff(headings, axis=1), np.where(key[:, None], np.diff(kh, axis=1), np.nan)
    moving = t > t0 + HEADING_MOVING_AFTER
    offsets, shift = [], np.zeros(rel.shape[1])
    for k in range(rel.shape[1]):
        off = inter_offset(t, rel[:, k], key_rel[:, k], moving, 0.0)
        offsets.append(off if off.n >= HEADING_KEYFRAMES else None)
        shift[k] = off.value if off.n >= HEADING_KEYFRAMES else 0.0
    if not shift.any():
        return headings, offsets
    predicted = moving & ~key
    headings[predicted, 1:] -= np.cumsum(shift)[None, :]
    on = moving & key & np.all(np.isfinite(kh), axis=1)
    headings[on] = kh[on]
    return headings, offsets


def stick_instants(t: np.ndarray, changes: np.ndarray, joints: tuple[int, ...], t_from: float,
                   dt: float) -> dict[int, tuple[float, float]]:
    """The instants (s, standard uncertainty) at which the joints' changes ``changes`` (F, J)
    rad come to rest after ``t_from`` (s) (:func:`pipeline.track.events.stick_time`), by joint
    number; a joint that does not stick is absent."""
    sticks = {}
    half = max(HALF_STICK, 20 * dt)
    for i, k in enumerate(joints):
        s = ev.stick_time(t, changes[:, i], t_from, half)
        if s is not None:
            # the hinge's shape is not the joint's deceleration: the instant moves with the
            # window, and that change is part of its uncertainty (as for the local fits; on the
            # track bench's clips joint 2's 41 sticks within 0.1 s of separation: median error
            # 2.5 ms, 36 within 2u)
            s_wide = ev.stick_time(t, changes[:, i], t_from, WIDER * half,
                                   profile_half=WIDER * ev.STICK_PROFILE_HALF)
            shift = abs(s_wide[0] - s[0]) if s_wide is not None else 0.0
            sticks[k] = (s[0], math.hypot(s[1], shift))
    return sticks


#: A stick closer than this to separation (s; or three frames) is not fitted as a kink of its own.
KNOT_GAP = 0.003


@dataclass(frozen=True)
class StickKnot:
    """A kink of the base travel where ``joint`` sticks: its instant ``at`` (s) and that
    instant's standard uncertainty ``at_unc`` (s), the model's jump of the base's rail
    acceleration there ``jump`` (m/s^2) and its standard uncertainty ``jump_unc``, and of the
    rail jerk ``jerk`` (m/s^3; NaN: not fitted) with ``jerk_unc``."""

    joint: int
    at: float
    at_unc: float
    jump: float
    jump_unc: float
    jerk: float = math.nan
    jerk_unc: float = math.nan

    def knot(self, shift: float = 0.0) -> tuple:
        """The kink as :func:`pipeline.track.events.local_fit` takes it, its instant moved by
        ``shift`` (s)."""
        if math.isfinite(self.jerk):
            return (self.at + shift, self.jump, self.jump_unc, self.jerk, self.jerk_unc)
        return (self.at + shift, self.jump, self.jump_unc)


def _knots(sticks, moved: int = -1, shift: float = 0.0) -> tuple:
    """The :class:`StickKnot` ``sticks`` as local-fit knots, the one at index ``moved`` shifted
    by ``shift`` (s)."""
    return tuple(k.knot(shift if i == moved else 0.0) for i, k in enumerate(sticks))


def push_bend(am: ArmModel, groups, t: np.ndarray, t_sep: float, half: float, Q: np.ndarray, V: np.ndarray,
              rate_floor: np.ndarray, travel: np.ndarray) -> tuple[float, float, float, float] | None:
    """The model's bend of the base's rail acceleration over the ``half`` (s) of the push before
    separation ``t_sep`` (s), as priors on the travel fit's terms (t - t_sep)^4 and ^5
    (:func:`pipeline.track.events.local_fit`'s ``bend``): (c4, unc, c5, unc). The model's push
    (:func:`pipeline.model.dynamics.rail_push`) through the state measured at the frame nearest
    separation (smoothed coordinates ``Q`` (F, nv), rates ``V`` (F, nv), the joints sliding
    whose rate exceeds ``rate_floor`` (G-1,), the rail force at the ``travel`` (F,) m),
    integrated back over the window, is fitted by the cubic in time nearest it (least squares
    over the window) whose second and third derivatives the travel's fourth and fifth are.
    (Through each frame's own measured state instead, the states' noise bends it: attitude 1's
    c4 read -2.4..+1.9 against -0.53.) Where the state at separation is not measured, None."""
    i = int(np.argmin(np.abs(t - t_sep)))
    if not (np.all(np.isfinite(Q[i])) and np.all(np.isfinite(V[i])) and math.isfinite(travel[i])):
        return None
    sliding = [j for c, j in enumerate(groups.joints) if abs(V[i, am.joint_index(j)]) > rate_floor[c]]
    # the cubic nearest the model's acceleration over the window (least squares over the
    # whole stretch, by Gauss-Legendre quadrature: the cubic does not depend on a sample grid)
    x, w = np.polynomial.legendre.leggauss(BEND_NODES)
    tau = (x - 1.0) * half / 2  # s from separation, over -half..0
    acc = dynamics.rail_push(am, Q[i], V[i], sliding, float(travel[i]), tau + t_sep - t[i])
    if not np.all(np.isfinite(acc)):
        return None
    a3, a2, _, _ = np.polyfit(tau, acc, 3, w=np.sqrt(w))
    c4, c5 = float(a2 / 12), float(a3 / 20)
    return c4, BEND_MODEL_REL * abs(c4), c5, BEND_MODEL_REL * abs(c5)


#: Relative standard uncertainty of the model's bend of the push (push_bend): on the bench
#: clips' measured states at attitude 1 (43 clips) c4 -0.41..-0.55 and c5 +3.8..+4.2 against
#: the simulation's own -0.53 and +4.0; attitude 4's -1.24 and +4.44 against -1.33 and +4.36.
BEND_MODEL_REL = 0.3
#: Gauss-Legendre nodes over the window at which the model's push is evaluated for its cubic.
BEND_NODES = 8


def stick_knots(am: ArmModel, groups, t: np.ndarray, t_sep: float, half: float, sticks: dict, Q: np.ndarray,
                V: np.ndarray, rate_floor: np.ndarray, travel: np.ndarray, lead: float) -> tuple[StickKnot, ...]:
    """The base travel's kinks (:class:`StickKnot`) where joints stick within ``half`` (s) of
    separation ``t_sep`` (s), with the model's jump of the rail acceleration
    (:func:`pipeline.model.dynamics.stick_jump`; its uncertainty :data:`JUMP_MODEL_REL`), for
    the ``sticks`` ({joint: (instant, unc)} s) of joints seen sliding ``lead`` (s) before
    (their smoothed rate there above ``rate_floor`` (G-1,)), at the state measured at the
    instant (smoothed coordinates ``Q`` (F, nv), rates ``V`` (F, nv); the stopping joint's rate
    zero, its friction opposing the rate it had). On the rail (before ``t_sep``) under the
    rail force at the ``travel`` (F,) m there. A stick within :data:`KNOT_GAP` (or three
    frames) of separation is left to the separation's own kink."""
    gap = max(KNOT_GAP, 3 * float(t[1] - t[0]))
    out = []
    for k, (s, s_unc) in sorted(sticks.items()):
        if not gap <= abs(s - t_sep) < half:
            continue
        i = int(np.argmin(np.abs(t - s)))
        i_before = int(np.argmin(np.abs(t - (s - lead))))
        c, ji = groups.joints.index(k), am.joint_index(k)
        direction = V[i_before, ji]
        if not (np.all(np.isfinite(Q[i])) and np.all(np.isfinite(V[i])) and abs(direction) > rate_floor[c]):
            continue
        v = V[i].copy()
        v[ji] = 0.0
        sliding = [j for n, j in enumerate(groups.joints) if j != k and abs(v[am.joint_index(j)]) > rate_floor[n]]
        on_rail = s < t_sep
        force = am.arm.esd.force(float(travel[i])) if on_rail else 0.0
        value = dynamics.stick_jump(am, Q[i], v, sliding, k, direction, on_rail, force)
        rate = -am.arm.esd.rail_stiffness * v[1] if on_rail and force > 0 else 0.0  # the rail force's (N/s)
        jerk = dynamics.stick_jerk(am, Q[i], v, sliding, k, direction, on_rail, force, rate)
        out.append(StickKnot(k, float(s), float(s_unc), value, JUMP_MODEL_REL * abs(value), jerk,
                             JERK_MODEL_REL * abs(jerk)))
    return tuple(out)


def analyse(t: np.ndarray, poses: np.ndarray, am: ArmModel, q0: np.ndarray | None,
            push_clock: bool = False, rail_px: np.ndarray | None = None,
            keyframe_z: np.ndarray | None = None, keyframe_headings: np.ndarray | None = None) -> Measurement:
    """Measure a clip from its group poses (F, G, 3) at times ``t`` (F,) s; ``q0`` (n,) rad
    the attitude the sidecar states (None: measured from the frames at rest). ``push_clock``:
    the times are on the sidecar's clock, which starts at the push (t = 0), so the ejection
    time is the separation instant itself; otherwise it is counted from the measured start.
    ``rail_px`` (2,) px/m and ``keyframe_z`` (F,) m: see :func:`rest_corrections`;
    ``keyframe_headings`` (F, G) rad: the groups' headings at a lossy video's keyframes (NaN
    elsewhere), see :func:`keyframe_footing`.

    Separation (zero spring force) is when the base has travelled the spring stroke l from
    rest: the crossing of the tracked travel with the level l, by a local fit around it. The
    rest position is the mean of the pre-roll frames at rest; only when the clip has too few
    of them does it come from the push-start fit (whose model of the push is approximate).

    Raises ValueError if the base never moves by the spring stroke (no ejection in the clip).
    """
    stroke = am.arm.esd.compression
    dt = float(t[1] - t[0])
    base = poses[:, 0]
    start = ev.motion_start(t, base[:, 1], stroke)
    t0 = start.t0
    rest_z = ev.rest_level(t, base[:, 1], t0, max(REST_MARGIN, 3 * dt) + 3 * start.t0_unc_white)
    s0, s0_unc = rest_z if rest_z is not None else (start.s0, start.s0_unc)
    travel = base[:, 1] - s0
    half_sep = max(HALF_SEPARATION, 12 * dt)
    sep = ev.crossing(t, travel, stroke, half_sep, s0_unc)
    headings = np.column_stack([unwrap_headings(poses[:, g, 2]) for g in range(poses.shape[1])])
    rc = rest_corrections(t, base[:, 1], headings[:, 0], s0, s0_unc, t0, sep, rail_px, keyframe_z)
    travel, s0_unc = rc.travel, rc.s0_unc
    heading_offsets = [None] * (headings.shape[1] - 1)
    if keyframe_headings is not None:
        headings, heading_offsets = keyframe_footing(t, headings, keyframe_headings, t0)

    rel = np.diff(headings, axis=1)
    half_rest = max(HALF_REST, 20 * dt)
    rest = np.array([ev.rest_value(t, rel[:, k], t0, half_rest) for k in range(rel.shape[1])])
    # the rail holds the base's heading from rest to separation: its rest value is the push's
    # mean, where the markers sweep across the pixels (the frames at rest share one draw of the
    # tracker's error; every clip of a rig has the base at rest at the same pixels)
    on_rail = rail_heading(t, headings[:, 0], t0 + 2 * max(REST_MARGIN, 3 * dt), sep.t) if len(rest) else None
    rail = None  # (the frames at rest's offset from it, its uncertainty; rad)
    if on_rail is not None:
        rail = (ev.rest_value(t, headings[:, 0], t0, half_rest)[0] - on_rail[0], on_rail[1])
        # the first joint's rest value holds the base heading's rest error with a minus sign
        rest[0, 0] += rail[0]
        rest[0, 1] = math.hypot(rest[0, 1], rail[1])
    elif rc.heading is not None and len(rest):
        rest[0, 0] += rc.heading.at_zero
        rest[0, 1] = math.hypot(rest[0, 1], rc.heading.at_zero_unc)
    rest_pose = np.array([[ev.rest_value(t, poses[:, g, c], t0, half_rest)[0] for c in range(3)]
                          for g in range(poses.shape[1])])
    rest_pose[:, 2] = jt.wrap(rest_pose[:, 2])

    # the attitude: the sidecar's, or the frames' own; plane joints always measured too
    q_frames, _ = jt.attitude_from_poses(am, rest_pose, held_guess=q0)
    q_att = np.asarray(q0, float) if q0 is not None else q_frames
    groups = jt.groups_at(am, q_att)
    measured_plane = jt.attitude_from_rest(groups, rest[:, 0], am)
    changes = jt.joint_changes(headings, groups, rest[:, 0])

    # rates (smoothed) and their white-noise level
    hf = max(3, int(round(HALF_SMOOTH / dt)))
    rates = np.column_stack([ev.smooth(t, changes[:, i], hf, deriv=1) for i in range(changes.shape[1])])
    sigma = np.array([ev.noise_level(changes[:, i]) for i in range(changes.shape[1])])
    rate_noise = sigma * math.sqrt(3.0 / (hf * (hf + 1) * (2 * hf + 1))) / dt
    rate_floor = np.maximum(6 * rate_noise, math.radians(0.02))

    half = max(HALF_JOINTS, 12 * dt)  # the joint-change fits' half window (s)
    held = held_rests(t, changes, groups.joints, t0, hf, half)
    for i, k in enumerate(groups.joints):
        if k in held:
            rest[i] = (rest[i, 0] + groups.signs[i] * held[k][0], held[k][1])
    if held:
        measured_plane = jt.attitude_from_rest(groups, rest[:, 0], am)
        changes = jt.joint_changes(headings, groups, rest[:, 0])

    # the whole arm's smoothed coordinates (for the model: the jump at separation, the momentum)
    smooth_base = np.column_stack([ev.smooth(t, x, hf) for x in (poses[:, 0, 0], poses[:, 0, 1], headings[:, 0])])
    smooth_changes = np.column_stack([ev.smooth(t, changes[:, i], hf) for i in range(changes.shape[1])])
    Q = jt.coordinates(groups, smooth_base, smooth_changes, am)

    # a lossy video's predicted frames share their errors within a keyframe interval (the
    # codec's motion compensation drifts from one keyframe to the next): the travel's fits
    # are told the intervals, so that their uncertainty holds the intervals' scatter
    interval = np.cumsum(np.isfinite(keyframe_z)) if keyframe_z is not None else None
    free = ev.crossing(t, travel, stroke, half_sep, s0_unc, cluster=interval)
    # the base's acceleration jumps at separation (the rail lets go of x and yaw): the model
    # predicts the jump from the state there, a prior that frees the velocity fit of a term
    jump = separation_jump(am, groups, t, free, Q, rates, rate_noise, rate_floor)
    # ... and again where a joint sticks within the window (joint 2 12-46 ms after separation
    # at the paper's attitudes, a jump of +0.06 to +0.17 m/s^2 beside the separation's -0.07 to
    # -0.26): each is a further kink of the travel, with the model's jump there as its prior
    V = np.zeros_like(Q)
    V[:, :3] = np.column_stack([ev.smooth(t, x, hf, deriv=1) for x in (poses[:, 0, 0], poses[:, 0, 1], headings[:, 0])])
    for i, k in enumerate(groups.joints):
        V[:, am.joint_index(k)] = rates[:, i]
    sticks = stick_instants(t, changes, groups.joints, free.t - half_sep, dt)
    knots = stick_knots(am, groups, t, free.t, half_sep, sticks, Q, V, rate_floor, travel, hf * dt)
    # ... and the push's acceleration bends as the springs ease off (its fourth and fifth
    # derivatives, which a cubic before separation lacks): the model's bend is a prior there
    bend = push_bend(am, groups, t, free.t, half_sep, Q, V, rate_floor, travel)
    if knots or bend is not None:
        free = ev.crossing(t, travel, stroke, half_sep, s0_unc, cluster=interval, knots=_knots(knots), bend=bend)
    # the tracker's slow error, from the base's wander across the rail while the rail holds it
    # (NaN where the push is too short to read it: no allowance, and the record says so)
    wander = slow_wander(t, base[:, 0], base[:, 1], t0 + SLOW_AFTER, free.t)
    slow_level = wander if math.isfinite(wander) else 0.0
    vel = velocity_fit(t, travel, stroke, half_sep, s0_unc, jump, rc.codec_rate_unc, interval, free=free,
                       slow=slow_level, sticks=knots, bend=bend)
    sep = vel.sep
    t_r = sep.t
    wide = vel.wide  # the separation instant's fit with its window widened
    # ... and its keyframes alone, each coded on its own (their errors independent): where
    # keyframes are dense they may read the velocity better than all frames do. Whether the
    # model's jump is in tension with the travel is all frames' finding (the keyframes alone
    # see too little of a joint sticking near separation)
    if keyframe_z is not None:
        keys = np.isfinite(keyframe_z) & (np.abs(t - t_r) <= vel.half)
        if keys.sum() >= KEYFRAME_FIT_MIN:
            try:
                on_keys = velocity_fit(t, np.where(np.isfinite(keyframe_z), travel, np.nan), stroke, half_sep,
                                       s0_unc, jump, 0.0, None, f"its {int(keys.sum())} keyframes", vel.weight,
                                       slow=slow_level, sticks=knots, bend=bend)
            except ValueError:  # too few keyframes in one of its windows: no choice to make
                on_keys = None
            if on_keys is not None and on_keys.unc < vel.unc:
                vel = replace(on_keys, other=vel)
    v_fit, v_half = vel.fit, vel.half

    i_sep = int(np.flatnonzero(np.isfinite(travel) & (travel >= stroke))[0])
    change_sep, change_sep_unc = {}, {}
    held_through = {}
    for i, k in enumerate(groups.joints):
        f = ev.local_fit(t, changes[:, i], t[i_sep], half, 3, kink=True, cluster=interval)
        value, unc = f.at(t_r)
        rate, _ = f.at(t_r, 1)
        window = ev.local_fit(t, changes[:, i], t[i_sep], WIDER * half, 3, kink=True, cluster=interval).at(t_r)[0] - value
        # the rest heading's pixel-locking error, as for the travel (see above); a held joint
        # also shows the tracker's slow error that the fit cannot average (its readings' scatter
        # while held), which a moving joint hides in its motion
        slow = held[k][2] if k in held else 0.0
        codec_u = heading_offsets[i].unc if heading_offsets[i] is not None else 0.0
        change_sep[k] = value
        change_sep_unc[k] = math.sqrt(unc**2 + rest[i, 1] ** 2 + f.sigma**2 + (rate * sep.t_unc) ** 2 + window**2
                                      + slow**2 + codec_u**2)
        # a joint held through separation: a straight line over the held stretch reads its
        # change, where it agrees with the local fit (a slow creep it missed would not), with
        # the weight of how long after separation it is seen held (see held_change)
        span = held_span(held[k][2]) if k in held else HELD_SPAN
        line = held_change(t, changes[:, i], t0, t_r, half, interval, span)
        if line is not None:
            u_local = math.sqrt(unc**2 + f.sigma**2 + window**2)
            if abs(line[0] - value) <= 2 * math.hypot(line[1], u_local):
                w = line[3]
                u_line = math.hypot(line[1], line[0] / (t_r - t0) * sep.t_unc)
                mixed = w * line[0] + (1 - w) * value
                # a mixture's spread: each reading's, and the readings' difference between them
                u_mixed = math.sqrt(w * u_line**2 + (1 - w) * change_sep_unc[k] ** 2 + w * (1 - w) * (line[0] - value) ** 2)
                change_sep[k], change_sep_unc[k] = mixed, u_mixed
                held_through[k] = (mixed, u_mixed, line[2], w, span)

    velocity = ev.smooth(t, travel, hf, deriv=1)
    t_end = float(t[np.isfinite(travel)][-1])
    moving_at_end = [k for i, k in enumerate(groups.joints)
                     if np.nanmax(np.abs(rates[t > t_end - STABLE_CONFIRM, i]), initial=0.0) > rate_floor[i]]
    stable_time = stable_unc = None
    change_stable = change_stable_unc = None
    if sticks and not moving_at_end:
        k_last = max(sticks, key=lambda k: sticks[k][0])
        stable_time, stable_unc = sticks[k_last]
        if stable_time < t_end - STABLE_CONFIRM:
            change_stable, change_stable_unc = {}, {}
            for i, k in enumerate(groups.joints):
                late = (t >= stable_time + 0.01) & np.isfinite(changes[:, i])
                change_stable[k] = float(np.mean(changes[late, i]))
                change_stable_unc[k] = math.sqrt(sigma[i] ** 2 / max(late.sum(), 1) + rest[i, 1] ** 2)
        else:
            stable_time = stable_unc = None

    # whole-arm motion after separation: angular momentum about the centre of mass
    after = (t > t_r + 2 * hf * dt) & np.all(np.isfinite(Q), axis=1) & np.all(np.isfinite(V), axis=1)
    L, vcom = jt.centroidal_series(am, Q[after], V[after])
    n_eff = max(after.sum() / (2 * hf + 1), 1.0)
    final = int(np.flatnonzero(after)[-1]) if stable_time is None else int(np.argmin(np.abs(t - stable_time - 0.01)))
    inertia = jt.locked_inertia(am, Q[final])
    w_momentum = float(np.mean(L)) / inertia
    w_momentum_unc = float(np.std(L)) / math.sqrt(n_eff) / inertia
    vc = np.mean(vcom, axis=0)
    stable_velocity = float(np.hypot(*vc))
    stable_velocity_unc = float(np.sqrt(np.sum(np.var(vcom, axis=0)) / n_eff))

    w_slope = w_slope_unc = None
    if stable_time is not None:
        late = t >= stable_time + 0.01
        w_slope, w_slope_unc = ev.slope(t[late], [headings[late, g] for g in range(headings.shape[1])])
    if w_slope is not None:
        w, w_unc = w_slope, w_slope_unc
    else:
        w, w_unc = w_momentum, w_momentum_unc

    # the ejection clock: the sidecar's (starts at the push) or the measured push start
    origin, origin_unc = (0.0, 0.0) if push_clock else (t0, start.t0_unc)
    ch = Characteristics(ejection_time=t_r - origin, ejection_velocity=v_fit.rate,
                         joint_change_at_separation=change_sep, stable_time=None if stable_time is None else stable_time - origin,
                         joint_change_at_stable=change_stable, stable_velocity=stable_velocity, angular_velocity=w)
    budget_v = vel.budget
    unc = dict(ejection_time=math.sqrt(sep.t_unc**2 + origin_unc**2 + (wide.t - sep.t) ** 2),
               ejection_velocity=vel.unc,
               joint_change_at_separation=change_sep_unc,
               stable_time=None if stable_time is None else math.hypot(stable_unc, origin_unc),
               joint_change_at_stable=change_stable_unc, stable_velocity=stable_velocity_unc, angular_velocity=w_unc)
    signals = {"travel": travel, "velocity": velocity}
    for i, k in enumerate(groups.joints):
        signals[f"joint{k}"] = q_att[k - 1] + changes[:, i]
        signals[f"joint{k}_change"] = changes[:, i]  # from the rest value the tracker measured
        signals[f"joint{k}_rate"] = rates[:, i]
    extra = dict(angular_velocity_momentum=(w_momentum, w_momentum_unc),
                 angular_velocity_slope=(w_slope, w_slope_unc), locked_inertia=inertia,
                 push_start=(t0, start.t0_unc), separation=(t_r, sep.t_unc), rest_travel=(s0, s0_unc),
                 push_clock=push_clock, separation_jump=jump, separation_jump_samples=vel.jump_samples,
                 separation_jump_tension=(vel.tension, vel.u_tension), velocity_window=v_half,
                 velocity_budget=budget_v, velocity_fit=vel, slow_wander=wander,
                 pixel_locking=rc.locking, heading_locking=rc.heading, codec_offset=rc.codec,
                 heading_offsets={k: o for k, o in zip(groups.joints, heading_offsets) if o is not None},
                 stick_times={k: v for k, v in sticks.items()}, stick_knots=knots, push_bend=bend, held_rest=held,
                 held_through=held_through, rail_heading=rail,
                 attitude_from_frames=q_frames)
    return Measurement(ch, unc, t0, signals, groups.joints,
                       None if q0 is None else np.asarray(q0, float)[[k - 1 for k in groups.joints]],
                       measured_plane, rest[:, 1], extra)


def rate_change(t: np.ndarray, travel: np.ndarray, delta: np.ndarray, stroke: float, half: float,
                jump: tuple[float, float] | None = None, sticks: tuple = (), bend: tuple | None = None) -> float:
    """How far (m/s) the ejection velocity read from ``travel`` (F,) m at times ``t`` (F,) s
    (the crossing of the spring ``stroke`` m over +-``half`` s with the ``jump`` prior and the
    kinks of the joints' ``sticks`` (:func:`stick_knots`) and the push's ``bend``
    (:func:`push_bend`), as in :func:`analyse`) moves when the
    travel is read as ``travel + delta`` (F,) m instead: the other reading minus this one; NaN
    where the other reading has no crossing to fit."""
    knots = _knots(sticks)
    try:
        other = ev.crossing(t, travel + delta, stroke, half, jump=jump, knots=knots, bend=bend).rate
    except ValueError:  # it never reaches the level, or too few samples around it
        return math.nan
    return float(other - ev.crossing(t, travel, stroke, half, jump=jump, knots=knots, bend=bend).rate)


def lost_capture_rates(t: np.ndarray, travel: np.ndarray, stroke: float, half: float, after: np.ndarray,
                       jump: tuple[float, float] | None = None, sticks: tuple = (),
                       bend: tuple | None = None) -> np.ndarray:
    """How far (m/s) the ejection velocity read from ``travel`` (F,) m at times ``t`` (F,) s
    (the crossing of the spring ``stroke`` m, fitted over +-``half`` s with the ``jump`` prior,
    the joints' ``sticks`` and the push's ``bend``, as in :func:`analyse`) would be off were one capture lost
    unseen just before each of the indices ``after`` (n,): the frames from there on were then
    taken a frame later than ``t`` says, so the fit is redone on the times so moved, and the
    change is the value read minus that one (n,). Zero for a place outside the window (a capture lost before it moves every
    sample alike)."""
    out = np.zeros(len(after))
    if not len(after):
        return out
    dt = float(t[1] - t[0])
    knots = _knots(sticks)
    read = ev.crossing(t, travel, stroke, half, jump=jump, knots=knots, bend=bend)
    for i, b in enumerate(np.asarray(after, int)):
        if abs(t[b] - read.t) < half:
            moved = t + dt * (np.arange(len(t)) >= b)
            out[i] = read.rate - ev.crossing(moved, travel, stroke, half, jump=jump, knots=knots, bend=bend).rate
    return out
