"""
Predicted accuracy: how well the calibrated arm places the ball, as a user needs it.

Each measurement type states it in its own quantity (:mod:`rvcal_ros.measurement`): a
fixed ball-bar and a distance instrument in the distance between two poses' points
(below), a point instrument in the position error of the measured point (per pose, the
norm of the predicted point's error, sqrt(trace(A_i C A_i^T)) with A_i its gradient).
Both are gauge-free. Everything below applies to both: "a pair" is then "a pose".

A ball-bar sees one distance per pose, so a small residual does not mean an accurate
arm: errors of E tangential to the sphere are invisible to it. What the user needs is
the error of the *distance between the ball centres of two poses* (ISO 9283's distance
accuracy), over the captured poses or the user's own task poses. It is gauge-free: the
parameter combinations no distance can see (a rotation of everything about the first
axis, a shift along it, an offset of an axis through E) move every ball centre rigidly,
so the prediction does not depend on what was held.

First order: for a pair (i, j), d_ij = |E_i - E_j| and

    delta d_ij = u_ij . (G_i - G_j) delta p,     var d_ij = a_ij^T C a_ij

with G = dE/dp over the estimated parameters and C their covariance (scaled by the
residual variance, as the reported std).

In a poorly conditioned cell (one placement, real 25 deg ball joints: parameter std of
several mm) the estimator is far from Gaussian: the least-squares solution wanders
along the valleys of the cost by several times its first-order std, and the first-order
figure understates the distance error (measured: 4x). So the prediction is checked by
a *parametric bootstrap*: sessions simulated from a centre model (the captured poses
moved onto its loop, the measured noise added) are calibrated again exactly as the
calibration was (from the nominal, the same estimated set), and the spread of their
distances about the centre's is the prediction.

**The centre** is not the fitted model but a regularised fit: the same cost plus a
weak prior pulling each estimated parameter towards its nominal value (1-sigma: the
model's ``uncertainty``, else :data:`DEFAULT_PRIOR`). Where the data determine a
direction well the two agree; where they do not (the valleys), the fitted model has
wandered from the truth by far more than a robot's geometry differs from its drawing,
and a bootstrap about the fitted model then samples a different part of the valley than
the one the calibration came from: measured on one placement with 25 deg cups, a
bootstrap about the fitted model still understated the realised error 1.7x, about the
regularised centre it was within 15 %.

**Which method.** A short pilot bootstrap (:data:`PILOT_RUNS` re-fits) is compared
with the first-order figure; when they agree within :data:`NONLINEARITY_LIMIT` the
first-order figure is reported (it is exact in the linear regime and has no sampling
noise), otherwise the bootstrap is completed to ``runs`` re-fits and reported. Which
one was used, and the pilot's ratio, are in the result. A well-conditioned calibration
(condition number up to :data:`PILOT_CONDITION`, far below any cell where first order
was seen to fail) skips the pilot: the result then gives the condition number instead.

**What calibration cannot remove.** The part of the residuals the noise model does not
explain (the calibration's goodness of fit, :mod:`.estimator`), an unexplained 1-sigma f
per row, remains in every pose; it is added, in quadrature, to every predicted element:
sqrt(2) f to a distance between two poses, f per axis (sqrt(3) f in the norm) to a
point. Whatever chi^2 says: the prediction carries f's point estimate (0 only when chi^2
<= dof), the upper bound the largest f the residuals allow (its one-sided 95 % bound,
``floor_upper_mm``): the bound is the larger of the one below with the point estimate
and the one with that f (chi^2 of the realised error, the scale then taken as bounded).
Systematic misfit the fit named (a group of poses it cannot fit, kept) is carried where
it sits: the others' floor at every pose, the group's own at its poses and near them
(:func:`.misfit.pose_floors`).
An instrument whose row sees one component of the point (a ball-bar, a distance) cannot
see the rest: in the bound the same residuals are also read as a joint error (the
encoders' noise shape), which moves the point mostly across the row, and the larger of
the two on the elements is carried (:func:`joint_factor`; the prediction keeps the row's).

**A prediction's own uncertainty.** When the scale of the noise is estimated from the
residuals (a floor, or a noise model scaled down) it rests on dof residual degrees of
freedom. The reported figure is then widened by the Student t factor sqrt(dof / (dof -
2)) (the predictive spread of an error whose scale is estimated), and withheld below 3.
The verdict judges an upper bound (:data:`VERDICT_CONFIDENCE`, one-sided): the realised
RMS error R of one calibration is one draw, R^2 / (predicted)^2 ~ F(nu, dof) with nu the
effective degrees of freedom of the error over the elements ((sum l)^2 / sum l^2 of the
eigenvalues l of the error's covariance over them, from first order or from the spread
of the bootstrap's re-fits; the floor's part, an independent draw per pose, with as many
as there are poses, combined by Satterthwaite's rule) and dof the
scale's (infinite when the noise model is taken as it is; a bootstrap's own sampling adds
nu x runs). "ok" only when that bound meets the target; "not proven" when only the
prediction does.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..measurement import measurement_of
from ..measurement.base import pair_distance_rows
from ..model import Model
from .misfit import pose_floors
from .residual import Weights, project_to_loop, rows
from .stats import MIN_WIDEN_DOF

MAX_POSES = 200             # pairs are drawn from at most this many poses (spread subset)
NONLINEARITY_LIMIT = 0.25   # |pilot bootstrap / first order - 1| beyond this: bootstrap
PILOT_RUNS = 30
# 'auto' trusts first order without the pilot below this condition number: the cells
# where first order failed had 3,900-7,600, those where it held up to 1,800 (25 deg cups,
# one placement); the paper's robot without cups has 11-30, a 6-axis arm 4-7
PILOT_CONDITION = 100.0
BOOTSTRAP_RUNS = 100
MIN_CONVERGED = 0.8         # share of re-fits that must converge for a sound bootstrap
METHODS = ('auto', 'linear', 'bootstrap')
# weak prior 1-sigma of the regularised centre (file units) where the model's
# `uncertainty` says nothing: generous against manufacturing tolerances
DEFAULT_PRIOR = {'angle': 1.0, 'length': 2.0, 'pivot': 10.0}
DEFAULT_TARGET_MM = 0.1
VERDICT_CONFIDENCE = 0.95   # one-sided confidence of the upper bound a verdict judges


@dataclass
class Accuracy:
    rms_mm: float                   # predicted 1-sigma error of the quantity, RMS over pairs
    p95_mm: float                   # its 95th percentile over pairs
    poses: int                      # poses the pairs are drawn from
    pairs: int                      # pairs (a position: poses) the RMS is over
    method: str                     # 'linear' or 'bootstrap'
    linear_rms_mm: float            # the first-order figure (always computed)
    nonlinearity: float | None      # |pilot / first order - 1|; None: not checked
    source: str = 'captured'        # 'captured' or 'workspace'
    per_pose_mm: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    runs: int = 0                   # bootstrap re-fits made (pilot included)
    bootstrap_failures: int = 0     # re-fits that did not converge
    reliable: bool = True           # False: too many re-fits failed; a lower bound
    condition_number: float | None = None   # set when it alone justified first order
    quantity: str = 'distance'      # 'distance' (between two poses) or 'position'
    parameters_rms_mm: float = 0.0  # what the parameters' uncertainty alone gives
    floor_mm: float = 0.0           # unexplained part added to every element (in quadrature)
    widening: str = 'none'          # 'none' | 'student_t' | 'withheld'
    widen_factor: float = 1.0
    scale_dof: float | None = None  # degrees of freedom of an estimated scale; None: known
    realised_dof: float = math.inf  # effective degrees of freedom of the realised error
    upper_mm: float = 0.0           # one-sided upper bound at `confidence`
    confidence: float = VERDICT_CONFIDENCE
    floor_upper_mm: float = 0.0     # the floor's own 95 % bound per element (in `upper_mm`)
    joint_factor: float = 1.0       # the bound's floor read as a joint error, over a row's

    @property
    def distance_rms_mm(self) -> float:
        """Return the RMS (the name of a ball-bar's quantity; any type's, for callers)."""
        return self.rms_mm

    @property
    def distance_p95_mm(self) -> float:
        return self.p95_mm

    def to_dict(self) -> dict:
        out = {f'{self.quantity}_rms_mm': _r(self.rms_mm), f'{self.quantity}_p95_mm':
               _r(self.p95_mm), 'poses': int(self.poses), 'pairs': int(self.pairs),
               'method': self.method, 'linear_rms_mm': _r(self.linear_rms_mm),
               'source': self.source}
        if self.nonlinearity is not None:
            out['nonlinearity'] = (_r(self.nonlinearity, 4) if math.isfinite(self.nonlinearity)
                                   else None)        # no re-fit converged
        if self.runs:
            out['bootstrap_runs'] = int(self.runs)
            out['bootstrap_failures'] = int(self.bootstrap_failures)
        if not self.reliable:
            out['reliable'] = False
        if self.condition_number is not None:
            out['condition_number'] = _r(self.condition_number, 3)
        out['parameters_rms_mm'] = _r(self.parameters_rms_mm)
        out['floor_mm'] = _r(self.floor_mm)
        out['floor_upper_mm'] = _r(self.floor_upper_mm)
        out['floor_joint_factor'] = _r(self.joint_factor, 4)
        out['widening'] = self.widening
        out['widen_factor'] = _r(self.widen_factor, 4)
        out['scale_dof'] = None if self.scale_dof is None else _r(self.scale_dof, 3)
        out['realised_dof'] = (_r(self.realised_dof, 3) if math.isfinite(self.realised_dof)
                               else None)
        out['upper_mm'] = _r(self.upper_mm)
        out['confidence'] = self.confidence
        return out

    @classmethod
    def from_dict(cls, d: dict) -> 'Accuracy':
        """Return the forecast a result file's ``accuracy`` section holds (for a verdict)."""
        quantity = 'position' if 'position_rms_mm' in d else 'distance'
        rms = float(d[f'{quantity}_rms_mm'])
        upper = d.get('upper_mm')
        return cls(rms, float(d.get(f'{quantity}_p95_mm') or rms), int(d.get('poses') or 0),
                   int(d.get('pairs') or 0), str(d.get('method') or 'linear'),
                   float(d.get('linear_rms_mm') or rms), None,
                   reliable=d.get('reliable', True) is not False, quantity=quantity,
                   floor_mm=float(d.get('floor_mm') or 0.0),
                   widening=str(d.get('widening') or 'none'),
                   scale_dof=d.get('scale_dof'),
                   upper_mm=float(upper) if upper is not None else rms * 1e6,
                   floor_upper_mm=float(d.get('floor_upper_mm') or 0.0))

    def summary(self) -> str:
        if self.method == 'linear':
            how = 'first order' + (f', checked by {self.runs} re-fits' if self.runs else
                                   f', well conditioned ({self.condition_number:.3g})'
                                   if self.condition_number is not None else '')
        else:
            how = (f'bootstrap of {self.runs - self.bootstrap_failures} re-fits; first order '
                   f'says {self.linear_rms_mm:.3g} mm, too optimistic here')
        bound = '' if self.reliable else (f'at least ({self.bootstrap_failures} of '
                                          f'{self.runs} re-fits failed) ')
        over = (f'{self.pairs} pairs of {self.poses}' if self.quantity == 'distance' else
                f'{self.poses}')
        return (f'predicted {self.quantity} error {bound}{self.rms_mm:.3g} mm RMS, '
                f'{self.p95_mm:.3g} mm p95 over {over} {self.source} poses ({how}'
                + self.honesty_note() + ')')

    def honesty_note(self) -> str:
        """Return what widened or bounds the figure, as a phrase after the method."""
        out = ''
        if self.floor_mm > 0:
            out += f'; with {self.floor_mm:.3g} mm unexplained by the noise model'
        if self.floor_upper_mm > self.floor_mm:
            out += f' (up to {self.floor_upper_mm:.3g} mm in the bound)'
        if self.widening == 'student_t':
            out += (f'; widened x{self.widen_factor:.3g} by Student t: the scale is '
                    f'estimated from {self.scale_dof:.0f} residual degrees of freedom')
        elif self.widening == 'withheld':
            out += (f'; not bounded: {self.scale_dof:.1f} residual degrees of freedom '
                    f'are too few to estimate the scale')
        if self.widening != 'withheld':
            out += f'; {100 * self.confidence:.0f} % upper bound {self.upper_mm:.3g} mm'
        return out


