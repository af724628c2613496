"""
The calibration engine: poses (and what the instrument measured) in, calibrated model out.

More in docs/modules.md, ``rvcal_ros/estimation/calibrate.py``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import CalibrationError, MeasurementError
from ..measurement import measurement_of
from ..model import Model
from .estimator import Estimator, NoiseFit, estimator_for, f_to_z, noise_fit, t_to_z
from .identifiability import Identifiability, analyse, generic_rank
from .design import design, noise_weights, projection, svd_tall
from .misfit import judge as judge_rejections
from .residual import rows, setup_index
from .selection import select
from .solver import gauss_newton, levenberg_marquardt

DEFAULT_OUTLIER_Z = 4.5
# below this many residual degrees of freedom no pose is rejected, and rejections never
# take them below it: the scale is then too poorly known to call a residual gross (15
# poses of the paper robot, 5 left: 3 ordinary poses were rejected and the predicted
# accuracy came out 19 times too small)
OUTLIER_MIN_DOF = 10
# the MAD scale of the first, robust round is as good as a variance estimate from about
# this share of the residual degrees of freedom (its asymptotic efficiency, 37 %)
MAD_EFFICIENCY = 0.37
# a std beyond these says the fit does not determine the parameter at all (the
# linearisation behind every figure is meaningless there): refuse, publish nothing
ABSURD_STD = {'angle': 45.0, 'length': 1000.0}       # deg, mm
# no calibration moves an encoder zero by more than this, or a length by more than half
# its nominal plus this: beyond, the fit found another (degenerate) geometry, such as a
# shrunken arm that fits every distance, not the robot
PLAUSIBLE_CHANGE = {'angle': 30.0, 'length': 50.0, 'length_fraction': 0.5}
# an instrument parameter whose std is below this share of the plausible change is pinned
# by the data: moving it far is no sign of a degenerate fit
PINNED_FRACTION = 0.1
# the groups of the layout that belong to the instrument, not the robot
INSTRUMENT_GROUPS = ('pivot', 'bar', 'length0', 'frame')


@dataclass
class Options:
    method: str = 'lm'                  # lm | gn (the paper's plain Gauss-Newton)
    robust: bool = True                 # robust loss + outlier rejection
    loss: str = 'cauchy'
    outlier_z: float = DEFAULT_OUTLIER_Z
    max_rejected_fraction: float = 0.25
    rtol: float = 1e-7                  # identifiability threshold (relative sv)
    prior_scale: float | str | None = None  # MAP priors' scale or 'auto'; None: the model's
    folds: int = 10                     # cross-validation folds (pose index mod folds)


@dataclass
class Rejection:
    index: int
    residual_mm: float          # one row: signed; several: the norm of the pose's rows
    z: float                    # several rows: the normal deviate of equal tail probability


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
    values: np.ndarray | None = None    # (N, k) what the instrument measured, or None
    rows_before: np.ndarray | None = None   # (N, k) mm, every row, nominal model
    rows_after: np.ndarray | None = None    # (N, k) mm, every row, calibrated model
    fit: NoiseFit | None = None         # goodness of fit against the noise model
    estimator: Estimator | None = None  # the weights and priors the fit used
    outliers: dict = field(default_factory=dict)    # what the outlier test could do
    selection: dict | None = None       # the cross-validated choice, when made
    # residual_before / residual_after: per pose, the row itself (one row per pose) or
    # the norm of its rows (a point: the distance from the measured point)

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


def _per_pose(r: np.ndarray) -> np.ndarray:
    """Return per pose the row itself (one row per pose) or the norm of its rows."""
    return r[:, 0] if r.shape[1] == 1 else np.linalg.norm(r, axis=1)


def _pose_rows(used: np.ndarray, k: int) -> np.ndarray:
    """Return the row indices (pose-major) of poses `used` with k rows each."""
    used = np.asarray(used, dtype=int)
    return used if k == 1 else (used[:, None] * k + np.arange(k)).reshape(-1)


def fit(model: Model, q: np.ndarray, names: list[str], x0: np.ndarray, opts: Options,
        loss: str = 'linear', f_scale: float = 1.0, setup=None, values=None,
        est: Estimator | None = None):
    """
    Fit the named parameters from x0 (file units); the rest stays at the model's values.

    The weights are fixed at the model's own parameters (as the calibration's), under the
    estimator ``est`` (default: the noise model, no priors), whose priors are rows of the
    problem. Returns the solver's result and the whitened problem ``fun(x) -> (r, J)``.
    """
    idx = model.layout.indices(names)
    base = model.vector.copy()
    dr_dq = rows(model, q, base, columns=(), setup=setup, values=values).dr_dq
    w = est.weights(model, dr_dq) if est is not None else noise_weights(model, dr_dq)
    prior = est is not None and est.has_priors
    if prior:
        pj = est.prior_jacobian()
        pm = np.flatnonzero(np.isfinite(est.prior_sigma))
        pc, pinv = est.centre[pm], 1.0 / est.prior_sigma[pm]

    def fun(x):
        v = base.copy()
        v[idx] = x
        res = rows(model, q, v, columns=idx, setup=setup, values=values)
        r, J = w.r(res.r), w.J(res.dr_dp[:, :, idx])
        if prior:
            return np.concatenate([r, (x[pm] - pc) * pinv]), np.concatenate([J, pj])
        return r, J

    if opts.method == 'gn' and loss == 'linear':
        sol = gauss_newton(fun, x0)
    elif opts.method in ('lm', 'gn'):
        sol = levenberg_marquardt(fun, x0, loss=loss, f_scale=f_scale)
    else:
        raise CalibrationError(f'unknown method {opts.method!r} (lm or gn)')
    return sol, fun


def calibrate(model: Model, q: np.ndarray, options: Options | None = None,
              setup=None, values=None) -> CalibrationResult:
    """
    Calibrate `model`'s free parameters from poses and what the instrument measured.

    ``q``: (N, J) in radians (metres for prismatic joints); ``setup``: (N,) the setup
    (placement, station) of each pose, None for a single-placement model; ``values``:
    (N, k) what the model's instrument measured at each pose (mm; None for a fixed
    ball-bar, which measures nothing). A point instrument with ``frame: auto`` starts its
    sensor frame from a registration of the poses: that start is the result's nominal.

    Refuses (CalibrationError, one line) rather than return a result it cannot vouch
    for: no poses, missing or malformed measured values, poses that reach a lower rank
    than the model reaches from a sound pose set (too alike: a degenerate set), too few
    poses, a fit that did not converge, or a parameter the fit does not determine at all
    (absurd std).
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
    kind = measurement_of(model)
    k = kind.k
    try:
        V = kind.check_values(model, n, values)
        model = kind.start(model, q, S, V)
    except MeasurementError as e:
        raise CalibrationError(str(e)) from None
    expected = generic_rank(model, opts.rtol)
    if expected == 0:
        raise CalibrationError(f'no free parameter is identifiable from {kind.quantity} '
                               f'data with this model')
    if n * k <= expected:       # the row count bounds the rank
        least, better = math.ceil((expected + 1) / k), math.ceil(3 * expected / k)
        raise CalibrationError(f'{n} poses are too few for {len(model.free)} free '
                               f'parameters ({expected} identifiable: capture at least '
                               f'{least}, better {better}, so that a residual '
                               f'is left to judge the fit)')
    ident = analyse(model, q, rtol=opts.rtol, setup=S, values=V)
    if ident.rank < expected:
        spread = model.q_file(np.ptp(q, axis=0))           # deg; mm for a prismatic joint
        raise CalibrationError(
            f'degenerate pose set: the {n} poses determine {ident.rank} of the '
            f'{expected} parameter combinations this model identifies from a sound pose '
            f'set (joint spread ' + ', '.join(f'{j} {s:.1f} {u}' for j, s, u in
                                              zip(model.joint_names, spread, model.joint_units))
            + '); capture poses that move every joint')
    scale_opt = model.prior_scale if opts.prior_scale is None else opts.prior_scale
    auto = scale_opt == 'auto'
    names = ident.estimated
    est = estimator_for(model, names, 1.0 if auto else float(scale_opt))
    idx = model.layout.indices(names)
    x0 = model.vector[idx].copy()
    used = np.arange(n)
    rejected: list[Rejection] = []
    sol, _ = fit(model, q, names, x0, opts, setup=S, values=V, est=est)
    iterations = sol.iterations
    x = sol.x
    outliers = {'test': 'externally studentised residual (t or F), as a normal deviate',
                'z': float(opts.outlier_z), 'min_dof': OUTLIER_MIN_DOF, 'active': False}
    if opts.robust:
        x, used, its, sol, outliers = _reject_outliers(model, q, names, x, opts, S, V, est,
                                                       outliers)
        iterations += its
        if len(used) < n:       # misfit is not an outlier: groups kept, the rest by CV
            def refit(members, x0):
                return fit(model, q[members], names, x0, opts, setup=S[members],
                           values=None if V is None else V[members], est=est)[0]
            x, kept, outliers = judge_rejections(model, q, names, x, used, opts, S, V, est,
                                                 refit, outliers)
            if not np.array_equal(kept, used):
                used, sol = kept, None
    qu, Su = q[used], S[used]
    Vu = None if V is None else V[used]
    selection = None
    first = sol if sol is not None and sol.converged else None   # the plain fit of `used`
    if auto:
        first = None
        chosen, selection = select(model, q, used, names, S, V, opts, fit, fit_with_noise)
        est, x0c = chosen.est, chosen.x0
        if set(chosen.names) != set(names):          # compliance left out by the choice
            ident.held = ident.held + [m for m in names if m not in chosen.names]
            ident.estimated = list(chosen.names)
        names = list(chosen.names)
        idx = model.layout.indices(names)
        x = x0c
    sol, est, nfit, its = fit_with_noise(model, qu, names, x, opts, Su, Vu, est, first=first)
    iterations += its
    x = sol.x
    if len(used) < n:
        cur = model.vector.copy()
        cur[idx] = x
        z = _studentised(model, q, cur, names, used, setup=S, values=V, est=est)
        res_all = _per_pose(rows(model, q, cur, jacobians=False, setup=S, values=V).r)
        rejected = [Rejection(int(i), float(res_all[i]), float(z[i]))
                    for i in np.setdiff1d(np.arange(n), used)]
    final = model.vector.copy()
    final[idx] = x
    if not sol.converged or not np.all(np.isfinite(final)):
        raise CalibrationError(f'the fit did not converge ({sol.message}); nothing '
                               f'calibrated')
    calibrated = model.with_vector(final, name=model.name)
    # identifiability and uncertainty at the solution, on the poses used
    std, corr, s, loo, cond = _uncertainty(calibrated, qu, names, Su, Vu, est)
    _check_plausible(model, names, final, std)
    absurd = [k for k, v in std.items() if not np.isfinite(v) or
              v > ABSURD_STD['angle' if model.is_angle(k) else 'length']]
    if absurd:
        k = absurd[0]
        unit = model.unit(k)
        raise CalibrationError(f'the poses do not determine {k} (std {std[k]:.3g} {unit}'
                               + (f', and {len(absurd) - 1} more' if len(absurd) > 1 else '')
                               + '); capture poses that move every joint')
    ident.condition_number = cond              # at the solution, on the poses used
    rows_before = rows(model, q, jacobians=False, setup=S, values=V).r
    rows_after = rows(calibrated, q, jacobians=False, setup=S, values=V).r
    sigma_scale = math.sqrt(nfit.chi2_dof) if math.isfinite(nfit.chi2_dof) else s
    return CalibrationResult(model, calibrated, ident, std, corr, used,
                             rejected, n, _per_pose(rows_before), _per_pose(rows_after),
                             loo, sigma_scale, iterations, sol.message, S, q, values=V,
                             rows_before=rows_before, rows_after=rows_after, fit=nfit,
                             estimator=est, outliers=outliers, selection=selection)


