"""
Joint targets planned with the nominal model, corrected for the calibrated arm.

More in docs/modules.md, ``rvcal_ros/compensation/solve.py``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import CompensationError
from ..geometry import matrix_to_rotvec
from ..model import Model
from ..model.kinematics import forward

TOLERANCE_MM = 0.01            # compensated position error allowed
TOLERANCE_DEG = 0.001          # compensated orientation error allowed (6+ joints)
MAX_CORRECTION_DEG = 10.0      # a larger correction is a singularity or a wrong calibration
MAX_ITER = 60
# the orientation error's weight against the position's (mm per rad). Six or more
# joints meet both: a lever of 100 mm puts them on one footing. Fewer cannot: fits of
# smaller and smaller weight meet the position but for micrometres, which position-only
# steps then remove (_polish_position), and match the orientation with what is left
ORIENTATION_WEIGHT = 100.0
FEW_JOINT_WEIGHTS = (100.0, 10.0, 1.0)
POLISH_ITER = 5
LAMBDA_START = 1e-3
LAMBDA_MIN, LAMBDA_MAX = 1e-12, 1e8
DONE_MM = 1e-10                # iterations stop when every error is below these
DONE_RAD = 1e-13
LIMIT_EPS = 1e-12              # q units: a joint this close to a limit is at it
SINGULAR_CONDITION = 100.0     # a task Jacobian worse conditioned is named near a singularity


@dataclass
class Compensation:
    """Corrected joints for N targets, and how well they meet the nominal tool poses."""

    q_target: np.ndarray            # (N, J) as planned (q units: rad, m for prismatic)
    q: np.ndarray                   # (N, J) compensated
    target_mm: np.ndarray           # (N, 3) nominal tool point at q_target
    target_R: np.ndarray            # (N, 3, 3) nominal tip orientation at q_target
    cartesian_mm: np.ndarray        # (N, 3) nominal tool point at q (for a controller's IK)
    cartesian_R: np.ndarray         # (N, 3, 3)
    nominal_error_mm: np.ndarray    # (N,) calibrated tool point at q_target vs the target
    error_mm: np.ndarray            # (N,) calibrated tool point at q vs the target
    orientation_error_deg: np.ndarray   # (N,) calibrated tip orientation at q vs target
    orientation: bool               # orientation matched (and checked) too
    why: list = field(default_factory=list)   # per target: None, or why it failed

    @property
    def ok(self) -> np.ndarray:
        return np.array([w is None for w in self.why], dtype=bool)

    @property
    def failed(self) -> list[int]:
        return [i for i, w in enumerate(self.why) if w is not None]

    def refusal(self, names=None, what: str = 'target') -> str:
        """Return one line naming the targets that failed (the first few) and why."""
        bad = self.failed
        label = (lambda i: str(names[i])) if names is not None else str
        first = '; '.join(f'{what} {label(i)}: {self.why[i]}' for i in bad[:3])
        more = f' (and {len(bad) - 3} more)' if len(bad) > 3 else ''
        return (f'{len(bad)} of {len(self.why)} {what}s cannot be compensated within '
                f'tolerance: {first}{more}')


def _residual(p_t, R_t, kin, w: float) -> np.ndarray:
    """Return the task error (N, 3 or 6): position (mm), then w x orientation (rad; w 0: none)."""
    e_p = p_t - kin.E
    if not w:
        return e_p
    e_o = matrix_to_rotvec(R_t @ kin.R_end.transpose(0, 2, 1))
    return np.concatenate([e_p, w * e_o], axis=1)


def _lm_step(J: np.ndarray, r: np.ndarray, lam: np.ndarray, free: np.ndarray,
             metric: np.ndarray) -> np.ndarray:
    """
    Return Levenberg steps (N, J) for task Jacobians J (N, m, J), errors r (N, m).

    Minimises |J dq - r|^2 + lam |dq|_M^2 over the free joints, with M = diag(metric)
    (per joint: 1 per rad^2, or per m^2 for a prismatic joint so that 1 mm weighs as 1
    deg). The smallest correction in that metric, which is what a redundant task (six
    joints for a position, seven for a pose) needs; computed as
    S^-1 J'^T (J' J'^T + lam I)^-1 r with J' = J S^-1 when there are fewer rows than
    joints (J'^T J' + lam I otherwise), S = sqrt(M).
    """
    Js = J * (free / np.sqrt(metric))[:, None, :]
    n, m, nj = Js.shape
    if m <= nj:
        A = Js @ Js.transpose(0, 2, 1) + lam[:, None, None] * np.eye(m)
        y = np.linalg.solve(A, r[:, :, None])
        dq = (Js.transpose(0, 2, 1) @ y)[:, :, 0]
    else:
        A = Js.transpose(0, 2, 1) @ Js + lam[:, None, None] * np.eye(nj)
        dq = np.linalg.solve(A, (Js.transpose(0, 2, 1) @ r[:, :, None]))[:, :, 0]
    return dq * free / np.sqrt(metric)


def _polish_position(model: Model, vec: np.ndarray, p_t: np.ndarray, q: np.ndarray,
                     lo: np.ndarray, hi: np.ndarray, metric: np.ndarray) -> np.ndarray:
    """
    Meet the position exactly after a joint-and-orientation fit of fewer than six joints.

    That fit trades a few micrometres of position for orientation the joints cannot
    reach; Gauss-Newton steps on the position alone, each the smallest in the joint
    metric, remove them and move the orientation by as little.
    """
    for _ in range(POLISH_ITER):
        kin = forward(model, q, vector=vec)
        e_p = p_t - kin.E
        if np.max(np.linalg.norm(e_p, axis=1)) < DONE_MM:
            break
        jp, _ = kin.joint_jacobian()
        free = np.ones_like(q)
        held = (q <= lo + LIMIT_EPS) | (q >= hi - LIMIT_EPS)
        free[held] = 0.0
        scale = np.sum((jp / np.sqrt(metric)) ** 2, axis=(1, 2)) + 1.0
        dq = _lm_step(jp, e_p, 1e-12 * scale, free, metric)
        q = np.clip(q + dq, lo, hi)
    return q


def _lm(model: Model, vec: np.ndarray, p_t, R_t, q0: np.ndarray, w: float, lo, hi,
        metric) -> np.ndarray:
    """
    Levenberg-Marquardt on the stacked task error, per target, from q0 within [lo, hi].

    A step is kept only when it lowers the target's error; the damping falls on success
    and rises on failure. A target is done when its error is below DONE_MM / DONE_RAD, its
    step below 1e-13 or its squared error falls by less than 1e-15 of itself, or its
    damping is beyond LAMBDA_MAX (no step helps any more).
    """
    q = q0.copy()
    n = len(q)
    r = _residual(p_t, R_t, forward(model, q, jacobians=False, vector=vec), w)
    lam = np.zeros(n)
    lam0 = None
    settled = np.zeros(n, dtype=bool)
    for _ in range(MAX_ITER):
        done = np.linalg.norm(r[:, :3], axis=1) < DONE_MM
        if w:
            done &= np.linalg.norm(r[:, 3:], axis=1) < DONE_RAD * w
        active = ~done & ~settled
        if lam0 is not None:
            active &= lam < LAMBDA_MAX * lam0
        if not active.any():
            break
        kin = forward(model, q[active], vector=vec)
        jp, jw = kin.joint_jacobian()
        J = np.concatenate([jp, w * jw], axis=1) if w else jp
        if lam0 is None:          # the damping starts small against the task's own scale
            lam0 = LAMBDA_START * np.mean(np.sum((J / np.sqrt(metric)) ** 2, axis=1))
            lam[:] = lam0
        qa, ra, la = q[active], r[active], lam[active]
        free = np.ones_like(qa)
        dq = _lm_step(J, ra, la, free, metric)
        # a joint at a limit that the step would push beyond it is held there
        held = ((qa <= lo + LIMIT_EPS) & (dq < 0)) | ((qa >= hi - LIMIT_EPS) & (dq > 0))
        if held.any():
            free = (~held).astype(float)
            dq = _lm_step(J, ra, la, free, metric)
        trial = np.clip(qa + dq, lo, hi)
        rt = _residual(p_t[active], R_t[active],
                       forward(model, trial, jacobians=False, vector=vec), w)
        cost, cost_t = np.sum(ra ** 2, axis=1), np.sum(rt ** 2, axis=1)
        better = cost_t < cost
        small = (np.max(np.abs(trial - qa), axis=1) < 1e-13) | (
            better & (cost - cost_t < 1e-15 * cost))
        qa[better], ra[better] = trial[better], rt[better]
        la = np.where(better, np.maximum(la / 3.0, LAMBDA_MIN * lam0), la * 4.0)
        q[active], r[active], lam[active] = qa, ra, la
        settled[np.flatnonzero(active)[small]] = True
    return q


def _with_tcp(model: Model, tcp) -> np.ndarray:
    vec = model.vector.copy()
    if tcp is not None:
        vec[model.layout.tool] = np.asarray(tcp, dtype=float)
    return vec


def check_pair(calibrated: Model, nominal: Model) -> None:
    """Refuse a calibrated and nominal model that are not the same robot's."""
    if calibrated.layout.names != nominal.layout.names or \
            calibrated.joint_names != nominal.joint_names:
        raise CompensationError(f'the calibrated model {calibrated.name!r} and the nominal '
                                f'{nominal.name!r} have other joints or parameters')


