"""Input uncertainty of the model's predictions: parameters as data, Monte Carlo propagation
through the theory and the simulation (JCGM 101), numerical uncertainty, sensitivity.

The pieces, each a small function over frozen data:

- :func:`load_uncertainties` reads ``model/uncertainty.toml`` (every lab-measured parameter
  with a standard uncertainty, a distribution and the assumption behind it), applies the
  overrides (B and u(B) from ``pipeline calibrate``, the initial joint angles' uncertainty
  from the tracker) and returns :class:`Inputs`: the nominal arm, the attitude and one
  :class:`Parameter` per uncertain quantity, all SI.
- :meth:`Inputs.apply` builds the perturbed :class:`~pipeline.model.data.Manipulator` for one
  sample (``dataclasses.replace``); :func:`evaluate` runs theory and simulation on it.
- :func:`monte_carlo` draws seeded Latin hypercube (or scrambled Sobol) samples in batches and
  evaluates them on an executor (:class:`pipeline.executor.Executor`, Dask; anything with an
  ordered ``map``); with no fixed sample count
  it stops when the means and standard uncertainties of the chosen quantities are stable to
  ``n_dig`` significant digits (JCGM 101 clause 7.9, :func:`jcgm_stable`). Batch ``r`` is drawn
  from the seed sequence (seed, r), the model is deterministic and results are gathered in
  order, so the result does not depend on the number of workers. Given the sensitivity
  coefficients, the first-order model serves as a control variate for the means and standard
  uncertainties (its variance sum (c_i u_i)^2 is known exactly), so they settle to 2 digits in
  far fewer samples when the model is near-linear; the spread is still measured per batch.
- :func:`numerical_uncertainty`: u_num of the theory from halving its step dt, of the
  simulation from tightening the integrator tolerances 100-fold.
- :func:`sensitivity_coefficients` (central differences over +-1 u, first-order
  propagation) and :func:`sobol_indices` (SALib, grouped variance-based indices);
  :func:`sensitivity_figure` draws either.
- :func:`propagate` runs the whole study for one attitude; :func:`pipeline.validation.validate`
  turns it and a measurement into Table IV in ASME V&V 20 form.

Units: SI inside (m, kg, kg m^2, N/m, N m, N m s/rad, rad, s); every table converts to the
edge units named by its ``unit`` column.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Iterable, Mapping, Protocol, Sequence

import numpy as np
import pandas as pd

from pipeline.common import DEG, MM, PROJECT_ROOT, TomlTable, read_toml
from pipeline.errors import InputError, PipelineError
from pipeline.model import dynamics
from pipeline.model import simulate as sim
from pipeline.model import theory
from pipeline.model.data import Manipulator
from pipeline.model.results import Characteristics

__all__ = [
    "DEFAULT_UNCERTAINTY", "DISTRIBUTIONS", "MODELS", "Parameter", "Inputs", "Numerics", "MCSettings",
    "MonteCarloResult", "NumericalStudy", "Sensitivity", "SobolResult", "UncertaintyStudy",
    "load_uncertainties", "joints_unc_from_measured", "quantities", "flatten", "standard_ppf",
    "unit_samples", "sample_values", "evaluate", "jcgm_tolerance", "jcgm_spread", "jcgm_stable", "monte_carlo",
    "numerical_uncertainty", "sensitivity_coefficients", "sobol_indices", "sensitivity_figure",
    "propagate", "Quantity", "MapExecutor", "input_table", "prediction_table", "study_text", "study_json",
]

#: The parameter uncertainties beside the model file.
DEFAULT_UNCERTAINTY = PROJECT_ROOT / "model" / "uncertainty.toml"
#: Distributions a parameter may have; ``u`` is always the standard deviation.
DISTRIBUTIONS = ("normal", "uniform", "triangular")
#: The models propagated, in this order along the model axis of every array.
MODELS = ("theory", "simulation")


# --------------------------------------------------------------------------------------------
# parameters


@dataclass(frozen=True)
class Parameter:
    """One uncertain model input (SI).

    ``name`` e.g. ``esd.stiffness_per_spring``, ``body.link2.centroid_x``, ``joint4.q0``;
    ``kind`` what it sets (``stiffness``, ``compression``, ``static``, ``coulomb``, ``damping``,
    ``mass``, ``centroid``, ``inertia`` (a factor on the tensor, nominal 1), ``q0``);
    ``index`` the body (0 = base) or joint number and, for a centroid, the component;
    ``nominal`` and ``u`` (standard uncertainty) in SI; ``unit``/``scale`` the edge unit and
    edge units per SI unit; ``group`` for grouped sensitivity; ``source`` where ``u`` came from
    (file and field, ``override`` or ``tracker``); ``assumption`` the file's note."""

    name: str
    kind: str
    index: tuple[int, ...]
    nominal: float
    u: float
    distribution: str
    unit: str
    scale: float
    group: str
    source: str
    assumption: str = ""