def _r(x: float, digits: int = 5) -> float:
    return float(round(float(x), digits))


def _spread_subset(n: int, k: int = MAX_POSES) -> np.ndarray:
    return np.arange(n) if n <= k else np.linspace(0, n - 1, k).astype(int)


def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(n, 1)


def distance_rows(model: Model, q: np.ndarray, names: list[str],
                  vector: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, tuple]:
    """a_ij (pairs, P) with delta d_ij = a_ij . delta p, the distances d_ij, and (i, j)."""
    return pair_distance_rows(model, q, model.layout.indices(names), vector)


def linear_prediction(model: Model, q: np.ndarray, names: list[str], cov: np.ndarray,
                      setup=None, rows_out: list | None = None
                      ) -> tuple[np.ndarray, tuple | None]:
    """
    Predicted 1-sigma error of every element of the model's accuracy quantity (mm).

    A pair's distance (a ball-bar, a distance instrument: and the pairs (i, j)), or a
    pose's measured point (a point instrument: and None). ``rows_out``: a list the
    accuracy rows (M, d, P) are appended to.
    """
    A, ij = measurement_of(model).accuracy_rows(model, q, names, setup)
    if rows_out is not None:
        rows_out.append(A)
    if A.shape[1] == 1:
        A = A[:, 0, :]
        var = np.einsum('np,pq,nq->n', A, cov, A)
    else:
        var = np.einsum('ndp,pq,ndq->n', A, cov, A)
    return np.sqrt(np.maximum(var, 0.0)), ij


