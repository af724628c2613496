"""Predicted accuracy: how well the calibrated arm places the ball, as a user needs it.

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

The linearisation fails in a poorly conditioned cell (one placement, real 25 deg ball
joints: parameter std of several mm): the estimator is then far from Gaussian and the
first-order figure understates the error about twofold. The linearity is checked along
the principal axes of C (the second-order part of the residual change over a 2-sigma
step, relative to the first-order part); where it fails, the error is predicted by a
parametric bootstrap: sessions simulated from the fitted model and the measured noise
are calibrated again, and the spread of their distances is the prediction. Which method
was used is reported.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..model import Model
from ..model.kinematics import forward
from .residual import project_to_loop, weighted

MAX_POSES = 200             # pairs are drawn from at most this many poses (spread subset)
NONLINEARITY_LIMIT = 0.1    # second-order / first-order residual change at 2 sigma
BOOTSTRAP_RUNS = 100
METHODS = ('auto', 'linear', 'bootstrap')


@dataclass
class Accuracy:
    distance_rms_mm: float          # predicted 1-sigma distance error, RMS over pairs
    distance_p95_mm: float          # its 95th percentile over pairs
    poses: int                      # poses the pairs are drawn from
    pairs: int
    method: str                     # 'linear' or 'bootstrap'
    linear_rms_mm: float            # the first-order figure (always computed)
    nonlinearity: float             # see NONLINEARITY_LIMIT
    source: str = 'captured'        # 'captured' or 'workspace'
    per_pose_mm: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    bootstrap_failures: int = 0

    def to_dict(self) -> dict:
        out = {'distance_rms_mm': _r(self.distance_rms_mm), 'distance_p95_mm':
               _r(self.distance_p95_mm), 'poses': int(self.poses), 'pairs': int(self.pairs),
               'method': self.method, 'linear_rms_mm': _r(self.linear_rms_mm),
               'nonlinearity': _r(self.nonlinearity, 4), 'source': self.source}
        if self.method == 'bootstrap':
            out['bootstrap_failures'] = int(self.bootstrap_failures)
        return out

    def summary(self) -> str:
        how = ('first order' if self.method == 'linear' else
               f'bootstrap; first order says {self.linear_rms_mm:.3g} mm, too optimistic '
               f'here (nonlinearity {self.nonlinearity:.2f})')
        return (f'predicted distance error {self.distance_rms_mm:.3g} mm RMS, '
                f'{self.distance_p95_mm:.3g} mm p95 over {self.pairs} pairs of '
                f'{self.poses} {self.source} poses ({how})')


def _r(x: float, digits: int = 5) -> float:
    return float(round(float(x), digits))


def _spread_subset(n: int, k: int = MAX_POSES) -> np.ndarray:
    return np.arange(n) if n <= k else np.linspace(0, n - 1, k).astype(int)


def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(n, 1)


def distance_rows(model: Model, q: np.ndarray, names: list[str],
                  vector: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, tuple]:
    """a_ij (pairs, P) with delta d_ij = a_ij . delta p, the distances d_ij, and (i, j)."""
    idx = model.layout.indices(names)
    kin = forward(model, q, vector=vector)
    G = kin.jacobian(idx)[:, :, idx]                       # (N, 3, P)
    i, j = _pairs(len(q))
    diff = kin.E[i] - kin.E[j]
    d = np.linalg.norm(diff, axis=1)
    u = diff / np.maximum(d, 1e-12)[:, None]
    A = np.einsum('nk,nkp->np', u, G[i] - G[j])
    return A, d, (i, j)


def linear_prediction(model: Model, q: np.ndarray, names: list[str], cov: np.ndarray
                      ) -> tuple[np.ndarray, tuple]:
    """Predicted 1-sigma error of every pair's distance (mm), and the pairs."""
    A, _, ij = distance_rows(model, q, names)
    var = np.einsum('np,pq,nq->n', A, cov, A)
    return np.sqrt(np.maximum(var, 0.0)), ij


def nonlinearity(model: Model, q: np.ndarray, names: list[str], cov: np.ndarray,
                 setup=None, k: int = 3) -> float:
    """Largest second-order / first-order ratio of the weighted residual change along the
    top-k principal axes of `cov` at 2 sigma (0: linear)."""
    if not names:
        return 0.0
    idx = model.layout.indices(names)
    r0, J = weighted(model, q, names, setup=setup)
    w, V = np.linalg.eigh(cov)
    worst = 0.0
    for m in np.argsort(w)[::-1][:k]:
        if w[m] <= 0:
            continue
        step = 2.0 * np.sqrt(w[m]) * V[:, m]
        lin = J @ step
        v = model.vector.copy()
        v[idx] += step
        r1 = weighted(model, q, [], v, setup=setup)[0]
        worst = max(worst, float(np.linalg.norm(r1 - r0 - lin) /
                                 max(np.linalg.norm(lin), 1e-300)))
    return worst


