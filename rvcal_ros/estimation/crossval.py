"""
A cross-validated accuracy beside the first-order one: k-fold, in the instrument's quantity.

The first-order prediction is the model's forecast of itself; the poses the fit did not
see are evidence. The calibration's used poses are split into ``folds`` folds, pose i in
fold i mod folds (fixed: the same data give the same figure on every machine, and the
same folds as the model selection of :mod:`.selection`). Each fold is predicted by the
fit on the others, warm-started from the full fit with its Jacobian reused: the
held-out whitened rows of fold f are

    e_f = (I - H_ff)^-1 r_f

with r_f the full fit's whitened rows of the fold and H_ff the fold's block of the hat
matrix of the full fit's whitened Jacobian (the MAP priors' rows stay in every training
set). That is one Gauss-Newton step from the full fit on the other folds, exact for a
linear model; the nonlinearity of a calibration (sub-millimetre corrections) moves it
far below the noise. One SVD of the Jacobian the calibration has already formed, and a
small solve per fold: no refit.

The figure is the instrument's own quantity on the held-out poses: the RMS over poses of
the norm of their predicted rows (a ball-bar: the bar-length error; a point: the position
error; a distance: the distance error), in mm. Beside it, the first-order prediction of
those same held-out rows: under the estimator's weights (the noise model, with the
scale and floor the goodness of fit found) the fold's whitened held-out rows have
covariance (I - H_ff)^-1 (the leverage of a pose left out with its fold, not of one
added to the fit), carried back to mm, widened as the predicted accuracy is when the
scale was estimated and the spread of the
cross-validated mean square that the prediction allows: every held-out row is a linear
function of the noise, e = B eps (B's fold rows (I - H_ff)^-1 (I - H)_f), so in mm
(G = L B, L the unwhitening) the sum of squares has mean tr(G G^T) and variance
2 ||G G^T||_F^2 (the held-out poses are correlated through the shared fits: as
independent, the spread came out too small on a UR5e's 40 poses), and the mean square
over n poses is taken as chi^2(nu) / nu times its expectation with nu = 2 mean^2 / var
(above :data:`FULL_COVARIANCE_ROWS` rows: the poses as independent, pose i's squared
norm with variance 2 p_i^4 / k). The cross-validated figure *exceeds* the
prediction when its mean square is above the one-sided 99 % point of that (the
goodness of fit's floor test is at 99 % too).

The excess mean square per pose (cross-validated minus predicted) is an error the model
does not explain and that held-out poses show: a model error, the same in every session
of that arm. Like the goodness of fit's floor, it is carried whether or not it is
significant (:func:`widen`, a separate step after the prediction): its point estimate
on every row of the prediction (the part beyond :data:`THRESHOLD_SD` standard deviations
of the held-out mean square: a soft threshold, as the spread alone would add a positive
part to a clean arm's; 0 when the folds show no more than that; all of it beyond the
99 % point), and the
largest value the folds allow (its one-sided 95 % bound: the cross-validated mean square
at its chi^2(nu) lower 5 % point, less the prediction) in the upper bound the verdict
judges (per row excess / k, carried to the quantity as the floor is: sqrt(2 d) for a
quantity over pairs, sqrt(d) per pose; the bound, for a row that sees one component of
the point, also as the floor's bound is: times :attr:`~.accuracy.Accuracy.joint_factor`).
The prediction is said to be *widened* when the held-out error exceeds its 99 % point;
below it the term is carried and said so.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..measurement import measurement_of
from .design import design, projection
from .residual import Weights, rows
from .stats import MIN_WIDEN_DOF, chi2_ppf

DEFAULT_FOLDS = 10
FULL_COVARIANCE_ROWS = 900      # up to this many rows the spread from the full covariance
CONFIDENCE = 0.99
BOUND_CONFIDENCE = 0.95         # the model error's own bound (the verdict's confidence)
# the model error's point estimate is the held-out mean square's excess beyond this many
# of its standard deviations: 1 sd still lowered clean cells' realised/predicted to
# 0.63-0.67 (bench_honesty: one station, one placement), 1.5 leaves ~0.03 sd on average
THRESHOLD_SD = 1.5


@dataclass
class CrossValidation:
    """The k-fold cross-validated error of a calibration and how it compares."""

    folds: int
    poses: int                          # held-out poses (every used pose once)
    quantity: str                       # what the rows measure (the instrument's)
    rms_mm: float                       # RMS over poses of the norm of the held-out rows
    predicted_mm: float                 # first-order prediction of that RMS
    bound_mm: float                     # the prediction's one-sided 99 % point for it
    per_pose_mm: np.ndarray             # (n,) held-out norm of each used pose's rows
    index: np.ndarray                   # (n,) the pose (row index) of each
    widened: bool = False               # the predicted accuracy was widened by it
    excess_mm: float = 0.0              # per row, the unexplained part the folds show
    why: str = ''
    excess_upper_mm: float = 0.0        # per row, the largest the folds allow (95 %)
    carried: bool = False               # the excess (or its bound) laid on the accuracy

    @property
    def ratio(self) -> float:
        """Return cross-validated over predicted (1: as forecast)."""
        return self.rms_mm / self.predicted_mm if self.predicted_mm > 0 else math.inf

    @property
    def exceeds(self) -> bool:
        """Return whether the held-out error is above the prediction beyond its spread."""
        return self.rms_mm > self.bound_mm

    def to_dict(self) -> dict:
        """Return the result file's ``cross_validation`` section."""
        return {'folds': int(self.folds), 'fold_of_pose': f'pose index mod {self.folds}',
                'method': 'warm-started from the full fit, its Jacobian reused '
                          '(one Gauss-Newton step per fold)',
                'poses': int(self.poses), 'quantity': self.quantity,
                'rms_mm': _r(self.rms_mm), 'predicted_mm': _r(self.predicted_mm),
                'bound_mm': _r(self.bound_mm), 'confidence': CONFIDENCE,
                'ratio': _r(self.ratio, 4), 'exceeds': bool(self.exceeds),
                'widened': bool(self.widened), 'excess_mm': _r(self.excess_mm),
                'excess_upper_mm': _r(self.excess_upper_mm), 'why': self.why}

    def line(self) -> str:
        """Return the summary's one line."""
        out = (f'cross-validation ({self.folds} folds, {self.poses} held-out poses): '
               f'{self.quantity} residual {self.rms_mm:.3g} mm RMS held out, first order '
               f'predicts {self.predicted_mm:.3g} mm (99 % point {self.bound_mm:.3g} mm, '
               f'ratio {self.ratio:.2f})')
        if self.widened:
            out += f'; prediction widened: {self.why}'
        elif self.carried:
            out += f'; {self.why}'
        return out


