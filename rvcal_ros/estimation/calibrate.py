"""
The calibration engine: poses in, calibrated model with its uncertainty out.

    1. judge identifiability at the nominal model (consistent point) and hold what the
       data cannot see;
    2. weight each pose by 1 / (|dr/dq| sigma_q): the first-order maximum-likelihood
       estimator for encoder noise;
    3. fit from the nominal (LM), then with a robust loss, reject gross errors by their
       standardised residual, refit the inliers with the plain loss;
    4. standard deviations from the covariance scaled by the residual variance,
       correlations, condition number, residuals before / after, and leave-one-out
       (PRESS) residuals as a held-out check.

The CLI and the calibrator node both call :func:`calibrate`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import RvcalError
from ..model import Model
from .identifiability import Identifiability, analyse, generic_rank
from .residual import pose_sigma, residual, setup_index, weighted
from .solver import gauss_newton, levenberg_marquardt

DEFAULT_OUTLIER_Z = 4.5
# a std beyond these says the fit does not determine the parameter at all (the
# linearisation behind every figure is meaningless there): refuse, publish nothing
ABSURD_STD = {'angle': 45.0, 'length': 1000.0}       # deg, mm
# no calibration moves an encoder zero by more than this, or a length by more than half
# its nominal plus this: beyond, the fit found another (degenerate) geometry, such as a
# shrunken arm that fits every distance, not the robot
PLAUSIBLE_CHANGE = {'angle': 30.0, 'length': 50.0, 'length_fraction': 0.5}


class CalibrationError(RvcalError):
    """The poses cannot be calibrated (too few, nothing identifiable, bad values)."""


@dataclass
class Options:
    method: str = 'lm'                  # lm | gn (the paper's plain Gauss-Newton)
    robust: bool = True                 # robust loss + outlier rejection
    loss: str = 'cauchy'
    outlier_z: float = DEFAULT_OUTLIER_Z
    max_rejected_fraction: float = 0.25
    rtol: float = 1e-7                  # identifiability threshold (relative sv)


@dataclass
class Rejection:
    index: int
    residual_mm: float
    z: float


@dataclass
class CalibrationResult:
    nominal: Model
    calibrated: Model
    ident: Identifiability
    std: dict[str, float]
    correlation: np.ndarray             # over ident.estimated
    used: np.ndarray                    # indices of poses used
    rejected: list[Rejection]
    n_poses: int
    residual_before: np.ndarray         # mm, all poses, nominal model
    residual_after: np.ndarray          # mm, all poses, calibrated model
    loo_rms_mm: float                   # leave-one-out prediction RMS of used poses
    sigma_scale: float                  # sqrt of weighted residual variance
    iterations: int
    message: str = ''
    setup: np.ndarray | None = None     # (N,) setup index of each pose
    poses: np.ndarray | None = None     # (N, J) the poses calibrated from (q units)
    extra: dict = field(default_factory=dict)

    @property
    def rms_before(self) -> float:
        return _rms(self.residual_before)

    @property
    def rms_after(self) -> float:
        return _rms(self.residual_after[self.used])

    @property
    def max_after(self) -> float:
        return float(np.max(np.abs(self.residual_after[self.used])))

    def summary_line(self) -> str:
        rej = ','.join(str(r.index) for r in self.rejected) or 'none'
        return (f'rank {self.ident.rank}/{len(self.ident.free)}, poses {len(self.used)}/'
                f'{self.n_poses} used, rejected [{rej}], residual RMS '
                f'{self.rms_before:.3f} -> {self.rms_after:.4f} mm'
                + (f', held {",".join(self.ident.held)}' if self.ident.held else ''))


def _svd_tall(J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Singular values and right vectors of a tall matrix, through its R factor."""
    if J.shape[0] > 2 * J.shape[1]:
        J = np.linalg.qr(J, mode='r')
    _, sv, vt = np.linalg.svd(J, full_matrices=False)
    return sv, vt


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else 0.0