def effective_dof(model: Model, q: np.ndarray, names: list[str], cov: np.ndarray,
                  setup=None, A: np.ndarray | None = None) -> float:
    """
    Return the effective degrees of freedom of the realised RMS error over the elements.

    The mean over the elements of a^T dp dp^T a is dp^T M dp with M = mean of a^T a; for
    dp ~ N(0, cov) it is a weighted sum of chi^2_1 with weights l, the eigenvalues of
    cov^1/2 M cov^1/2; Satterthwaite's (sum l)^2 / sum l^2 degrees of freedom. ``A``: the
    accuracy rows (M, d, P) when the caller has them.
    """
    if A is None:
        A, _ = measurement_of(model).accuracy_rows(model, q, names, setup)
    if not A.size:
        return math.inf
    w, U = np.linalg.eigh(0.5 * (cov + cov.T))
    L = U * np.sqrt(np.maximum(w, 0.0))
    AL = A @ L
    B = np.einsum('edp,edq->pq', AL, AL) / len(A)
    lam = np.maximum(np.linalg.eigvalsh(B), 0.0)
    s2 = float(np.sum(lam ** 2))
    return float(np.sum(lam)) ** 2 / s2 if s2 > 0 else math.inf


def design_accuracy(model: Model, q: np.ndarray, names: list[str], setup=None) -> float:
    """
    Return the first-order predicted RMS (mm) of the accuracy quantity over a pose set.

    At the model's own noise (the Cramér-Rao covariance at the nominal): what the live
    status shows before a calibration; 0 without poses (a distance: fewer than two).
    """
    from .design import svd_tall
    from .residual import weighted
    if len(q) < 2 or not names:
        return 0.0
    sv, vt = svd_tall(weighted(model, q, names, setup=setup)[1])
    if not len(sv) or sv[-1] <= 1e-12 * sv[0]:
        return math.inf
    cov = (vt.T / sv ** 2) @ vt
    sub = _spread_subset(len(q))
    S = None if setup is None else np.asarray(setup)[sub]
    sig, _ = linear_prediction(model, q[sub], names, cov, S)
    return _rms(sig)


def covariance(res) -> np.ndarray:
    """Covariance (file units) of the estimated parameters of a CalibrationResult."""
    names = res.ident.estimated
    std = np.array([res.std[k] for k in names])
    return res.correlation * np.outer(std, std)


def prior_sigma(model: Model, names: list[str]) -> np.ndarray:
    """1-sigma of the regularised centre's prior for each name (file units)."""
    out = []
    for k in names:
        p = model.layout.param(k)
        s = model.uncertainty.get(k)
        if s is None or s <= 0:
            s = DEFAULT_PRIOR['pivot' if p.group == 'pivot' else
                              ('angle' if p.is_angle else 'length')]
        out.append(float(s))
    return np.array(out)


def regularised_centre(res) -> Model:
    """
    Minimise, from the fitted model, the calibration's cost plus a weak prior.

    The prior pulls towards the nominal (see the module's text).
    """
    from .solver import levenberg_marquardt
    nominal = res.nominal
    names = list(res.ident.estimated)
    idx = nominal.layout.indices(names)
    used = np.asarray(res.used)
    q = res.poses[used]
    setup = None if res.setup is None else np.asarray(res.setup)[used]
    values = None if res.values is None else np.asarray(res.values)[used]
    base = nominal.vector.copy()
    dr_dq = rows(nominal, q, base, columns=(), setup=setup, values=values).dr_dq
    est = res.estimator
    if est is not None and est.names == names:
        w = est.weights(nominal, dr_dq)
        ps = np.minimum(prior_sigma(nominal, names), est.prior_sigma)
    else:
        w = Weights(nominal, dr_dq).scaled(max(float(res.sigma_scale), 1e-3))
        ps = prior_sigma(nominal, names)
    x_nom = base[idx]

    def fun(x):
        v = base.copy()
        v[idx] = x
        r = rows(nominal, q, v, columns=idx, setup=setup, values=values)
        rr = np.concatenate([w.r(r.r), (x - x_nom) / ps])
        J = np.vstack([w.J(r.dr_dp[:, :, idx]), np.diag(1.0 / ps)])
        return rr, J

    sol = levenberg_marquardt(fun, res.calibrated.vector[idx], max_iter=200)
    v = base.copy()
    v[idx] = sol.x if np.all(np.isfinite(sol.x)) else res.calibrated.vector[idx]
    return nominal.with_vector(v, name=f'{nominal.name}_centre')