def geometry_fit(model: Model, res: CalibrationResult, q: np.ndarray,
                 options: Options | None = None, setup=None, values=None
                 ) -> tuple[CalibrationResult | None, str]:
    """
    Return the geometry-only calibration beside ``res`` when its model bends, and why not.

    A URDF (or ur_description's file) carries geometry only: a calibration whose model has
    a compliance block (calibrated compliances not zero) fitted the geometry together
    with the compliance, and that geometry alone does not stand (TIAGo against motion
    capture: 2.4 mm held out with the compliances, 10.3 mm without them). What is handed
    to the robot is then the geometry fitted without the block, on the same poses with
    the same options: (that result, ''). (None, '') when the model does not bend; (None,
    why) when the geometry-only fit is refused.
    """
    if not res.calibrated.bends:
        return None, ''
    try:
        return calibrate(model.geometry_only(), q, options, setup=setup, values=values), ''
    except CalibrationError as e:
        return None, str(e)


def truth_in_gauge(res: CalibrationResult, truth: Model) -> tuple[Model, int]:
    """
    Return a known truth moved into the fit's gauge, and how many gauge holds it took.

    What the instrument cannot see (the null directions) the fit held at nominal, one
    parameter of each; the truth has its own values there, and compared as it is, a
    difference along such a direction (the pivot's azimuth against joint 1's zero) would
    read as an error of the fit. So the truth's held parameters are set to the fit's,
    and the parameters the fit estimated refitted to the truth's own noiseless
    measurements on a sound pose set of the instrument: the same robot and instrument in
    the fit's gauge (what every predicted instrument quantity shares). Parameters the
    cross-validated choice left out keep the truth's values. (truth, 0) when nothing was
    held or the refit fails.
    """
    gauge = [n for n in res.ident.held[:len(res.ident.null_directions)] if n in truth.layout]
    names = [n for n in res.ident.estimated if n in truth.layout]
    if not gauge or not names:
        return truth, 0
    moved = truth.with_values({n: res.calibrated.get(n) for n in gauge}, name=truth.name)
    kind = measurement_of(truth)
    q, setup, values = kind.generic_poses(truth, len(names) + len(gauge))
    if not len(q):
        return truth, 0
    idx = moved.layout.indices(names)
    sol, _ = fit(moved, q, names, moved.vector[idx].copy(), Options(robust=False),
                 setup=setup if truth.n_setups > 1 else None, values=values)
    if not sol.converged or not np.all(np.isfinite(sol.x)):
        return truth, 0
    v = moved.vector.copy()
    v[idx] = sol.x
    return moved.with_vector(v), len(gauge)