def _check_poses(model: Model, q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != model.n_joints:
        raise CalibrationError(f'poses must be an (N, {model.n_joints}) array of joint '
                               f'angles, got shape {q.shape}')
    if not np.all(np.isfinite(q)):
        raise CalibrationError('poses contain NaN or infinite joint angles')
    return q


def _fit(model: Model, q: np.ndarray, names: list[str], x0: np.ndarray, opts: Options,
         loss: str = 'linear', f_scale: float = 1.0, setup=None):
    idx = model.layout.indices(names)
    base = model.vector.copy()
    res0 = residual(model, q, base, columns=(), setup=setup)
    sigma = pose_sigma(model, res0.dr_dq)

    def fun(x):
        v = base.copy()
        v[idx] = x
        res = residual(model, q, v, columns=idx, setup=setup)
        return res.r / sigma, res.dr_dp[:, idx] / sigma[:, None]

    if opts.method == 'gn' and loss == 'linear':
        sol = gauss_newton(fun, x0)
    elif opts.method in ('lm', 'gn'):
        sol = levenberg_marquardt(fun, x0, loss=loss, f_scale=f_scale)
    else:
        raise CalibrationError(f'unknown method {opts.method!r} (lm or gn)')
    return sol, fun


def calibrate(model: Model, q: np.ndarray, options: Options | None = None,
              setup=None) -> CalibrationResult:
    """
    Calibrate `model`'s free parameters from closed-loop poses.

    ``q``: (N, J) in radians (metres for prismatic joints); ``setup``: (N,) the setup
    (placement) of each pose, None for a single-placement model.

    Refuses (CalibrationError, one line) rather than return a result it cannot vouch
    for: no poses, poses that reach a lower rank than the model reaches from a sound pose
    set (too alike: a degenerate set), too few poses, a fit that did not converge, or a
    parameter the fit does not determine at all (absurd std).
    """
    opts = options or Options()
    q = _check_poses(model, q)
    n = len(q)
    S = setup_index(model, n, setup)
    if len(S) and (S.min() < 0 or S.max() >= model.n_setups):
        raise CalibrationError(f'setup index out of range 0..{model.n_setups - 1}')
    if not model.free:
        raise CalibrationError('the model frees no parameter (free: [] in the model file)')
    if n == 0:
        raise CalibrationError('no poses to calibrate from')
    expected = generic_rank(model, opts.rtol)
    if expected == 0:
        raise CalibrationError('no free parameter is identifiable from distance data '
                               'with this model')
    if n <= expected:       # the pose count bounds the rank
        raise CalibrationError(f'{n} poses are too few for {len(model.free)} free '
                               f'parameters ({expected} identifiable: capture at least '
                               f'{expected + 1}, better {3 * expected}, so that a residual '
                               f'is left to judge the fit)')
    ident = analyse(model, q, rtol=opts.rtol, setup=S)
    if ident.rank < expected:
        spread = np.degrees(np.ptp(q, axis=0))
        raise CalibrationError(
            f'degenerate pose set: the {n} poses determine {ident.rank} of the '
            f'{expected} parameter combinations this model identifies from a sound pose '
            f'set (joint spread ' + ', '.join(f'{j} {s:.1f}' for j, s in
                                              zip(model.joint_names, spread))
            + ' deg); capture poses that move every joint')
    names = ident.estimated
    idx = model.layout.indices(names)
    x0 = model.vector[idx].copy()
    used = np.arange(n)
    rejected: list[Rejection] = []
    sol, _ = _fit(model, q, names, x0, opts, setup=S)
    iterations = sol.iterations
    x = sol.x
    if opts.robust and n > len(names) + 2:
        x, used, its, sol = _reject_outliers(model, q, names, idx, x, opts, S)
        iterations += its
        cur = model.vector.copy()
        cur[idx] = x
        z = _studentised(model, q, cur, idx, used, setup=S)
        res_all = residual(model, q, cur, jacobians=False, setup=S).r
        rejected = [Rejection(int(i), float(res_all[i]), float(z[i]))
                    for i in np.setdiff1d(np.arange(n), used)]
    final = model.vector.copy()
    final[idx] = x
    if not sol.converged or not np.all(np.isfinite(final)):
        raise CalibrationError(f'the fit did not converge ({sol.message}); nothing '
                               f'calibrated')
    _check_plausible(model, names, final)
    calibrated = model.with_vector(final, name=model.name)
    # identifiability and uncertainty at the solution, on the poses used
    std, corr, s, loo, cond = _uncertainty(calibrated, q[used], names, S[used])
    absurd = [k for k, v in std.items() if not np.isfinite(v) or
              v > ABSURD_STD['angle' if model.is_angle(k) else 'length']]
    if absurd:
        k = absurd[0]
        unit = 'deg' if model.is_angle(k) else 'mm'
        raise CalibrationError(f'the poses do not determine {k} (std {std[k]:.3g} {unit}'
                               + (f', and {len(absurd) - 1} more' if len(absurd) > 1 else '')
                               + '); capture poses that move every joint')
    ident.condition_number = cond              # at the solution, on the poses used
    res_before = residual(model, q, jacobians=False, setup=S).r
    res_after = residual(calibrated, q, jacobians=False, setup=S).r
    return CalibrationResult(model, calibrated, ident, std, corr, used,
                             rejected, n, res_before, res_after, loo, s, iterations,
                             sol.message, S, q)


def _check_plausible(model: Model, names: list[str], final: np.ndarray) -> None:
    """Refuse a solution that moved a parameter further than any calibration does."""
    for k in names:
        nom, cal = model.get(k), float(final[model.index(k)])
        if model.is_angle(k):
            limit = PLAUSIBLE_CHANGE['angle']
        else:
            limit = PLAUSIBLE_CHANGE['length_fraction'] * abs(nom) + PLAUSIBLE_CHANGE['length']
        if abs(cal - nom) > limit:
            unit = model.unit(k)
            raise CalibrationError(
                f'the poses do not determine the geometry: the fit moved {k} from '
                f'{nom:g} to {cal:.4g} {unit} (more than a calibration can, {limit:g} '
                f'{unit}); check the nominal model and capture poses that move every joint')


def _reject_outliers(model: Model, q: np.ndarray, names: list[str], idx: np.ndarray,
                     x: np.ndarray, opts: Options, S: np.ndarray):
    """
    Robust fit, then reject large studentised residuals and refit until stable.

    The robust loss's scale shrinks round by round (2.5 x the MAD scale of the current
    fit) so that an outlier absorbed by the plain fit is uncovered. Rejection uses
    studentised residuals r_w / (s sqrt(1 - h)), h the pose's leverage, so that a gross
    error on a pose that pulls the fit towards itself still stands out.
    """
    n = len(q)
    cur = model.vector.copy()
    its = 0
    prev = np.inf
    for _ in range(6):
        cur[idx] = x
        s_mad = 1.4826 * float(np.median(np.abs(_weighted(model, q, cur, S)))) or 1.0
        if s_mad > 0.95 * prev:
            break
        prev = s_mad
        sol, _ = _fit(model, q, names, x, opts, loss=opts.loss, f_scale=2.5 * s_mad,
                      setup=S)
        x, its = sol.x, its + sol.iterations
    used = np.arange(n)
    sol = None
    for round_ in range(6):
        cur[idx] = x
        z = _studentised(model, q, cur, idx, used, robust_scale=(round_ == 0), setup=S)
        out = np.flatnonzero(np.abs(z) > opts.outlier_z)
        cap = int(opts.max_rejected_fraction * n)
        if len(out) > cap:
            out = np.argsort(-np.abs(z))[:cap]
        new_used = np.setdiff1d(np.arange(n), out)
        if len(new_used) < len(names) + 1:
            raise CalibrationError('too few poses left after rejecting gross errors')
        if round_ > 0 and np.array_equal(new_used, used):
            break
        used = new_used
        sol, _ = _fit(model, q[used], names, x, opts, setup=S[used])
        x, its = sol.x, its + sol.iterations
    return x, used, its, sol


def _studentised(model: Model, q: np.ndarray, vector: np.ndarray, idx: np.ndarray,
                 used: np.ndarray, robust_scale: bool = False, setup=None) -> np.ndarray:
    """r_w / (s sqrt(1 - h)) for every pose; leverage and s from the poses in `used`."""
    rw, J = weighted(model, q, [model.layout.names[i] for i in idx], vector, setup)
    sv, vt = _svd_tall(J[used])
    keep = sv > 1e-12 * sv[0]
    # leverage w.r.t. the fit on `used`: h = j (J^T J)^-1 j^T. A fitted pose's residual
    # has variance (1 - h) s^2; a left-out pose's prediction error (1 + h) s^2.
    proj = J @ (vt[keep].T / sv[keep])
    h = np.sum(proj ** 2, axis=1)
    inside = np.zeros(len(q), dtype=bool)
    inside[used] = True
    var = np.where(inside, np.clip(1.0 - h, 0.01, 1.0), 1.0 + h)
    if robust_scale:
        s = 1.4826 * float(np.median(np.abs(rw[used])))
    else:
        s = _scale(rw[used], len(idx))
    return rw / ((s or 1.0) * np.sqrt(var))


def _weighted(model: Model, q: np.ndarray, vector: np.ndarray, setup=None) -> np.ndarray:
    return weighted(model, q, [], vector, setup)[0]


def _scale(rw: np.ndarray, n_params: int) -> float:
    dof = max(len(rw) - n_params, 1)
    return float(np.sqrt(np.sum(rw ** 2) / dof)) or 1.0


def _uncertainty(model: Model, q: np.ndarray, names: list[str], setup=None):
    """
    Return the uncertainty of a fit.

    std (file units), correlation matrix, residual scale, leave-one-out RMS (mm) and
    the condition number of the column-scaled weighted Jacobian.
    """
    rw, J = weighted(model, q, names, setup=setup)
    s = _scale(rw, len(names))
    sv, vt = _svd_tall(J)
    scaled = _svd_tall(J / np.linalg.norm(J, axis=0))[0]
    cond = float(scaled[0] / scaled[-1]) if scaled[-1] > 0 else float('inf')
    inv = (vt.T / sv ** 2) @ vt
    cov = s ** 2 * inv
    std_v = np.sqrt(np.maximum(np.diag(cov), 0.0))
    corr = cov / np.outer(std_v, std_v)
    lev = np.sum((J @ (vt.T / sv)) ** 2, axis=1)
    r_mm = residual(model, q, jacobians=False, setup=setup).r
    loo = r_mm / np.maximum(1.0 - lev, 1e-6)
    return ({k: float(v) for k, v in zip(names, std_v)}, corr, s, _rms(loo), cond)


def cramer_rao_std(model: Model, q: np.ndarray, names: list[str] | None = None,
                   setup=None) -> dict[str, float]:
    """Cramér-Rao bound on the std of each parameter for poses q with the model's noise."""
    names = names or analyse(model, q, setup=setup).estimated
    sv, vt = _svd_tall(weighted(model, q, names, setup=setup)[1])
    inv = (vt.T / sv ** 2) @ vt
    return {k: float(np.sqrt(v)) for k, v in zip(names, np.diag(inv))}