def predict_accuracy(res, q_eval: np.ndarray | None = None, method: str = 'auto',
                     runs: int = BOOTSTRAP_RUNS, rng: np.random.Generator | None = None
                     ) -> Accuracy:
    """
    Predicted accuracy of a calibration (a CalibrationResult), in its instrument's quantity.

    ``q_eval``: the poses whose pairwise distances (a point instrument: whose measured
    points) count (the user's task poses, joint values in q units); None: the captured
    poses the calibration used.
    """
    if method not in METHODS:
        raise ValueError(f'method must be one of {METHODS}')
    rng = np.random.default_rng(0) if rng is None else rng
    model = res.calibrated
    names = list(res.ident.estimated)
    used = np.asarray(res.used)
    source = 'captured' if q_eval is None else 'workspace'
    q_all = res.poses[used] if q_eval is None else np.atleast_2d(q_eval)
    sub = _spread_subset(len(q_all))
    q = q_all[sub]
    S = (np.asarray(res.setup)[used][sub] if q_eval is None and res.setup is not None
         else None)
    kind = measurement_of(model)
    cov = covariance(res)
    arows: list = []
    sig, ij = linear_prediction(model, q, names, cov, S, rows_out=arows)
    lin_rms = _rms(sig)
    per_pair, chosen, nl = sig, 'linear', None
    made = failures = 0
    reliable = True
    err = None
    cond = float(res.ident.condition_number)
    well = method == 'auto' and math.isfinite(cond) and cond <= PILOT_CONDITION
    if method != 'linear' and len(sig) and not well:
        centre = regularised_centre(res)
        pilot = runs if method == 'bootstrap' else min(PILOT_RUNS, runs)
        err, failures = bootstrap_errors(res, q, pilot, rng, centre)
        made = pilot
        boot = _rms_runs(err)
        nl = abs(boot / lin_rms - 1.0) if lin_rms > 0 and math.isfinite(boot) else math.inf
        if method == 'bootstrap' or nl > NONLINEARITY_LIMIT:
            if method == 'auto' and runs > pilot:
                more, f2 = bootstrap_errors(res, q, runs - pilot, rng, centre)
                err = np.concatenate([err, more]) if len(more) else err
                failures += f2
                made = runs
            chosen = 'bootstrap'
            if len(err):
                per_pair = np.sqrt(np.mean(err ** 2, axis=0))
            reliable = made - failures >= MIN_CONVERGED * made
            if not len(err) or _rms(per_pair) < lin_rms and not reliable:
                per_pair = np.maximum(per_pair, sig) if len(err) else sig
    # the realised error's spread (nu), the floor, the scale's degrees of freedom
    if chosen == 'bootstrap' and err is not None and len(err) >= 10:
        R2 = np.mean(err ** 2, axis=1)
        var = float(np.var(R2, ddof=1))
        nu = 2.0 * float(np.mean(R2)) ** 2 / var if var > 0 else math.inf
        boot_dof = nu * len(err) if math.isfinite(nu) else math.inf
    else:
        nu = effective_dof(model, q, names, cov, S, A=arows[0]) if len(sig) else math.inf
        boot_dof = math.inf
    fitq = getattr(res, 'fit', None)
    f = float(getattr(fitq, 'floor_point_mm', 0.0) or fitq.floor_mm) if fitq is not None \
        else 0.0
    f_up = max(float(getattr(fitq, 'floor_upper_mm', 0.0)), f) if fitq is not None else 0.0
    d = kind.accuracy_dims
    per_el = math.sqrt(2.0 * d if kind.pairs else d)
    floor_el, up_el = per_el * f, per_el * f_up
    # named misfit: its part where it sits, the others' floor everywhere else
    split = None if fitq is None else pose_floors(res, None if q_eval is None else q, f,
                                                  f_up)
    if split is not None:
        fp, fu = (a if q_eval is not None else a[sub] for a in split)
        if ij is not None:          # a pair's distance: both poses' floors
            fp, fu = (np.sqrt(0.5 * (a[ij[0]] ** 2 + a[ij[1]] ** 2)) for a in (fp, fu))
        floor_el, up_el = per_el * fp, per_el * fu
    # in the bound, the floor at its largest read as a joint error where that reaches
    # the elements more than a row's (an instrument that sees one component of the point)
    jf = joint_factor(model, res.poses[used], q, fitq,
                      None if res.setup is None else np.asarray(res.setup)[used],
                      None if res.values is None else np.asarray(res.values)[used]) \
        if f_up > 0 else 1.0
    up_el = up_el * jf
    base = np.sqrt(per_pair ** 2 + floor_el ** 2)
    par_rms, base_rms = _rms(per_pair), _rms(base)
    nu_r = _realised_dof(par_rms, base_rms, nu, len(q))
    scale_dof = (float(fitq.dof) if fitq is not None and fitq.estimated else math.inf)
    den = 1.0 / (1.0 / scale_dof + 1.0 / boot_dof) if (
        math.isfinite(scale_dof) or math.isfinite(boot_dof)) else math.inf
    widening, factor = 'none', 1.0
    if math.isfinite(scale_dof):
        if den > MIN_WIDEN_DOF:
            widening, factor = 'student_t', math.sqrt(den / (den - 2.0))
        else:
            widening = 'withheld'
    upper = base_rms * _f_bound(nu_r, den, VERDICT_CONFIDENCE)
    # the floor at the largest value the residuals allow (its own 95 % bound): the bound
    # on one calibration's error with it, never below the bound with its point estimate
    floor_rms, up_rms = (float(a) if np.ndim(a) == 0 else _rms(a) for a in (floor_el, up_el))
    top_rms = math.hypot(par_rms, up_rms)
    upper = max(upper, top_rms * _f_bound(_realised_dof(par_rms, top_rms, nu, len(q)),
                                          boot_dof, VERDICT_CONFIDENCE))
    out_el = base * factor
    per_pose = out_el if ij is None else _per_pose(out_el, ij[0], ij[1], len(q))
    return Accuracy(_rms(out_el), float(np.percentile(out_el, 95)) if len(out_el)
                    else 0.0, len(q), len(out_el), chosen, lin_rms, nl, source,
                    per_pose, made, failures, reliable, cond if well else None,
                    kind.quantity, par_rms, floor_rms, widening, factor,
                    scale_dof if math.isfinite(scale_dof) else None, nu_r,
                    upper if math.isfinite(upper) else base_rms * 1e6, VERDICT_CONFIDENCE,
                    up_rms, jf)


