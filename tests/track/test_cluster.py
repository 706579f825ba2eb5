"""Fits whose errors are shared by groups of samples (a lossy video's predicted frames between
two keyframes): the cluster-robust covariance against its textbook special case and against
the scatter of repeated draws, and the covariance that is at least both."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.track import events as ev


def _design(n=120):
    tau = np.linspace(-0.06, 0.06, n)
    return tau, np.column_stack([tau**p for p in range(4)])


def test_one_sample_per_group_is_the_heteroscedasticity_robust_covariance():
    """With every sample its own group the sandwich is White's (HC1: n/(n-k) times
    (A'A)^-1 A' diag(r^2) A (A'A)^-1)."""
    rng = np.random.default_rng(0)
    _, A = _design()
    r = rng.normal(0, 1e-4, len(A))
    bread = np.linalg.inv(A.T @ A)
    n, k = A.shape
    hc1 = n / (n - k) * bread @ (A.T * r**2) @ A @ bread
    assert ev.cluster_cov(A, r, np.arange(n)) == pytest.approx(hc1, rel=1e-9)


def test_too_few_groups_give_none():
    _, A = _design()
    assert ev.cluster_cov(A, np.ones(len(A)), np.arange(len(A)) // 40) is None  # 3 groups


def test_shared_errors_the_white_covariance_misses_the_sandwich_holds():
    """Samples in groups of 12 sharing an offset of 150 um besides 40 um of white noise: over
    300 draws the slope of a cubic scatters about 2.5 times as far as the white covariance says;
    the cluster-robust standard error, averaged over the draws, is within 25 % of the scatter."""
    rng = np.random.default_rng(1)
    tau, A = _design(204)
    groups = np.arange(len(tau)) // 12
    slopes, white, robust = [], [], []
    for _ in range(300):
        y = rng.normal(0, 150e-6, groups.max() + 1)[groups] + rng.normal(0, 40e-6, len(tau))
        c, *_ = np.linalg.lstsq(A, y, rcond=None)
        r = y - A @ c
        slopes.append(c[1])
        white.append(np.sqrt(r @ r / (len(r) - 4) * np.linalg.inv(A.T @ A)[1, 1]))
        robust.append(np.sqrt(ev.cluster_cov(A, r, groups)[1, 1]))
    spread = np.std(slopes)
    assert spread > 2.0 * np.mean(white)
    assert np.mean(robust) == pytest.approx(spread, rel=0.25)


def test_psd_max_is_at_least_both_in_every_direction():
    rng = np.random.default_rng(2)
    X, Y = rng.normal(size=(4, 4)), rng.normal(size=(4, 4))
    a, b = X @ X.T + 0.1 * np.eye(4), Y @ Y.T
    c = ev.psd_max(a, b)
    assert np.linalg.eigvalsh(c - a).min() > -1e-9
    assert np.linalg.eigvalsh(c - b).min() > -1e-9
    assert ev.psd_max(a, 0.5 * a) == pytest.approx(a)  # b within a: a itself


@pytest.mark.parametrize("nu, rel", [(3, 8e-3), (5, 1.5e-3), (11, 1e-4), (30, 1e-5), (200, 1e-6)])
def test_student_factor_is_students_t_over_the_normal(nu, rel):
    from scipy.stats import norm, t

    assert ev.student_factor(nu) == pytest.approx(t.ppf(0.975, nu) / norm.ppf(0.975), rel=rel)