def _r(x: float, digits: int = 5) -> float | None:
    return float(round(float(x), digits)) if math.isfinite(x) else None


def fold_of(index: np.ndarray, folds: int) -> np.ndarray:
    """Return the fold of each pose (row index): index mod folds."""
    return np.asarray(index, dtype=int) % max(int(folds), 2)


def held_out_rows(model, q: np.ndarray, names: list[str], setup, values, est,
                  fold: np.ndarray, vector: np.ndarray | None = None,
                  predicted: list | None = None) -> np.ndarray:
    """
    Return each pose's rows (N, k) in mm as predicted by the fit without its fold.

    ``vector``: the full fit (default the model's); one Gauss-Newton step from it on the
    other folds, its Jacobian reused (see the module's text). ``predicted``: a list to
    which the first-order expected squared norm (mm^2, (N,)) of each pose's held-out rows
    is appended: under the estimator's weights the fold's whitened rows have covariance
    (I - H_ff)^-1, carried back to mm.
    """
    k = measurement_of(model).k
    rw, J = design(model, q, names, vector, setup, values, est)
    proj, _, _ = projection(J, est)
    e = np.empty_like(rw)
    cov = np.zeros((len(q), k, k))
    for f in np.unique(fold):
        poses = np.flatnonzero(fold == f)
        rr = (poses[:, None] * k + np.arange(k)).reshape(-1)
        P = proj[rr]
        A = np.eye(len(rr)) - P @ P.T
        try:
            inv = np.linalg.inv(A)
        except np.linalg.LinAlgError:
            inv = np.linalg.pinv(A)
        e[rr] = inv @ rw[rr]
        blocks = inv.reshape(len(poses), k, len(poses), k)
        cov[poses] = blocks[np.arange(len(poses)), :, np.arange(len(poses)), :]
    dr_dq = rows(model, q, vector, columns=(), setup=setup, values=values).dr_dq
    w = est.weights(model, dr_dq) if est is not None else Weights(model, dr_dq)
    if predicted is not None:
        L = w.sigma[:, None, None] if w.Linv is None else np.linalg.inv(w.Linv)
        expect = np.einsum('nij,njk,nik->n', L, cov, L)
        spread = math.nan
        m = len(rw)
        if m <= FULL_COVARIANCE_ROWS:
            # every held-out row is a linear function of the noise: e = B eps, with
            # B's fold rows (I - H_ff)^-1 (I - H)_f; in mm G = L B, covariance G G^T
            M = np.eye(m) - proj @ proj.T
            B = np.empty((m, m))
            for f in np.unique(fold):
                poses = np.flatnonzero(fold == f)
                rr = (poses[:, None] * k + np.arange(k)).reshape(-1)
                B[rr] = np.linalg.lstsq(np.eye(len(rr)) - proj[rr] @ proj[rr].T, M[rr],
                                        rcond=None)[0]
            G = np.einsum('nij,njm->nim', L, B.reshape(len(q), k, m)).reshape(m, m)
            C = G @ G.T
            spread = 2.0 * float(np.sum(C * C))       # variance of the sum of squares
        predicted.append((expect, spread))
    return w.unwhiten(e)


