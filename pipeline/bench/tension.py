"""How far the travel's own acceleration jump at separation sits from the model's on a perfect
clip: the tension rule's baseline (an experiment on the simulation, no video).

For each attitude and frame rate the simulation's base travel is read as the tracker reads a
clip's (``measure.velocity_fit`` over its usual window, the stick kinks at the simulation's own
stick instants with its own jumps of the acceleration and the jerk as priors, the push's bend
from the model at the simulated state at separation (``measure.push_bend``), the separation
jump the simulation's own at 12 %):

- ``misread``: the travel's own jump (the fit without the model's prior) minus the simulated
  jump (m/s^2), on the noise-free travel; ``cubic``: the same without the bend and the jerks
  (the one-kink cubic of sessions 15 and before);
- ``u``, ``tension``, ``over 1``: the jump's standard uncertainty, the mean tension and the
  share of draws beyond one deviation with :data:`NOISE` of white noise on the travel
  (:data:`DRAWS` draws);
- ``v`` : the noise-free velocity's error (%);
- ``jerk jump``: the jump of the base's rail jerk (m/s^3) where a joint sticks within the
  window (simulation, one-sided differences), which the fit's kinks do not carry.

Run: ``pipeline bench tension``.
"""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from pipeline.common.console import table
from pipeline.model import dynamics, simulate
from pipeline.model.data import DEFAULT_ATTITUDES, load_attitudes, load_manipulator
from pipeline.track import joints, measure

__all__ = ["bench", "DRAWS", "NOISE", "RATES"]

#: White noise (m) on the travel, and draws of it per attitude and rate.
NOISE = 10e-6
DRAWS = 200
#: Frame rates (frames/s).
RATES = (1000.0, 500.0)
#: Step (s) of the one-sided differences of the simulated rate.
STEP = 1e-6
#: Span (s) of the one-sided differences of the simulated acceleration (the jerk).
JERK_SPAN = 2e-3


def _acceleration(sim, at: float) -> float:
    """The simulated base's rail acceleration (m/s^2) at ``at`` (s; central difference)."""
    s = sim.sample(np.array([at - STEP, at + STEP]))
    return float((s.v[1, 1] - s.v[0, 1]) / (2 * STEP))


def _jump(sim, at: float) -> float:
    """The simulated rail acceleration's jump (m/s^2, after minus before) at ``at`` (s)."""
    s = sim.sample(at + STEP * np.array([-2.0, -1.0, 1.0, 2.0]))
    return float((s.v[3, 1] - s.v[2, 1] - s.v[1, 1] + s.v[0, 1]) / STEP)


def _jerk_jump(sim, at: float) -> float:
    """The simulated rail jerk's jump (m/s^3, after minus before) at ``at`` (s)."""
    near, far = 1e-4, JERK_SPAN
    after = (_acceleration(sim, at + far) - _acceleration(sim, at + near)) / (far - near)
    before = (_acceleration(sim, at - near) - _acceleration(sim, at - far)) / (far - near)
    return after - before


def _bend(am, sim, q_joints, t: np.ndarray, half: float):
    """The model's bend of the push (measure.push_bend) at the simulated state (no noise)."""
    groups = joints.groups_at(am, q_joints)
    s = sim.sample(t)
    floor = np.full(len(groups.joints), 1e-9)
    return measure.push_bend(am, groups, t, sim.separation_time, half, s.q, s.v, floor, s.travel)


def bench() -> dict:
    arm = load_manipulator()
    am = dynamics.build(arm)
    stroke = arm.esd.compression
    rng = np.random.default_rng(1)
    rows, out = [], {}
    attitudes = load_attitudes(DEFAULT_ATTITUDES, arm)
    bar = tqdm(total=len(attitudes) * len(RATES), desc="tension", unit="case")
    for name, att in attitudes.items():
        sim = simulate.simulate(am, att.q, t_max=1.0)
        ts = sim.separation_time
        jump = _jump(sim, ts)
        v_true = sim.characteristics.ejection_velocity
        sticks = [(t, int(d.split()[1])) for t, d in sim.events
                  if d.endswith("sticks") and measure.KNOT_GAP <= abs(t - ts) < 0.1]
        knots = tuple(measure.StickKnot(j, t, 1e-3, _jump(sim, t), measure.JUMP_MODEL_REL * abs(_jump(sim, t)),
                                        _jerk_jump(sim, t), measure.JERK_MODEL_REL * abs(_jerk_jump(sim, t)))
                      for t, j in sticks)
        plain = tuple(measure.StickKnot(k.joint, k.at, k.at_unc, k.jump, k.jump_unc) for k in knots)
        prior = (jump, measure.JUMP_MODEL_REL * abs(jump))
        for fps in RATES:
            dt = 1.0 / fps
            t = np.arange(0.0, ts + 0.3, dt)
            travel = sim.sample(t).travel
            half = max(measure.HALF_SEPARATION, 12 * dt)
            bend = _bend(am, sim, att.q, t, half)
            clean = measure.velocity_fit(t, travel, stroke, half, 0.0, prior, weight=0.0, sticks=knots, bend=bend)
            cubic = measure.velocity_fit(t, travel, stroke, half, 0.0, prior, weight=0.0, sticks=plain)
            noisy = [measure.velocity_fit(t, travel + rng.normal(0.0, NOISE, len(t)), stroke, half, 0.0, prior,
                                          weight=0.0, sticks=knots, bend=bend) for _ in range(DRAWS)]
            tension = np.array([f.tension for f in noisy])
            misread = clean.jump_samples[0] - jump
            out[(name, fps)] = dict(misread=misread, cubic=cubic.jump_samples[0] - jump, tension=float(tension.mean()))
            rows.append([name, f"{fps:.0f}", f"{jump:+.3f}", f"{misread:+.3f}", f"{cubic.jump_samples[0] - jump:+.3f}",
                         f"{np.mean([f.jump_samples[1] for f in noisy]):.3f}", f"{tension.mean():+.2f}",
                         f"{np.mean(np.abs(tension) > 1):.2f}", f"{100 * (clean.sep.rate / v_true - 1):+.3f}",
                         ", ".join(f"j{j} {1e3 * (s - ts):+.0f} ms {_jerk_jump(sim, s):+.2f}" for s, j in sticks)])
            bar.update()
    bar.close()
    print(table(["attitude", "fps", "sim jump m/s2", "misread m/s2", "cubic m/s2", "u m/s2", "tension", "over 1", "v %",
                 "stick: jerk jump m/s3"], rows,
                title=f"the travel's own jump at separation on the simulated travel (+{1e6 * NOISE:.0f} um noise, "
                      f"{DRAWS} draws)"))
    return out


if __name__ == "__main__":
    bench()
