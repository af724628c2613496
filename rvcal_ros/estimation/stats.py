"""
The few distribution functions the goodness of fit, the outlier test and the verdict need.

More in docs/modules.md, ``rvcal_ros/estimation/stats.py``.
"""
from __future__ import annotations

import math

import numpy as np

_EPS = 1e-15
_TINY = 1e-300
_MAXIT = 400
MIN_WIDEN_DOF = 2.0     # at or below this many scale degrees of freedom: widening withheld
SCALAR_BELOW = 16      # at most this many elements: the pure-Python path


# ----- scalars --------------------------------------------------------------------------
def _betacf(a: float, b: float, x: float) -> float:
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > _TINY else _TINY)
    h = d
    for m in range(1, _MAXIT + 1):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > _TINY else _TINY)
        c = 1.0 + aa / c
        c = c if abs(c) > _TINY else _TINY
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > _TINY else _TINY)
        c = 1.0 + aa / c
        c = c if abs(c) > _TINY else _TINY
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < _EPS:
            break
    return h


def _betainc_xy(a: float, b: float, x: float, y: float) -> float:
    """Return I_x(a, b) given x and y = 1 - x (each as precise as the caller has it)."""
    if x <= 0.0:
        return 0.0
    if y <= 0.0:
        return 1.0
    lf = (math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x)
          + b * math.log(y))
    if x < (a + 1.0) / (a + b + 2.0):
        return math.exp(lf) * _betacf(a, b, x) / a
    return 1.0 - math.exp(lf) * _betacf(b, a, y) / b


def gammainc(a: float, x: float) -> float:
    """Return the regularised lower incomplete gamma function P(a, x) (a scalar)."""
    if x <= 0.0:
        return 0.0
    lf = a * math.log(x) - x - math.lgamma(a)
    if x < a + 1.0:                               # series
        ap, s, term = a, 1.0 / a, 1.0 / a
        for _ in range(_MAXIT * 10):
            ap += 1.0
            term *= x / ap
            s += term
            if abs(term) < abs(s) * _EPS:
                break
        return min(s * math.exp(lf), 1.0)
    b = x + 1.0 - a                               # continued fraction for Q
    c, d = 1.0 / _TINY, 1.0 / b
    h = d
    for i in range(1, _MAXIT * 10):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = 1.0 / (d if abs(d) > _TINY else _TINY)
        c = b + an / c
        c = c if abs(c) > _TINY else _TINY
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < _EPS:
            break
    return max(1.0 - math.exp(lf) * h, 0.0)


def _invert(cdf, logpdf, p: float, x0: float) -> float:
    """
    Return x > 0 with cdf(x) = p: Newton in log x from x0, kept inside a bracket.

    ``logpdf(x)``: the log of cdf's derivative. A Newton step that would leave the
    bracket found so far halves it instead (in log x), so that it always converges; from
    a good start it takes a few steps.
    """
    lo, hi = -math.inf, math.inf
    u = math.log(max(x0, 1e-300))
    for _ in range(300):
        x = math.exp(u)
        g = cdf(x) - p
        if g == 0.0:
            return x
        if g < 0:
            lo = max(lo, u)
        else:
            hi = min(hi, u)
        slope = math.exp(logpdf(x) + u)                 # d cdf / d log x
        step = -g / slope if slope > 0 else (2.0 if g < 0 else -2.0)
        new = u + max(min(step, 5.0), -5.0)
        if not lo < new < hi:
            new = 0.5 * (lo + hi) if math.isfinite(lo) and math.isfinite(hi) else (
                u + (2.0 if g < 0 else -2.0))
        if abs(new - u) <= 1e-14 * max(1.0, abs(u)):
            return math.exp(new)
        u = new
    return math.exp(u)


def chi2_ppf(p: float, dof: float) -> float:
    """Return the p-quantile of chi^2(dof) (Wilson-Hilferty's start, then Newton)."""
    k = 0.5 * dof
    z = float(-normal_isf(np.array([p]))[0]) if p < 0.5 else float(
        normal_isf(np.array([1.0 - p]))[0])
    c = 2.0 / (9.0 * dof)
    x0 = dof * max(1.0 - c + z * math.sqrt(c), 0.1) ** 3

    def logpdf(x):
        return (k - 1.0) * math.log(x) - 0.5 * x - k * math.log(2.0) - math.lgamma(k)
    return _invert(lambda x: gammainc(k, 0.5 * x), logpdf, p, x0)


def f_ppf(p: float, d1: float, d2: float) -> float:
    """Return the p-quantile of F(d1, d2) (from the chi^2 ratio's start, then Newton)."""
    a, b = 0.5 * d1, 0.5 * d2
    lbeta = math.lgamma(a) + math.lgamma(b) - math.lgamma(a + b)
    x0 = (chi2_ppf(p, d1) / d1) / max(chi2_ppf(0.5, d2) / d2, 1e-3)

    def cdf(f):
        return _betainc_xy(a, b, d1 * f / (d1 * f + d2), d2 / (d1 * f + d2))

    def logpdf(f):
        return (a * math.log(d1) + b * math.log(d2) + (a - 1.0) * math.log(f)
                - (a + b) * math.log(d1 * f + d2) - lbeta)
    return _invert(cdf, logpdf, p, x0)


# ----- arrays ---------------------------------------------------------------------------
def _betacf_array(a, b, x: np.ndarray) -> np.ndarray:
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c = np.ones_like(x)
    d = 1.0 - qab * x / qap
    d = 1.0 / np.where(np.abs(d) > _TINY, d, _TINY)
    h = d.copy()
    for m in range(1, _MAXIT + 1):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / np.where(np.abs(d) > _TINY, d, _TINY)
        c = 1.0 + aa / c
        c = np.where(np.abs(c) > _TINY, c, _TINY)
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / np.where(np.abs(d) > _TINY, d, _TINY)
        c = 1.0 + aa / c
        c = np.where(np.abs(c) > _TINY, c, _TINY)
        delta = d * c
        h *= delta
        if np.all(np.abs(delta - 1.0) < _EPS):
            break
    return h


