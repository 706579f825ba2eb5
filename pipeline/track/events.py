"""Events and values from sampled signals by local least-squares fits (never frame
differences). Pure functions of arrays: times ``t`` (F,) s and a signal ``y`` (F,) in SI.

A local fit is a polynomial in tau = t - tc over a window of half-width ``half`` (s); with a
``kink`` it also carries one-sided terms min(tau, 0)^2 and min(tau, 0)^3, so jumps of the
second and third derivatives at tc do not bias it: at separation the spring force reaches
zero (a jump of the jerk) and the rail lets go of the base's x and yaw, whose coupling to z
through the mass matrix makes the base's acceleration jump.
Uncertainties are standard uncertainties from the fit's covariance, with the noise level
estimated from its residuals. The residual tracking error is not white: it is correlated over
about a pixel of motion (pixel locking), so the covariance is scaled by n / n_eff, the
effective number of independent samples from the residuals' own autocorrelation
(:func:`correlation_factor`). Where the errors are shared by groups of samples (a lossy video's
predicted frames between two keyframes), a fit can be told the groups (``cluster``) and its
covariance holds their scatter too (:func:`cluster_cov`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.common.lsq import least_squares, parabolic_minimum

__all__ = ["LocalFit", "Start", "Crossing", "START_WINDOW", "MAX_LAG_FRACTION", "KNOT_ITERATIONS", "CLUSTER_MIN",
           "correlation_factor", "cluster_cov", "psd_max", "student_factor",
           "noise_level", "local_fit", "smooth", "savgol", "motion_start", "rest_level", "crossing", "rest_value",
           "held_scatter", "held_until", "held_value", "STICK_EVIDENCE", "STICK_TRAVEL", "KNOT_SAMPLES", "stick_time",
           "locking", "Locking", "slope"]


@dataclass(frozen=True)
class LocalFit:
    """A fitted local polynomial: coefficients (k,), their covariance (k, k), centre tc (s),
    residual rms (signal units), degree, whether it carries the kink term, frames used, and
    the instants (s) of its further kinks (:func:`local_fit`'s ``knots``), those of them that
    carry a jump of the third derivative as well, and whether the kink's side before tc
    carries the push's bend (:func:`local_fit`'s ``bend``)."""

    coef: np.ndarray
    cov: np.ndarray
    tc: float
    sigma: float
    degree: int
    kink: bool
    n: int
    knots: tuple[float, ...] = ()
    knot_jerks: tuple[float, ...] = ()
    bend: bool = False

    def basis(self, t: float, deriv: int = 0) -> np.ndarray:
        """Row (k,) mapping coefficients to the ``deriv``-th derivative at time ``t``."""
        tau = t - self.tc
        row = [(math.factorial(p) / math.factorial(p - deriv)) * tau ** (p - deriv) if p >= deriv else 0.0
               for p in range(self.degree + 1)]
        if self.kink:
            m = min(tau, 0.0)
            neg = 1.0 if tau < 0 else 0.0
            row.append([m**2, 2 * m, 2.0 * neg, 0.0][deriv] if deriv <= 3 else 0.0)
            row.append([m**3, 3 * m**2, 6 * m, 6.0 * neg][deriv] if deriv <= 3 else 0.0)
            if self.bend:
                row.append([m**4, 4 * m**3, 12 * m**2, 24 * m][deriv] if deriv <= 3 else 0.0)
                row.append([m**5, 5 * m**4, 20 * m**3, 60 * m**2][deriv] if deriv <= 3 else 0.0)
        for s in self.knots:
            m = max(t - s, 0.0) if s > self.tc else min(t - s, 0.0)
            row.append([m**2, 2 * m, 2.0 * (m != 0.0), 0.0][deriv] if deriv <= 3 else 0.0)
        for s in self.knot_jerks:
            m = max(t - s, 0.0) if s > self.tc else min(t - s, 0.0)
            row.append([m**3, 3 * m**2, 6 * m, 6.0 * (m != 0.0)][deriv] if deriv <= 3 else 0.0)
        return np.array(row)

    def at(self, t: float, deriv: int = 0) -> tuple[float, float]:
        """(value, standard uncertainty) of the ``deriv``-th derivative at ``t``."""
        g = self.basis(t, deriv)
        return float(g @ self.coef), float(math.sqrt(max(g @ self.cov @ g, 0.0)))


#: Longest lag (fraction of the samples) searched for the residuals' autocorrelation.
MAX_LAG_FRACTION = 0.25


def correlation_factor(res: np.ndarray, index: np.ndarray | None = None) -> float:
    """n / n_eff >= 1 for residuals ``res`` (n,) of a least-squares fit at integer sample
    positions ``index`` (n,) (frame numbers; None: consecutive): 1 + 2 sum rho_k over the
    initial positive sequence of the residuals' autocorrelation rho_k (lags in frames, up to
    MAX_LAG_FRACTION of n; missing frames leave their pairs out). Scaling a white-noise
    covariance by it gives the variance of averages of correlated errors."""
    n = len(res)
    if n < 8:
        return 1.0
    idx = np.arange(n) if index is None else np.asarray(index, int) - int(np.min(index))
    span = int(idx.max()) + 1
    dense, have = np.zeros(span), np.zeros(span)
    dense[idx] = res - np.mean(res)
    have[idx] = 1.0
    c0 = float(dense @ dense) / n
    if c0 <= 0:
        return 1.0
    total = 0.0
    for k in range(1, max(1, int(MAX_LAG_FRACTION * n)) + 1):
        pairs = float(have[:-k] @ have[k:])
        if pairs < 4:
            break
        rho = float(dense[:-k] @ dense[k:]) / pairs / c0
        if rho <= 0:
            break
        total += rho
    return 1.0 + 2.0 * total


#: Fewest groups of samples for a cluster-robust covariance (fewer: the scatter of their sums
#: says too little).
CLUSTER_MIN = 8


def cluster_cov(A: np.ndarray, res: np.ndarray, labels: np.ndarray) -> np.ndarray | None:
    """Cluster-robust covariance (k, k) of least-squares coefficients for the design ``A``
    (n, k) and residuals ``res`` (n,) whose errors are shared within groups ``labels`` (n,)
    and independent between them: the sandwich (A'A)^-1 [sum_g (A_g' r_g)(A_g' r_g)'] (A'A)^-1
    with the small-sample factor G/(G-1) (n-1)/(n-k). None for fewer than :data:`CLUSTER_MIN`
    groups."""
    groups, inverse = np.unique(labels, return_inverse=True)
    G, (n, k) = len(groups), A.shape
    if G < CLUSTER_MIN or n <= k:
        return None
    scores = np.zeros((G, k))
    np.add.at(scores, inverse, A * res[:, None])
    bread = np.linalg.pinv(A.T @ A)
    return G / (G - 1) * (n - 1) / (n - k) * bread @ (scores.T @ scores) @ bread


def psd_max(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The least covariance (k, k) at least as large as both ``a`` and ``b`` in every direction
    that ``a`` spans: c - a and c - b positive semi-definite, so that every linear
    combination's variance under c is the larger of the two (``a`` positive definite)."""
    try:
        L = np.linalg.cholesky(a)
    except np.linalg.LinAlgError:
        return a
    Li = np.linalg.inv(L)
    lam, V = np.linalg.eigh(Li @ b @ Li.T)
    M = (V * np.maximum(lam, 1.0)) @ V.T
    c = L @ M @ L.T
    return 0.5 * (c + c.T)


_Z975 = 1.959963984540054  # the standard normal's 97.5 % quantile


def student_factor(nu: float) -> float:
    """t(0.975, nu) / z(0.975): how much wider a 95 % interval is when the noise level comes
    from ``nu`` residual degrees of freedom (>= 3) rather than being known (Cornish-Fisher
    expansion of Student's t: within 0.7 % at nu = 3, 0.1 % at 5, 1e-4 from 10). A fit's standard
    uncertainty scaled by it covers its error at 2u as often as one with a known noise level."""
    z, n = _Z975, max(float(nu), 3.0)
    t = (z + (z**3 + z) / (4 * n) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * n**2)
         + (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / (384 * n**3))
    return t / z


def _frame_index(t: np.ndarray) -> np.ndarray:
    """Integer frame numbers (n,) of sample times ``t`` (n,) on an even grid."""
    if len(t) < 2:
        return np.zeros(len(t), int)
    dt = float(np.min(np.diff(t)))
    return np.rint((t - t[0]) / dt).astype(int) if dt > 0 else np.arange(len(t))


def noise_level(y: np.ndarray) -> float:
    """Robust white-noise standard deviation of a smooth signal ``y`` (F,) from its third
    differences (median absolute deviation)."""
    d = np.diff(y[np.isfinite(y)], 3)
    if len(d) < 5:
        return math.nan
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(20.0))