def effective_parameters(model: Model, q: np.ndarray, names: list[str], vector, setup,
                         values, est: Estimator) -> float:
    """Return the trace of the data's hat matrix: the parameters the data pay for."""
    if not est.has_priors:
        return float(len(names))            # the estimated set is identifiable
    _, J = design(model, q, names, vector, setup, values, est)
    proj, _, _ = projection(J, est)
    return float(np.sum(proj ** 2))


def fit_with_noise(model: Model, q: np.ndarray, names: list[str], x0: np.ndarray,
                   opts: Options, setup, values, est: Estimator, max_rounds: int = 8,
                   first=None):
    """
    Fit, judge the residuals against the noise model, and refit under what that says.

    Returns (the solver's result, the estimator with its scale and floor, the
    :class:`~.estimator.NoiseFit`, iterations). The weights and priors of a MAP fit
    depend on the floor and scale, and they on the fit's residuals: rounds until the floor
    and the scale settle (to 0.1 %). ``first``: the fit of these poses under the noise
    model (``est`` without scale or floor) when the caller has it already.
    """
    idx = model.layout.indices(names)
    base = model.vector.copy()
    dr_dq = rows(model, q, base, columns=(), setup=setup, values=values).dr_dq
    est = est.with_noise(1.0, 0.0)
    x, its, sol, nfit = x0, 0, None, None
    for k in range(max_rounds):
        if k == 0 and first is not None:
            sol = first
        else:
            sol, _ = fit(model, q, names, x, opts, setup=setup, values=values, est=est)
            its += sol.iterations
        x = sol.x
        v = base.copy()
        v[idx] = x
        r = rows(model, q, v, jacobians=False, setup=setup, values=values).r
        nfit = noise_fit(model, r, dr_dq, effective_parameters(model, q, names, None, setup,
                                                               values, est))
        new = est.with_noise(nfit.scale, nfit.floor_mm)
        same = (abs(new.scale - est.scale) <= 1e-3 * est.scale and
                abs(new.floor_mm - est.floor_mm) <= 1e-3 * max(est.floor_mm, 1e-12))
        if same or not np.all(np.isfinite(x)):
            break
        if not est.has_priors and new.floor_mm == 0.0 and est.floor_mm == 0.0:
            est = new                 # a scale alone does not move a fit without priors
            break
        est = new
    return sol, est, nfit, its


