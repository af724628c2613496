"""
Nonlinear least squares for small dense problems with analytic Jacobians.

``levenberg_marquardt`` (Marquardt scaling, Nielsen's damping update) with an optional
robust loss applied by iteratively reweighting (the same rho functions as
scipy.optimize.least_squares: linear, huber, soft_l1, cauchy), and ``gauss_newton``, the
paper's plain undamped iteration, kept for comparison.

``fun(x)`` returns (r, J): weighted residuals (m,) and their Jacobian (m, n).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

LOSSES = ('linear', 'huber', 'soft_l1', 'cauchy')


@dataclass
class SolveResult:
    x: np.ndarray
    cost: float              # 0.5 * sum rho(r^2)
    iterations: int
    converged: bool
    message: str


def rho(z: np.ndarray, loss: str) -> tuple[np.ndarray, np.ndarray]:
    """Return the loss rho and its derivative rho' at z = (r / f_scale)^2."""
    if loss == 'linear':
        return z, np.ones_like(z)
    if loss == 'huber':
        big = z > 1
        sq = np.sqrt(np.maximum(z, 1e-300))
        return np.where(big, 2 * sq - 1, z), np.where(big, 1 / sq, 1.0)
    if loss == 'soft_l1':
        t = 1 + z
        return 2 * (np.sqrt(t) - 1), 1 / np.sqrt(t)
    if loss == 'cauchy':
        return np.log1p(z), 1 / (1 + z)
    raise ValueError(f'unknown loss {loss!r}; choose from {LOSSES}')


def _cost(r: np.ndarray, loss: str, f_scale: float) -> float:
    return 0.5 * f_scale ** 2 * float(np.sum(rho((r / f_scale) ** 2, loss)[0]))


def levenberg_marquardt(fun: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
                        x0: np.ndarray, loss: str = 'linear', f_scale: float = 1.0,
                        max_iter: int = 300, xtol: float = 1e-9, ftol: float = 1e-10,
                        gtol: float = 1e-8) -> SolveResult:
    """
    Minimise 0.5 sum rho((r/f_scale)^2) f_scale^2 from x0.

    ``converged`` is True only at a point the iteration can vouch for: a step or cost
    change below tolerance, or a quadratic model that predicts no measurable reduction.
    When the damping runs away (no step of any size lowers the cost), the point counts as
    a minimum only if it is stationary (scaled gradient below ``gtol``); otherwise, and
    when the residuals or the Jacobian are not finite, the result says it failed.
    """
    x = np.asarray(x0, dtype=float).copy()
    r, J = fun(x)
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(J))):
        return SolveResult(x, np.inf, 0, False, 'failed: residuals or Jacobian not finite '
                                                'at the starting point')
    cost = _cost(r, loss, f_scale)
    lam, nu = 1e-4, 2.0       # dimensionless: the damping is lam * diag(J^T W J)
    non_finite = 0
    for it in range(1, max_iter + 1):
        if loss == 'linear':
            JtW = J.T
        else:
            JtW = J.T * rho((r / f_scale) ** 2, loss)[1]    # IRLS weights
        A = JtW @ J
        g = JtW @ r
        diag = np.maximum(np.diag(A), 1e-12 * max(np.max(np.diag(A)), 1e-300))
        first = True          # the first step of an iteration, before failures inflate lam
        while True:
            try:
                step = -np.linalg.solve(A + lam * np.diag(diag), g)
            except np.linalg.LinAlgError:
                step = None
            if step is not None and np.all(np.isfinite(step)):
                predicted = 0.5 * float(step @ (lam * diag * step - g))
                if loss == 'linear' and first and lam <= 1.0 and predicted <= ftol * cost:
                    # a nearly undamped step promises nothing measurable: x is the minimum
                    return SolveResult(x, cost, it, True, 'converged (predicted reduction)')
                first = False
                x_new = x + step
                r_new, J_new = fun(x_new)
                finite = np.all(np.isfinite(r_new)) and np.all(np.isfinite(J_new))
                non_finite += not finite
                cost_new = _cost(r_new, loss, f_scale) if finite else np.inf
                if cost_new < cost:
                    rel_drop = (cost - cost_new) / max(cost, 1e-300)
                    ratio = (cost - cost_new) / max(predicted, 1e-300)
                    lam *= max(1 / 3, 1 - (2 * ratio - 1) ** 3)
                    nu = 2.0
                    small_step = np.linalg.norm(step) <= xtol * (np.linalg.norm(x) + xtol)
                    x, r, J, cost = x_new, r_new, J_new, cost_new
                    if small_step or rel_drop < ftol:
                        return SolveResult(x, cost, it, True, 'converged')
                    break
            lam *= nu
            nu *= 2
            if lam > 1e16:
                # no step lowers the cost: a minimum only if the gradient vanishes there
                scaled = np.abs(g) / np.sqrt(diag)
                if float(np.max(scaled, initial=0.0)) <= gtol * max(np.sqrt(2 * cost), 1e-300):
                    return SolveResult(x, cost, it, True, 'converged (stationary point)')
                why = (f' after {non_finite} non-finite evaluations' if non_finite else '')
                return SolveResult(x, cost, it, False, 'failed: the damping ran away '
                                   f'(lambda > 1e16) away from a stationary point{why}')
    return SolveResult(x, cost, max_iter, False, f'stopped after {max_iter} iterations')


def gauss_newton(fun: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
                 x0: np.ndarray, max_iter: int = 50, xtol: float = 1e-10) -> SolveResult:
    """Run the paper's iteration (eq. 6-12): dp = (C^T C)^-1 C^T dr, no damping."""
    x = np.asarray(x0, dtype=float).copy()
    for it in range(1, max_iter + 1):
        r, J = fun(x)
        step = np.linalg.lstsq(J, -r, rcond=None)[0]
        x = x + step
        if not np.all(np.isfinite(x)):
            return SolveResult(x - step, np.inf, it, False, 'diverged')
        if np.linalg.norm(step) <= xtol * (np.linalg.norm(x) + xtol):
            r, _ = fun(x)
            return SolveResult(x, 0.5 * float(r @ r), it, True, 'converged')
    r, _ = fun(x)
    return SolveResult(x, 0.5 * float(r @ r), max_iter, False,
                       f'stopped after {max_iter} iterations')