def compensate(calibrated: Model, nominal: Model, q_target, tcp=None,
               orientation: bool = True, tolerance_mm: float = TOLERANCE_MM,
               tolerance_deg: float = TOLERANCE_DEG,
               max_correction_deg: float = MAX_CORRECTION_DEG, start=None) -> Compensation:
    """
    Return the joints that put the calibrated arm's tool where the nominal model puts it.

    ``q_target`` (N, J): joints planned with the nominal model, in q units (rad; m for
    prismatic), in the models' joint order. ``tcp`` (mm, in the tip frame): the tool
    point; None: the ball centre of each model (nominal and calibrated ``tool``).
    ``orientation``: match the tip frame's orientation too (checked against
    ``tolerance_deg`` when the arm has six or more joints; matched as far as the joints
    allow with fewer). ``max_correction_deg`` (mm for a prismatic joint): a target whose
    correction is larger is refused (near a singularity, or a calibration far from the
    nominal). Targets that fail keep their last iterate and a reason in ``why``.
    """
    check_pair(calibrated, nominal)
    q_t = np.atleast_2d(np.asarray(q_target, dtype=float))
    if q_t.ndim != 2 or q_t.shape[1] != calibrated.n_joints:
        raise CompensationError(f'expected {calibrated.n_joints} joint values per target '
                                f'({", ".join(calibrated.joint_names)}), got '
                                f'{q_t.shape[-1]}')
    if tcp is not None:
        tcp = np.asarray(tcp, dtype=float)
        if tcp.shape != (3,) or not np.all(np.isfinite(tcp)):
            raise CompensationError('the TCP must be three finite numbers X,Y,Z (mm)')
    for what, x in (('tolerance_mm', tolerance_mm), ('tolerance_deg', tolerance_deg),
                    ('max_correction_deg', max_correction_deg)):
        if not (math.isfinite(x) and x > 0):
            raise CompensationError(f'{what} must be a positive number, got {x!r}')
    n, nj = q_t.shape
    vec_c, vec_n = _with_tcp(calibrated, tcp), _with_tcp(nominal, tcp)
    lim = calibrated.q_limits
    lo, hi = lim[:, 0], lim[:, 1]
    names = calibrated.joint_names
    why: list = [None] * n
    finite = np.all(np.isfinite(q_t), axis=1)
    for i in np.flatnonzero(~finite):
        why[i] = 'a joint value is not a finite number'
    q_safe = np.where(finite[:, None], q_t, 0.0)
    outside = (q_safe < lo - LIMIT_EPS) | (q_safe > hi + LIMIT_EPS)
    to_file = calibrated.q_to_file
    for i, j in zip(*np.nonzero(outside)):
        if why[i] is None:
            why[i] = (f'{names[j]} = {q_safe[i, j] * to_file[j]:.6g} is outside its limits '
                      f'[{calibrated.limits[j, 0]:g}, {calibrated.limits[j, 1]:g}]')
    target = forward(nominal, q_safe, jacobians=False, vector=vec_n)
    p_t, R_t = target.E, target.R_end
    orient = bool(orientation)
    q0 = q_safe if start is None else np.clip(np.asarray(start, dtype=float), lo, hi)
    if q0.shape != q_safe.shape:
        raise CompensationError('start must have one row per target')
    # 1 mm of a prismatic joint weighs as 1 deg of a revolute one
    metric = np.where(calibrated.prismatic, (math.degrees(1.0) * 1e3) ** 2, 1.0)
    if not orient:
        q = _lm(calibrated, vec_c, p_t, R_t, q0, 0.0, lo, hi, metric)
    elif nj >= 6:
        q = _lm(calibrated, vec_c, p_t, R_t, q0, ORIENTATION_WEIGHT, lo, hi, metric)
    else:
        # fewer than six joints cannot meet both: from the balanced fit, the orientation
        # weighs less and less (each fit starting where the last ended, so that the
        # position is not bought with a wild turn of a joint that hardly moves it), and
        # position-only steps remove what is left of the position error
        q = q0
        # a start near the answer (a neighbour's solution) needs only the last fit
        for w in (FEW_JOINT_WEIGHTS if start is None else FEW_JOINT_WEIGHTS[-1:]):
            q = _lm(calibrated, vec_c, p_t, R_t, q, w, lo, hi, metric)
        q = _polish_position(calibrated, vec_c, p_t, q, lo, hi, metric)
    w = ORIENTATION_WEIGHT if orient else 0.0
    final = forward(calibrated, q, jacobians=False, vector=vec_c)
    err = np.linalg.norm(p_t - final.E, axis=1)
    err_o = np.degrees(np.linalg.norm(matrix_to_rotvec(R_t @ final.R_end.transpose(0, 2, 1)),
                                      axis=1))
    before = forward(calibrated, q_safe, jacobians=False, vector=vec_c)
    nominal_err = np.linalg.norm(p_t - before.E, axis=1)
    check_orientation = orient and nj >= 6
    correction = np.abs(q - q_safe) * to_file
    kin_t = forward(calibrated, q_safe, vector=vec_c)
    jp, jw = kin_t.joint_jacobian()
    # the conditioning of the task the joints must meet (the position alone for fewer
    # than six joints, whose orientation is matched only as far as they allow)
    sv = np.linalg.svd(np.concatenate([jp, w * jw], axis=1) if check_orientation else jp,
                       compute_uv=False)
    cond = sv[:, 0] / np.maximum(sv[:, min(sv.shape[1], nj) - 1], 1e-300)
    at_limit = (q <= lo + LIMIT_EPS) | (q >= hi - LIMIT_EPS)
    for i in range(n):
        if why[i] is not None:
            continue
        limit = [names[j] for j in np.flatnonzero(at_limit[i])]
        at = f' ({", ".join(limit)} at its limit)' if limit else ''
        if cond[i] > SINGULAR_CONDITION:
            at += f' (near a singularity: condition number {cond[i]:.3g})'
        k = int(np.argmax(correction[i]))
        if not err[i] <= tolerance_mm:
            why[i] = (f'position error {err[i]:.3g} mm after compensation (tolerance '
                      f'{tolerance_mm:g} mm){at}')
        elif check_orientation and not err_o[i] <= tolerance_deg:
            why[i] = (f'orientation error {err_o[i]:.3g} deg after compensation (tolerance '
                      f'{tolerance_deg:g} deg){at}')
        elif correction[i, k] > max_correction_deg:
            unit = 'mm' if calibrated.prismatic[k] else 'deg'
            hint = at or ' (a calibration far from the nominal?)'
            why[i] = (f'{names[k]} would move {correction[i, k]:.3g} {unit}, more than '
                      f'max_correction {max_correction_deg:g}{hint}')
    cart = forward(nominal, q, jacobians=False, vector=vec_n)
    return Compensation(q_t, q, p_t, R_t, cart.E, cart.R_end, nominal_err, err, err_o,
                        check_orientation, why)