def joint_factor(model: Model, q_rows: np.ndarray, q_el: np.ndarray, fitq, setup=None,
                 values=None) -> float:
    """
    Return how much more the bound's unexplained part gives the elements as a joint error.

    For an instrument whose rows measure fewer components than the point has (a ball-bar,
    a distance): the residuals' unexplained part read as a joint error dq_j ~ N(0, t^2
    sigma_j^2) (the encoders' noise model's shape) instead of one per row, t solved from
    the same chi^2 equation as the row floor f (:func:`~.estimator.solve_floor`: with
    C_i + t^2 S_i, S_i the row's response to it). Such an error moves the point mostly
    where the row does not look, and an element (the distance between two poses'
    points) sees what the row misses. Returned: the ratio of that error's element RMS to
    the row floor's (sqrt(2 d) f a pair, sqrt(d) f a pose), both at the floor's bound
    (chi^2 at its lower 5 % point), at least 1; 1 for an instrument that sees the whole
    point or when nothing is unexplained. A pose measured from several setups (stations)
    has one joint error for all its rows (:func:`_shared_pose_blocks`): together they may
    see the whole point, and then little is left unseen. ``q_rows``: the poses (and ``setup``,
    ``values``) of the rows, ``q_el`` those of the elements; ``fitq`` the fit's
    :class:`~.estimator.NoiseFit`.
    """
    from ..model.kinematics import forward
    from .estimator import PESSIMISTIC, _chi2_low, solve_floor
    kind = measurement_of(model)
    sq = np.asarray(model.q_sigma, dtype=float)
    if (kind.k >= 3 or fitq is None or not fitq.dof > 0 or not len(q_rows)
            or len(q_el) < 2 or not np.any(sq > 0)):
        return 1.0
    res = rows(model, q_rows, None, columns=(), setup=setup, values=values)
    C = Weights(model, res.dr_dq).noise_variances()
    if fitq.regime == PESSIMISTIC:
        C = fitq.scale ** 2 * C
    D = res.dr_dq * sq                                          # (N, k, J) per 1-sigma
    blocks = _shared_pose_blocks(q_rows, res.r, C, D)
    q_el = np.unique(np.asarray(q_el, dtype=float), axis=0)     # each pose once
    if len(q_el) < 2:
        return 1.0
    kin = forward(model, q_el)
    G = kin.jacobians(columns=())[1] * sq                       # (N, 3, J) per 1-sigma
    d = kind.accuracy_dims
    if kind.pairs:
        i, j = _pairs(len(q_el))
        diff = kin.E[i] - kin.E[j]
        u = diff / np.maximum(np.linalg.norm(diff, axis=1), 1e-12)[:, None]
        el2 = float(np.mean(np.sum(np.einsum('nk,nkj->nj', u, G[i]) ** 2, axis=1)
                            + np.sum(np.einsum('nk,nkj->nj', u, G[j]) ** 2, axis=1)))
        iso = 2.0 * d
    else:
        el2 = float(np.mean(np.sum(G ** 2, axis=(1, 2))))
        iso = float(d)
    dof = _chi2_low(fitq.dof)
    f = solve_floor(res.r, C, dof)
    t = _solve_joint_floor(*blocks, dof)
    if not (f > 0 and math.isfinite(t) and math.isfinite(el2)):
        return 1.0
    return max(1.0, math.sqrt(t * t * el2 / (iso * f * f)))


def _shared_pose_blocks(q: np.ndarray, r: np.ndarray, C: np.ndarray, D: np.ndarray):
    """
    Return the rows by distinct pose: per group size, (rows, noise, joint error's) blocks.

    A pose measured from several setups (a distance instrument's stations) has one joint
    error for all its rows: its rows' blocks are stacked, the noise block-diagonal, the
    joint error's D D^T across them. Lists, one entry per group size.
    """
    _, inv = np.unique(np.asarray(q, dtype=float), axis=0, return_inverse=True)
    inv = np.asarray(inv).reshape(-1)
    order = np.argsort(inv, kind='stable')
    starts = np.flatnonzero(np.r_[True, np.diff(inv[order]) != 0])
    groups = np.split(order, starts[1:])
    k = r.shape[1]
    es, Cs, Ss = [], [], []
    for size in sorted({len(g) for g in groups}):
        idx = np.array([g for g in groups if len(g) == size])          # (G, size)
        es.append(r[idx].reshape(len(idx), size * k))
        Dg = D[idx].reshape(len(idx), size * k, D.shape[2])
        Ss.append(np.einsum('gaj,gbj->gab', Dg, Dg))
        Cg = np.zeros((len(idx), size * k, size * k))
        for m in range(size):
            Cg[:, m * k:(m + 1) * k, m * k:(m + 1) * k] = C[idx[:, m]]
        Cs.append(Cg)
    return es, Cs, Ss


def _solve_joint_floor(e: list, C: list, S: list, dof: float) -> float:
    """
    Return t >= 0 with sum_g e_g^T (C_g + t^2 S_g)^-1 e_g = dof (0 when the left side is <= dof).

    The blocks of :func:`_shared_pose_blocks`; bisection on t^2 (the left side falls
    monotonically in it); inf when no t reaches it (rows the joint error cannot move).
    """
    def side(t2: float) -> float:
        return float(sum(np.einsum('ni,ni->', eg, np.linalg.solve(
            Cg + t2 * Sg, eg[..., None])[..., 0]) for eg, Cg, Sg in zip(e, C, S)))

    if not dof > 0 or side(0.0) <= dof:
        return 0.0
    lo, hi = 0.0, 1.0
    while side(hi) > dof:
        hi *= 4.0
        if hi > 1e12:
            return math.inf
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if side(mid) > dof else (lo, mid)
        if hi - lo <= 1e-9 * hi:
            break
    return math.sqrt(hi)


def _realised_dof(par_rms: float, total_rms: float, nu: float, poses: int) -> float:
    """
    Return the realised RMS error's effective degrees of freedom (Satterthwaite).

    The parameters' part (``par_rms`` of ``total_rms``) with ``nu``, the floor's with one
    draw per pose.
    """
    share = par_rms ** 2 / total_rms ** 2 if total_rms > 0 else 1.0
    spread = (share ** 2 / nu if math.isfinite(nu) else 0.0) + (1.0 - share) ** 2 / max(
        poses, 1)
    return 1.0 / spread if spread > 0 else math.inf


def _f_bound(nu: float, den: float, confidence: float) -> float:
    """
    Return sqrt of the upper ``confidence`` point of F(nu, den) (chi^2_nu / nu for den inf).

    The factor from a prediction to the bound on one calibration's realised RMS error.
    """
    from .stats import chi2_ppf, f_ppf
    if not math.isfinite(nu) and not math.isfinite(den):
        return 1.0
    if not math.isfinite(den) or den > 1e7:
        return math.sqrt(chi2_ppf(confidence, nu) / nu)
    if not math.isfinite(nu) or nu > 1e7:
        return math.sqrt(den / chi2_ppf(1.0 - confidence, den))
    return math.sqrt(f_ppf(confidence, nu, den))