def cross_validate(res, folds: int = DEFAULT_FOLDS) -> CrossValidation | None:
    """
    Return the k-fold cross-validated error of a calibration, or None (too few poses).

    ``res``: a :class:`~.calibrate.CalibrationResult`; its used poses, estimator and
    estimated parameters, nothing refitted.
    """
    used = np.asarray(res.used, dtype=int)
    K = max(int(folds), 2)
    if len(used) < 2 * K and len(used) >= 4:
        K = max(len(used) // 2, 2)
    if len(used) < 4:
        return None
    model = res.calibrated
    names = list(res.ident.estimated)
    S = None if res.setup is None else np.asarray(res.setup)[used]
    V = None if res.values is None else np.asarray(res.values)[used]
    q = np.asarray(res.poses)[used]
    fold = fold_of(used, K)
    expect: list = []
    e = held_out_rows(model, q, names, S, V, res.estimator, fold, predicted=expect)
    per = np.linalg.norm(e, axis=1)
    k = e.shape[1]
    p2, spread = expect[0]
    p2 = np.maximum(p2, 0.0)
    grow = 1.0
    fitq = res.fit
    if fitq is not None and fitq.estimated and fitq.dof > MIN_WIDEN_DOF:
        grow = fitq.dof / (fitq.dof - 2.0)      # the scale estimated: Student t, as accuracy
    p2 = p2 * grow
    m = float(np.mean(p2))
    if math.isfinite(spread):
        var = spread * grow ** 2 / len(p2) ** 2
    else:           # too many rows for the full covariance: the poses as independent
        var = float(np.sum(2.0 * p2 ** 2 / k)) / len(p2) ** 2
    nu = 2.0 * m * m / var if var > 0 else math.inf
    bound2 = m * chi2_ppf(CONFIDENCE, nu) / nu if math.isfinite(nu) else m
    cv = float(np.sqrt(np.mean(per ** 2)))
    if not np.all(np.isfinite(per)):
        return None
    kind = measurement_of(model)
    quantity = 'bar length' if kind.closed_loop else kind.quantity
    # the model error the folds show (per row, mm^2), and the largest they allow: the
    # held-out mean square at its lower 5 % point (chi^2(nu) / nu), less the prediction
    low = chi2_ppf(1.0 - BOUND_CONFIDENCE, nu) / nu if math.isfinite(nu) else 1.0
    # the point estimate: beyond THRESHOLD_SD standard deviations of the held-out mean
    # square (a soft threshold: sampling spread alone adds a positive part on a clean arm);
    # beyond the 99 % point the excess is significant: all of it, as the widening was
    sd = m * math.sqrt(2.0 / nu) if math.isfinite(nu) and nu > 0 else 0.0
    shrink = 0.0 if cv * cv > bound2 else THRESHOLD_SD * sd
    excess2 = max(cv * cv - m - shrink, 0.0) / k
    upper2 = max(cv * cv / max(low, 1e-12) - m, excess2 * k) / k
    return CrossValidation(K, len(used), quantity, cv, math.sqrt(m), math.sqrt(bound2),
                           per, used, excess_mm=math.sqrt(excess2),
                           excess_upper_mm=math.sqrt(upper2))


def widen(acc, cv: CrossValidation | None, model=None):
    """
    Return the predicted accuracy with the cross-validated model error laid on, ``cv`` noted.

    Unchanged (the same object) when there is no cross-validation or the folds allow
    no model error at all. Otherwise a copy of ``acc`` whose every element carries the
    excess's point estimate in quadrature and whose upper bound carries its 95 % bound
    (see the module's text); ``cv.widened`` (beyond the 99 % point), ``carried``,
    ``why`` and ``excess_mm`` say what was done.
    """
    if cv is None or acc is None or not (cv.excess_upper_mm > 0 or cv.excess_mm > 0):
        return acc
    pairs, d = True, 1
    if model is not None:
        kind = measurement_of(model)
        pairs = kind.pairs
        d = 1 if pairs else kind.k
    to_el = math.sqrt(2.0 * d if pairs else d)          # per row -> per element
    el = to_el * cv.excess_mm
    el_up = to_el * float(getattr(acc, 'joint_factor', 1.0)) * cv.excess_upper_mm
    per = np.sqrt(np.asarray(acc.per_pose_mm, dtype=float) ** 2 + el ** 2)
    rms = math.sqrt(acc.rms_mm ** 2 + el ** 2)
    p95 = math.sqrt(acc.p95_mm ** 2 + el ** 2)
    grow = rms / acc.rms_mm if acc.rms_mm > 0 else 1.0
    # the bound: the forecast's own, grown with the point estimate, or with the model
    # error at the largest the folds allow added to it, whichever is larger
    upper = max(acc.upper_mm * grow, math.hypot(acc.upper_mm, el_up))
    cv.carried = True
    if cv.exceeds:
        cv.widened = True
        cv.why = (f'held out, the residuals are {cv.ratio:.2f} times the first-order '
                  f'prediction (above its 99 % point {cv.bound_mm:.3g} mm): '
                  f'{cv.excess_mm:.3g} mm per row that the model does not explain is added '
                  f'to every element ({acc.rms_mm:.3g} -> {rms:.3g} mm RMS; up to '
                  f'{cv.excess_upper_mm:.3g} mm in the {100 * BOUND_CONFIDENCE:.0f} % bound)')
    else:
        cv.why = (f'model error the held-out poses allow: {cv.excess_mm:.3g} mm per row '
                  f'in the prediction ({acc.rms_mm:.3g} -> {rms:.3g} mm RMS), up to '
                  f'{cv.excess_upper_mm:.3g} mm in the {100 * BOUND_CONFIDENCE:.0f} % bound '
                  f'({acc.upper_mm:.3g} -> {upper:.3g} mm)')
    return dataclasses.replace(acc, rms_mm=rms, p95_mm=p95, per_pose_mm=per,
                               upper_mm=upper)