def betainc_array(a: float, b: float, x: np.ndarray, y: np.ndarray | None = None
                  ) -> np.ndarray:
    """
    Return I_x(a, b) for an array of x (a, b scalars).

    ``y``: 1 - x when the caller has it more precisely than 1 - x rounds to.
    """
    x = np.asarray(x, dtype=float)
    y = 1.0 - x if y is None else np.asarray(y, dtype=float)
    out = np.where(x >= 1.0, 1.0, 0.0)
    inside = (x > 0.0) & (y > 0.0)
    if not np.any(inside):
        return out
    xi, yi = x[inside], y[inside]
    lbeta = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b)
    lf = lbeta + a * np.log(xi) + b * np.log(yi)
    direct = xi < (a + 1.0) / (a + b + 2.0)
    val = np.empty_like(xi)
    if np.any(direct):
        val[direct] = np.exp(lf[direct]) * _betacf_array(a, b, xi[direct]) / a
    if np.any(~direct):
        val[~direct] = 1.0 - np.exp(lf[~direct]) * _betacf_array(b, a, yi[~direct]) / b
    out[inside] = val
    return out


def normal_isf(p: np.ndarray) -> np.ndarray:
    """
    Return z with P(Z > z) = p for 0 < p <= 0.5 (the standard normal's inverse tail).

    Acklam's rational approximation (relative error below 1.2e-9), then one Halley step
    on erfc where it does not underflow.
    """
    p = np.clip(np.asarray(p, dtype=float), 1e-300, 0.5)
    a = (-3.969683028665376e+01, 2.209460984245205e+02, -2.759285104469687e+02,
         1.383577518672690e+02, -3.066479806614716e+01, 2.506628277459239e+00)
    b = (-5.447609879822406e+01, 1.615858368580409e+02, -1.556989798598866e+02,
         6.680131188771972e+01, -1.328068155288572e+01)
    c = (-7.784894002430293e-03, -3.223964580411365e-01, -2.400758277161838e+00,
         -2.549732539343734e+00, 4.374664141464968e+00, 2.938163982698783e+00)
    d = (7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e+00,
         3.754408661907416e+00)
    low = p < 0.02425
    z = np.empty_like(p)
    if np.any(low):
        t = np.sqrt(-2.0 * np.log(p[low]))
        z[low] = ((((((c[0] * t + c[1]) * t + c[2]) * t + c[3]) * t + c[4]) * t + c[5])
                  / ((((d[0] * t + d[1]) * t + d[2]) * t + d[3]) * t + 1.0))
    if np.any(~low):
        q = p[~low] - 0.5
        r = q * q
        z[~low] = ((((((a[0] * r + a[1]) * r + a[2]) * r + a[3]) * r + a[4]) * r + a[5]) * q
                   / (((((b[0] * r + b[1]) * r + b[2]) * r + b[3]) * r + b[4]) * r + 1.0))
    z = -z                                  # the lower quantile's mirror: the upper one
    # Halley on Q(z) = erfc(z / sqrt 2) / 2 = p, where erfc is representable
    ok = z < 37.0
    if np.any(ok):
        zz = z[ok]
        e = 0.5 * np.array([math.erfc(v / math.sqrt(2.0)) for v in zz]) - p[ok]
        u = e * math.sqrt(2.0 * math.pi) * np.exp(0.5 * zz * zz)
        z[ok] = zz + u / (1.0 - 0.5 * zz * u)
    return z


def t_normal_deviate(t: np.ndarray, nu: float) -> np.ndarray:
    """
    Return the normal deviate with Student t(nu)'s tail beyond t: Hill's transformation.

    G. W. Hill, "Algorithm 395: Student's t-distribution", CACM 13 (1970): with a = nu -
    1/2 and y = a log(1 + t^2 / nu), z = sqrt(y) (1 + (y + 3 + c(y)) / (48 a^2)). Within
    7e-7 of the exact deviate from 200 degrees of freedom, 2e-7 for |t| <= 2 from 14.
    """
    t = np.asarray(t, dtype=float)
    a = nu - 0.5
    b = 48.0 * a * a
    y = a * np.log1p(t * t / nu)
    c = (((-0.4 * y - 3.3) * y - 24.0) * y - 85.5) / (0.8 * y * y + 100.0 + b)
    z = ((c + y + 3.0) / b + 1.0) * np.sqrt(y)
    return np.sign(t) * z


def t_sf(t: np.ndarray, nu: float) -> np.ndarray:
    """Return P(T > |t|) for Student t with nu degrees of freedom (one tail)."""
    t2 = np.asarray(t, dtype=float) ** 2
    x, y = nu / (nu + t2), t2 / (nu + t2)
    if t2.size <= SCALAR_BELOW:         # a few elements: a loop beats numpy's per-call cost
        return 0.5 * np.array([_betainc_xy(0.5 * nu, 0.5, a, b) for a, b in
                               zip(x.reshape(-1), y.reshape(-1))]).reshape(t2.shape)
    return 0.5 * betainc_array(0.5 * nu, 0.5, x, y)


def f_sf(F: np.ndarray, d1: float, d2: float) -> np.ndarray:
    """Return P(X > F) for X ~ F(d1, d2)."""
    F = np.maximum(np.asarray(F, dtype=float), 0.0)
    return betainc_array(0.5 * d2, 0.5 * d1, d2 / (d2 + d1 * F), d1 * F / (d2 + d1 * F))
