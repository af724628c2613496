"""
What a fit assumes of its poses and parameters, and how well the noise model explains it.

More in docs/modules.md, ``rvcal_ros/estimation/estimator.py``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from .residual import Weights
from .stats import chi2_ppf, f_sf, normal_isf, t_normal_deviate, t_sf

FIT_TAIL = 0.01              # chi^2/dof above its 99 % point: an unexplained part
LOW_TAIL = 0.001             # below its 0.1 % point: the noise model is too pessimistic
# an unexplained part this large (mm RMS per row) is not backlash, compliance or heat: the
# data's units, columns or frame are wrong (a column read twice: 260 mm)
GROSS_FLOOR_MM = 20.0
GROSS_CAUSE = ('the fit and the data disagree grossly: check the units (m or mm, rad or '
               'deg), the columns and the instrument\'s frame, not backlash, compliance or '
               'heat')
# the one-sided confidence of the unexplained part's upper bound (the largest floor the
# residuals allow: chi^2 with it at the lower 5 % point of chi^2(dof))
FLOOR_CONFIDENCE = 0.95
MIN_SCALE = 1e-3             # a noise model is never scaled below this (weights stay finite)
CONSISTENT, UNEXPLAINED, PESSIMISTIC = 'consistent', 'unexplained', 'pessimistic'


@dataclass
class Estimator:
    """The weights and priors of a fit over the estimated parameters ``names``."""

    names: list[str]
    prior_sigma: np.ndarray          # (P,) file units; inf: no prior
    centre: np.ndarray               # (P,) the priors' centres (the nominal values)
    scale: float = 1.0               # multiplies the noise model's 1-sigma
    floor_mm: float = 0.0            # unexplained 1-sigma added to every row (mm)
    prior_scale: float = 1.0         # the factor the priors' 1-sigma carry

    @property
    def has_priors(self) -> bool:
        return bool(np.any(np.isfinite(self.prior_sigma)))

    def weights(self, model, dr_dq: np.ndarray) -> Weights:
        """Return the whitening of rows with joint Jacobians ``dr_dq`` under this estimator."""
        return Weights(model, dr_dq, scale=self.scale, floor_mm=self.floor_mm)

    def prior_jacobian(self) -> np.ndarray:
        """Return the prior rows' Jacobian (priors, P)."""
        m = np.flatnonzero(np.isfinite(self.prior_sigma))
        out = np.zeros((len(m), len(self.names)))
        out[np.arange(len(m)), m] = 1.0 / self.prior_sigma[m]
        return out

    def augment(self, J: np.ndarray) -> np.ndarray:
        """Return the whitened data Jacobian with the prior rows below it."""
        return np.vstack([J, self.prior_jacobian()]) if self.has_priors else J

    def with_noise(self, scale: float, floor_mm: float) -> 'Estimator':
        return replace(self, scale=float(scale), floor_mm=float(floor_mm))

    def priors(self) -> dict[str, float]:
        """Return the prior 1-sigma of every name that has one (file units)."""
        return {n: float(s) for n, s in zip(self.names, self.prior_sigma) if np.isfinite(s)}


def estimator_for(model, names: list[str], prior_scale: float = 1.0) -> Estimator:
    """Return the noise model's estimator over ``names`` with the model's MAP priors."""
    sig = []
    for n in names:
        s = model.map_prior(n)
        sig.append(math.inf if s is None else float(s) * float(prior_scale))
    idx = model.layout.indices(names)
    return Estimator(list(names), np.array(sig, dtype=float), model.vector[idx].copy(),
                     prior_scale=float(prior_scale))