FD_STEP = 1e-5                 # rad (m): the step of the derivative of the compensation
CURVATURE_STEP = 1e-3          # rad (m): the step of its second derivative along a path
MAX_RATE_GAIN = 1.0            # the correction may change as fast as the joints, not faster


@dataclass
class CompensatedPath:
    """A compensated trajectory: positions, and velocities/accelerations mapped with them."""

    comp: Compensation
    velocities: np.ndarray | None   # (N, J), or None when none were given
    accelerations: np.ndarray | None


def compensate_path(calibrated: Model, nominal: Model, q, velocities=None,
                    accelerations=None, max_rate_gain: float = MAX_RATE_GAIN,
                    **kw) -> CompensatedPath:
    """
    Compensate the points of a trajectory, and map their velocities and accelerations.

    ``q``, ``velocities``, ``accelerations``: (N, J) in q units (per second, per second
    squared), the models' joint order; a velocity or acceleration array may be None.
    The corrected velocity is M qdot with M = d q_c / d q_t, the derivative of the
    compensation at each point (central differences of :func:`compensate` itself, one
    sided at a joint limit), so that the corrected positions and velocities agree; the
    corrected acceleration is M qddot plus the correction's curvature along the path,
    d2 q_c / d q2 [qdot, qdot] (second differences along qdot).

    A point where the correction changes faster than ``max_rate_gain`` times the planned
    joints (an element of M - I beyond it: near a singularity, where the corrected path
    would swing a joint between neighbouring points) is refused like a target that
    cannot be compensated, velocities given or not. Keywords as :func:`compensate`.
    """
    if not (math.isfinite(max_rate_gain) and max_rate_gain > 0):
        raise CompensationError(f'max_rate_gain must be a positive number, got '
                                f'{max_rate_gain!r}')
    comp = compensate(calibrated, nominal, q, **kw)
    q_t = comp.q_target
    n, nj = q_t.shape
    lim = calibrated.q_limits
    M = np.zeros((n, nj, nj))
    if comp.ok.any():
        ok = np.flatnonzero(comp.ok)
        base = q_t[ok][:, None, :]
        eye = np.eye(nj) * FD_STEP
        h_up = np.diagonal(np.minimum(base + eye, lim[:, 1]) - base, axis1=1, axis2=2)
        h_down = np.diagonal(base - np.maximum(base - eye, lim[:, 0]), axis1=1, axis2=2)
        plus = np.repeat(base, nj, axis=1) + np.eye(nj)[None] * h_up[:, :, None]
        minus = np.repeat(base, nj, axis=1) - np.eye(nj)[None] * h_down[:, :, None]
        both = np.concatenate([plus.reshape(-1, nj), minus.reshape(-1, nj)])
        warm = np.repeat(np.tile(comp.q[ok][:, None, :], (1, nj, 1)).reshape(-1, nj)[None],
                         2, axis=0).reshape(-1, nj)
        fd = compensate(calibrated, nominal, both, start=warm, **kw)
        qp = fd.q[:len(ok) * nj].reshape(len(ok), nj, nj)
        qm = fd.q[len(ok) * nj:].reshape(len(ok), nj, nj)
        span = np.maximum(h_up + h_down, 1e-300)
        M[ok] = ((qp - qm) / span[:, :, None]).transpose(0, 2, 1)   # [i, row, column k]
        fd_ok = fd.ok.reshape(2, len(ok), nj).all(axis=(0, 2))
        gain = np.max(np.abs(M[ok] - np.eye(nj)), axis=(1, 2))
        for i, good, g in zip(ok, fd_ok, gain):
            if not good:
                comp.why[i] = (f'the compensation fails {FD_STEP:g} away from it (its rate '
                               f'cannot be mapped)')
            elif not g <= max_rate_gain:
                comp.why[i] = (f'near a singularity: the correction changes {g:.3g} times as '
                               f'fast as the joints there (max_rate_gain {max_rate_gain:g})')

    def mapped(x):
        return None if x is None else np.einsum('nij,nj->ni', M, np.asarray(x, dtype=float))
    acc = mapped(accelerations)
    if acc is not None and velocities is not None and comp.ok.any():
        acc += _curvature(calibrated, nominal, comp, np.asarray(velocities, dtype=float), kw)
    return CompensatedPath(comp, mapped(velocities), acc)