def instrument_names(model: Model) -> list[str]:
    """
    Return the model's parameters that are the instrument's, not the robot's.

    Its pivots, bars, lengths at zero reading and sensor frame; for a point or distance
    instrument also the measured point on the tool (``tool.*``: a marker or reflector,
    whose place on the tool is often known to nobody).
    """
    groups = INSTRUMENT_GROUPS + (('tool',) if measurement_of(model).value_names else ())
    return [p.name for p in model.layout if p.group in groups]


def _check_plausible(model: Model, names: list[str], final: np.ndarray,
                     std: dict[str, float] | None = None) -> None:
    """
    Refuse a solution that moved a parameter further than any calibration does.

    An instrument parameter (:func:`instrument_names`) the data pin down (its std below
    :data:`PINNED_FRACTION` of the limit) is no geometry the fit found by mistake: where
    the instrument stands, or where a marker sits on the tool, is anybody's guess.
    """
    std = std or {}
    own = set(instrument_names(model))
    for k in names:
        nom, cal = model.get(k), float(final[model.index(k)])
        if model.is_angle(k):
            limit = PLAUSIBLE_CHANGE['angle']
        else:
            limit = PLAUSIBLE_CHANGE['length_fraction'] * abs(nom) + PLAUSIBLE_CHANGE['length']
        if k in own and std.get(k, math.inf) < PINNED_FRACTION * limit:
            continue
        if abs(cal - nom) > limit:
            unit = model.unit(k)
            raise CalibrationError(
                f'the poses do not determine the geometry: the fit moved {k} from '
                f'{nom:g} to {cal:.4g} {unit} (more than a calibration can, {limit:g} '
                f'{unit}); check the nominal model and capture poses that move every joint'
                + ('; or the measured values\' units, columns or frame are wrong (the '
                   'instrument re-referenced, a column swapped)'
                   if measurement_of(model).value_names else ''))


