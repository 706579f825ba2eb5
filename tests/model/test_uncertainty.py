"""Parameter uncertainties as data, sampling, JCGM 101 stopping, Monte Carlo against the
closed form, sensitivity coefficients, V&V 20 glue."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.common import DEG, PROJECT_ROOT
from pipeline.errors import InputError, PipelineError
from pipeline.executor import Executor, ExecutorConfig
from pipeline.model import uncertainty as unc
from pipeline.model.data import load_manipulator

PLANAR3 = PROJECT_ROOT / "tests" / "data" / "planar3.toml"
#: The rigid arm separates at 0.15 s and never sticks: a short flight keeps the tests quick.
SHORT = unc.Numerics(t_flight=0.3, t_max=0.3)

#: Only the rail's closed-form inputs uncertain: springs, stroke, masses (centroids stay on
#: the rail line, so the straight frictionless arm stays rigid).
CLOSED_FORM = """
[esd.stiffness_per_spring_N_m]
u = 10.0
distribution = "normal"
note = "2 % of 500 N/m"
[esd.compression_mm]
u = 1.0
distribution = "uniform"
note = "2 % of 50 mm"
[friction.static_Nm]
u = 0.0
distribution = "normal"
note = "frictionless"
[friction.coulomb_Nm]
u = 0.0
distribution = "normal"
note = "frictionless"
[friction.damping_Nms_rad]
u = 0.0
distribution = "normal"
note = "frictionless"
[body.default.mass_kg]
u = 0.05
distribution = "normal"
note = "per body"
[body.default.centroid_mm]
u = 0.0
distribution = "normal"
note = "on the rail line"
[body.default.inertia_rel]
u = 0.0
distribution = "normal"
note = "does not enter the rigid push"
[initial_joints.q_deg]
u = 0.0
distribution = "normal"
note = "straight arm"
"""


@pytest.fixture(scope="module")
def threads():
    with Executor(ExecutorConfig(workers=1, processes=False)) as ex:
        yield ex


@pytest.fixture(scope="module")
def rigid(tmp_path_factory):
    """The 3R test arm straight along the rail, frictionless: a rigid body on the spring pair."""
    path = tmp_path_factory.mktemp("unc") / "closed.toml"
    path.write_text(CLOSED_FORM)
    arm = load_manipulator(PLANAR3).without_friction()
    return unc.load_uncertainties(arm, (0.0, 0.0, 0.0), path)


def closed_form(inputs):
    """v = l sqrt(2k/m), t = pi/2 sqrt(m/2k) and their first-order standard uncertainties."""
    arm = inputs.arm
    k, l, m = arm.esd.stiffness, arm.esd.compression, arm.total_mass
    p = {q.name: q for q in inputs.parameters}
    u_k = p["esd.stiffness_per_spring"].u
    u_l = p["esd.compression"].u
    u_m = math.sqrt(sum(q.u**2 for q in inputs.parameters if q.kind == "mass"))
    v, t = l * math.sqrt(2 * k / m), math.pi / 2 * math.sqrt(m / (2 * k))
    u_v = v * math.sqrt((u_k / (2 * k))**2 + (u_l / l)**2 + (u_m / (2 * m))**2)
    u_t = t * math.sqrt((u_k / (2 * k))**2 + (u_m / (2 * m))**2)
    return v, t, u_v, u_t


# -- the data file ---------------------------------------------------------------------------


def test_default_file_covers_every_measured_parameter(arm, attitudes):
    inputs = unc.load_uncertainties(arm, attitudes["attitude1"].q)
    names = set(inputs.names)
    assert {"esd.stiffness_per_spring", "esd.compression", "friction.static", "friction.coulomb",
            "friction.damping"} <= names
    for b in arm.bodies:
        assert {f"body.{b.name}.mass", f"body.{b.name}.inertia"} | {f"body.{b.name}.centroid_{a}" for a in "xyz"} <= names
    assert {f"joint{j}.q0" for j in arm.plane_joints} <= names
    for p in inputs.parameters:
        assert p.u > 0 and p.distribution in unc.DISTRIBUTIONS and p.assumption
    table = unc.input_table(inputs)
    assert len(table) == len(inputs.parameters) and table["assumption"].str.len().min() > 0


def test_overrides_and_tracker(arm, attitudes):
    q0 = attitudes["attitude3"].q
    inputs = unc.load_uncertainties(arm, q0, joints_unc={2: 0.05 * DEG},
                                    overrides={"friction.damping": (6.0, 0.1)})
    p = dict(zip(inputs.names, inputs.parameters))
    assert (p["friction.damping"].nominal, p["friction.damping"].u, p["friction.damping"].source) == (6.0, 0.1, "override")
    assert p["joint2.q0"].u == pytest.approx(0.05 * DEG) and p["joint2.q0"].source.startswith("tracker")
    assert p["joint4.q0"].u == pytest.approx(0.2 * DEG)        # the file's default
    nominal_arm, q = inputs.apply(inputs.nominal)
    assert nominal_arm.friction.damping == 6.0 and np.allclose(q, q0)
    assert unc.joints_unc_from_measured({"initial_joints_measured_deg_unc": {"2": 0.1}}) == {2: pytest.approx(0.1 * DEG)}
    with pytest.raises(InputError, match="unknown parameter"):
        unc.load_uncertainties(arm, q0, overrides={"friction.B": (6.0, 0.1)})


def test_apply_builds_the_perturbed_arm(arm, attitudes):
    inputs = unc.load_uncertainties(arm, attitudes["attitude1"].q)
    v = inputs.nominal.copy()
    names = list(inputs.names)
    v[names.index("esd.stiffness_per_spring")] = 800.0
    v[names.index("body.link2.mass")] = 35.0
    v[names.index("body.link2.centroid_y")] = -0.5
    v[names.index("body.link2.inertia")] = 1.1
    v[names.index("joint4.q0")] += 0.01
    v[names.index("friction.coulomb")] = -1.0
    a, q = inputs.apply(v)
    assert a.esd.stiffness == 800.0 and a.bodies[2].mass == 35.0 and a.bodies[2].centroid[1] == -0.5
    assert np.allclose(a.bodies[2].inertia, 1.1 * arm.bodies[2].inertia)
    assert q[3] == pytest.approx(attitudes["attitude1"].q[3] + 0.01)
    assert a.friction.coulomb == 0.0                                   # clipped
    assert arm.bodies[2].mass == 34.83                                 # the original is untouched


BAD = [
    ("u = 8.0", "u = -1.0", "esd.stiffness_per_spring_N_m.u", ">= 0"),
    ("u = 8.0", "u = nan", "esd.stiffness_per_spring_N_m.u", "finite"),
    ('u = 0.5\ndistribution = "uniform"', 'u = 0.5\ndistribution = "gamma"', "esd.compression_mm.distribution",
     "unknown distribution"),
]


@pytest.mark.parametrize("old,new,field,problem", BAD)
def test_bad_file_is_one_line_input_error(tmp_path, arm, attitudes, old, new, field, problem):
    text = unc.DEFAULT_UNCERTAINTY.read_text()
    assert old in text
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(InputError) as err:
        unc.load_uncertainties(arm, attitudes["attitude1"].q, path)
    msg = str(err.value)
    assert "\n" not in msg and str(path) in msg and field in msg and problem in msg


def test_bad_override_and_tracker_values(arm, attitudes):
    q0 = attitudes["attitude1"].q
    with pytest.raises(InputError, match="friction.damping"):
        unc.load_uncertainties(arm, q0, overrides={"friction.damping": (6.0, -0.1)})
    with pytest.raises(InputError, match="initial_joints_measured_deg_unc"):
        unc.load_uncertainties(arm, q0, joints_unc={2: math.nan})


# -- sampling and stopping ---------------------------------------------------------------------


@pytest.mark.parametrize("dist", unc.DISTRIBUTIONS)
def test_distributions_have_unit_standard_deviation(dist):
    x = unc.standard_ppf(dist, unc.unit_samples(1, 4000, seed=1)[:, 0])
    assert abs(x.mean()) < 0.01 and x.std() == pytest.approx(1.0, rel=0.01)


def test_samples_are_seeded_and_batches_independent():
    a = unc.unit_samples(5, 64, seed=3, batch=0)
    assert np.array_equal(a, unc.unit_samples(5, 64, seed=3, batch=0))
    assert not np.allclose(a, unc.unit_samples(5, 64, seed=3, batch=1))
    s = unc.unit_samples(5, 64, seed=3, method="sobol")
    assert s.shape == (64, 5) and (s > 0).all() and (s < 1).all()
    with pytest.raises(PipelineError, match="power of 2"):
        unc.unit_samples(5, 60, seed=3, method="sobol")


def test_jcgm_tolerance_and_stopping_rule():
    # u = 0.0123 written to 2 digits is 12 x 10^-3: delta = 0.5e-3
    assert unc.jcgm_tolerance(np.array([0.0123]), 2)[0] == pytest.approx(0.5e-3)
    assert unc.jcgm_tolerance(np.array([5.2]), 1)[0] == pytest.approx(0.5)
    rng = np.random.default_rng(0)
    h = 10
    stds = 0.0123 + rng.normal(0, 1e-4, (h, 2))      # sd of the average: 3e-5 -> 2 sd << delta
    stds[:, 1] = 0.0123 + rng.normal(0, 3e-3, h)     # sd of the average ~1e-3 -> 2 sd > delta
    means = 1.0 + rng.normal(0, 1e-5, (h, 2))
    assert unc.jcgm_stable(means, stds, 2).tolist() == [True, False]
    assert not unc.jcgm_stable(means[:1], stds[:1], 2).any()          # one batch: never


# -- propagation --------------------------------------------------------------------------------


def test_monte_carlo_matches_first_order_on_the_closed_form(rigid, threads):
    """Theory only (fast): MC std of v and t against first-order propagation of
    v = l sqrt(2k/m), t = pi/2 sqrt(m/2k); and the sensitivity coefficients agree too."""
    v, t, u_v, u_t = closed_form(rigid)
    nominal = unc.evaluate(*rigid.apply(rigid.nominal), models=("theory",))[0]
    assert nominal[1] == pytest.approx(v, rel=1e-9) and nominal[0] == pytest.approx(t, rel=1e-9)
    mc = unc.monte_carlo(rigid, threads, unc.MCSettings(samples=64, batch_size=32, seed=7), models=("theory",),
                         numerics=SHORT)
    assert mc.n == 64 and mc.batches == (32, 32) and not mc.failures
    u = mc.u()[0]
    assert u[1] == pytest.approx(u_v, rel=0.1)
    assert u[0] == pytest.approx(u_t, rel=0.1)
    sens = unc.sensitivity_coefficients(rigid, threads, models=("theory",), numerics=SHORT)
    assert sens.u_first_order[0, 1] == pytest.approx(u_v, rel=0.01)
    assert sens.u_first_order[0, 0] == pytest.approx(u_t, rel=0.01)
    table = sens.table()
    top = table[(table.quantity == "ejection_velocity_mm_s")].sort_values("share").iloc[-1]
    assert top.parameter == "esd.compression"          # 2 % on l counts fully, 2 % on k by half


def test_control_variate_is_unbiased_and_settles_faster():
    """A synthetic near-linear output: the control-variate estimates agree with the plain ones
    within their noise and their batch-to-batch spread is far smaller."""
    rng = np.random.default_rng(0)
    M, d = 400, 3
    x = rng.normal(0, 1, (M, d))
    c = np.array([2.0, 1.0, 0.5])
    y = (x @ c + 0.05 * x[:, 0] ** 2)[:, None, None]
    lin = (x @ c)[:, None, None]
    var_lin = np.array([[np.sum(c**2)]])
    m_cv, u_cv = unc._cv_stats(y, lin, var_lin)
    m, u = unc._cv_stats(y, None, None)
    assert u_cv[0, 0] == pytest.approx(u[0, 0], rel=0.1)
    batches = [slice(i, i + 50) for i in range(0, M, 50)]
    spread = np.std([unc._cv_stats(y[b], None, None)[1][0, 0] for b in batches])
    spread_cv = np.std([unc._cv_stats(y[b], lin[b], var_lin)[1][0, 0] for b in batches])
    assert spread_cv < spread / 5
    exact = math.sqrt(np.sum(c**2) + 2 * 0.05**2)
    err, err_cv = [], []
    for seed in range(20):
        xs = np.random.default_rng(seed + 1).normal(0, 1, (100, d))
        ys, ls = (xs @ c + 0.05 * xs[:, 0] ** 2)[:, None, None], (xs @ c)[:, None, None]
        err.append(unc._cv_stats(ys, None, None)[1][0, 0] - exact)
        err_cv.append(unc._cv_stats(ys, ls, var_lin)[1][0, 0] - exact)
    assert np.sqrt(np.mean(np.square(err_cv))) < np.sqrt(np.mean(np.square(err))) / 3


def test_monte_carlo_is_reproducible(rigid, threads):
    s = unc.MCSettings(samples=8, batch_size=4, seed=11)
    a = unc.monte_carlo(rigid, threads, s, models=("theory",), numerics=SHORT)
    b = unc.monte_carlo(rigid, threads, s, models=("theory",), numerics=SHORT)
    assert np.array_equal(a.values, b.values) and np.array_equal(a.outputs, b.outputs, equal_nan=True)


def test_vv20_glue(rigid, threads):
    from pipeline.validation import comparisons, validate, validation_table, verdict

    study = unc.numerical_uncertainty(rigid, SHORT)
    assert study.u_num.shape == (2, len(study.quantities)) and np.all(study.u_num[np.isfinite(study.u_num)] >= 0)
    mc = unc.monte_carlo(rigid, threads, unc.MCSettings(samples=8, batch_size=4), numerics=SHORT)
    v = study.S[1, 1]
    whole = unc.UncertaintyStudy(study, mc, None, 1)
    rows, pairs = comparisons(whole, {"ejection_velocity": (v * 0.95, 0.002)})
    df = validation_table(rows)
    assert list(df.model) == ["theory", "simulation"] and df.disagrees.all()
    assert "simulation disagrees" in verdict(rows, pairs)
    measured = {"ejection_velocity_mm_s": v * 1e3, "ejection_velocity_mm_s_unc": 2.0,
                "joint_change_at_separation_deg": {"1": 0.0, "2": 0.0, "3": 0.0},
                "joint_change_at_separation_deg_unc": {"1": 0.1, "2": 0.1, "3": 0.1}}
    table, text = validate(whole, measured)
    assert len(table) == 2 * 4 and not table.disagrees.any() and "agree within" in text
    import json

    record = json.loads(json.dumps(unc.study_json(whole)))
    assert record["samples"] == 8 and not record["adaptive"] and len(record["predictions"]) == 2 * len(study.quantities)
    assert "Monte Carlo: 8 lhs samples" in unc.study_text(whole)


def test_sensitivity_figure(rigid, threads):
    from matplotlib.figure import Figure

    sens = unc.sensitivity_coefficients(rigid, threads, models=("theory",), numerics=SHORT)
    fig = unc.sensitivity_figure(sens.table(), quantities_shown=["ejection_velocity_mm_s", "ejection_time_s"])
    assert isinstance(fig, Figure) and len(fig.axes) == 2
    assert [t.get_text() for t in fig.axes[0].get_yticklabels()][-1] == "ESD stroke"   # largest on top


@pytest.mark.slow
def test_closed_form_theory_and_simulation_on_processes(rigid):
    """Both models, 200 samples on a local process cluster: MC std within 5 % of first order."""
    _, _, u_v, u_t = closed_form(rigid)
    with Executor(ExecutorConfig(workers=2)) as ex:
        mc = unc.monte_carlo(rigid, ex, unc.MCSettings(samples=200, batch_size=100, seed=5), numerics=SHORT)
    u = mc.u()
    for m in range(2):
        assert u[m, 1] == pytest.approx(u_v, rel=0.05)
        assert u[m, 0] == pytest.approx(u_t, rel=0.05)


@pytest.mark.slow
def test_monte_carlo_identical_on_1_2_4_workers(arm, attitudes):
    """The paper's arm (both models, every parameter uncertain): bit-identical outputs."""
    inputs = unc.load_uncertainties(arm, attitudes["attitude3"].q)
    settings = unc.MCSettings(samples=24, batch_size=8, chunk_size=3, seed=4)
    runs = []
    for n in (1, 2, 4):
        with Executor(ExecutorConfig(workers=n)) as ex:
            runs.append(unc.monte_carlo(inputs, ex, settings))
    for mc in runs[1:]:
        assert np.array_equal(mc.values, runs[0].values)
        assert np.array_equal(mc.outputs, runs[0].outputs, equal_nan=True)