@dataclass(frozen=True)
class Inputs:
    """The arm with its nominal values, the attitude ``q0`` (rad, one per joint) and the
    uncertain parameters. Parameters with u = 0 stay at their nominal value."""

    arm: Manipulator
    q0: tuple[float, ...]
    parameters: tuple[Parameter, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)

    @property
    def nominal(self) -> np.ndarray:
        """Nominal values (SI), one per parameter."""
        return np.array([p.nominal for p in self.parameters], float)

    @property
    def u(self) -> np.ndarray:
        """Standard uncertainties (SI), one per parameter."""
        return np.array([p.u for p in self.parameters], float)

    @property
    def active(self) -> tuple[int, ...]:
        """Indices of the parameters with u > 0 (the sampled ones)."""
        return tuple(i for i, p in enumerate(self.parameters) if p.u > 0)

    def only(self, *patterns: str) -> "Inputs":
        """A copy in which only the parameters matching ``patterns`` (names, ``*`` wildcards)
        keep their uncertainty; the rest are exact (u = 0). For footage rendered from the
        model file itself, where only a deliberately wrong parameter (B) is uncertain, and for
        one-parameter studies."""
        from fnmatch import fnmatchcase

        return replace(self, parameters=tuple(
            p if any(fnmatchcase(p.name, pat) for pat in patterns) else replace(p, u=0.0)
            for p in self.parameters))

    def apply(self, values: Sequence[float]) -> tuple[Manipulator, np.ndarray]:
        """The arm and attitude (rad) with ``values`` (SI, one per parameter) in place of the
        nominal ones. Friction terms are clipped at 0; a non-positive mass or inertia factor
        raises PipelineError."""
        values = np.asarray(values, float)
        if values.shape != (len(self.parameters),):
            raise PipelineError(f"uncertainty: expected {len(self.parameters)} parameter values, "
                                f"got shape {values.shape}")
        arm = self.arm
        esd, fr = arm.esd, arm.friction
        q0 = np.array(self.q0, float)
        stiffness, compression = esd.stiffness, esd.compression
        friction = {"static": fr.static, "coulomb": fr.coulomb, "damping": fr.damping}
        mass = [b.mass for b in arm.bodies]
        centroid = [b.centroid.astype(float).copy() for b in arm.bodies]
        inertia = [1.0] * len(arm.bodies)
        for p, v in zip(self.parameters, values):
            if p.kind == "stiffness":
                stiffness = v
            elif p.kind == "compression":
                compression = v
            elif p.kind in friction:
                friction[p.kind] = max(v, 0.0)
            elif p.kind == "mass":
                mass[p.index[0]] = v
            elif p.kind == "centroid":
                centroid[p.index[0]][p.index[1]] = v
            elif p.kind == "inertia":
                inertia[p.index[0]] = v
            elif p.kind == "q0":
                q0[p.index[0] - 1] = v
            else:  # pragma: no cover - constructed only by this module
                raise PipelineError(f"uncertainty: unknown parameter kind {p.kind!r}")
        if not (stiffness > 0 and compression > 0):
            raise PipelineError(f"uncertainty: sampled spring stiffness {stiffness} N/m or "
                                f"compression {compression} m is not positive")
        bodies = []
        for b, m, c, s in zip(arm.bodies, mass, centroid, inertia):
            if not (m > 0 and s > 0):
                raise PipelineError(f"uncertainty: sampled mass {m} kg or inertia factor {s} of "
                                    f"{b.name} is not positive")
            bodies.append(replace(b, mass=float(m), centroid=c, inertia=b.inertia * float(s)))
        out = replace(arm, bodies=tuple(bodies),
                      esd=replace(esd, stiffness=float(stiffness), compression=float(compression)),
                      friction=replace(fr, static=friction["static"], coulomb=friction["coulomb"],
                                       damping=friction["damping"]))
        return out, q0


def _spec(t: TomlTable) -> tuple[float, str, str]:
    """(u, distribution, assumption) of one entry, checked."""
    t.check_keys({"u", "distribution"}, {"assumption", "note"})
    u = t.data["u"]
    if isinstance(u, bool) or not isinstance(u, (int, float)) or not math.isfinite(u) or u < 0:
        raise InputError(t.path, t.name("u"), f"expected a finite standard uncertainty >= 0, got {u!r}")
    dist = t.data["distribution"]
    if dist not in DISTRIBUTIONS:
        raise InputError(t.path, t.name("distribution"),
                         f"unknown distribution {dist!r} (expected one of: {', '.join(DISTRIBUTIONS)})")
    note = t.data.get("assumption", t.data.get("note"))
    if not isinstance(note, str) or not note.strip():
        raise InputError(t.path, t.name("assumption"), "expected an assumption (or note) saying where u comes from")
    return float(u), dist, note.strip()


def joints_unc_from_measured(measured: Mapping) -> dict[int, float]:
    """The tracker's initial-joint standard uncertainties (rad) from a measured.json dict
    (``initial_joints_measured_deg_unc``: joint number -> deg); {} if it has none."""
    unc = measured.get("initial_joints_measured_deg_unc")
    if not isinstance(unc, Mapping):
        return {}
    out = {}
    for key, value in unc.items():
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise InputError("measured.json", f"initial_joints_measured_deg_unc.{key}",
                             f"expected a finite standard uncertainty >= 0, got {value!r}")
        out[int(key)] = float(value) * DEG
    return out


def load_uncertainties(arm: Manipulator, q0: Sequence[float], path: str | Path = DEFAULT_UNCERTAINTY, *,
                       joints_unc: Mapping[int, float] | None = None,
                       overrides: Mapping[str, tuple[float, float]] | None = None) -> Inputs:
    """The uncertain inputs of ``arm`` at attitude ``q0`` (rad).

    ``path``: the uncertainty file (see ``model/uncertainty.toml``); bad entries raise a
    one-line InputError naming the file and the field. ``joints_unc``: plane joint number ->
    standard uncertainty (rad) of its initial angle, from the tracker; replaces the file's
    default for those joints. ``overrides``: parameter name -> (value, u) in SI, e.g.
    ``{"friction.damping": (B, u_B)}`` from a damping calibration; the value replaces the
    nominal one too."""
    path = Path(path)
    top = TomlTable(path, "", read_toml(path))
    top.check_keys({"esd", "friction", "body", "initial_joints"}, {"units", "note"})
    params: list[Parameter] = []
    src = str(path)

    def add(name, kind, index, nominal, t: TomlTable, key, unit, scale, group, relative=False):
        u, dist, note = _spec(t.sub(key))
        u_si = u * abs(nominal) if relative else u / scale
        params.append(Parameter(name, kind, index, float(nominal), float(u_si), dist, unit, scale, group,
                                f"{src}: {t.name(key)}", note))

    esd = top.sub("esd")
    esd.check_keys({"stiffness_per_spring_N_m", "compression_mm"})
    add("esd.stiffness_per_spring", "stiffness", (), arm.esd.stiffness, esd, "stiffness_per_spring_N_m",
        "N/m", 1.0, "spring stiffness")
    add("esd.compression", "compression", (), arm.esd.compression, esd, "compression_mm", "mm", 1 / MM,
        "ESD stroke")
    fr = top.sub("friction")
    fr.check_keys({"static_Nm", "coulomb_Nm", "damping_Nms_rad"})
    add("friction.static", "static", (), arm.friction.static, fr, "static_Nm", "N m", 1.0, "static friction")
    add("friction.coulomb", "coulomb", (), arm.friction.coulomb, fr, "coulomb_Nm", "N m", 1.0,
        "Coulomb friction")
    add("friction.damping", "damping", (), arm.friction.damping, fr, "damping_Nms_rad", "N m s/rad", 1.0,
        "damping B")

    body_t = top.sub("body")
    names = [b.name for b in arm.bodies]
    body_t.check_keys({"default"}, set(names))
    body_t.sub("default").check_keys({"mass_kg", "centroid_mm", "inertia_rel"})
    for i, b in enumerate(arm.bodies):
        own = body_t.sub(b.name) if b.name in body_t.data else None
        if own is not None:
            own.check_keys(set(), {"mass_kg", "centroid_mm", "inertia_rel"})

        def table(key, own=own):
            return own if own is not None and key in own.data else body_t.sub("default")

        add(f"body.{b.name}.mass", "mass", (i,), b.mass, table("mass_kg"), "mass_kg", "kg", 1.0, "masses")
        for c, axis in enumerate("xyz"):
            add(f"body.{b.name}.centroid_{axis}", "centroid", (i, c), b.centroid[c], table("centroid_mm"),
                "centroid_mm", "mm", 1 / MM, "centroids")
        add(f"body.{b.name}.inertia", "inertia", (i,), 1.0, table("inertia_rel"), "inertia_rel", "1", 1.0,
            "inertias", relative=True)

    jt = top.sub("initial_joints")
    jt.check_keys({"q_deg"})
    q0 = tuple(float(v) for v in q0)
    if len(q0) != arm.n_joints:
        raise PipelineError(f"uncertainty: expected {arm.n_joints} joint angles, got {len(q0)}")
    joints_unc = dict(joints_unc or {})
    for j in arm.plane_joints:
        add(f"joint{j}.q0", "q0", (j,), q0[j - 1], jt, "q_deg", "deg", 1 / DEG, "initial joints")
        if j in joints_unc:
            u = joints_unc[j]
            if not (isinstance(u, (int, float)) and math.isfinite(u) and u >= 0):
                raise InputError("tracker", f"initial_joints_measured_deg_unc.{j}",
                                 f"expected a finite standard uncertainty >= 0, got {u!r}")
            params[-1] = replace(params[-1], u=float(u), source="tracker (measured initial attitude)")

    by_name = {p.name: k for k, p in enumerate(params)}
    for name, pair in (overrides or {}).items():
        if name not in by_name:
            raise InputError("overrides", name, f"unknown parameter (expected one of: {', '.join(by_name)})")
        try:
            value, u = (float(v) for v in pair)
        except (TypeError, ValueError):
            raise InputError("overrides", name, f"expected (value, standard uncertainty), got {pair!r}") from None
        if not (math.isfinite(value) and math.isfinite(u) and u >= 0):
            raise InputError("overrides", name, f"expected a finite value and a standard uncertainty >= 0, "
                             f"got ({value}, {u})")
        params[by_name[name]] = replace(params[by_name[name]], nominal=value, u=u, source="override")
    return Inputs(arm, q0, tuple(params))


