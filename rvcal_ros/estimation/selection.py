"""
Model selection that generalises: what to estimate, chosen by k-fold cross-validation.

More in docs/modules.md, ``rvcal_ros/estimation/selection.py``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import CalibrationError
from .estimator import Estimator, estimator_for
from .residual import rows

PRIOR_SCALES = (0.5, 1.0, 2.0, 5.0, 10.0)      # multiply every MAP prior 1-sigma
TIE = 1e-6


@dataclass
class Candidate:
    prior_scale: float
    compliance: bool
    names: list[str]
    est: Estimator = None               # with the floor and scale of its fit on all poses
    x0: np.ndarray = None               # its fit on all poses
    cv_rms_mm: float = math.inf
    train_rms_mm: float = math.inf

    def to_dict(self) -> dict:
        out = {'prior_scale': float(self.prior_scale), 'compliance': bool(self.compliance),
               'cv_rms_mm': _r(self.cv_rms_mm), 'train_rms_mm': _r(self.train_rms_mm)}
        return out


def _r(x: float) -> float | None:
    return float(round(float(x), 5)) if math.isfinite(x) else None


def candidates(model, names: list[str]) -> list[Candidate]:
    """Return what may be chosen, simplest first (see the module's text)."""
    comp = [n for n in names if model.layout.param(n).group == 'compliance']
    priors = any(model.map_prior(n) is not None for n in names if n not in comp)
    scales = PRIOR_SCALES if priors else (1.0,)
    out = []
    for with_c in ([False, True] if comp else [False]):
        nm = list(names) if with_c else [n for n in names if n not in comp]
        out += [Candidate(sc, with_c, nm) for sc in scales]
    return out


def _rms_norm(r: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(r ** 2, axis=1)))) if len(r) else 0.0


def select(model, q: np.ndarray, used: np.ndarray, names: list[str], S: np.ndarray, V,
           opts, fit, fit_with_noise) -> tuple[Candidate, dict]:
    """
    Choose what to estimate from the poses ``used`` by cross-validation.

    ``fit`` and ``fit_with_noise`` are the calibration's own fits
    (:func:`rvcal_ros.estimation.calibrate.fit`, ``fit_with_noise``: the calibration
    calls this module, so it hands them in). Returns the chosen candidate (its names,
    estimator and fit on every used pose) and the result's ``selection`` record.
    """
    used = np.asarray(used, dtype=int)
    K = max(int(opts.folds), 2)
    fold = used % K
    cands = candidates(model, names)
    for c in cands:
        idx = model.layout.indices(c.names)
        est = estimator_for(model, c.names, c.prior_scale)
        Vu = None if V is None else V[used]
        sol, est, _, _ = fit_with_noise(model, q[used], c.names, model.vector[idx].copy(),
                                        opts, S[used], Vu, est)
        if not sol.converged or not np.all(np.isfinite(sol.x)):
            continue
        c.est, c.x0 = est, sol.x
        v = model.vector.copy()
        v[idx] = sol.x
        c.train_rms_mm = _rms_norm(rows(model, q[used], v, jacobians=False, setup=S[used],
                                        values=Vu).r)
        if len(cands) == 1:
            break
        total, count = 0.0, 0
        for f in range(K):
            tr, te = used[fold != f], used[fold == f]
            if not len(te):
                continue
            s2, _ = fit(model, q[tr], c.names, sol.x, opts, setup=S[tr],
                        values=None if V is None else V[tr], est=est)
            if not s2.converged or not np.all(np.isfinite(s2.x)):
                total = math.inf
                break
            v = model.vector.copy()
            v[idx] = s2.x
            r = rows(model, q[te], v, jacobians=False, setup=S[te],
                     values=None if V is None else V[te]).r
            total += float(np.sum(r ** 2))
            count += len(te)
        c.cv_rms_mm = math.sqrt(total / count) if count and math.isfinite(total) else math.inf
    fitted = [c for c in cands if c.x0 is not None]
    if not fitted:
        raise CalibrationError('no candidate of the model selection could be fitted (every '
                               'fit failed to converge); nothing calibrated')
    if len(cands) == 1:
        return fitted[0], {'method': 'none', 'why': 'nothing to choose: no MAP priors and '
                           'no compliance among the estimated parameters',
                           'chosen': {'prior_scale': fitted[0].prior_scale,
                                      'compliance': fitted[0].compliance}}
    best_cv = min(c.cv_rms_mm for c in fitted)
    best = next(c for c in fitted if c.cv_rms_mm <= best_cv * (1.0 + TIE))
    record = {'method': 'cross-validation', 'folds': K,
              'fold_of_pose': f'pose index mod {K}',
              'score': 'RMS over held-out poses of the norm of their predicted rows (mm)',
              'chosen': {'prior_scale': float(best.prior_scale),
                         'compliance': bool(best.compliance)},
              'candidates': [c.to_dict() for c in cands]}
    return best, record