@dataclass
class NoiseFit:
    """How well the noise model explains a fit's residuals (see the module's text)."""

    chi2: float                      # sum of squared residuals whitened by the noise model
    dof: float                       # rows - effective parameters
    rows: int
    regime: str                      # CONSISTENT | UNEXPLAINED | PESSIMISTIC
    scale: float = 1.0               # the noise model's multiplier the figures use
    floor_mm: float = 0.0            # the unexplained 1-sigma per row (mm)
    lower: float = 0.0               # chi^2/dof of the 0.1 % point
    upper: float = math.inf          # chi^2/dof of the 99 % point
    # the unexplained part whatever the regime (the predictions carry it): its point
    # estimate (chi^2 = dof) and its one-sided FLOOR_CONFIDENCE upper bound
    floor_point_mm: float = 0.0
    floor_upper_mm: float = 0.0

    @property
    def chi2_dof(self) -> float:
        return self.chi2 / self.dof if self.dof > 0 else math.inf

    @property
    def gross(self) -> bool:
        """Tell whether the unexplained part is too large to be the arm's (module text)."""
        return self.regime == UNEXPLAINED and self.floor_mm >= GROSS_FLOOR_MM

    @property
    def estimated(self) -> bool:
        """Tell whether the figures rest on a scale estimated from the residuals."""
        return self.regime != CONSISTENT

    def to_dict(self) -> dict:
        c = self.chi2_dof
        return {'chi2_dof': _r(c, 4) if math.isfinite(c) else None,
                'unexplained_rms_mm': _r(self.floor_mm, 5),
                'dof': _r(self.dof, 3), 'noise_model': self.regime,
                'chi2_dof_99': _r(self.upper, 4) if math.isfinite(self.upper) else None,
                'chi2_dof_0_1': _r(self.lower, 4), 'scale': _r(self.scale, 4),
                'unexplained_estimate_mm': _r(self.floor_point_mm, 5),
                'unexplained_upper_mm': _r(self.floor_upper_mm, 5)}

    def summary_line(self, quantity: str = 'distance', k: int = 1) -> str | None:
        """Return the summary's line when the noise model does not explain the fit."""
        if self.regime == UNEXPLAINED:
            add = (f'{math.sqrt(2.0) * self.floor_mm:.3g} mm to every predicted distance'
                   if quantity == 'distance' else
                   f'{self.floor_mm:.3g} mm per axis to every predicted position')
            return (f'unexplained by the noise model: {self.floor_mm:.3g} mm RMS per '
                    f'{"row" if k == 1 else "axis"} (chi²/dof {self.chi2_dof:.3g}, '
                    f'{self.dof:.0f} residual degrees of freedom): '
                    + (GROSS_CAUSE if self.gross else 'backlash, compliance or heat')
                    + f'; added to every prediction ({add})')
        if self.regime == PESSIMISTIC:
            return (f'the residuals are smaller than the noise model says (chi²/dof '
                    f'{self.chi2_dof:.3g}, below its 0.1 % point {self.lower:.3g}): the noise '
                    f'is scaled by {self.scale:.3g} (is noise_deg or sigma_mm set too high?)')
        return None


def _r(x: float, digits: int = 5) -> float:
    return float(round(float(x), digits))


@lru_cache(maxsize=256)
def chi2_bounds(dof: float, upper: float = FIT_TAIL, lower: float = LOW_TAIL
                ) -> tuple[float, float]:
    """Return chi^2/dof at the ``lower`` and the upper ``upper`` tail points of chi^2(dof)."""
    if not dof > 0:
        return 0.0, math.inf
    return chi2_ppf(lower, dof) / dof, chi2_ppf(1.0 - upper, dof) / dof