def _curvature(calibrated: Model, nominal: Model, comp: Compensation, qd: np.ndarray,
               kw: dict) -> np.ndarray:
    """
    Return the second directional derivative of the compensation along qd, times |qd|^2.

    The part of the corrected acceleration that the joint rates make: d2 q_c / d q2
    [qd, qd], by second differences of :func:`compensate` along qd.
    """
    n, nj = comp.q.shape
    out = np.zeros((n, nj))
    speed = np.linalg.norm(qd, axis=1)
    use = np.flatnonzero(comp.ok & (speed > 0))
    if not len(use):
        return out
    u = qd[use] / speed[use, None]
    lim = calibrated.q_limits
    q0 = comp.q_target[use]
    room = np.min(np.where(u > 0, (lim[:, 1] - q0) / np.maximum(u, 1e-300),
                           np.where(u < 0, (q0 - lim[:, 0]) / np.maximum(-u, 1e-300),
                                    np.inf)), axis=1)
    room = np.minimum(room, np.min(np.where(u < 0, (lim[:, 1] - q0) / np.maximum(-u, 1e-300),
                                            np.where(u > 0, (q0 - lim[:, 0]) /
                                                     np.maximum(u, 1e-300), np.inf)), axis=1))
    h = np.minimum(CURVATURE_STEP, 0.5 * room)
    inside = h > 1e-8
    use, u, q0, h = use[inside], u[inside], q0[inside], h[inside]
    if not len(use):
        return out
    fd = compensate(calibrated, nominal, np.concatenate([q0 + h[:, None] * u,
                                                         q0 - h[:, None] * u]),
                    start=np.concatenate([comp.q[use], comp.q[use]]), **kw)
    k = len(use)
    qp, qm = fd.q[:k], fd.q[k:]
    second = (qp - 2.0 * comp.q[use] + qm) / (h ** 2)[:, None]
    good = fd.ok[:k] & fd.ok[k:]
    out[use[good]] = second[good] * (speed[use[good]] ** 2)[:, None]
    return out