# --------------------------------------------------------------------------------------------
# the predicted quantities


@dataclass(frozen=True)
class Quantity:
    """A predicted scalar: ``name`` (e.g. ``joint2_change_at_separation``), ``unit`` (edge
    unit label, e.g. ``deg``), ``scale`` (edge units per SI unit, e.g. 180/pi), ``json_key``
    and ``joint`` (where measured.json holds it: ``json_key`` or ``json_key[joint]``),
    ``resolution`` (SI: a difference below it is numerically meaningless). It is what
    :mod:`pipeline.validation` compares."""

    name: str
    unit: str
    scale: float
    json_key: str
    joint: int | None = None
    resolution: float = 0.0

    @property
    def label(self) -> str:
        """The name with its edge unit, e.g. ``ejection_velocity_mm_s``."""
        return f"{self.name}_{self.unit.replace('/', '_')}"


class MapExecutor(Protocol):
    """What the propagation needs of an executor (e.g. :class:`pipeline.executor.Executor`):
    ``map(fn, items)`` returning ``[fn(item) for item in items]`` in order."""

    def map(self, fn: Callable, items: Iterable, *, chunk_size: int = 1) -> list: ...


def quantities(arm: Manipulator) -> tuple[Quantity, ...]:
    """Every ejection characteristic as a scalar :class:`Quantity` (per plane joint where it
    has one), in the order of :func:`flatten`."""
    rad = 1 / DEG
    out = [Quantity("ejection_time", "s", 1.0, "ejection_time_s", resolution=1e-7),
           Quantity("ejection_velocity", "mm/s", 1e3, "ejection_velocity_mm_s", resolution=1e-6)]
    out += [Quantity(f"joint{j}_change_at_separation", "deg", rad, "joint_change_at_separation_deg", j, 1e-7)
            for j in arm.plane_joints]
    out += [Quantity("stable_time", "s", 1.0, "stable_time_s", resolution=1e-6)]
    out += [Quantity(f"joint{j}_change_at_stable", "deg", rad, "joint_change_at_stable_deg", j, 1e-7)
            for j in arm.plane_joints]
    out += [Quantity("stable_velocity", "mm/s", 1e3, "stable_velocity_mm_s", resolution=1e-6),
            Quantity("angular_velocity", "deg/s", rad, "angular_velocity_deg_s", resolution=1e-7)]
    return tuple(out)


def flatten(ch: Characteristics, plane_joints: Sequence[int]) -> np.ndarray:
    """The characteristics as a vector in the order of :func:`quantities` (SI; NaN where a
    value is not reached, e.g. no stable instant)."""
    def joints(changes):
        return [math.nan if changes is None else float(changes.get(j, math.nan)) for j in plane_joints]

    def num(x):
        return math.nan if x is None else float(x)

    return np.array([num(ch.ejection_time), num(ch.ejection_velocity), *joints(ch.joint_change_at_separation),
                     num(ch.stable_time), *joints(ch.joint_change_at_stable), num(ch.stable_velocity),
                     num(ch.angular_velocity)], float)


# --------------------------------------------------------------------------------------------
# sampling


def standard_ppf(distribution: str, p: np.ndarray) -> np.ndarray:
    """Inverse CDF of the zero-mean, unit-variance ``distribution`` at probabilities ``p``."""
    from scipy.stats import norm

    p = np.clip(np.asarray(p, float), 1e-12, 1 - 1e-12)
    if distribution == "normal":
        return norm.ppf(p)
    if distribution == "uniform":
        return math.sqrt(3.0) * (2 * p - 1)
    if distribution == "triangular":
        a = math.sqrt(6.0)
        return np.where(p < 0.5, -a + a * np.sqrt(2 * p), a - a * np.sqrt(2 * (1 - p)))
    raise PipelineError(f"uncertainty: unknown distribution {distribution!r}")


def unit_samples(d: int, n: int, seed: int, batch: int = 0, method: str = "lhs") -> np.ndarray:
    """(n, d) points in (0, 1)^d for batch ``batch`` of a study seeded ``seed``: a Latin
    hypercube (``lhs``) or a scrambled Sobol sequence (``sobol``, n a power of 2), from the
    seed sequence (seed, batch), so every batch is independent and repeatable."""
    from scipy.stats import qmc

    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(batch)]))
    if method == "lhs":
        return qmc.LatinHypercube(d, rng=rng).random(n)
    if method == "sobol":
        m = int(round(math.log2(n))) if n > 0 else -1
        if n < 1 or 2**m != n:
            raise PipelineError(f"uncertainty: Sobol sampling needs a power of 2 per batch, got {n}")
        return qmc.Sobol(d, rng=rng).random_base2(m)
    raise PipelineError(f"uncertainty: unknown sampling method {method!r} (expected lhs or sobol)")


