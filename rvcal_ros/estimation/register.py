"""
Re-registration of a moved instrument: its own parameters re-fitted, the robot kept.

More in docs/modules.md, ``rvcal_ros/estimation/register.py``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..measurement import measurement_of
from .residual import Weights, rows

# the smallest singular value of the whitened Jacobian, relative to its largest, below
# which the registering poses do not determine the instrument's parameters
RANK_TOL = 1e-7


# a gravity-following registration: at most this many re-fits, until the base's gravity
# turns by less than GRAVITY_TOL rad between two of them (1e-7 rad: 1e-4 mm a metre away)
GRAVITY_ITERATIONS = 20
GRAVITY_TOL = 1e-7


@dataclass
class Registration:
    """The instrument re-fitted on registering poses."""

    model: object              # the calibrated model with the instrument re-fitted
    names: list                # the re-fitted parameters
    covariance: np.ndarray     # (m, m) file units: the registration's own uncertainty
    poses: int                 # registering poses
    rms_mm: float              # RMS over them of each pose's rows' norm after the fit
    gravity: np.ndarray | None = None   # (3,) m/s^2 in the base frame, if it was set
    iterations: int = 1        # fits made (a gravity-following registration: several)


def model_gravity(model) -> np.ndarray | None:
    """Return the gravity (3,) m/s^2 in the base frame the model's load blocks use, or None."""
    if model.compliance is not None:
        return np.asarray(model.compliance.gravity, dtype=float)
    b = model.bending
    if b is not None:
        return np.asarray(b.gravity if b.load is None else b.load, dtype=float)
    return None


def with_gravity(model, gravity):
    """
    Return ``model`` with its load blocks under ``gravity`` (3,) m/s^2 in the base frame.

    The ``compliance:`` block's gravity (its loads, backlash flanks included) and
    ``column_bending:``'s ``load_gravity`` (the column's axis stays where its ``gravity``
    put it: fixed to the base). A model without either is returned as it is.
    """
    import dataclasses
    g = np.asarray(gravity, dtype=float).reshape(3)
    if not (np.all(np.isfinite(g)) and np.linalg.norm(g) > 1e-9):
        raise ValueError(f'the gravity {g.tolist()} is not a direction')
    if model.compliance is None and model.bending is None:
        return model
    out = dataclasses.replace(model)
    if model.compliance is not None:
        out.compliance = dataclasses.replace(model.compliance, gravity=g.copy())
    if model.bending is not None:
        col = np.asarray(model.bending.gravity, dtype=float)
        level = float(np.dot(g, col)) / (np.linalg.norm(g) * np.linalg.norm(col))
        out.bending = dataclasses.replace(model.bending,
                                          load=None if level >= 1.0 - 1e-15 else g.copy())
    return out