def local_fit(t: np.ndarray, y: np.ndarray, tc: float, half: float, degree: int = 3,
              kink: bool = False, jump: tuple[float, float] | None = None,
              cluster: np.ndarray | None = None, knots=(), bend: tuple | None = None) -> LocalFit:
    """Least-squares polynomial (plus the kink term) to the finite samples within ``half`` of
    ``tc``; raises ValueError if too few samples. ``jump`` (value, standard uncertainty), in
    signal units per s^2: a prior on the kink's jump of the second derivative at ``tc``
    (after minus before), combined with the samples' own estimate of it. ``cluster`` (F,):
    groups of samples whose errors may be shared (labels); the covariance is then at least
    the cluster-robust one (:func:`cluster_cov`, :func:`psd_max`). ``knots``: further kinks,
    each (instant s, jump of the second derivative there, its standard uncertainty; inf:
    free), a term (t - s)^2 on the side of the instant away from ``tc`` (zero between them,
    so the value and rate at ``tc`` keep their meaning); one with fewer than
    :data:`KNOT_SAMPLES` samples beyond it in the window is left out. A knot given as (instant,
    jump, unc, jump of the third derivative, its unc) carries a term (t - s)^3 as well, with
    that prior. ``bend`` (c4, unc, c5, unc): with the kink, the side before ``tc`` carries the
    terms (t - tc)^4 and (t - tc)^5 with these priors on their coefficients (a 24th of the
    signal's fourth derivative there, a 120th of its fifth)."""
    sel = (np.abs(t - tc) <= half) & np.isfinite(y)
    tau = t[sel] - tc
    cols = [tau**p for p in range(degree + 1)]
    if kink:
        cols += [np.minimum(tau, 0.0) ** 2, np.minimum(tau, 0.0) ** 3]
    priors = [(degree + 1, -0.5 * jump[0], 0.5 * jump[1])] if kink and jump is not None else []
    bent = kink and bend is not None
    if bent:
        b4, u4, b5, u5 = bend
        priors += [(len(cols), b4, u4), (len(cols) + 1, b5, u5)]
        cols += [np.minimum(tau, 0.0) ** 4, np.minimum(tau, 0.0) ** 5]
    used = []
    jerks = []
    for knot in knots:
        s, value, unc = knot[:3]
        m = np.maximum(tau - (s - tc), 0.0) if s > tc else np.minimum(tau - (s - tc), 0.0)
        if np.count_nonzero(m) < KNOT_SAMPLES:
            continue
        used.append(float(s))
        # the term's coefficient is half the jump (after minus before) beyond tc, minus half before it
        sign = 1.0 if s > tc else -1.0
        priors.append((len(cols), sign * 0.5 * value, 0.5 * unc))
        cols.append(m**2)
        if len(knot) > 3:
            # its coefficient is a sixth of the third derivative's jump, signed as above
            jerks.append((s, m**3, sign * knot[3] / 6, knot[4] / 6))
    for s, m3, value, unc in jerks:
        priors.append((len(cols), value, unc))
        cols.append(m3)
    A = np.column_stack(cols)
    k = A.shape[1]
    if len(tau) < k + 3:
        raise ValueError(f"only {len(tau)} samples in the window around t = {tc:.4f} s")
    # solved and combined with the priors in columns scaled to unit size: the terms' sizes span
    # many decades (tau^3 over 0.1 s is 1e-3), which an unscaled normal matrix loses
    scale = np.maximum(np.abs(A).max(axis=0), 1e-300)
    As = A / scale
    coef, *_ = np.linalg.lstsq(As, y[sel], rcond=None)
    res = y[sel] - As @ coef
    sigma = float(np.sqrt(np.sum(res**2) / (len(tau) - k)))
    cov = sigma**2 * correlation_factor(res, _frame_index(t[sel])) * np.linalg.pinv(As.T @ As)
    shared = cluster_cov(As, res, np.asarray(cluster)[sel]) if cluster is not None else None
    if shared is not None:
        cov = psd_max(cov, shared)
    cov = cov * student_factor(len(tau) - k) ** 2  # the noise level from few residuals
    for i, value, unc in priors:
        coef, cov = _with_prior(coef, cov, i, value * scale[i], unc * scale[i])
    coef, cov = coef / scale, cov / np.outer(scale, scale)
    return LocalFit(coef, cov, tc, sigma, degree, kink, len(tau), tuple(used),
                    tuple(j[0] for j in jerks), bent)