def _covariance(res) -> np.ndarray:
    names = res.ident.estimated
    std = np.array([res.std[k] for k in names])
    return res.correlation * np.outer(std, std)


def predict_accuracy(res, q_eval: np.ndarray | None = None, method: str = 'auto',
                     runs: int = BOOTSTRAP_RUNS, rng: np.random.Generator | None = None
                     ) -> Accuracy:
    """Predicted distance accuracy of a calibration (a CalibrationResult).

    ``q_eval``: the poses whose pairwise distances count (the user's task poses, joint
    values in q units); None: the captured poses the calibration used.
    """
    if method not in METHODS:
        raise ValueError(f'method must be one of {METHODS}')
    model = res.calibrated
    names = list(res.ident.estimated)
    used = np.asarray(res.used)
    source = 'captured' if q_eval is None else 'workspace'
    q_all = res.poses[used] if q_eval is None else np.atleast_2d(q_eval)
    q = q_all[_spread_subset(len(q_all))]
    cov = _covariance(res)
    sig, (i, j) = linear_prediction(model, q, names, cov)
    setup = None if res.setup is None else np.asarray(res.setup)[used]
    nl = nonlinearity(model, res.poses[used], names, cov, setup)
    lin_rms = _rms(sig)
    chosen = method if method != 'auto' else ('bootstrap' if nl > NONLINEARITY_LIMIT
                                              else 'linear')
    failures = 0
    if chosen == 'bootstrap':
        err, failures = bootstrap_errors(res, q, runs, rng)
        per_pair = np.sqrt(np.mean(err ** 2, axis=0))
    else:
        per_pair = sig
    per_pose = _per_pose(per_pair, i, j, len(q))
    return Accuracy(_rms(per_pair), float(np.percentile(per_pair, 95)) if len(per_pair)
                    else 0.0, len(q), len(per_pair), chosen, lin_rms, nl, source,
                    per_pose, failures)


def bootstrap_errors(res, q_eval: np.ndarray, runs: int = BOOTSTRAP_RUNS,
                     rng: np.random.Generator | None = None) -> tuple[np.ndarray, int]:
    """(runs, pairs) distance errors of re-calibrations of sessions simulated from the
    fitted model: the captured poses moved onto its loop, the measured noise added,
    calibrated from the nominal model with the same free and held parameters."""
    from .calibrate import Options, _fit
    rng = np.random.default_rng(0) if rng is None else rng
    nominal, fitted = res.nominal, res.calibrated
    names = list(res.ident.estimated)
    idx = nominal.layout.indices(names)
    used = np.asarray(res.used)
    setup = None if res.setup is None else np.asarray(res.setup)[used]
    q_true = project_to_loop(fitted, res.poses[used], setup=setup, iters=10)
    sigma = nominal.q_sigma * max(float(res.sigma_scale), 1e-3)
    _, d_fit, _ = distance_rows(fitted, q_eval, names)
    x0 = nominal.vector[idx]
    errs, failures = [], 0
    opts = Options(robust=False)
    for _ in range(runs):
        q_meas = q_true + rng.normal(0.0, 1.0, q_true.shape) * sigma
        sol, _ = _fit(nominal, q_meas, names, x0, opts, setup=setup)
        if not sol.converged or not np.all(np.isfinite(sol.x)):
            failures += 1
            continue
        v = nominal.vector.copy()
        v[idx] = sol.x
        E = forward(nominal, q_eval, jacobians=False, vector=v).E
        i, j = _pairs(len(q_eval))
        errs.append(np.linalg.norm(E[i] - E[j], axis=1) - d_fit)
    if not errs:
        errs = [np.full(len(d_fit), np.inf)]
    return np.array(errs), failures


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


def realised_errors(calibrated: Model, truth: Model, q: np.ndarray) -> np.ndarray:
    """Distance errors (mm) of the calibrated arm against the true one over pose pairs
    (simulation only: what the prediction is judged against)."""
    Ec = forward(calibrated, q, jacobians=False).E
    Et = forward(truth, q, jacobians=False).E
    i, j = _pairs(len(q))
    return np.linalg.norm(Ec[i] - Ec[j], axis=1) - np.linalg.norm(Et[i] - Et[j], axis=1)