def frame_gravity(model, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """
    Return the gravity in the base frame that a gravity-aligned sensor frame says (3,).

    The point instrument's frame R (sensor <- base): g_base = -|g| R^T u, u the sensor's
    up (a levelled total station or tracker: +z), |g| the model's own (9.81 without a
    load block).
    """
    from ..measurement.point import sensor_frame
    if measurement_of(model).keys.slots != 'frame':
        raise ValueError('the gravity from the frame needs a point instrument (a sensor '
                         f'frame); this model\'s measurement is {model.measurement.type}')
    R, _, _ = sensor_frame(np.asarray(model.vector, dtype=float), model.layout.frame)
    u = np.asarray(up, dtype=float)
    u = u / np.linalg.norm(u)
    g0 = model_gravity(model)
    mag = float(np.linalg.norm(g0)) if g0 is not None else 9.81
    return -mag * (R.T @ u)


def instrument_names(model, setup=None) -> list[str]:
    """Return the parameters a registration re-fits for poses of setups ``setup`` (N,)."""
    kind = measurement_of(model)
    lay = model.layout
    if kind.keys.slots == 'frame':
        return [lay.names[i] for i in lay.frame]
    used = sorted(set(np.zeros(1, dtype=int) if setup is None else
                      np.asarray(setup, dtype=int).reshape(-1).tolist()))
    out = []
    for s in used:
        out += [lay.names[i] for i in lay.pivots[s]]
        if kind.keys.slots == 'stations':
            k = lay.names[lay.length0s[s]]
            if k in model.free:
                out.append(k)
    return list(dict.fromkeys(out))


def _weights(model, dr_dq, weights):
    return weights(model, dr_dq) if weights is not None else Weights(model, dr_dq)


def _starts(model, q, setup, values, names) -> list[np.ndarray]:
    """Return starting vectors for the fit: the model's own, and a closed-form one."""
    from ..geometry import matrix_to_rpy_deg
    from ..model.kinematics import forward
    kind = measurement_of(model)
    vec = np.array(model.vector, dtype=float)
    out = [vec]
    E = forward(model, q, jacobians=False).E
    if kind.keys.slots == 'frame':
        from ..measurement.point import register
        R, t = register(E, np.asarray(values, dtype=float)[:, :3])   # refuses a line of points
        v = vec.copy()
        v[model.layout.frame] = list(t) + list(matrix_to_rpy_deg(R))
        return [v]
    lay = model.layout
    s = np.zeros(len(q), dtype=int) if setup is None else np.asarray(setup, dtype=int)
    v = vec.copy()
    for k in sorted(set(s.tolist())):
        m = s == k
        if m.sum() < 4:
            continue
        # |E - D|^2 = rho^2, linear in D and |D|^2 - rho^2 with rho known per pose
        rho = vec[lay.bars[k]] if kind.keys.slots == 'bars' else (
            vec[lay.length0s[k]] + np.asarray(values, dtype=float).reshape(-1)[m])
        rho = np.broadcast_to(rho, (int(m.sum()),))
        A = np.column_stack([2.0 * E[m], -np.ones(int(m.sum()))])
        b = np.sum(E[m] ** 2, axis=1) - rho ** 2
        sol, *_ = np.linalg.lstsq(A, b, rcond=None)
        sv = np.linalg.svd(A, compute_uv=False)
        if sv[-1] > 1e-9 * sv[0] and np.all(np.isfinite(sol)):
            v[lay.pivots[k]] = sol[:3]
    out.append(v)
    return out


def _turn(a, b) -> float:
    """Return the angle (rad) between two vectors."""
    c = float(np.dot(a, b)) / (np.linalg.norm(a) * np.linalg.norm(b))
    return math.acos(max(-1.0, min(1.0, c)))


def tilt_deg(a, b) -> float:
    """Return the angle (deg) between two gravity vectors (the tilt of one from the other)."""
    return math.degrees(_turn(a, b))


def _follow_gravity(model, fit, fits: int, tol: float):
    """
    Fit ``model`` with its load blocks under the gravity its fitted frame says, until settled.

    ``fit(model, previous)`` -> (its output, the fitted model), ``previous`` the last
    output (None first); each time the load blocks are put under the gravity the fitted
    frame says (:func:`frame_gravity`), until it turns by less than ``tol`` rad. Returns
    (the last output, that gravity, fits made); ValueError when it does not settle in
    ``fits``.
    """
    g, out = model_gravity(model), None
    for it in range(1, fits + 1):
        out, fitted = fit(with_gravity(model, g), out)
        new = frame_gravity(fitted)
        turn, g = _turn(new, g), new
        if turn < tol:
            return out, g, it
    raise ValueError(f'the gravity from the fitted frame did not settle in {fits} fits '
                     f'(last turn {turn:.2g} rad)')


def levelled(model, q: np.ndarray, options=None, setup=None, values=None,
             fits: int = 5, tol: float = 1e-6):
    """
    Return (``model`` under the gravity its fitted frame says, that gravity) for a calibration.

    A levelled point instrument (its z up) and a robot that may stand tilted: calibrated
    (:func:`rvcal_ros.estimation.calibrate.calibrate`, ``options``), the load blocks put
    under the gravity the fitted frame says (:func:`frame_gravity`), calibrated again,
    until the gravity turns by less than ``tol`` rad (at most ``fits`` fits, else
    ValueError); the model's values are its own (the caller calibrates it once more). A
    model without load blocks: returned as it is, gravity None. ValueError: not a point
    instrument; CalibrationError: a fit refused.
    """
    from .calibrate import calibrate
    frame_gravity(model)                              # refuses an instrument without one
    if model_gravity(model) is None:
        return model, None

    def fit(m, previous):
        res = calibrate(m, q, options, setup=setup, values=values)
        return res, res.calibrated
    _, g, _ = _follow_gravity(model, fit, fits, tol)
    return with_gravity(model, g), g


def register(model, q: np.ndarray, setup=None, values=None, weights=None,
             start=None, gravity=None) -> Registration:
    """
    Re-fit the instrument's own parameters of ``model`` on poses ``q`` (see docs/modules.md).

    ``weights(model, dr_dq)`` the calibration's whitening (None: the model's noise
    model); ``start`` a model whose instrument values are tried as a start too (a
    session's recorded placement). ValueError when the poses do not determine them.
    ``gravity``: None keeps the model's gravity (fixed in the base frame); ``'frame'``
    follows the registered frame (a gravity-aligned point instrument, its z up: the robot
    may stand tilted): the frame fitted, the load blocks put under the gravity it says
    (:func:`frame_gravity`), fitted again, until the gravity turns by less than
    GRAVITY_TOL; a (3,) vector (m/s^2, base frame: an accelerometer on the base) sets it
    before the fit. The returned model carries that gravity.
    """
    if gravity is None:
        return _register(model, q, setup, values, weights, start)
    if isinstance(gravity, str):
        if gravity != 'frame':
            raise ValueError(f'gravity {gravity!r}: give None, \'frame\' or a vector')
        frame_gravity(model)                          # refuses an instrument without one
        if model.compliance is None and model.bending is None:
            reg = _register(model, q, setup, values, weights, start)
            reg.gravity = frame_gravity(reg.model)
            return reg

        def fit(m, previous):
            r = _register(m, q, setup, values, weights,
                          start if previous is None else previous.model)
            return r, r.model
        reg, g, it = _follow_gravity(model, fit, GRAVITY_ITERATIONS, GRAVITY_TOL)
        reg.model = with_gravity(reg.model, g)
        reg.gravity, reg.iterations = g, it
        return reg
    m = with_gravity(model, gravity)
    reg = _register(m, q, setup, values, weights, start)
    reg.gravity = np.asarray(gravity, dtype=float).reshape(3).copy()
    return reg


def _register(model, q, setup=None, values=None, weights=None, start=None) -> Registration:
    """Fit the instrument's parameters once, the model's gravity kept (see :func:`register`)."""
    from scipy.optimize import least_squares
    q = np.atleast_2d(np.asarray(q, dtype=float))
    kind = measurement_of(model)
    names = instrument_names(model, setup)
    idx = model.layout.indices(names)
    what = _what(kind)
    n_rows = len(q) * kind.k
    # a pivot: 3 bars of one length meet at two points (mirror images across the plane
    # of their ball centres); a fourth pose tells which
    least = max(3, -(-len(names) // kind.k)) + (kind.keys.slots == 'bars')
    if n_rows < len(names) or len(q) < least:
        raise ValueError(f'{len(q)} registering pose{"s" if len(q) != 1 else ""} cannot '
                         f'determine {what} ({len(names)} parameters: '
                         f'{", ".join(names)}; at least {least} poses'
                         + ('; 3 bars meet at two mirror points' if least == 4 and
                            kind.keys.slots == 'bars' else '') + ')')
    starts = _starts(model, q, setup, values, names)
    if start is not None:
        v = np.array(model.vector, dtype=float)
        for n in names:
            if n in start.layout:
                v[model.layout.index(n)] = start.get(n)
        starts.append(v)
    w = _weights(model, rows(model, q, setup=setup, values=values).dr_dq, weights)

    def fun(x, base):
        vec = base.copy()
        vec[idx] = x
        return w.r(rows(model, q, vector=vec, jacobians=False, setup=setup,
                        values=values).r)

    def jac(x, base):
        vec = base.copy()
        vec[idx] = x
        r = rows(model, q, vector=vec, columns=idx, setup=setup, values=values)
        return w.J(r.dr_dp[:, :, idx])
    best = None
    for base in starts:
        sol = least_squares(fun, base[idx], jac=jac, args=(base,), method='lm',
                            xtol=1e-12, ftol=1e-12)
        if best is None or sol.cost < best[0].cost:
            best = (sol, base)
    sol, base = best
    vec = base.copy()
    vec[idx] = sol.x
    Jw = jac(sol.x, base)
    sv = np.linalg.svd(Jw, compute_uv=False)
    if not np.all(np.isfinite(sol.x)) or sv[-1] <= RANK_TOL * max(sv[0], 1e-300):
        raise ValueError(f'the {len(q)} registering poses do not determine {what} (move '
                         'the robot through poses that spread the measured point in '
                         'space)')
    cov = np.linalg.inv(Jw.T @ Jw)
    fitted = model.with_values(dict(zip(names, (float(x) for x in sol.x))),
                               name=model.name)
    if kind.keys.slots == 'frame' and getattr(fitted.measurement, 'frame_auto', False):
        import dataclasses
        fitted.measurement = dataclasses.replace(fitted.measurement, frame_auto=False)
    r = rows(fitted, q, jacobians=False, setup=setup, values=values).r
    rms = math.sqrt(float(np.mean(np.sum(r ** 2, axis=1))))
    return Registration(fitted, names, cov, int(len(q)), rms)


def _what(kind) -> str:
    return {'frame': 'the sensor frame', 'bars': 'the pivot',
            'stations': 'the station'}.get(kind.keys.slots, 'the instrument')


def registered_prediction(prediction, reg: Registration, q_reg: np.ndarray, setup_reg,
                          q: np.ndarray, setup=None, robot_names=None,
                          own_part: bool = False) -> np.ndarray:
    """
    Return the predicted 1-sigma (mm) of each judged pose's rows after a registration.

    As :func:`rvcal_ros.estimation.accuracy.predicted_residuals`, with the instrument
    re-fitted on ``q_reg``: the judged rows move with the calibration's robot parameters
    (``robot_names``: the estimated ones that are not the instrument's) both directly and
    through the registration they shift (dphi/dtheta = -(Jphi' W Jphi)^-1 Jphi' W
    Jtheta), and with the registration's own noise (its covariance); plus the noise model
    and the unexplained floor, widened as the calibration's prediction is. The root of
    the sum of :func:`registered_parts`. ``own_part``: only the registration's own noise
    (its covariance), not widened: what a verdict takes out of the judged rows with the
    instrument's noise (no arm error).
    """
    parts = registered_parts(prediction, reg, q_reg, setup_reg, q, setup, robot_names)
    if own_part:
        return np.sqrt(np.maximum(parts['registration'] / _widen(prediction), 0.0))
    return np.sqrt(np.maximum(sum(parts[k] for k in PARTS), 0.0))


def _widen(prediction) -> float:
    """Return the factor on a prediction's variances when its noise scale was estimated."""
    from .stats import MIN_WIDEN_DOF
    fitq = getattr(prediction, 'fit', None)
    if fitq is not None and fitq.estimated and fitq.dof > MIN_WIDEN_DOF:
        return fitq.dof / (fitq.dof - 2.0)
    return 1.0


# the parts of a registered prediction (registered_parts), in the order they are summed
PARTS = ('calibration', 'registration', 'rows')


def registered_parts(prediction, reg: Registration, q_reg: np.ndarray, setup_reg,
                     q: np.ndarray, setup=None, robot_names=None) -> dict:
    """
    Return the parts of :func:`registered_prediction`, each judged pose's variance (N,) mm^2.

    ``calibration``: the calibration's robot parameters' uncertainty, directly and through
    the registration they shift; ``registration``: the registration's own (its
    covariance, from the noise model and the floor at the registering poses);
    ``rows``: the noise model and the unexplained floor of the judged rows themselves.
    Each widened as the calibration's prediction is; their sum is the prediction squared.
    """
    from .accuracy import covariance
    model = reg.model
    q = np.atleast_2d(np.asarray(q, dtype=float))
    q_reg = np.atleast_2d(np.asarray(q_reg, dtype=float))
    est_names = list(prediction.ident.estimated)
    theta = [n for n in (robot_names if robot_names is not None else est_names)
             if n in est_names and n not in reg.names]
    it = [est_names.index(n) for n in theta]
    C = covariance(prediction)[np.ix_(it, it)] if theta else np.zeros((0, 0))
    ti, pi = model.layout.indices(theta), model.layout.indices(reg.names)
    cols = np.concatenate([ti, pi]).astype(int)
    est = prediction.estimator
    wfun = est.weights if est is not None else None
    rr = rows(model, q_reg, columns=cols, setup=setup_reg)
    wr = _weights(model, rr.dr_dq, wfun)
    Jt, Jp = wr.J(rr.dr_dp[:, :, ti]), wr.J(rr.dr_dp[:, :, pi])
    K = -np.linalg.lstsq(Jp, Jt, rcond=None)[0]               # (m, T): dphi / dtheta
    r = rows(model, q, columns=cols, setup=setup)
    At, Ap = r.dr_dp[:, :, ti], r.dr_dp[:, :, pi]
    g = At + np.einsum('nkm,mt->nkt', Ap, K)
    cal = np.einsum('nkp,pq,nkq->n', g, C, g)
    own = np.einsum('nkp,pq,nkq->n', Ap, reg.covariance, Ap)
    w = _weights(model, r.dr_dq, wfun)
    noise = np.trace(w.noise_variances(), axis1=1, axis2=2)
    from .misfit import pose_floors
    f = float(getattr(est, 'floor_mm', 0.0) or 0.0)
    split = pose_floors(prediction, q, f, f) if f > 0 else None
    if split is not None:       # named misfit: its part where it sits (pose_floors)
        noise = noise + r.dr_dq.shape[1] * (split[0] ** 2 - f * f)
    widen = _widen(prediction)
    return dict(zip(PARTS, (widen * cal, widen * own, widen * noise)))