def _values(inputs: Inputs, unit: np.ndarray) -> np.ndarray:
    """Parameter values (n, n_parameters), SI, from unit points (n, n_active)."""
    values = np.tile(inputs.nominal, (len(unit), 1))
    for col, i in enumerate(inputs.active):
        p = inputs.parameters[i]
        values[:, i] = p.nominal + p.u * standard_ppf(p.distribution, unit[:, col])
    return values


def sample_values(inputs: Inputs, n: int, seed: int = 0, batch: int = 0, method: str = "lhs") -> np.ndarray:
    """(n, n_parameters) parameter values (SI) of batch ``batch`` of a seeded Latin hypercube
    (or Sobol) design over the active parameters; inactive ones at their nominal values."""
    return _values(inputs, unit_samples(len(inputs.active), n, seed, batch, method))


# --------------------------------------------------------------------------------------------
# one evaluation


@dataclass(frozen=True)
class Numerics:
    """Numerical settings: the theory's ESD step ``theory_dt`` (s) and flight span
    ``t_flight`` (s); the simulation's ``t_max`` (s) and integrator tolerances ``rtol``,
    ``atol`` (None: the simulation module's defaults)."""

    theory_dt: float = 0.02
    t_flight: float = 10.0
    t_max: float = 10.0
    rtol: float | None = None
    atol: float | None = None


def _simulate(am, q0, numerics: Numerics):
    return sim.simulate(am, q0, t_max=numerics.t_max,
                        rtol=numerics.rtol if numerics.rtol is not None else sim.RTOL,
                        atol=numerics.atol if numerics.atol is not None else sim.ATOL)


def evaluate(arm: Manipulator, q0: Sequence[float], models: Sequence[str] = MODELS,
             numerics: Numerics = Numerics()) -> np.ndarray:
    """(n_models, n_quantities) predictions (SI, order of :func:`quantities`) of ``models``
    for ``arm`` at ``q0`` (rad)."""
    am = dynamics.build(arm)
    out = []
    for model in models:
        if model == "theory":
            ch = theory.predict(am, q0, dt=numerics.theory_dt, t_flight=numerics.t_flight).characteristics
        elif model == "simulation":
            ch = _simulate(am, q0, numerics).characteristics
        else:
            raise PipelineError(f"uncertainty: unknown model {model!r} (expected one of {', '.join(MODELS)})")
        out.append(flatten(ch, arm.plane_joints))
    return np.array(out)


@dataclass(frozen=True)
class _Task:
    inputs: Inputs
    values: np.ndarray
    models: tuple[str, ...]
    numerics: Numerics


def _evaluate_task(task: _Task) -> tuple[np.ndarray, list[str]]:
    """Evaluate rows of parameter values (on a worker): (rows, n_models, n_q) and the
    failure messages (NaN rows) of samples the model refused."""
    n_q = len(quantities(task.inputs.arm))
    out = np.full((len(task.values), len(task.models), n_q), np.nan)
    failures = []
    for r, row in enumerate(task.values):
        try:
            arm, q0 = task.inputs.apply(row)
            out[r] = evaluate(arm, q0, task.models, task.numerics)
        except PipelineError as exc:
            failures.append(str(exc))
    return out, failures


def _run(inputs: Inputs, values: np.ndarray, executor: MapExecutor, models, numerics, chunk_size: int):
    tasks = [_Task(inputs, values[i:i + chunk_size], tuple(models), numerics)
             for i in range(0, len(values), chunk_size)]
    results = executor.map(_evaluate_task, tasks)
    out = np.concatenate([r[0] for r in results]) if results else np.empty((0, len(models), 0))
    return out, [m for r in results for m in r[1]]


# --------------------------------------------------------------------------------------------
# Monte Carlo with adaptive stopping