def solve_floor(e: np.ndarray, C: np.ndarray, dof: float) -> float:
    """
    Return f >= 0 with sum_i e_i^T (C_i + f^2 I)^-1 e_i = dof (0 when the left side is <= dof).

    ``e`` (N, k) rows in mm, ``C`` (N, k, k) their noise covariances. The left side falls
    and is convex in t = f^2, so Newton from t = 0 climbs monotonically to the root.
    """
    lam, U = np.linalg.eigh(C)
    z2 = np.einsum('nij,ni->nj', U, e) ** 2
    lam = np.maximum(lam, 1e-300)
    if not dof > 0 or float(np.sum(z2 / lam)) <= dof:
        return 0.0
    t = 0.0
    for _ in range(200):
        g = float(np.sum(z2 / (lam + t))) - dof
        dg = -float(np.sum(z2 / (lam + t) ** 2))
        step = -g / dg
        t += step
        if abs(step) <= 1e-12 * max(t, 1e-300):
            break
    return math.sqrt(max(t, 0.0))


def noise_fit(model, rows_mm: np.ndarray, dr_dq: np.ndarray, p_eff: float) -> NoiseFit:
    """
    Judge residual rows (N, k) mm against the noise model (weights at joint Jacobians dr_dq).

    ``p_eff``: the fit's effective number of parameters. See the module's text.
    """
    w = Weights(model, dr_dq)
    rw = w.r(rows_mm)
    chi2 = float(rw @ rw)
    n_rows = int(rw.size)
    dof = n_rows - float(p_eff)
    lower, upper = chi2_bounds(dof)
    out = NoiseFit(chi2, dof, n_rows, CONSISTENT, lower=lower, upper=upper)
    if not dof > 0:
        return out
    c = chi2 / dof
    C = w.noise_variances()
    if c > upper:
        out.regime = UNEXPLAINED
        out.floor_mm = solve_floor(rows_mm, C, dof)
    elif c < lower:
        out.regime = PESSIMISTIC
        out.scale = max(math.sqrt(c), MIN_SCALE)
        C = out.scale ** 2 * C
    # an unexplained part too small to be significant is not zero: its point estimate
    # and the largest value the residuals allow, whatever the regime
    out.floor_point_mm = out.floor_mm or solve_floor(rows_mm, C, dof)
    out.floor_upper_mm = max(solve_floor(rows_mm, C, _chi2_low(dof)), out.floor_point_mm)
    return out


@lru_cache(maxsize=256)
def _chi2_low(dof: float) -> float:
    """Return chi^2(dof)'s lower 1 - FLOOR_CONFIDENCE point (the floor bound's chi^2)."""
    return chi2_ppf(1.0 - FLOOR_CONFIDENCE, dof)


def t_to_z(t: np.ndarray, nu: float) -> np.ndarray:
    """
    Return the signed normal deviate whose two-sided tail equals Student t(nu)'s beyond t.

    Beyond double precision's tail the deviate is kept ordered (|t| itself, large anyway).
    Hill's normalising transformation (:func:`~.stats.t_normal_deviate`, within 1e-6 of
    the exact deviate there) where it is that close: 200 degrees of freedom and more, or
    |t| up to 2 from 14 on; elsewhere the exact tail.
    """
    t = np.asarray(t, dtype=float)
    if not nu > 0:
        return np.zeros_like(t)
    z = t_normal_deviate(t, nu)
    exact = (np.abs(t) > 2.0) if nu >= 14 else np.ones(t.shape, dtype=bool)
    if nu < 200 and np.any(exact):
        tail = t_sf(t[exact], nu)
        ze = normal_isf(np.clip(tail, 1e-300, 0.5))
        z[exact] = np.sign(t[exact]) * np.where(tail > 1e-290, ze, np.abs(t[exact]))
    return z


def f_to_z(F: np.ndarray, d1: float, d2: float) -> np.ndarray:
    """Return the normal deviate |z| whose two-sided tail equals F(d1, d2)'s beyond F."""
    F = np.maximum(np.asarray(F, dtype=float), 0.0)
    if not d2 > 0:
        return np.zeros_like(F)
    tail = f_sf(F, d1, min(d2, 1e7))
    z = normal_isf(np.clip(0.5 * tail, 1e-300, 0.5))
    return np.where(tail > 1e-290, z, np.sqrt(F * d1))