@pytest.mark.slow
def test_adaptive_stopping_converges_on_the_closed_form(rigid):
    with Executor(ExecutorConfig(workers=2)) as ex:
        mc = unc.monte_carlo(rigid, ex, unc.MCSettings(batch_size=50, max_samples=3000, n_dig=1,
                                                       stop_on=("ejection_velocity", "ejection_time")),
                             models=("theory",), numerics=SHORT)
    assert mc.converged and mc.n < 3000 and mc.n % 50 == 0
    assert mc.n >= 5 * 50                                   # min_batches


@pytest.mark.slow
def test_adaptive_stopping_with_the_control_variate_two_digits(rigid):
    """With the first-order model as control variate the 2-digit rule holds at min_batches on
    the near-linear closed form, and u agrees with first-order propagation to 2 digits."""
    _, _, u_v, u_t = closed_form(rigid)
    settings = unc.MCSettings(batch_size=50, max_samples=2000, n_dig=2, stop_on=("ejection_velocity", "ejection_time"))
    with Executor(ExecutorConfig(workers=2)) as ex:
        sens = unc.sensitivity_coefficients(rigid, ex, models=("theory",), numerics=SHORT)
        mc = unc.monte_carlo(rigid, ex, settings, models=("theory",), numerics=SHORT, linear=sens)
    assert mc.converged and mc.n == 250
    assert mc.u()[0, 1] == pytest.approx(u_v, rel=0.005) and mc.u()[0, 0] == pytest.approx(u_t, rel=0.005)