def _reject_outliers(model: Model, q: np.ndarray, names: list[str], x: np.ndarray,
                     opts: Options, S: np.ndarray, V, est: Estimator, info: dict):
    """
    Robust fit, then reject poses with large studentised residuals and refit until stable.

    The robust loss's scale shrinks round by round (2.5 x the MAD scale of the current
    fit) so that an outlier absorbed by the plain fit is uncovered. Rejection uses
    externally studentised residuals (:func:`_studentised`), so that a gross error on a
    pose that pulls the fit towards itself still stands out and an ordinary residual of a
    fit with few degrees of freedom is not called gross. Nothing is rejected with fewer
    than :data:`OUTLIER_MIN_DOF` residual degrees of freedom, and at most as many poses
    as keep that many (and ``max_rejected_fraction`` of them). Returns (x, used poses,
    iterations, the last solver result or None, ``info`` with what the test could do).
    """
    n = len(q)
    k = measurement_of(model).k
    idx = model.layout.indices(names)
    cur = model.vector.copy()
    cur[idx] = x
    # the parameter count, at least the effective number a MAP fit pays for: a cap that
    # errs towards rejecting fewer
    dof = n * k - len(names)
    cap = min(int(opts.max_rejected_fraction * n), int((dof - OUTLIER_MIN_DOF) // k))
    info = dict(info, dof=round(float(dof), 3), max_rejected=max(cap, 0))
    if cap <= 0:
        info['why'] = (f'{dof:.0f} residual degrees of freedom: too few to tell a gross '
                       f'error from an ordinary residual (at least {OUTLIER_MIN_DOF} must '
                       f'remain)')
        return x, np.arange(n), 0, None, info
    info['active'] = True
    its = 0
    prev = np.inf
    for _ in range(6):
        cur[idx] = x
        s_mad = 1.4826 * float(np.median(np.abs(_weighted(model, q, cur, S, V, est)))) or 1.0
        if s_mad > 0.95 * prev:
            break
        prev = s_mad
        sol, _ = fit(model, q, names, x, opts, loss=opts.loss, f_scale=2.5 * s_mad,
                     setup=S, values=V, est=est)
        x, its = sol.x, its + sol.iterations
    used = np.arange(n)
    sol = None
    for round_ in range(6):
        cur[idx] = x
        z = _studentised(model, q, cur, names, used, robust_scale=(round_ == 0), setup=S,
                         values=V, est=est)
        out = np.flatnonzero(np.abs(z) > opts.outlier_z)
        if len(out) > cap:
            out = np.argsort(-np.abs(z))[:cap]
        new_used = np.setdiff1d(np.arange(n), out)
        if k * len(new_used) < len(names) + 1:
            raise CalibrationError('too few poses left after rejecting gross errors')
        if round_ > 0 and np.array_equal(new_used, used):
            break
        used = new_used
        sol, _ = fit(model, q[used], names, x, opts, setup=S[used],
                     values=None if V is None else V[used], est=est)
        x, its = sol.x, its + sol.iterations
    return x, used, its, sol, info


def _blocks(proj: np.ndarray, k: int) -> np.ndarray:
    """Return each pose's k x k block of the hat matrix proj proj^T (proj: (N k, r))."""
    P = proj.reshape(-1, k, proj.shape[1])
    return P @ P.transpose(0, 2, 1)


def _studentised(model: Model, q: np.ndarray, vector: np.ndarray, names: list[str],
                 used: np.ndarray, robust_scale: bool = False, setup=None,
                 values=None, est: Estimator | None = None) -> np.ndarray:
    """
    Return every pose's studentised residual as a normal deviate; the fit is on `used`.

    Leverage h from the fit on the poses in `used` (priors included): a fitted pose's
    residual has variance (1 - h) s^2, a left-out pose's prediction error (1 + h) s^2.
    One row per pose, signed: externally studentised, e / (s_(i) sqrt(1 - h)) with s_(i)
    the scale without pose i, Student t with dof - 1 degrees of freedom; a left-out pose
    e / (s sqrt(1 + h)), t with dof. k rows: the pose's whitened rows e judged together,
    T^2 = e^T (I -+ H_ii)^-1 e with H_ii the pose's k x k block of the hat matrix, and
    T^2 / (k s^2) F distributed (F(k, dof - k) with s_(i) for a fitted pose, F(k, dof)
    for a left-out one). ``robust_scale`` (the first round, before any rejection): s is
    the MAD of the leverage-corrected rows, and the statistic is judged as t (or F) with
    :data:`MAD_EFFICIENCY` of the degrees of freedom. Each is given as the normal deviate
    of the same two-sided tail probability (:func:`~.estimator.t_to_z`, ``f_to_z``).
    """
    k = measurement_of(model).k
    rw, J = design(model, q, names, vector, setup, values, est)
    urows = _pose_rows(used, k)
    proj, _, _ = projection(J, est, urows)
    inside = np.zeros(len(q), dtype=bool)
    inside[used] = True
    dof = max(len(urows) - float(np.sum(proj[urows] ** 2)), 1e-9)
    if k == 1:
        h = np.sum(proj ** 2, axis=1)
        var = np.where(inside, np.clip(1.0 - h, 0.01, 1.0), 1.0 + h)
        if robust_scale:
            s = 1.4826 * float(np.median(np.abs(rw[used] / np.sqrt(var[used])))) or 1.0
            return t_to_z(rw / (s * np.sqrt(var)), max(MAD_EFFICIENCY * dof, 1.0))
        s2 = float(np.sum(rw[urows] ** 2)) / dof or 1.0
        d = rw ** 2 / var
        s2_out = np.maximum((dof * s2 - d) / max(dof - 1.0, 1e-9), 1e-300)
        z = np.empty(len(q))
        z[inside] = t_to_z(rw[inside] / np.sqrt(var[inside] * s2_out[inside]), dof - 1.0)
        z[~inside] = t_to_z(rw[~inside] / np.sqrt(var[~inside] * s2), dof)
        return z
    H = _blocks(proj, k)
    # a fitted pose's block is clipped as one row's leverage is (at most 0.99 of it)
    w, U = np.linalg.eigh(H)
    w = np.where(inside[:, None], np.clip(1.0 - w, 0.01, 1.0), 1.0 + w)
    Vm = (U * w[:, None, :]) @ U.transpose(0, 2, 1)
    e = rw.reshape(-1, k)
    t2 = np.einsum('ni,ni->n', e, np.linalg.solve(Vm, e[:, :, None])[:, :, 0])
    if robust_scale:
        hr = np.clip(1.0 - np.einsum('nii->ni', H), 0.01, 1.0).reshape(-1)
        s = 1.4826 * float(np.median(np.abs(rw[urows] / np.sqrt(hr[urows])))) or 1.0
        return f_to_z(t2 / (k * s * s), k, max(MAD_EFFICIENCY * dof, 1.0))
    s2 = float(np.sum(rw[urows] ** 2)) / dof or 1.0
    s2_out = np.maximum((dof * s2 - t2) / max(dof - k, 1e-9), 1e-300)
    z = np.empty(len(q))
    z[inside] = f_to_z(t2[inside] / (k * s2_out[inside]), k, dof - k)
    z[~inside] = f_to_z(t2[~inside] / (k * s2), k, dof)
    return z


def _weighted(model: Model, q: np.ndarray, vector: np.ndarray, setup=None,
              values=None, est: Estimator | None = None) -> np.ndarray:
    return design(model, q, [], vector, setup, values, est)[0]


def _scale(rw: np.ndarray, n_params: float) -> float:
    dof = max(len(rw) - n_params, 1)
    return float(np.sqrt(np.sum(rw ** 2) / dof)) or 1.0


def _uncertainty(model: Model, q: np.ndarray, names: list[str], setup=None, values=None,
                 est: Estimator | None = None):
    """
    Return the uncertainty of a fit.

    std (file units), correlation matrix, residual scale, leave-one-out RMS (mm: of the
    pose's row, or of the norm of its rows) and the condition number of the
    column-scaled weighted Jacobian. The covariance is the estimator's own,
    (J^T W J + P)^-1 with W its weights (the noise model, with its scale or floor when the
    goodness of fit says so) and P its priors' information: not rescaled by the residual
    variance, which the goodness of fit has already judged. ``est`` None: the noise model
    without priors, scaled by the residual variance (for callers outside a calibration).
    """
    rw, J = design(model, q, names, setup=setup, values=values, est=est)
    proj, sv, vt = projection(J, est)
    p_eff = float(np.sum(proj ** 2))
    s = _scale(rw, p_eff)
    scaled = svd_tall(J / np.linalg.norm(J, axis=0))[0]
    cond = float(scaled[0] / scaled[-1]) if scaled[-1] > 0 else float('inf')
    inv = (vt.T / sv ** 2) @ vt
    cov = inv if est is not None else s ** 2 * inv
    std_v = np.sqrt(np.maximum(np.diag(cov), 0.0))
    corr = cov / np.outer(std_v, std_v)
    k = measurement_of(model).k
    if k == 1:
        lev = np.sum(proj ** 2, axis=1)
        r_mm = rows(model, q, jacobians=False, setup=setup, values=values).r[:, 0]
        loo = r_mm / np.maximum(1.0 - lev, 1e-6)
    else:
        # each pose left out: its whitened rows e become (I - H_ii)^-1 e, back to mm
        H = _blocks(proj, k)
        e = rw.reshape(-1, k)
        w, U = np.linalg.eigh(H)
        Vinv = (U / np.maximum(1.0 - w, 1e-6)[:, None, :]) @ U.transpose(0, 2, 1)
        e_loo = np.einsum('nij,nj->ni', Vinv, e).reshape(-1)
        dr_dq = rows(model, q, columns=(), setup=setup, values=values).dr_dq
        wts = est.weights(model, dr_dq) if est is not None else noise_weights(model, dr_dq)
        loo = np.linalg.norm(wts.unwhiten(e_loo), axis=1)
    return ({k: float(v) for k, v in zip(names, std_v)}, corr, s, _rms(loo), cond)


def cramer_rao_std(model: Model, q: np.ndarray, names: list[str] | None = None,
                   setup=None) -> dict[str, float]:
    """
    Cramér-Rao bound on the std of each parameter for poses q with the model's noise.

    Encoder and instrument noise; the Jacobians do not depend on what was measured.
    """
    names = names or analyse(model, q, setup=setup).estimated
    sv, vt = svd_tall(design(model, q, names, setup=setup)[1])
    inv = (vt.T / sv ** 2) @ vt
    return {k: float(np.sqrt(v)) for k, v in zip(names, np.diag(inv))}


def instrument_baseline(model: Model, q: np.ndarray, setup=None, values=None
                        ) -> tuple[Model, np.ndarray]:
    """
    Fit the nominal robot: joints nominal, only the instrument's own free parameters fitted.

    What calibration is judged against (``rvcal verify``'s nominal figures): the
    instrument's pivots, bars, lengths at zero reading or sensor frame, as far as the
    model frees them, fitted to the poses with the robot as drawn. Returns that model
    and its rows (N, k) in mm on the poses. No free instrument parameter: the nominal
    model (a point's frame still started by registration when ``frame: auto``).
    """
    q = _check_poses(model, q)
    kind = measurement_of(model)
    S = setup_index(model, len(q), setup)
    try:
        V = kind.check_values(model, len(q), values)
        start = kind.start(model, q, S, V)
    except MeasurementError as e:
        raise CalibrationError(str(e)) from None
    own = [n for n in start.free if start.layout.param(n).group in INSTRUMENT_GROUPS]
    fitted = start
    if own:
        names = analyse(start, q, free=own, setup=S, values=V).estimated
        if names:
            idx = start.layout.indices(names)
            sol, _ = fit(start, q, names, start.vector[idx], Options(robust=False),
                         setup=S, values=V)
            if sol.converged and np.all(np.isfinite(sol.x)):
                v = start.vector.copy()
                v[idx] = sol.x
                fitted = start.with_vector(v, name=f'{model.name}_baseline')
    return fitted, rows(fitted, q, jacobians=False, setup=S, values=V).r