def bootstrap_errors(res, q_eval: np.ndarray, runs: int = BOOTSTRAP_RUNS,
                     rng: np.random.Generator | None = None, centre: Model | None = None
                     ) -> tuple[np.ndarray, int]:
    """
    Return (converged runs, elements) errors of re-calibrations, and failed re-fits.

    The elements are those of the instrument's accuracy quantity over ``q_eval`` (pairs'
    distances: signed errors; points: the norm of the error). The re-calibrations are of
    sessions simulated from `centre` (default: the fitted model): the captured poses at
    a consistent point of it (a ball-bar's moved onto its loop; otherwise kept, measured
    by the centre), the measured noise added (encoder and instrument, as the
    calibration's estimator says: its scale, and its floor on every row), calibrated from
    the nominal model with the same estimated set, weights and priors, as
    :func:`~.calibrate.calibrate` fits. Also the count of re-fits that failed.
    """
    from .calibrate import Options, fit
    rng = np.random.default_rng(0) if rng is None else rng
    nominal = res.nominal
    kind = measurement_of(nominal)
    centre = res.calibrated if centre is None else centre
    names = list(res.ident.estimated)
    idx = nominal.layout.indices(names)
    used = np.asarray(res.used)
    setup = None if res.setup is None else np.asarray(res.setup)[used]
    q_true = project_to_loop(centre, res.poses[used], setup=setup, iters=10)
    v_true = kind.predict(centre, q_true, setup)
    est = res.estimator if (res.estimator is not None and res.estimator.names == names) \
        else None
    if est is not None:
        scale, floor = est.scale, est.floor_mm
    else:
        scale, floor = max(float(res.sigma_scale), 1e-3), 0.0
    sigma = nominal.q_sigma * scale
    sigma_m = kind.sigma_mm(nominal) * scale
    if floor and v_true is None:
        # a row that measures nothing: the floor moves each pose along its row's gradient
        g = rows(centre, q_true, setup=setup).dr_dq[:, 0, :]
        lift = g / np.maximum(np.einsum('nj,nj->n', g, g), 1e-300)[:, None]
    value_centre = kind.accuracy_values(centre, q_eval)
    x0 = nominal.vector[idx]
    errs, failures = [], 0
    opts = Options(robust=False)
    for _ in range(runs):
        q_meas = q_true + rng.normal(0.0, 1.0, q_true.shape) * sigma
        v_meas = None if v_true is None else \
            v_true + rng.normal(0.0, 1.0, v_true.shape) * np.hypot(sigma_m, floor)
        if floor and v_true is None:
            q_meas = q_meas + lift * (floor * rng.normal(0.0, 1.0, len(q_meas)))[:, None]
        sol, _ = fit(nominal, q_meas, names, x0, opts, setup=setup, values=v_meas, est=est)
        if not sol.converged or not np.all(np.isfinite(sol.x)):
            failures += 1
            continue
        v = nominal.vector.copy()
        v[idx] = sol.x
        errs.append(_element_errors(kind.accuracy_values(nominal, q_eval, vector=v),
                                    value_centre))
    return (np.array(errs) if errs else np.zeros((0, len(value_centre)))), failures


