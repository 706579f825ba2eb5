"""ASME V&V 20 comparison of a model with a test: pure functions of typed inputs.

For one quantity (an ejection velocity, a joint change, ...) and one model (theory or
simulation), with S the model's value, D the measured value and standard uncertainties
u_num (numerical), u_input (propagated from the model's inputs) and u_D (the measurement):

- comparison error E = S - D;
- validation uncertainty u_val = sqrt(u_num^2 + u_input^2 + u_D^2);
- the model error delta_model lies in E +- k u_val (k = 2: about 95 % for near-normal
  distributions);
- the model *disagrees* with the test when |E| > k u_val: the model error is then resolved
  and about E; otherwise it is within the noise of this validation.

Theory and simulation are compared with each other the same way (E = S_theory - S_simulation,
no measurement), with the input uncertainty *of the difference*: both models see the same
inputs, so their input uncertainties are correlated and must be propagated together (the
Monte Carlo gives the standard deviation of the paired difference).

Everything is SI inside (s, m/s, rad, rad/s); :func:`validation_table` converts to the edge
unit of each :class:`Quantity` (mm/s, deg, ...) and names it in the table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Mapping, Protocol, Sequence

import pandas as pd

__all__ = ["Quantity", "Comparison", "ModelComparison", "compare", "compare_models",
           "validation_table", "verdict", "measurement_from_json", "comparisons", "validate", "COVERAGE_K"]

#: Coverage factor of the model-error interval (about 95 %).
COVERAGE_K = 2.0


class Quantity(Protocol):
    """What a comparison needs to know of a quantity (e.g.
    :class:`pipeline.model.uncertainty.Quantity`): ``name``, ``unit`` (edge unit label),
    ``scale`` (edge units per SI unit), ``label`` (name with unit, for tables); for
    :func:`measurement_from_json` also ``json_key`` and ``joint``."""

    name: str
    unit: str
    scale: float
    json_key: str
    joint: int | None

    @property
    def label(self) -> str: ...


@dataclass(frozen=True)
class Comparison:
    """One model against the test for one quantity (SI): see the module docstring."""

    quantity: Quantity
    model: str
    S: float
    D: float
    u_num: float
    u_input: float
    u_D: float
    k: float = COVERAGE_K

    @property
    def E(self) -> float:
        """Comparison error S - D."""
        return self.S - self.D

    @property
    def u_val(self) -> float:
        """Validation uncertainty sqrt(u_num^2 + u_input^2 + u_D^2)."""
        return math.sqrt(self.u_num**2 + self.u_input**2 + self.u_D**2)

    @property
    def interval(self) -> tuple[float, float]:
        """The interval E -+ k u_val that holds the model error."""
        return self.E - self.k * self.u_val, self.E + self.k * self.u_val

    @property
    def disagrees(self) -> bool:
        """|E| > k u_val: the model and the test differ beyond the uncertainties."""
        return abs(self.E) > self.k * self.u_val


@dataclass(frozen=True)
class ModelComparison:
    """Theory against simulation for one quantity (SI): E = S_theory - S_simulation,
    u = sqrt(u_num_theory^2 + u_num_simulation^2 + u_input_difference^2)."""

    quantity: Quantity
    S_theory: float
    S_simulation: float
    u_num_theory: float
    u_num_simulation: float
    u_input_difference: float
    k: float = COVERAGE_K

    @property
    def E(self) -> float:
        return self.S_theory - self.S_simulation

    @property
    def u(self) -> float:
        return math.sqrt(self.u_num_theory**2 + self.u_num_simulation**2 + self.u_input_difference**2)

    @property
    def disagrees(self) -> bool:
        return abs(self.E) > self.k * self.u


def _check(name: str, value: float, *, uncertainty: bool = False) -> float:
    value = float(value)
    if not math.isfinite(value) or (uncertainty and value < 0):
        kind = "a finite standard uncertainty >= 0" if uncertainty else "a finite number"
        raise ValueError(f"{name}: expected {kind}, got {value}")
    return value


def compare(quantity: Quantity, model: str, S: float, D: float, u_num: float, u_input: float,
            u_D: float, k: float = COVERAGE_K) -> Comparison:
    """The V&V 20 comparison of ``model`` (``"theory"`` or ``"simulation"``) with the test for
    ``quantity``; all values SI. ValueError on a non-finite value or a negative uncertainty."""
    return Comparison(quantity, model, _check("S", S), _check("D", D),
                      _check("u_num", u_num, uncertainty=True), _check("u_input", u_input, uncertainty=True),
                      _check("u_D", u_D, uncertainty=True), _check("k", k, uncertainty=True))


def compare_models(quantity: Quantity, S_theory: float, S_simulation: float, u_num_theory: float,
                   u_num_simulation: float, u_input_difference: float,
                   k: float = COVERAGE_K) -> ModelComparison:
    """Theory against simulation for ``quantity`` (SI); ``u_input_difference`` is the standard
    uncertainty of S_theory - S_simulation due to the inputs (paired Monte Carlo)."""
    return ModelComparison(quantity, _check("S_theory", S_theory), _check("S_simulation", S_simulation),
                           _check("u_num_theory", u_num_theory, uncertainty=True),
                           _check("u_num_simulation", u_num_simulation, uncertainty=True),
                           _check("u_input_difference", u_input_difference, uncertainty=True),
                           _check("k", k, uncertainty=True))


#: Columns of :func:`validation_table` (values in the unit of the row's ``unit``).
COLUMNS = ("quantity", "unit", "model", "S", "D", "E", "u_num", "u_input", "u_D", "u_val", "k",
           "model_error_low", "model_error_high", "disagrees")


def validation_table(comparisons: Iterable[Comparison]) -> pd.DataFrame:
    """Table IV in V&V 20 form: one row per (quantity, model), tidy. ``quantity`` is the
    quantity's name with its unit (``ejection_velocity_mm_s``), ``unit`` the edge unit every
    number of the row is in; ``model_error_low/high`` the interval E -+ k u_val."""
    rows = []
    for c in comparisons:
        s = c.quantity.scale
        lo, hi = c.interval
        rows.append({"quantity": c.quantity.label, "unit": c.quantity.unit, "model": c.model,
                     "S": c.S * s, "D": c.D * s, "E": c.E * s, "u_num": c.u_num * s,
                     "u_input": c.u_input * s, "u_D": c.u_D * s, "u_val": c.u_val * s, "k": c.k,
                     "model_error_low": lo * s, "model_error_high": hi * s, "disagrees": c.disagrees})
    return pd.DataFrame(rows, columns=list(COLUMNS))


def _fmt(x: float) -> str:
    return f"{x:.3g}"


def _one(c: Comparison) -> str:
    s, unit = c.quantity.scale, c.quantity.unit
    rel = ">" if c.disagrees else "<="
    state = "disagrees with" if c.disagrees else "agrees with"
    return (f"{c.model} {state} the test (|E| = {_fmt(abs(c.E) * s)} {rel} "
            f"{_fmt(c.k)} u_val = {_fmt(c.k * c.u_val * s)} {unit})")


def verdict(comparisons: Sequence[Comparison], model_comparisons: Sequence[ModelComparison] = ()) -> str:
    """Plain text: for every quantity, which of theory, simulation and test disagree beyond
    their uncertainties, then a one-line summary. Quantities in the order first seen."""
    by_q: dict[str, list[Comparison]] = {}
    for c in comparisons:
        by_q.setdefault(c.quantity.name, []).append(c)
    mc = {m.quantity.name: m for m in model_comparisons}
    lines = []
    flagged: dict[str, list[str]] = {}
    for name in list(by_q) + [n for n in mc if n not in by_q]:
        parts = [_one(c) for c in by_q.get(name, [])]
        for c in by_q.get(name, []):
            if c.disagrees:
                flagged.setdefault(f"{c.model} vs test", []).append(name)
        m = mc.get(name)
        if m is not None:
            s, unit = m.quantity.scale, m.quantity.unit
            state = "disagree" if m.disagrees else "agree"
            rel = ">" if m.disagrees else "<="
            parts.append(f"theory and simulation {state} (|E| = {_fmt(abs(m.E) * s)} {rel} "
                         f"{_fmt(m.k)} u = {_fmt(m.k * m.u * s)} {unit})")
            if m.disagrees:
                flagged.setdefault("theory vs simulation", []).append(name)
        lines.append(f"{name}: " + "; ".join(parts) + ".")
    if flagged:
        summary = "Beyond the uncertainties: " + "; ".join(
            f"{pair} on {', '.join(names)}" for pair, names in flagged.items()) + "."
    else:
        summary = ("Theory, simulation and test agree within the validation uncertainties on every "
                   "quantity: the model error is not resolved by this test.")
    return "\n".join(lines + [summary])


def measurement_from_json(measured: Mapping, quantities: Iterable[Quantity]) -> dict[str, tuple[float, float]]:
    """D and u_D (SI) for each quantity found in a measured.json dict (its ``KEY`` and
    ``KEY_unc`` entries, per joint where the quantity has one). Quantities whose value or
    uncertainty is missing or null are left out."""
    out = {}
    for q in quantities:
        value, unc = measured.get(q.json_key), measured.get(q.json_key + "_unc")
        if q.joint is not None:
            value = value.get(str(q.joint)) if isinstance(value, Mapping) else None
            unc = unc.get(str(q.joint)) if isinstance(unc, Mapping) else None
        if isinstance(value, (int, float)) and isinstance(unc, (int, float)) \
                and math.isfinite(value) and math.isfinite(unc) and unc >= 0:
            out[q.name] = (value / q.scale, unc / q.scale)
    return out


def comparisons(study, measured: Mapping[str, tuple[float, float]], k: float = COVERAGE_K
                ) -> tuple[list[Comparison], list[ModelComparison]]:
    """The V&V 20 comparisons of each model with the test, for every quantity in ``measured``
    (name -> (D, u_D), SI; see :func:`measurement_from_json`), and of theory with simulation.

    ``study``: an uncertainty study (:class:`pipeline.model.uncertainty.UncertaintyStudy`):
    ``study.numerical`` gives ``quantities``, ``models``, nominal ``S`` and ``u_num``
    (n_models, n_q); ``study.monte_carlo`` gives ``u()`` (u_input, same shape) and
    ``u_difference()`` (theory - simulation over the paired samples)."""
    num, mc = study.numerical, study.monte_carlo
    u_in = mc.u()
    models = tuple(num.models)
    both = "theory" in models and "simulation" in models
    u_diff = mc.u_difference() if both else None
    out, pairs = [], []
    for kq, q in enumerate(num.quantities):
        if q.name not in measured:
            continue
        D, u_D = measured[q.name]
        for m, model in enumerate(models):
            if math.isfinite(num.S[m, kq]):
                out.append(compare(q, model, num.S[m, kq], D, _finite(num.u_num[m, kq]), _finite(u_in[m, kq]), u_D, k))
        if both:
            t, s = models.index("theory"), models.index("simulation")
            if math.isfinite(num.S[t, kq]) and math.isfinite(num.S[s, kq]):
                pairs.append(compare_models(q, num.S[t, kq], num.S[s, kq], _finite(num.u_num[t, kq]),
                                            _finite(num.u_num[s, kq]), _finite(u_diff[kq]), k))
    return out, pairs


def validate(study, measured: Mapping, k: float = COVERAGE_K,
             names: Iterable[str] | None = None) -> tuple[pd.DataFrame, str]:
    """Table IV in V&V 20 form (:func:`validation_table`) and its :func:`verdict` for a
    measured.json dict (edge units, with ``..._unc``): the quantities ``names`` (default: the
    ejection velocity and the joints' changes at separation, Table IV's rows) that the test
    measured. ``study`` as in :func:`comparisons`."""
    qs = study.numerical.quantities
    wanted = set(names) if names is not None else {q.name for q in qs if q.name == "ejection_velocity"
                                                    or q.name.endswith("_change_at_separation")}
    D = measurement_from_json(measured, [q for q in qs if q.name in wanted])
    rows, pairs = comparisons(study, D, k)
    return validation_table(rows), verdict(rows, pairs)


def _finite(x: float) -> float:
    """A missing uncertainty (NaN: nothing propagated) counts as 0."""
    x = float(x)
    return x if math.isfinite(x) else 0.0