@pytest.mark.slow
def test_sobol_indices_on_the_closed_form(rigid):
    with Executor(ExecutorConfig(workers=2)) as ex:
        res = unc.sobol_indices(rigid, ex, models=("theory",), numerics=SHORT, n=128, seed=2)
    t = res.table
    v = t[t.quantity == "ejection_velocity_mm_s"].set_index("group")
    p = {q.name: q for q in rigid.parameters}
    arm = rigid.arm
    shares = {"ESD stroke": (p["esd.compression"].u / arm.esd.compression) ** 2,
              "spring stiffness": (p["esd.stiffness_per_spring"].u / (2 * arm.esd.stiffness)) ** 2,
              "masses": sum(q.u**2 for q in rigid.parameters if q.kind == "mass") / (2 * arm.total_mass) ** 2}
    total = sum(shares.values())
    assert v.loc["ESD stroke", "ST"] > v.loc["spring stiffness", "ST"] > v.loc["masses", "ST"]
    for group, share in shares.items():
        assert v.loc[group, "S1"] == pytest.approx(share / total, abs=0.1)


@pytest.mark.slow
def test_verdict_on_a_wrong_damping(arm, attitudes):
    """The acceptance case at the library level: a "test" that is the simulation with B = 6.0
    (as rendered footage is), the model at B = 4.8 with only B uncertain (u = 0.3; the other
    parameters are exactly those the footage was made with), tracker-like u_D. The simulation
    disagrees with the test on the ejection velocity; so does the theory (model-form error)."""
    from pipeline.validation import comparisons, validation_table, verdict

    q0 = attitudes["attitude3"].q
    truth = unc.evaluate(arm.with_damping(6.0), q0, ("simulation",))[0]
    qs = unc.quantities(arm)
    u_D = {"ejection_velocity": 0.5e-3, "joint2_change_at_separation": 0.02 * DEG,
           "joint4_change_at_separation": 0.02 * DEG}
    measured = {q.name: (truth[k], u_D[q.name]) for k, q in enumerate(qs) if q.name in u_D}
    inputs = unc.load_uncertainties(arm.with_damping(4.8), q0).only("friction.damping")
    assert inputs.active == (inputs.names.index("friction.damping"),)
    study = unc.numerical_uncertainty(inputs)
    with Executor(ExecutorConfig(workers=2)) as ex:
        mc = unc.monte_carlo(inputs, ex, unc.MCSettings(samples=32, batch_size=16))
    rows, pairs = comparisons(unc.UncertaintyStudy(study, mc, None, 2), measured)
    df = validation_table(rows).set_index(["quantity", "model"])
    assert df.loc[("ejection_velocity_mm_s", "simulation"), "disagrees"]
    assert df.loc[("ejection_velocity_mm_s", "theory"), "disagrees"]
    text = verdict(rows, pairs)
    assert "simulation disagrees with the test" in text.splitlines()[0]


# -- the command line ---------------------------------------------------------------------------


@pytest.mark.parametrize("extra,words", [(["--samples", "1"], "--samples"), (["--workers", "0"], "--workers"),
                                         (["--scheduler", "xyz://h:1"], "address scheme")])
def test_cli_bad_options_are_one_line_errors(capsys, extra, words):
    from pipeline.cli import main

    assert main(["model", "--attitude", "attitude1", "--uncertainty", *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err and err.startswith("pipeline model: error:")


@pytest.mark.slow
def test_cli_unreachable_scheduler_writes_nothing(capsys, tmp_path, monkeypatch):
    from pipeline.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["model", "--attitude", "attitude1", "--uncertainty", "--scheduler", "tcp://127.0.0.1:9"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.count("\n") == 1 and "cannot reach" in captured.err
    assert list(tmp_path.iterdir()) == []