def _element_errors(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Return the error of each element: signed for one component, else its norm."""
    return a[:, 0] - b[:, 0] if a.shape[1] == 1 else np.linalg.norm(a - b, axis=1)


def _rms_runs(err: np.ndarray) -> float:
    return float(np.sqrt(np.mean(err ** 2))) if err.size else math.inf


def _per_pose(per_pair: np.ndarray, i: np.ndarray, j: np.ndarray, n: int) -> np.ndarray:
    """RMS predicted error of the distances from each pose to every other one."""
    acc = np.zeros(n)
    cnt = np.zeros(n)
    np.add.at(acc, i, per_pair ** 2)
    np.add.at(acc, j, per_pair ** 2)
    np.add.at(cnt, i, 1)
    np.add.at(cnt, j, 1)
    return np.sqrt(acc / np.maximum(cnt, 1))


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else 0.0


def predicted_residuals(res, q: np.ndarray, setup=None) -> np.ndarray:
    """
    Return the predicted 1-sigma (mm) of the rows of poses the calibration did not use.

    Per pose, the RMS size of its rows (a point: the norm of its three): the parameters'
    uncertainty carried to the rows (g^T C g), the noise model's own (with the
    calibration's scale) and the unexplained floor on every row, widened as the
    predicted accuracy is when the scale was estimated. What held-out residuals (``rvcal
    verify``, a validation session) should show: compare the RMS over poses of their
    norms with the RMS of these. ``q`` (N, J) q units, ``setup`` (N,) or None.
    """
    model = res.calibrated
    names = list(res.ident.estimated)
    idx = model.layout.indices(names)
    q = np.atleast_2d(np.asarray(q, dtype=float))
    r = rows(model, q, columns=idx, setup=setup)
    A = r.dr_dp[:, :, idx]
    par = np.einsum('nkp,pq,nkq->n', A, covariance(res), A)
    est = res.estimator
    w = (est.weights(model, r.dr_dq) if est is not None else
         Weights(model, r.dr_dq).scaled(max(float(res.sigma_scale), 1e-3)))
    noise = np.trace(w.noise_variances(), axis1=1, axis2=2)
    f = float(getattr(est, 'floor_mm', 0.0) or 0.0)
    split = pose_floors(res, q, f, f) if f > 0 else None
    if split is not None:       # named misfit: its part where it sits (pose_floors)
        noise = noise + r.dr_dq.shape[1] * (split[0] ** 2 - f * f)
    out = np.sqrt(np.maximum(par + noise, 0.0))
    fitq = res.fit
    if fitq is not None and fitq.estimated and fitq.dof > MIN_WIDEN_DOF:
        out = out * math.sqrt(fitq.dof / (fitq.dof - 2.0))
    return out


def realised_errors(calibrated: Model, truth: Model, q: np.ndarray,
                    q_true: np.ndarray | None = None) -> np.ndarray:
    """
    Return the errors (mm) of the calibrated arm's accuracy quantity against the true arm's.

    Over pose pairs (distances, signed) or poses (a point instrument: the norm of the
    measured point's error). Simulation only: what the prediction is judged against.
    ``q_true``: where the truth's links were when the encoders read ``q`` (a simulated
    backlash: :attr:`rvcal_ros.simulate.SimSession.reported_poses` against its
    ``true_poses``); default ``q``.
    """
    kind = measurement_of(calibrated)
    return _element_errors(kind.accuracy_values(calibrated, q),
                           kind.accuracy_values(truth, q if q_true is None else q_true))


# ----- the verdict ------------------------------------------------------------------------
# statuses (docs/result-file.md, `verdict`): only verified evidence gives MET
MET, PREDICTED, NOT_MET, NOT_PROVEN = 'met', 'predicted', 'not_met', 'not_proven'
VERIFIED, FORECAST = 'verified', 'forecast'


@dataclass
class Evidence:
    """
    Held-out evidence: the realised error on poses the calibration did not use.

    ``realised_mm`` and its one-sided 95 % bound ``upper_mm`` in the accuracy quantity
    (:func:`rvcal_ros.estimation.verify.evidence`); ``setups`` where the poses were
    captured; ``sees_all``: False when the poses cannot see what the calibration cannot
    (a single ball-bar placement verified at that same placement: nothing along its
    sphere), so that the evidence can refute the forecast but not prove it.
    """

    poses: int
    realised_mm: float
    upper_mm: float
    setups: list = field(default_factory=list)
    sees_all: bool = True

    def where(self) -> str:
        s = [x for x in self.setups if x]
        return f' at setup {", ".join(s)}' if s else ''

    def to_dict(self) -> dict:
        return {'poses': int(self.poses), 'realised_mm': _r(self.realised_mm),
                'upper_mm': _r(self.upper_mm), 'setups': [str(x) for x in self.setups]}


@dataclass
class Verdict:
    ok: bool                            # status MET: verified to meet the target
    target_mm: float
    predicted_mm: float
    line: str                           # one line for a person, led by the status in words
    advice: dict | None = None          # what would help, as data
    status: str = MET                   # MET | PREDICTED | NOT_MET | NOT_PROVEN
    upper_mm: float | None = None       # the forecast's bound (None: withheld)
    evidence: Evidence | None = None    # the held-out evidence that decided (None: forecast)
    blind: dict | None = None           # what a single ball-bar placement cannot see

    @property
    def claims(self) -> bool:
        """Tell whether the verdict says the target is met or predicted to be."""
        return self.status in (MET, PREDICTED)

    def to_dict(self) -> dict:
        ev = self.evidence
        out = {'status': self.status, 'evidence': VERIFIED if ev is not None else FORECAST,
               'target_mm': _r(self.target_mm), 'met': bool(self.ok)}
        if ev is not None:
            out.update(ev.to_dict())
        else:
            out['upper_mm'] = None if self.upper_mm is None else _r(self.upper_mm)
        out['predicted_mm'] = _r(self.predicted_mm)
        out['predicted_upper_mm'] = None if self.upper_mm is None else _r(self.upper_mm)
        if self.blind:
            out['blind'] = self.blind
        out['line'] = self.line
        if self.advice:
            out['advice'] = self.advice
        return out


def needs_advice(acc: Accuracy, target_mm: float) -> bool:
    """Tell whether the forecast against the target would be anything but a claim to meet it."""
    return not (acc.reliable and acc.widening != 'withheld' and acc.upper_mm <= target_mm)


def verdict(acc: Accuracy, target_mm: float = DEFAULT_TARGET_MM, advice=None,
            evidence: Evidence | None = None, blind: dict | None = None) -> Verdict:
    """
    Judge a calibration against the target: held-out evidence first, else its forecast.

    ``evidence`` (:class:`Evidence`, None: none): a realised error above the target is
    ``not_met`` whatever the forecast says; its 95 % bound within the target is ``met``
    (only evidence gives met); in between ``not_proven``. Without evidence (or with
    evidence that cannot see what ``blind`` says a single ball-bar placement cannot),
    the forecast: its upper bound (:data:`VERDICT_CONFIDENCE`, the unexplained part's
    own bound included) within the target is ``predicted`` (to meet, not verified); only
    the prediction within it ``not_proven``; else ``not_met``. When not met or not
    proven, say what would help. ``advice``: a
    :class:`rvcal_ros.planning.placements.NextAdvice`, or None.
    """
    if not target_mm > 0:
        raise ValueError('the target accuracy must be positive')
    pred = acc.rms_mm
    what = acc.quantity
    conf = f'{100 * acc.confidence:.0f} %'
    upper = None if acc.widening == 'withheld' else acc.upper_mm
    blind_note = ''
    if blind:
        blind_note = f'; {blind["line"]}'
    if evidence is not None:
        ev = evidence
        said = (f'{ev.poses} held-out pose{"s" if ev.poses != 1 else ""}{ev.where()}: '
                f'{ev.realised_mm:.3g} mm, {conf} bound {ev.upper_mm:.3g}')
        if ev.realised_mm > target_mm:
            return Verdict(False, target_mm, pred,
                           f'not met (verified on {said}): the realised {what} error is '
                           f'above the target {target_mm:g} mm whatever the forecast '
                           f'({pred:.3g} mm predicted)' + blind_note, None, NOT_MET, upper,
                           ev, blind)
        if ev.sees_all and ev.upper_mm <= target_mm:
            return Verdict(True, target_mm, pred,
                           f'met (verified on {said}) against the target {target_mm:g} mm; '
                           f'predicted {pred:.3g} mm', None, MET, upper, ev, blind)
        if ev.sees_all:
            return Verdict(False, target_mm, pred,
                           f'not proven (verified on {said}): the realised {what} error is '
                           f'within the target {target_mm:g} mm but its bound is not: more '
                           'verify poses narrow it', None, NOT_PROVEN, upper, ev, blind)
    seen = ''
    if evidence is not None:         # it refutes nothing, and cannot prove
        seen = (f'; verify on {evidence.poses} poses{evidence.where()} '
                f'{evidence.realised_mm:.3g} mm, but one ball-bar placement cannot see '
                'across its bar')
    bound = '' if acc.reliable else 'at least '
    if pred <= target_mm and acc.reliable and upper is not None and upper <= target_mm:
        return Verdict(False, target_mm, pred,
                       f'predicted to meet, not verified: predicted {what} error {pred:.3g} '
                       f'mm RMS meets the target {target_mm:g} mm ({conf} upper bound '
                       f'{upper:.3g} mm){seen}'
                       + (blind_note or '; verify captures (role verify) on poses kept out '
                          'of the fit verify it'), status=PREDICTED, upper_mm=upper,
                       blind=blind)
    how = 'first order' if acc.method == 'linear' else acc.method
    if pred <= target_mm and acc.reliable:
        status = NOT_PROVEN
        if upper is None:
            line = (f'not proven: predicted {what} error {pred:.3g} mm RMS ({how}) is within '
                    f'the target {target_mm:g} mm, but {acc.scale_dof:.1f} residual degrees '
                    f'of freedom are too few to bound it')
        else:
            why = (f'the scale is estimated from {acc.scale_dof:.0f} residual degrees of '
                   f'freedom' if acc.scale_dof is not None else
                   'the error of one calibration scatters about the prediction')
            line = (f'not proven: predicted {what} error {pred:.3g} mm RMS ({how}) is within '
                    f'the target {target_mm:g} mm, but its {conf} upper bound is '
                    f'{upper:.3g} mm ({why})')
    else:
        status = NOT_MET
        line = (f'not met: predicted {what} error {bound}{pred:.3g} mm RMS ({how}) is worse '
                f'than the target {target_mm:g} mm')
    floor = acc.floor_mm
    data = None
    if floor >= target_mm:
        from .estimator import GROSS_CAUSE, GROSS_FLOOR_MM
        line += (f': the part the noise model does not explain ({floor:.3g} mm) alone '
                 f'exceeds the target; more poses cannot remove it: '
                 + (GROSS_CAUSE if floor >= GROSS_FLOOR_MM else
                    'look for its cause (backlash, compliance, heat) or model it'))
        return Verdict(False, target_mm, pred, line + seen + blind_note, None, status, upper,
                       None, blind)
    if advice is not None and advice.pivot is not None and advice.move:
        p = advice.pivot
        where = f'setup {advice.setup_name} ' if getattr(advice, 'setup_name', '') else ''
        move, here = math.hypot(advice.move_mm, floor), math.hypot(advice.here_mm, floor)
        line += (f': add a placement, e.g. the pivot at {where}({p[0]:.0f}, {p[1]:.0f}, '
                 f'{p[2]:.0f}) mm' + (f' on bar {advice.bar_name}' if advice.bar_name else '')
                 + f' with {advice.k} poses (predicted {_mm(move)} mm first '
                 f'order; {advice.k} more poses here: {_mm(here)} mm)')
        data = {'action': 'add_placement', 'setup': getattr(advice, 'setup_name', '') or None,
                'pivot': [_r(x, 1) for x in p],
                'bar': advice.bar_name, 'bar_length': _r(advice.bar, 3), 'poses': advice.k,
                'predicted_mm': _r(move) if math.isfinite(move) else None,
                'more_here_mm': _r(here) if math.isfinite(here) else None}
    elif advice is not None:
        here = math.hypot(advice.here_mm, floor)
        line += (f': capture more poses here ({advice.k} more: predicted '
                 f'{_mm(here)} mm first order' +
                 (f'; a new placement: {_mm(math.hypot(advice.move_mm, floor))} mm)'
                  if advice.pivot is not None else ')'))
        data = {'action': 'more_poses', 'poses': advice.k, 'predicted_mm': _r(here)
                if math.isfinite(here) else None}
    elif status == NOT_PROVEN:
        line += ': more poses, spread over the range of every joint, narrow it'
    elif what == 'distance':
        line += (': other placements of the pivot (positions and heights) see what these '
                 'poses cannot (rvcal plan --setups N)')
    else:
        line += ': more poses, spread over the range of every joint, help'
    return Verdict(False, target_mm, pred, line + seen + blind_note, data, status, upper,
                   None, blind)


def blind_spots(res) -> dict | None:
    """
    Say what a single ball-bar placement cannot see; None for any other calibration.

    The bar measures each pose along its own length only: an error of the ball centre
    tangential to the sphere about the pivot moves no row (the compliance under
    gravity seen by one placement: realised 0.15-0.22 mm where the residuals said 0.04).
    The predicted error of the ball relative to the pivot, (G_i - G_pivot) C (..)^T,
    split along the bar and across it; the directions (base frame, unit) of the mean
    tangential part's two largest eigenvalues, and their RMS: where a verify placement's
    bars must point to see it (:func:`rvcal_ros.planning.verify.verify_placement`).
    """
    from ..model.kinematics import forward
    model = res.calibrated
    kind = measurement_of(model)
    used = np.asarray(res.used)
    setups = set() if res.setup is None else set(np.asarray(res.setup)[used].tolist())
    if not kind.blind_across or len(setups) > 1 or not len(used):
        return None
    names = list(res.ident.estimated)
    idx = model.layout.indices(names)
    q = res.poses[used][_spread_subset(len(used))]
    kin = forward(model, q)
    G = kin.jacobian(idx)[:, :, idx]
    piv = model.layout.pivots[0]
    for c in range(3):                      # relative to the pivot
        hit = np.nonzero(np.asarray(idx) == piv[c])[0]
        if len(hit):
            G[:, c, hit[0]] -= 1.0
    D = model.vector[piv]
    u = kin.E - D
    u = u / np.maximum(np.linalg.norm(u, axis=1), 1e-12)[:, None]
    S = np.einsum('nap,pq,nbq->nab', G, covariance(res), G)
    P = np.eye(3)[None] - np.einsum('na,nb->nab', u, u)
    T = np.einsum('nab,nbc,ncd->nad', P, S, P).mean(axis=0)
    radial = float(np.sqrt(max(np.mean(np.einsum('na,nab,nb->n', u, S, u)), 0.0)))
    w, V = np.linalg.eigh(0.5 * (T + T.T))
    order = np.argsort(w)[::-1][:2]
    sign = np.sign(V[np.argmax(np.abs(V), axis=0), np.arange(3)])    # largest part > 0
    dirs = [[_r(x, 4) for x in V[:, k] * sign[k]] for k in order]
    tang = float(np.sqrt(max(np.trace(T), 0.0)))
    return {'placements': 1, 'tangential_rms_mm': _r(tang), 'radial_rms_mm': _r(radial),
            'directions': dirs,
            'line': (f'one ball-bar placement cannot see along its sphere (predicted '
                     f'{tang:.3g} mm across the bar, mostly along '
                     + ' and '.join('(' + ', '.join(f'{x:.2f}' for x in d) + ')'
                                    for d in dirs)
                     + f', against {radial:.3g} mm along it; an unmodelled error there no '
                       'row shows): at best predicted; verify at another placement (rvcal '
                       'plan --verify)')}


def _mm(x: float) -> str:
    return f'{x:.3g}' if math.isfinite(x) else 'not identifiable'