#: Fewest samples beyond a further kink (:func:`local_fit`'s ``knots``) for its term to be fitted.
KNOT_SAMPLES = 5


def _with_prior(coef: np.ndarray, cov: np.ndarray, i: int, value: float, unc: float) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients (k,) with covariance (k, k) combined with an independent Gaussian prior
    ``value`` +- ``unc`` on coefficient ``i`` (information form: the posterior of a linear fit)."""
    if not (math.isfinite(value) and unc > 0):
        return coef, cov
    info = np.linalg.pinv(cov)
    rhs = info @ coef
    info[i, i] += 1.0 / unc**2
    rhs[i] += value / unc**2
    post = np.linalg.pinv(info)
    return post @ rhs, 0.5 * (post + post.T)


def smooth(t: np.ndarray, y: np.ndarray, half_frames: int, deriv: int = 0, degree: int = 3) -> np.ndarray:
    """Savitzky-Golay value or derivative (F,) of ``y`` (F,) sampled evenly at ``t``; NaN
    stays NaN (short runs of finite samples are left NaN)."""
    out = np.full(len(y), np.nan)
    win = 2 * half_frames + 1
    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    ok = np.isfinite(y)
    m = np.concatenate([[False], ok, [False]]).astype(int)
    starts, ends = np.flatnonzero(np.diff(m) == 1), np.flatnonzero(np.diff(m) == -1)
    for a, b in zip(starts, ends):
        if b - a >= win:
            out[a:b] = savgol(y[a:b], half_frames, degree, deriv, dt)
    return out


def savgol(y: np.ndarray, half: int, degree: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """Savitzky-Golay filter (n,) of ``y`` (n,) (n >= 2 half + 1): the ``deriv``-th derivative
    (units of y per ``delta``^deriv) of a least-squares polynomial of ``degree`` over 2 half + 1
    samples around each; the first and last half samples from the polynomial of the first and
    last window (scipy's mode "interp"). Plain numpy: scipy.signal costs ~1 s to import."""
    win = 2 * half + 1
    pos = np.arange(-half, half + 1, dtype=float)
    A = pos[:, None] ** np.arange(degree + 1)[None, :]
    P = np.linalg.pinv(A)  # (degree + 1, win): window samples -> polynomial coefficients
    powers = np.arange(degree + 1)
    scale = np.array([math.factorial(p) / math.factorial(p - deriv) if p >= deriv else 0.0 for p in powers])

    def rows(at: np.ndarray) -> np.ndarray:  # (len(at), win): samples -> derivative at positions
        basis = scale[None, :] * np.where(powers >= deriv, at[:, None] ** np.maximum(powers - deriv, 0), 0.0)
        return basis @ P / delta**deriv

    y = np.asarray(y, float)
    centre = rows(np.zeros(1))[0]
    out = np.empty(len(y))
    out[half:len(y) - half] = np.lib.stride_tricks.sliding_window_view(y, win) @ centre
    edge = rows(pos[:half])
    out[:half] = edge @ y[:win]
    out[len(y) - half:] = rows(pos[half + 1:]) @ y[-win:]
    return out


# --------------------------------------------------------------------------------------------
# events


@dataclass(frozen=True)
class Start:
    """Start of the push: the instant t0 (s), the signal's rest value s0 (m), their
    uncertainties, and the spring-mass rate omega (rad/s) of the fit. ``t0_unc_white`` is
    t0's uncertainty with the residuals taken as white (without the correlation factor): the
    rest-frame margin is set from it, so the honest uncertainty does not move the values."""

    t0: float
    t0_unc: float
    s0: float
    s0_unc: float
    omega: float
    t0_unc_white: float = math.nan


#: Travel window of the start fit, as fractions of the stroke: from well clear of the first
#: sub-pixel motion (video codecs hold a static picture until a change is large enough) up to
#: where the effective mass has changed little.
START_WINDOW = (0.012, 0.6)


def motion_start(t: np.ndarray, z: np.ndarray, stroke: float, window=START_WINDOW) -> Start:
    """When a spring push of stroke ``stroke`` (m) starts moving a body at rest: fit
    z = s0 + stroke (1 - cos(omega tau)) + c tau^4 (tau = t - t0 >= 0; the spring-mass
    motion, with a quartic term for the slowly changing effective mass) to the samples whose
    travel from the rest value lies within ``window`` (fractions of the stroke), by least
    squares over (t0, s0, omega, c). The rest value comes from the fit, not from the frames
    before the push, so a small offset the first motion leaves is absorbed.

    Raises ValueError if the signal never travels that far.
    """
    ok = np.isfinite(z)
    first = np.flatnonzero(ok)[0]
    rest = float(np.median(z[first:first + 5]))
    s = z - rest
    lo, hi = window[0] * stroke, window[1] * stroke
    i1 = np.flatnonzero(ok & (s >= lo))
    i2 = np.flatnonzero(ok & (s >= hi))
    if len(i2) == 0 or len(i1) == 0:
        raise ValueError(f"the base never travels {hi * 1e3:.1f} mm (no push in the clip)")
    i1, i2 = int(i1[0]), int(i2[0])
    sel = np.zeros(len(z), bool)
    sel[i1:i2 + 1] = True
    sel &= ok
    if sel.sum() < 8:
        raise ValueError("too few frames during the push to find its start")
    tt, zz = t[sel], z[sel]
    # first guess from the two window edges: omega tau = acos(1 - s/l)
    a1, a2 = math.acos(1 - s[i1] / stroke), math.acos(1 - s[i2] / stroke)
    r = a2 / a1
    t0 = (r * t[i1] - t[i2]) / (r - 1)
    w0 = a2 / (t[i2] - t0)

    def resid(p):
        tau = np.maximum(tt - p[0], 0.0)
        return p[1] + stroke * (1 - np.cos(p[2] * tau)) + p[3] * tau**4 - zz

    def jac(p):
        tau = np.maximum(tt - p[0], 0.0)
        moving = (tt > p[0]).astype(float)
        sin = np.sin(p[2] * tau)
        return np.column_stack([-(stroke * p[2] * sin + 4 * p[3] * tau**3) * moving, np.ones_like(tt),
                                stroke * tau * sin, tau**4])

    fit = least_squares(resid, [t0, rest, w0, 0.0], jac=jac, x_scale=[1e-3, 1e-4, 0.1, 1.0])
    p = fit.x
    J = fit.jac
    sigma2 = float(np.sum(fit.fun**2) / max(len(tt) - 4, 1))
    white = sigma2 * np.linalg.pinv(J.T @ J)
    cov = correlation_factor(fit.fun, _frame_index(tt)) * white
    return Start(float(p[0]), float(math.sqrt(cov[0, 0])), float(p[1]), float(math.sqrt(cov[1, 1])), float(p[2]),
                 float(math.sqrt(white[0, 0])))


def rest_level(t: np.ndarray, y: np.ndarray, t_start: float, margin: float,
               min_frames: int = 5) -> tuple[float, float] | None:
    """Rest value of ``y`` (F,) from the frames at rest before a motion starting near
    ``t_start`` (s): the mean of the finite samples before ``t_start - margin`` (the margin
    covers the start estimate's error; nothing near the start enters). Returns (value,
    standard uncertainty of the mean) or None if fewer than ``min_frames`` such frames."""
    sel = np.isfinite(y) & (t < t_start - margin)
    n = int(sel.sum())
    if n < min_frames:
        return None
    v = y[sel]
    # a video codec repeats a static picture, so equal samples are one measurement: the mean's
    # uncertainty counts the distinct ones
    distinct = max(len(np.unique(v)), 2)
    return float(np.mean(v)), float(np.std(v, ddof=1) / math.sqrt(distinct))


@dataclass(frozen=True)
class Locking:
    """The periodic (pixel-locking) part of a signal's tracking error, fitted over a stretch
    of motion: its value at image phase zero ``at_zero`` (signal units; the error of a frame
    at the stretch's origin, relative to the error's mean over the stretch), the standard
    uncertainty of that value ``at_zero_unc``, the amplitude of the first harmonic
    ``amplitude``, and the phase axes used (px; an axis the stretch crosses by less than
    :data:`LOCKING_MIN_CYCLES` pixels carries no periodic terms)."""

    at_zero: float
    at_zero_unc: float
    amplitude: float
    axes: tuple[int, ...]


#: A phase axis must be swept over at least this many pixels to carry periodic terms.
LOCKING_MIN_CYCLES = 3.0
#: Harmonics of the one-pixel period fitted (the second takes the error's asymmetry).
LOCKING_HARMONICS = 2
#: Degree of the time polynomial that takes the motion itself over the stretch.
LOCKING_DEGREE = 8


def locking(t: np.ndarray, y: np.ndarray, phase: np.ndarray, sel: np.ndarray) -> Locking:
    """Pixel-locking error of a signal ``y`` (F,) over the samples ``sel`` (F,) bool of a
    stretch of smooth motion, from its image phase ``phase`` (F, 2) px (the image
    displacement of the markers it is measured from, relative to the stretch's origin).

    A sub-pixel estimator's error is a periodic function of where the pattern lies on the
    pixel grid (period one pixel on each image axis). At rest every frame has the same phase,
    so averaging the rest frames keeps that one value of the error; while the body moves the
    phase sweeps through many periods and the error shows as a periodic function of it. Fitted
    here as y = polynomial in t (the motion) + Fourier terms in each swept phase axis (the
    error), the error at phase zero (cosine coefficients' sum) is that rest value, relative to
    the error's mean over the stretch (which the local fits of the motion average to)."""
    t, y, phase = np.asarray(t, float), np.asarray(y, float), np.asarray(phase, float)
    sel = sel & np.isfinite(y) & np.all(np.isfinite(phase), axis=1)
    axes = tuple(a for a in range(2) if sel.any() and np.ptp(phase[sel, a]) >= LOCKING_MIN_CYCLES)
    if not axes:
        return Locking(0.0, 0.0, 0.0, ())
    ts = t[sel]
    tau = (ts - ts.mean()) / max(np.ptp(ts), 1e-12)
    cols = [tau**p for p in range(LOCKING_DEGREE + 1)]
    cos_cols, first = [], []
    for a in axes:
        for h in range(1, LOCKING_HARMONICS + 1):
            arg = 2 * math.pi * h * phase[sel, a]
            cos_cols.append(len(cols))
            if h == 1:
                first.append(len(cols))
            cols += [np.cos(arg), np.sin(arg)]
    A = np.column_stack(cols)
    if len(ts) < 2 * A.shape[1]:
        return Locking(0.0, 0.0, 0.0, ())
    scale = np.maximum(np.abs(A).max(axis=0), 1e-300)
    coef, *_ = np.linalg.lstsq(A / scale, y[sel], rcond=None)
    coef = coef / scale
    res = y[sel] - A @ coef
    s2 = float(res @ res) / (len(ts) - A.shape[1])
    cov = s2 * correlation_factor(res, _frame_index(ts)) * np.linalg.pinv(A.T @ A)
    g = np.zeros(A.shape[1])
    g[cos_cols] = 1.0
    amp = math.sqrt(sum(coef[i] ** 2 + coef[i + 1] ** 2 for i in first))
    return Locking(float(g @ coef), float(math.sqrt(max(g @ cov @ g, 0.0))), amp, axes)


@dataclass(frozen=True)
class Crossing:
    """The instant (s) a signal reaches a level, its rate there, and their uncertainties."""

    t: float
    t_unc: float
    rate: float
    rate_unc: float
    fit: LocalFit


#: Refits of the crossing with its kink moved to the latest estimate (converges in 2-4).
KNOT_ITERATIONS = 8


def crossing(t: np.ndarray, y: np.ndarray, level: float, half: float, level_unc: float = 0.0,
             kink: bool = True, jump: tuple[float, float] | None = None,
             cluster: np.ndarray | None = None, knots=(), bend: tuple | None = None) -> Crossing:
    """First instant ``y`` reaches ``level`` (rising), refined by a local fit solved for the
    level; with ``kink`` the fit carries the kink term at the crossing instant itself (refitted
    until it stays put: the force vanishes there, not at a sample), and ``jump`` is a prior on
    its jump of the second derivative, ``cluster`` groups of samples sharing errors and
    ``knots`` further kinks and ``bend`` the push's bend before it (:func:`local_fit`).
    ``level_unc`` is the uncertainty of the level itself (e.g. of the rest value it is measured
    from)."""
    above = np.flatnonzero(np.isfinite(y) & (y >= level))
    if len(above) == 0:
        raise ValueError(f"the signal never reaches {level}")
    i = above[0]
    tc = t[i] - 0.5 * (t[1] - t[0])
    # the kink belongs at the crossing itself (there the force vanishes), which lies between
    # samples: refit with the kink at each new estimate until it stays put
    for _ in range(KNOT_ITERATIONS if kink else 1):
        f = local_fit(t, y, tc, half, 3, kink, jump, cluster, knots, bend)
        knot = tc
        for _ in range(20):
            val, _ = f.at(tc)
            rate, _ = f.at(tc, 1)
            step = (val - level) / rate
            tc -= step
            if abs(step) < 1e-10:
                break
        if abs(tc - knot) < 1e-7:
            break
    rate, _ = f.at(tc, 1)
    _, val_unc = f.at(tc)
    t_unc = math.hypot(val_unc, level_unc) / abs(rate)
    acc, _ = f.at(tc, 2)
    # the rate is taken at the crossing instant, which is itself uncertain
    g = f.basis(tc, 1) - f.basis(tc, 0) * acc / rate
    rate_unc = math.sqrt(max(g @ f.cov @ g, 0.0) + (acc * level_unc / rate) ** 2)
    return Crossing(float(tc), float(t_unc), float(rate), float(rate_unc), f)


def rest_value(t: np.ndarray, y: np.ndarray, t0: float, half: float) -> tuple[float, float]:
    """Value of ``y`` at the instant t0 it starts moving from rest: fit
    y = c + a tau_+^2 + b tau_+^3 over t0 - half .. t0 + half; (value, uncertainty)."""
    sel = np.isfinite(y) & (t >= t0 - half) & (t <= t0 + half)
    tau = np.maximum(t[sel] - t0, 0.0)
    A = np.column_stack([np.ones_like(tau), tau**2, tau**3])
    c, *_ = np.linalg.lstsq(A, y[sel], rcond=None)
    dof = max(sel.sum() - 3, 1)
    res = y[sel] - A @ c
    sigma2 = float(np.sum(res**2) / dof)
    cov = sigma2 * correlation_factor(res, _frame_index(t[sel])) * np.linalg.pinv(A.T @ A)
    return float(c[0]), float(math.sqrt(cov[0, 0]))


def held_until(t: np.ndarray, y: np.ndarray, t_from: float, span: float, half_frames: int) -> float:
    """First instant after ``t_from`` (s) at which ``y`` (F,), smoothed over ``half_frames``
    either side, has strayed by more than ``span`` (signal units) from where it was at
    ``t_from``: until then it was held there (inf: never; -inf: no finite sample after
    ``t_from``). A span, not a rate, because a tracker's error wanders (a codec's over tens of
    frames) and its rate noise is not white."""
    s = smooth(t, y, half_frames)
    after = np.flatnonzero((t >= t_from) & np.isfinite(s))
    if not len(after):
        return -math.inf
    away = np.abs(s[after] - s[after[0]]) > span
    return float(t[after[np.argmax(away)]]) if away.any() else math.inf


def held_scatter(t: np.ndarray, y: np.ndarray, value: float, t0: float, t1: float, half: float,
                 step: int = 5) -> float:
    """Rms about ``value`` (signal units) of what a local cubic over +-``half`` (s) reads of
    ``y`` (F,) at instants every ``step`` frames from ``t0`` to ``t1 - half`` (s), where ``y`` is
    held at ``value``: the tracker's slow error that such a fit cannot average out (markers
    crossing the pixel grid slowly, a codec's drift), which a held signal shows and a moving
    one hides in its motion. Readings whose window holds a NaN are left out; NaN without a
    reading. On uniform samples a local cubic's value at its centre is a Savitzky-Golay
    filter's (:func:`savgol`), which reads them all at once."""
    dt = float(t[1] - t[0]) if len(t) > 1 else math.nan
    hf = int(math.floor(half / dt + 1e-9)) if math.isfinite(dt) and dt > 0 else 0
    at = np.flatnonzero((t >= t0) & (t <= t1 - half))[::step]
    at = at[(at >= hf) & (at < len(y) - hf)]
    if hf < 2 or not len(at):
        return math.nan
    readings = savgol(np.asarray(y, float), hf, 3)[at] - value
    readings = readings[np.isfinite(readings)]
    return float(np.sqrt(np.mean(readings**2))) if len(readings) else math.nan


def held_value(t: np.ndarray, y: np.ndarray, t0: float, t1: float) -> tuple[float, float, int]:
    """Value at ``t0`` (s) of a straight line fitted to ``y`` (F,) over t0 < t < t1 (a signal
    held there, up to a slow creep), its standard uncertainty (residuals' autocorrelation
    included) and the samples used (NaN, NaN with fewer than 8)."""
    sel = np.isfinite(y) & (t > t0) & (t < t1)
    n = int(sel.sum())
    if n < 8:
        return math.nan, math.nan, n
    A = np.column_stack([np.ones(n), t[sel] - t0])
    c, *_ = np.linalg.lstsq(A, y[sel], rcond=None)
    res = y[sel] - A @ c
    cov = float(res @ res) / (n - 2) * correlation_factor(res, _frame_index(t[sel])) * np.linalg.pinv(A.T @ A)
    return float(c[0]), float(math.sqrt(cov[0, 0])), n


#: A stick is taken where the hinge model of :func:`stick_time` fits better than a cubic by
#: this many times its residual variance (about 5 standard deviations of the difference).
STICK_EVIDENCE = 25.0
#: ... and where the joint slid by at least this many of its noise levels within the window.
STICK_TRAVEL = 20.0


def _window_fits(t: np.ndarray, y: np.ndarray, centres: np.ndarray, n_half: int,
                 columns) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares fits of the design ``columns(tau)`` (C, n, k) (tau (C, n) s from each
    candidate) to the samples within ``n_half`` samples of each candidate index ``centres``
    (C,), all at once (NaN samples weigh nothing): (SSE (C,), samples used (C,),
    coefficients (C, k))."""
    idx = centres[:, None] + np.arange(-n_half, n_half + 1)[None, :]
    inside = (idx >= 0) & (idx < len(t))
    idx = np.clip(idx, 0, len(t) - 1)
    yy = y[idx]
    w = (inside & np.isfinite(yy)).astype(float)
    yy = np.where(w > 0, yy, 0.0)
    ts = t[centres][:, None]
    A = columns(t[idx] - ts)
    Aw = np.swapaxes(A * w[..., None], 1, 2)  # (C, k, n)
    coef = np.linalg.solve(Aw @ A + 1e-12 * np.eye(A.shape[2]), Aw @ yy[..., None])[..., 0]
    r = yy - (A @ coef[..., None])[..., 0]
    return np.sum(w * r * r, axis=1), w.sum(axis=1), coef


def stick_time(t: np.ndarray, y: np.ndarray, t_from: float, half: float,
               evidence: float = STICK_EVIDENCE,
               profile_half: float | None = None) -> tuple[float, float] | None:
    """The instant after ``t_from`` at which a sliding signal ``y`` (F,) comes to rest (a
    joint's friction stick): (ts, standard uncertainty) s, or None.

    Every other sample instant from ``t_from`` to ``half`` before the last sample is a candidate
    ts; over the samples within ``half`` of it, the hinge y = c + a m^2 + b m^3, m = (ts - t)_+
    (moving before ts, at rest from ts on), is compared with a cubic through the same samples. A
    cubic follows a joint at rest or moving smoothly at least as well as the hinge, but not the
    end of a slide. The stick is the candidate where the cubic's residual sum exceeds the
    hinge's by the most, if by at least ``evidence`` times the hinge's residual variance (or the
    noise level's square, if larger) and the hinge slides by at least :data:`STICK_TRAVEL` noise
    levels. The instant is then where the hinge fits the samples within ``profile_half``
    (default :data:`STICK_PROFILE_HALF`) of that candidate best (its residual sum on a
    sub-sample grid over :data:`STICK_PROFILE_SPAN` either side), and its uncertainty is where
    that sum rises by the hinge's residual variance. The hinge's shape is not a constant
    deceleration's: a hard stop reads up to ~5 ms late at 1 kHz, and the change of ts with the
    window (:func:`pipeline.track.measure.stick_instants`) is part of its uncertainty."""
    dt = float(t[1] - t[0])
    n_half = max(4, int(round(half / dt)))
    ok = np.isfinite(y)
    if ok.sum() < 2 * n_half + 1:
        return None
    last = float(t[ok][-1])
    # every other sample: the refinement below searches two samples either side
    centres = np.flatnonzero((t >= t_from) & (t <= last - n_half * dt))[::2]
    if len(centres) < 3:
        return None
    scale = n_half * dt

    def hinge(tau):
        m = np.maximum(-tau, 0.0) / scale
        return np.stack([np.ones_like(m), m**2, m**3], axis=-1)

    def cubic(tau):
        x = tau / scale
        return np.stack([np.ones_like(x), x, x**2, x**3], axis=-1)

    sse_h, n, coef = _window_fits(t, y, centres, n_half, hinge)
    sse_c, _, _ = _window_fits(t, y, centres, n_half, cubic)
    noise = noise_level(y)
    score = (sse_c - sse_h) / np.maximum(np.maximum(sse_h / np.maximum(n - 3, 1), noise**2), 1e-300)
    # a joint held throughout (its scatter alone) is not a stick: the slide before ts must
    # cover STICK_TRAVEL noise levels within the window
    score[np.abs(coef[:, 1:].sum(axis=1)) < STICK_TRAVEL * noise] = -np.inf
    if not np.any(score >= evidence):
        return None
    guess = float(t[centres[int(np.argmax(score))]])

    # the instant is where the hinge fits one fixed stretch of samples best (its residual sum
    # against ts; a window that moved with each trial instant compared different samples, and
    # read attitude 2's and 5's sticks 6-7 ms off on the simulation's angles)
    sel = np.isfinite(y) & (np.abs(t - guess) <= (profile_half or STICK_PROFILE_HALF))
    tt, yy = t[sel], y[sel]

    def sse(ts):
        A = hinge(tt - ts)
        c, *_ = np.linalg.lstsq(A, yy, rcond=None)
        return float(np.sum((yy - A @ c) ** 2))

    grid = np.arange(guess - STICK_PROFILE_SPAN, guess + STICK_PROFILE_SPAN + 0.5 * dt, dt / 4)
    profile = np.array([sse(g) for g in grid])
    ts = parabolic_minimum(grid, profile)
    s_min = sse(ts)
    sigma2 = s_min / max(len(tt) - 4, 1)
    h = 2 * dt
    curv = (sse(ts + h) - 2 * s_min + sse(ts - h)) / h**2
    unc = math.sqrt(2 * sigma2 / curv) if curv > 0 else dt
    return ts, unc


#: Half width (s) of the fixed stretch about the first guess over which :func:`stick_time`
#: profiles the hinge, and how far (s) either side of the guess it searches.
STICK_PROFILE_HALF = 0.040
STICK_PROFILE_SPAN = 0.015


def slope(t: np.ndarray, ys: list[np.ndarray]) -> tuple[float, float]:
    """Common rate (units/s) of several signals ``ys`` (each (F,)) sampled at ``t``, each with
    its own offset, by least squares; (rate, uncertainty)."""
    rows, rhs = [], []
    for k, y in enumerate(ys):
        ok = np.isfinite(y)
        block = np.zeros((ok.sum(), 1 + len(ys)))
        block[:, 0] = t[ok] - t[ok].mean()
        block[:, 1 + k] = 1.0
        rows.append(block)
        rhs.append(y[ok])
    A, b = np.vstack(rows), np.concatenate(rhs)
    c, *_ = np.linalg.lstsq(A, b, rcond=None)
    dof = max(len(b) - A.shape[1], 1)
    sigma2 = float(np.sum((b - A @ c) ** 2) / dof)
    cov = sigma2 * np.linalg.pinv(A.T @ A)
    return float(c[0]), float(math.sqrt(cov[0, 0]))