def jcgm_tolerance(u: np.ndarray, n_dig: int = 2) -> np.ndarray:
    """JCGM 101 7.9.2: the numerical tolerance delta = (1/2) 10^l of a standard uncertainty
    ``u`` written with ``n_dig`` significant digits as c x 10^l (NaN where u <= 0)."""
    u = np.asarray(u, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        ell = np.floor(np.log10(np.where(u > 0, u, np.nan))) - (n_dig - 1)
    return 0.5 * 10.0**ell


def jcgm_spread(batch_means: np.ndarray, batch_stds: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """JCGM 101 7.9.4 over h batches (rows) of each quantity (columns): the average standard
    uncertainty u_bar and twice the standard deviations of the averages of the batch means and
    of the batch standard uncertainties, (u_bar, 2 s_y, 2 s_u). Non-finite batch values are
    left out; NaN where fewer than 2 batches are valid."""
    m = np.asarray(batch_means, float)
    s = np.asarray(batch_stds, float)
    ok = np.isfinite(m) & np.isfinite(s)
    n = ok.sum(axis=0)
    u_bar = np.where(n >= 1, np.where(ok, s, 0.0).sum(axis=0) / np.maximum(n, 1), np.nan)
    m_bar = np.where(ok, m, 0.0).sum(axis=0) / np.maximum(n, 1)

    def two_sd(x, mean):
        var = (np.where(ok, x - mean, 0.0) ** 2).sum(axis=0) / np.maximum(n - 1, 1)
        return np.where(n >= 2, 2 * np.sqrt(var / np.maximum(n, 1)), np.nan)

    return u_bar, two_sd(m, m_bar), two_sd(s, u_bar)


def jcgm_stable(batch_means: np.ndarray, batch_stds: np.ndarray, n_dig: int = 2,
                resolution: np.ndarray | float = 0.0) -> np.ndarray:
    """JCGM 101 7.9.4 for h >= 2 batches (rows) of each quantity (columns): True where twice
    the standard deviation of the average of the batch means and twice that of the average of
    the batch standard uncertainties are both at most delta (:func:`jcgm_tolerance` of the
    average standard uncertainty, at least ``resolution``). A quantity with fewer than two
    valid batches is stable only if it has none at all (nothing to report); one whose u is at
    or below ``resolution`` needs only a stable mean."""
    m = np.asarray(batch_means, float)
    if len(m) < 2:
        return np.zeros(m.shape[1:], bool)
    u_bar, sd_m, sd_s = jcgm_spread(batch_means, batch_stds)
    res = np.broadcast_to(np.asarray(resolution, float), u_bar.shape)
    delta = jcgm_tolerance(u_bar, n_dig)
    delta = np.where(np.isfinite(delta), np.maximum(delta, res), res)
    with np.errstate(invalid="ignore"):
        stable = (sd_m <= delta) & ((sd_s <= delta) | (u_bar <= res))
    n_valid = (np.isfinite(m) & np.isfinite(np.asarray(batch_stds, float))).sum(axis=0)
    return np.where(n_valid == 0, True, np.where(n_valid < 2, False, stable))


def _nanstd(x: np.ndarray, axis=0) -> np.ndarray:
    n = np.isfinite(x).sum(axis=axis)
    mean = np.nansum(x, axis=axis) / np.maximum(n, 1)
    dev = np.where(np.isfinite(x), x - np.expand_dims(mean, axis), 0.0)
    return np.where(n >= 2, np.sqrt((dev**2).sum(axis=axis) / np.maximum(n - 1, 1)), np.nan)


def _nanmean(x: np.ndarray, axis=0) -> np.ndarray:
    n = np.isfinite(x).sum(axis=axis)
    return np.where(n >= 1, np.nansum(x, axis=axis) / np.maximum(n, 1), np.nan)


def _cv_stats(y: np.ndarray, lin: np.ndarray | None, var_lin: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation along axis 0 of ``y``; with a control variate ``lin``
    (the first-order model's deviation from the nominal output, zero mean, exactly known
    variance ``var_lin``): mean(y - lin) and sqrt(var_lin + var(y - lin) + 2 cov(lin, y - lin)),
    unbiased for any coefficients and as precise as the nonlinear remainder y - lin is small.
    Columns whose control variate is not finite fall back to the plain estimates."""
    mean, std = _nanmean(y), _nanstd(y)
    if lin is None:
        return mean, std
    r = y - lin
    ok = np.isfinite(r)
    n = ok.sum(axis=0)
    r0 = np.where(ok, r, 0.0)
    l0 = np.where(ok, lin, 0.0)
    r_mean = r0.sum(axis=0) / np.maximum(n, 1)
    l_mean = l0.sum(axis=0) / np.maximum(n, 1)
    dr = np.where(ok, r0 - r_mean, 0.0)
    dl = np.where(ok, l0 - l_mean, 0.0)
    var_r = (dr * dr).sum(axis=0) / np.maximum(n - 1, 1)
    cov = (dl * dr).sum(axis=0) / np.maximum(n - 1, 1)
    var = np.maximum(var_lin + var_r + 2 * cov, 0.0)
    use = np.isfinite(var_lin) & (n >= 2) & (n == np.isfinite(y).sum(axis=0))
    return np.where(use, r_mean, mean), np.where(use, np.sqrt(var), std)


#: Quantities whose stability stops the adaptive Monte Carlo by default: Table IV's (the
#: ejection velocity, joints 2 and 4 at separation) and t_r. Not every joint: one that static
#: friction holds in most samples and lets slip in a few (joint 6 of the paper's attitudes) has
#: a u made of rare events that does not settle to 2 digits in any affordable run; it is still
#: reported, with its spread (u_input_2s).
DEFAULT_STOP_ON = ("ejection_time", "ejection_velocity", "joint2_change_at_separation",
                   "joint4_change_at_separation")


@dataclass(frozen=True)
class MCSettings:
    """Monte Carlo settings: ``seed``; ``method`` (``lhs`` or ``sobol``); ``batch_size`` h;
    ``samples``: a fixed sample count (no adaptive stopping; in batches of at most h and at
    least two batches, so the spread of u is still reported), else batches run until the
    ``stop_on`` quantities (names, ``*`` wildcards) have means and standard uncertainties
    stable to ``n_dig`` significant digits (checked from ``min_batches`` batches on: the
    spread of a few small batches is itself uncertain) or ``max_samples`` is reached;
    ``chunk_size`` samples per Dask task. The rule is applied to the means and standard
    uncertainties (what V&V 20 uses), not to the coverage interval's end points."""

    seed: int = 0
    method: str = "lhs"
    batch_size: int = 100
    samples: int | None = None
    max_samples: int = 5000
    min_batches: int = 5
    n_dig: int = 2
    stop_on: tuple[str, ...] = DEFAULT_STOP_ON
    chunk_size: int = 10

    def __post_init__(self):
        for name in ("batch_size", "max_samples", "chunk_size", "min_batches"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise PipelineError(f"uncertainty: {name} must be a whole number >= 1, got {v!r}")
        if self.samples is not None and (isinstance(self.samples, bool) or not isinstance(self.samples, int)
                                         or self.samples < 2):
            raise PipelineError(f"--samples: expected a whole number >= 2, got {self.samples!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise PipelineError(f"--seed: expected a whole number >= 0, got {self.seed!r}")
        if self.n_dig not in (1, 2):
            raise PipelineError(f"uncertainty: n_dig must be 1 or 2, got {self.n_dig!r}")
        if self.method not in ("lhs", "sobol"):
            raise PipelineError(f"uncertainty: unknown sampling method {self.method!r} (expected lhs or sobol)")


@dataclass(frozen=True)
class MonteCarloResult:
    """Propagated distributions (SI). ``values``: (M, n_parameters) sampled inputs;
    ``outputs``: (M, n_models, n_q); ``batches``: samples per batch; ``stable``: per quantity,
    whether the stopping rule held at the end (all True for the stop_on quantities when
    ``converged``); ``failures``: messages of samples the model refused (NaN rows)."""

    inputs: Inputs
    quantities: tuple[Quantity, ...]
    models: tuple[str, ...]
    values: np.ndarray
    outputs: np.ndarray
    settings: MCSettings
    batches: tuple[int, ...]
    stable: np.ndarray
    converged: bool
    failures: tuple[str, ...] = ()
    linear: "Sensitivity | None" = None

    @property
    def n(self) -> int:
        return len(self.outputs)

    def _lin(self, rows: slice = slice(None)):
        if self.linear is None:
            return None, None
        return _linear_part(self.inputs, self.linear, self.values[rows]), self.linear.u_first_order**2

    def mean(self, plain: bool = False) -> np.ndarray:
        """(n_models, n_q) means, SI (with the first-order control variate where there is one,
        unless ``plain``)."""
        return _cv_stats(self.outputs, *((None, None) if plain else self._lin()))[0]

    def u(self, plain: bool = False) -> np.ndarray:
        """(n_models, n_q) standard uncertainties u_input, SI (control variate as in :meth:`mean`)."""
        return _cv_stats(self.outputs, *((None, None) if plain else self._lin()))[1]

    def interval(self, p: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
        """Probabilistically symmetric coverage interval (low, high), each (n_models, n_q)."""
        q = [(1 - p) / 2 * 100, (1 + p) / 2 * 100]
        out = np.full((2,) + self.outputs.shape[1:], np.nan)
        for m in range(self.outputs.shape[1]):
            for k in range(self.outputs.shape[2]):
                col = self.outputs[:, m, k]
                col = col[np.isfinite(col)]
                if len(col):
                    out[:, m, k] = np.percentile(col, q)
        return out[0], out[1]

    def batch_spread(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u_bar, 2 s_y, 2 s_u), each (n_models, n_q), of :func:`jcgm_spread` over the
        batches: how far the reported mean and standard uncertainty are settled."""
        bounds = np.cumsum((0,) + self.batches)
        stats = [_cv_stats(self.outputs[a:b], *self._lin(slice(a, b))) for a, b in zip(bounds[:-1], bounds[1:])]
        return jcgm_spread(np.array([m for m, _ in stats]), np.array([s for _, s in stats]))

    def u_difference(self, a: str = "theory", b: str = "simulation") -> np.ndarray:
        """(n_q) standard uncertainty of model ``a`` minus model ``b`` over the paired samples."""
        ia, ib = self.models.index(a), self.models.index(b)
        y = self.outputs[:, ia] - self.outputs[:, ib]
        if self.linear is None:
            return _nanstd(y)
        lin = _linear_part(self.inputs, self.linear, self.values)
        dc = self.linear.contributions[ia] - self.linear.contributions[ib]
        return _cv_stats(y, lin[:, ia] - lin[:, ib], np.sum(dc**2, axis=-1))[1]


def _linear_part(inputs: Inputs, linear: "Sensitivity", values: np.ndarray) -> np.ndarray:
    """(M, n_models, n_q) first-order prediction of the outputs' deviations from nominal."""
    idx = list(linear.active)
    dx = values[:, idx] - inputs.nominal[idx]
    return np.einsum("md,nqd->mnq", dx, linear.coefficients)


def _stop_mask(qs: Sequence[Quantity], patterns: Iterable[str]) -> np.ndarray:
    from fnmatch import fnmatchcase

    pats = list(patterns)
    return np.array([any(fnmatchcase(q.name, p) for p in pats) for q in qs], bool)


def monte_carlo(inputs: Inputs, executor: MapExecutor, settings: MCSettings = MCSettings(),
                models: Sequence[str] = MODELS, numerics: Numerics = Numerics(),
                linear: "Sensitivity | None" = None) -> MonteCarloResult:
    """JCGM 101 propagation of ``inputs`` through ``models`` on ``executor``; see
    :class:`MCSettings`. Deterministic given the settings, whatever the number of workers.

    ``linear``: sensitivity coefficients of the same inputs and models; the first-order model
    then serves as a control variate for the means and standard uncertainties (and for the
    stopping rule), which settle as fast as the nonlinear remainder allows. The samples and
    coverage intervals are those of plain Monte Carlo either way."""
    if linear is not None and (tuple(linear.models) != tuple(models) or linear.inputs.names != inputs.names):
        raise PipelineError("uncertainty: the sensitivity coefficients are for other models or inputs")
    qs = quantities(inputs.arm)
    d = len(inputs.active)
    if d == 0:
        raise PipelineError("uncertainty: every parameter has u = 0, nothing to propagate")
    h = settings.batch_size
    if settings.samples is not None:
        h = min(h, settings.samples // 2)          # at least two batches: the spread is reported
        sizes = [h] * (settings.samples // h) + ([settings.samples % h] if settings.samples % h else [])
    else:
        sizes = [h] * max(2, settings.min_batches, -(-settings.max_samples // h))
    mask = _stop_mask(qs, settings.stop_on)
    resolution = np.array([q.resolution for q in qs])
    values, outputs, failures, done = [], [], [], []
    stable = np.zeros((len(models), len(qs)), bool)
    converged = False
    # a fixed count runs as one submission; adaptive batches run min_batches at once (the rule
    # needs at least two), then one by one
    first = max(2, settings.min_batches)
    r = 0
    while r < len(sizes):
        step = len(sizes) if settings.samples is not None else (first if r == 0 else 1)
        for size in sizes[r:r + step]:
            unit = unit_samples(d, size, settings.seed, len(done), settings.method)
            values.append(_values(inputs, unit))
            done.append(size)
        r += step
        new = np.concatenate(values[len(outputs):]) if len(values) > len(outputs) else None
        out, fails = _run(inputs, new, executor, models, numerics, settings.chunk_size)
        failures += fails
        start = 0
        for size in done[len(outputs):]:
            outputs.append(out[start:start + size])
            start += size
        if len(outputs) >= 2:
            var_lin = None if linear is None else linear.u_first_order**2
            stats = [_cv_stats(o, None if linear is None else _linear_part(inputs, linear, v), var_lin)
                     for o, v in zip(outputs, values)]
            means = np.array([m for m, _ in stats])               # (h, n_models, n_q)
            stds = np.array([sd for _, sd in stats])
            stable = jcgm_stable(means, stds, settings.n_dig, resolution[None, :])
            if settings.samples is None and stable[:, mask].all():
                converged = True
                break
    all_out = np.concatenate(outputs)
    return MonteCarloResult(inputs, qs, tuple(models), np.concatenate(values[:len(outputs)]), all_out, settings,
                            tuple(done[:len(outputs)]), stable, converged, tuple(failures), linear)


# --------------------------------------------------------------------------------------------
# numerical uncertainty


@dataclass(frozen=True)
class NumericalStudy:
    """Nominal predictions ``S`` (n_models, n_q, SI) at ``numerics`` and their numerical
    standard uncertainty ``u_num`` (same shape): theory |S(dt) - S(dt/refine)|, simulation
    |S(tol) - S(tol/tighten)| (the change on refining, the usual estimate of the coarse
    solution's error; an upper bound for schemes converging faster than first order), at
    least the quantity's resolution (floating-point noise, e.g. a joint that does not move)."""

    quantities: tuple[Quantity, ...]
    models: tuple[str, ...]
    S: np.ndarray
    u_num: np.ndarray
    refined: np.ndarray
    numerics: Numerics
    description: str


def numerical_uncertainty(inputs: Inputs, numerics: Numerics = Numerics(), models: Sequence[str] = MODELS,
                          *, refine: float = 2.0, tighten: float = 100.0) -> NumericalStudy:
    """u_num from a step / tolerance study at the nominal inputs (run here, serially)."""
    arm, q0 = inputs.apply(inputs.nominal)
    S = evaluate(arm, q0, models, numerics)
    rtol = numerics.rtol if numerics.rtol is not None else sim.RTOL
    atol = numerics.atol if numerics.atol is not None else sim.ATOL
    fine = {"theory": replace(numerics, theory_dt=numerics.theory_dt / refine),
            "simulation": replace(numerics, rtol=rtol / tighten, atol=atol / tighten)}
    refined = np.array([evaluate(arm, q0, (m,), fine[m])[0] for m in models])
    desc = (f"theory: dt {numerics.theory_dt:g} s against {numerics.theory_dt / refine:g} s; simulation: "
            f"rtol/atol {rtol:g}/{atol:g} against {rtol / tighten:g}/{atol / tighten:g}")
    qs = quantities(inputs.arm)
    resolution = np.array([q.resolution for q in qs])
    u = np.maximum(np.abs(S - refined), resolution)
    return NumericalStudy(qs, tuple(models), S, np.where(np.isfinite(u), u, np.nan), refined, numerics, desc)


# --------------------------------------------------------------------------------------------
# sensitivity


@dataclass(frozen=True)
class Sensitivity:
    """First-order sensitivity coefficients by central differences over +-``step`` u_i:
    ``coefficients`` (n_models, n_q, n_active) dS/dx_i (SI per SI), ``contributions`` c_i u_i
    and ``u_first_order`` = sqrt(sum (c_i u_i)^2) (n_models, n_q)."""

    inputs: Inputs
    quantities: tuple[Quantity, ...]
    models: tuple[str, ...]
    active: tuple[int, ...]
    coefficients: np.ndarray
    contributions: np.ndarray
    u_first_order: np.ndarray
    step: float

    def table(self) -> pd.DataFrame:
        """Tidy: model, quantity, unit, parameter, parameter_unit, u_parameter (edge unit),
        contribution = c_i u_i (quantity's unit), share of sum (c_i u_i)^2."""
        rows = []
        for m, model in enumerate(self.models):
            for k, q in enumerate(self.quantities):
                total = np.nansum(self.contributions[m, k] ** 2)
                for a, i in enumerate(self.active):
                    p = self.inputs.parameters[i]
                    c = self.contributions[m, k, a]
                    rows.append({"model": model, "quantity": q.label, "unit": q.unit, "parameter": p.name,
                                 "group": p.group, "parameter_unit": p.unit, "u_parameter": p.u * p.scale,
                                 "contribution": c * q.scale,
                                 "share": (c * c / total) if total > 0 else math.nan})
        return pd.DataFrame(rows)


def sensitivity_coefficients(inputs: Inputs, executor: MapExecutor, models: Sequence[str] = MODELS,
                             numerics: Numerics = Numerics(), *, step: float = 1.0,
                             chunk_size: int = 4) -> Sensitivity:
    """Central differences at nominal +- ``step`` u_i for every parameter with u > 0
    (2 d model runs on ``executor``)."""
    active = inputs.active
    base = inputs.nominal
    rows = []
    for i in active:
        for sign in (+1, -1):
            v = base.copy()
            v[i] += sign * step * inputs.parameters[i].u
            rows.append(v)
    out, failures = _run(inputs, np.array(rows), executor, models, numerics, chunk_size)
    if failures:
        raise PipelineError(f"uncertainty: the model refused a sensitivity step: {failures[0]}")
    plus, minus = out[0::2], out[1::2]                       # (d, n_models, n_q)
    u = np.array([inputs.parameters[i].u for i in active])
    coef = np.moveaxis((plus - minus) / (2 * step * u[:, None, None]), 0, -1)
    contrib = coef * u
    return Sensitivity(inputs, quantities(inputs.arm), tuple(models), active, coef, contrib,
                       np.sqrt(np.nansum(contrib**2, axis=-1)), step)


@dataclass(frozen=True)
class SobolResult:
    """Grouped variance-based indices (SALib, Saltelli/Jansen estimators): ``table`` tidy with
    model, quantity, unit, group, S1, S1_conf, ST, ST_conf; ``n`` base samples, ``runs`` model
    evaluations = n (groups + 2)."""

    table: pd.DataFrame
    n: int
    runs: int
    seed: int


def sobol_indices(inputs: Inputs, executor: MapExecutor, models: Sequence[str] = MODELS,
                  numerics: Numerics = Numerics(), *, n: int = 64, seed: int = 0, grouped: bool = True,
                  chunk_size: int = 10) -> SobolResult:
    """First-order and total Sobol indices of every quantity over the parameter groups
    (``grouped``) or the single parameters, with n (a power of 2) base samples."""
    from SALib.analyze import sobol as sobol_analyze
    from SALib.sample import sobol as sobol_sample

    active = inputs.active
    params = [inputs.parameters[i] for i in active]
    problem = {"num_vars": len(active), "names": [p.name for p in params], "bounds": [[0.0, 1.0]] * len(active)}
    if grouped:
        problem["groups"] = [p.group for p in params]
    unit = sobol_sample.sample(problem, n, calc_second_order=False, seed=seed)
    values = _values(inputs, unit)
    out, failures = _run(inputs, values, executor, models, numerics, chunk_size)
    rows = []
    qs = quantities(inputs.arm)
    for m, model in enumerate(models):
        for k, q in enumerate(qs):
            y = out[:, m, k]
            if not np.all(np.isfinite(y)) or np.std(y) <= max(q.resolution, 1e-300):
                continue
            res = sobol_analyze.analyze(problem, y, calc_second_order=False, seed=seed)
            names = sorted(set(problem["groups"]), key=problem["groups"].index) if grouped else problem["names"]
            for g, name in enumerate(names):
                rows.append({"model": model, "quantity": q.label, "unit": q.unit, "group": name,
                             "S1": float(res["S1"][g]), "S1_conf": float(res["S1_conf"][g]),
                             "ST": float(res["ST"][g]), "ST_conf": float(res["ST_conf"][g])})
    return SobolResult(pd.DataFrame(rows), n, len(unit), seed)


def sensitivity_figure(table: pd.DataFrame, value: str = "share", by: str = "group",
                       quantities_shown: Sequence[str] | None = None, top: int = 6):
    """A matplotlib Figure: for each quantity (one panel), the ``top`` largest ``value``
    (``share`` of a :meth:`Sensitivity.table`, summed over ``by``; or ``ST``/``S1`` of a
    :class:`SobolResult` table) for theory and simulation side by side."""
    from matplotlib.figure import Figure

    df = table.groupby(["quantity", "model", by], sort=False)[value].sum().reset_index()
    names = list(quantities_shown) if quantities_shown is not None else list(dict.fromkeys(df["quantity"]))
    fig = Figure(figsize=(7.0, 1.9 * max(len(names), 1) + 0.4), layout="constrained")
    axes = fig.subplots(max(len(names), 1), 1, squeeze=False)[:, 0]
    for ax, name in zip(axes, names):
        sub = df[df["quantity"] == name]
        order = sub.groupby(by)[value].max().sort_values(ascending=False).index[:top][::-1]
        y = np.arange(len(order))
        for off, (model, colour) in zip((-0.2, 0.2), (("theory", "tab:blue"), ("simulation", "tab:orange"))):
            vals = sub[sub["model"] == model].set_index(by)[value].reindex(order).fillna(0.0)
            ax.barh(y + off, vals.to_numpy(), height=0.38, color=colour, label=model)
        ax.set_yticks(y, list(order))
        ax.set_xlim(0, max(1.0, float(np.nanmax(sub[value])) if len(sub) else 1.0))
        ax.set_title(name, fontsize=9, loc="left")
        ax.tick_params(labelsize=8)
    axes[0].legend(fontsize=8, loc="lower right")
    axes[-1].set_xlabel({"share": "share of the first-order input variance", "ST": "total Sobol index",
                         "S1": "first-order Sobol index"}.get(value, value))
    return fig


# --------------------------------------------------------------------------------------------
# V&V 20 and the whole study


@dataclass(frozen=True)
class UncertaintyStudy:
    """Everything :func:`propagate` computed for one attitude."""

    numerical: NumericalStudy
    monte_carlo: MonteCarloResult
    sensitivity: Sensitivity | None
    workers: int
    elapsed_s: float = field(default=0.0)


def propagate(inputs: Inputs, executor: MapExecutor, settings: MCSettings = MCSettings(),
              numerics: Numerics = Numerics(), sensitivity: bool = True) -> UncertaintyStudy:
    """The study for one attitude on a running ``executor``: u_num (here), the first-order
    sensitivity coefficients (``sensitivity``; also the Monte Carlo's control variate) and the
    Monte Carlo. ``inputs`` from :func:`load_uncertainties` (load them before starting a
    cluster, so that bad input fails first)."""
    import time

    t0 = time.perf_counter()
    study = numerical_uncertainty(inputs, numerics)
    sens = sensitivity_coefficients(inputs, executor, study.models, numerics) if sensitivity else None
    mc = monte_carlo(inputs, executor, settings, study.models, numerics, linear=sens)
    return UncertaintyStudy(study, mc, sens, int(getattr(executor, "n_workers", 1)), time.perf_counter() - t0)


def input_table(inputs: Inputs) -> pd.DataFrame:
    """The parameters as the report lists them (edge units): parameter, unit, nominal, u,
    distribution, group, source, assumption."""
    return pd.DataFrame([{"parameter": p.name, "unit": p.unit, "nominal": p.nominal * p.scale,
                          "u": p.u * p.scale, "distribution": p.distribution, "group": p.group,
                          "source": p.source, "assumption": p.assumption} for p in inputs.parameters])


def prediction_table(study: UncertaintyStudy, p: float = 0.95) -> pd.DataFrame:
    """Tidy predictions with their uncertainties (edge units): model, quantity, unit, S
    (nominal), u_num, mc_mean, u_input, u_input_2s (twice the standard deviation of the
    batch average of u: how settled u_input is), u_first_order (sqrt(sum (c_i u_i)^2) of the
    sensitivity coefficients, NaN without them), low/high of the ``p`` coverage interval,
    n valid samples, stable (the 7.9 rule held)."""
    mc, num = study.monte_carlo, study.numerical
    mean, u = mc.mean(), mc.u()
    _, _, two_s_u = mc.batch_spread()
    lo, hi = mc.interval(p)
    n_valid = np.isfinite(mc.outputs).sum(axis=0)
    rows = []
    for m, model in enumerate(mc.models):
        for k, q in enumerate(mc.quantities):
            s = q.scale
            rows.append({"model": model, "quantity": q.label, "unit": q.unit, "S": num.S[m, k] * s,
                         "u_num": num.u_num[m, k] * s, "mc_mean": mean[m, k] * s, "u_input": u[m, k] * s,
                         "u_input_2s": two_s_u[m, k] * s,
                         "u_first_order": (study.sensitivity.u_first_order[m, k] * s
                                           if study.sensitivity is not None else math.nan),
                         "low": lo[m, k] * s, "high": hi[m, k] * s, "n": int(n_valid[m, k]),
                         "stable": bool(mc.stable[m, k])})
    return pd.DataFrame(rows)


def study_text(study: UncertaintyStudy, top: int = 3) -> str:
    """A terminal summary: what was run, the prediction table, the largest first-order
    contributions per Table IV quantity."""
    mc = study.monte_carlo
    st = mc.settings
    stop = ("fixed sample count" if st.samples is not None else
            f"adaptive (JCGM 101 7.9, {st.n_dig} significant digits on {', '.join(st.stop_on)}): "
            + ("stable" if mc.converged else f"NOT stable after {mc.n} samples (max_samples)"))
    estimator = ("means and u with the first-order model as control variate" if mc.linear is not None
                 else "plain sample means and u")
    lines = [f"Monte Carlo: {mc.n} {st.method} samples in batches of {st.batch_size}, seed {st.seed}, "
             f"{len(mc.inputs.active)} uncertain parameters, {study.workers} Dask workers, "
             f"{study.elapsed_s:.1f} s; {stop}; {estimator}",
             f"u_num: {study.numerical.description}"]
    if mc.failures:
        lines.append(f"{len(mc.failures)} samples refused by the model (left out), first: {mc.failures[0]}")
    table = prediction_table(study)
    lines += ["", table.to_string(index=False, float_format=lambda x: f"{x:.5g}")]
    if study.sensitivity is not None:
        sens = study.sensitivity.table()
        mask = _stop_mask(mc.quantities, st.stop_on)
        names = [q.label for q, keep in zip(mc.quantities, mask) if keep]
        lines += ["", f"Largest first-order contributions c_i u_i (top {top}):"]
        for model in mc.models:
            for name in names:
                sub = sens[(sens.model == model) & (sens.quantity == name)].sort_values("share", ascending=False)
                if not len(sub) or not np.isfinite(sub["share"]).any():
                    continue
                parts = [f"{r.parameter} {r.contribution:+.3g} {r.unit} ({100 * r.share:.0f} %)"
                         for r in sub.head(top).itertuples()]
                lines.append(f"  {model} {name}: " + "; ".join(parts))
    return "\n".join(lines)


def study_json(study: UncertaintyStudy) -> dict:
    """The study's edge form for scripts: settings, stopping, u_num method and the rows of
    :func:`prediction_table` (units in the ``unit`` field of each row)."""
    mc = study.monte_carlo
    st = mc.settings
    rows = prediction_table(study).to_dict(orient="records")
    clean = [{k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()} for r in rows]
    return {"samples": mc.n, "method": st.method, "seed": st.seed, "batch_size": st.batch_size,
            "adaptive": st.samples is None, "n_dig": st.n_dig, "stop_on": list(st.stop_on),
            "converged": mc.converged, "workers": study.workers, "elapsed_s": study.elapsed_s,
            "refused_samples": len(mc.failures), "u_num_method": study.numerical.description,
            "control_variate": mc.linear is not None,
            "parameters": len(mc.inputs.active), "predictions": clean}
