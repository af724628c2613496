"""
Which free parameters the poses can determine, and what to hold so the rest can be.

More in docs/modules.md, ``rvcal_ros/estimation/identifiability.py``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..measurement import measurement_of
from ..model import Model
from .residual import consistent as consistent_point
from .residual import project_to_loop, weighted

__all__ = ['Identifiability', 'analyse', 'generic_rank', 'hold_order', 'pivot_order',
           'project_to_loop', 'scaled_jacobian']

DEFAULT_RTOL = 1e-7        # singular values below rtol * largest count as zero
ABS_TOL = 1e-9             # and below this, whatever the largest (weighted, unitless)


@dataclass
class Identifiability:
    free: list[str]
    rank: int
    held: list[str]
    estimated: list[str]
    null_directions: list[dict[str, float]]
    labels: list[str]
    condition_number: float             # of the column-scaled Jacobian of `estimated`
    singular_values: np.ndarray = field(repr=False)

    @property
    def identifiable(self) -> bool:
        return self.rank == len(self.free)

    def describe(self) -> list[str]:
        out = []
        for lab, d in zip(self.labels, self.null_directions):
            combo = ' '.join(f'{v:+.4g}*{k}' for k, v in d.items())
            out.append(f'{lab}: {combo}')
        return out


def asked_not_identified(model: Model, ident: Identifiability) -> list[str]:
    """
    Return the held parameters the user asked to estimate (what ``--strict`` refuses).

    An explicit ``free`` list asks for each of its parameters: every held one is refused.
    ``free: auto`` asks for what the instrument can see: its holds are the gauge (one
    parameter of each combination no pose set of that instrument sees, chosen by
    :func:`analyse`), and what a cross-validated choice left out was the user's to
    choose; so nothing (a session that sees less than a sound pose set is refused as
    degenerate before).
    """
    return [] if model.free_auto else list(ident.held)


def scaled_jacobian(model: Model, q: np.ndarray, names: list[str],
                    vector: np.ndarray | None = None, setup=None, values=None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Weighted Jacobian of `names` at (q, vector) and its column norms."""
    J = weighted(model, q, names, vector, setup=setup, values=values)[1]
    return J, np.linalg.norm(J, axis=0)


def pivot_order(A: np.ndarray) -> np.ndarray:
    """
    Return the column order of QR with column pivoting.

    LAPACK geqp3's choice: at each step the column with the largest norm orthogonal to
    those already taken.

    Written with numpy (modified Gram-Schmidt, re-orthogonalised) rather than
    scipy.linalg.qr: importing scipy.linalg costs ~0.2 s, most of a small calibration.
    """
    Q = np.array(A, dtype=float, copy=True)
    n = Q.shape[1]
    order: list[int] = []
    left = list(range(n))
    for _ in range(min(n, Q.shape[0])):
        norms = np.einsum('ij,ij->j', Q[:, left], Q[:, left])
        k = left[int(np.argmax(norms))]
        order.append(k)
        left.remove(k)
        v = Q[:, k] / max(np.sqrt(norms.max()), 1e-300)
        for _ in range(2):                      # twice is enough (Kahan)
            Q[:, left] -= np.outer(v, v @ Q[:, left])
    return np.array(order + left, dtype=int)


def _base_joints(model: Model) -> set[str]:
    """Chain joints up to and including the first moving one (they carry the base)."""
    out = set()
    for cj in model.chain:
        out.add(cj.name)
        if cj.moves:
            break
    return out


# hold classes of a urdf chain, held first to last (see the module docstring)
_FIXED, _ORIGIN, _OFFSET, _TOOL, _PIVOT = range(5)


def _hold_class(model: Model, name: str) -> int:
    p = model.layout.param(name)
    if measurement_of(model).held_last(model, name):
        return _PIVOT
    if p.group == 'joint':
        if p.field in ('theta_offset', 'offset'):
            return _OFFSET
        fixed = next(cj for cj in model.chain if cj.name == p.owner).type == 'fixed'
        return _FIXED if fixed else _ORIGIN
    return {'tool': _TOOL, 'pivot': _PIVOT}.get(p.group, _ORIGIN)


def hold_order(model: Model, free: list[str], qr_order: np.ndarray) -> list[list[str]]:
    """
    Return the candidates to hold, in groups tried one after the other.

    The parameters with a prior 1-sigma (smallest first), then the rest in QR's order
    (most dependent first); for a urdf chain the rest is split by class first
    (fixed-joint origins, moving-joint origins, offsets, tool, pivot). What the
    measurement type holds last (a sensor frame) comes after everything else.
    """
    prior = {k: model.prior(k) for k in free if model.prior(k) is not None}
    first = sorted(prior, key=lambda n: prior[n])
    rest = [free[i] for i in qr_order[::-1] if free[i] not in prior]
    if model.convention != 'urdf':
        kind = measurement_of(model)
        last = [n for n in rest if kind.held_last(model, n)]
        if not last:
            return [first, rest]
        return [first, [n for n in rest if n not in last], last]
    classes = [[n for n in rest if _hold_class(model, n) == c] for c in range(5)]
    return [first] + [c for c in classes if c]


def _choose_held(null: np.ndarray, free: list[str], groups: list[list[str]]) -> list[int]:
    """
    Rows of the (orthonormal) null basis to hold: one per null direction.

    A candidate is taken when the part of its null-space row outside the span of those
    already taken is at least ``tau``; within each group the threshold starts high and
    is lowered only when the group has no candidate left above it, so that a parameter
    barely touched by a null direction is not held for it (which would make the
    estimated set ill-conditioned). The prior group takes any independent candidate.
    """
    k = null.shape[1]
    rows: list[int] = []
    basis = np.zeros((0, k))
    for g, group in enumerate(groups):
        taus = (1e-6,) if g == 0 else (0.3, 0.1, 0.03, 1e-3, 1e-6)
        for tau in taus:
            for name in group:
                if len(rows) == k:
                    return rows
                i = free.index(name)
                if i in rows:
                    continue
                v = null[i] - basis.T @ (basis @ null[i])
                nv = float(np.linalg.norm(v))
                if nv >= tau:
                    rows.append(i)
                    basis = np.vstack((basis, v / nv))
    return rows


def _joint_axis_in_parent(model: Model, joint: str) -> np.ndarray | None:
    """Return a urdf joint's axis in its parent link's frame (origin rotation applied)."""
    cj = next((c for c in model.chain if c.name == joint), None)
    if cj is None or not cj.moves or model.convention != 'urdf':
        return None
    r, p, y = np.radians([model.get(f'{joint}.{f}') for f in ('roll', 'pitch', 'yaw')])
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    R = np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                  [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                  [-sp, cp * sr, cp * cr]])
    return R @ np.asarray(cj.axis)


def _along_own_axis(model: Model, p) -> bool:
    """Tell whether a urdf origin translation runs along its own joint's axis."""
    if p.field not in ('x', 'y', 'z'):
        return False
    a = _joint_axis_in_parent(model, p.owner)
    return a is not None and abs(abs(a['xyz'.index(p.field)]) - 1.0) < 1e-6


def _pivot_motion(model: Model, d: dict[str, float]) -> str:
    """
    Tell how a null direction moves the (first) pivot it touches, seen from joint 1's axis.

    'azimuth' (about the axis), 'height' (along it), 'across' (a shift across it), or
    'other'.
    """
    from ..model.kinematics import forward
    setup = next(s for s in model.layout.setups
                 if any(model.layout.names[i] in d for i in s.pivot))
    dp = np.array([d.get(model.layout.names[i], 0.0) for i in setup.pivot])
    kin = forward(model, np.zeros((1, model.n_joints)))
    rec = next(r for r in kin.records if r[4] == 0)        # joint 1's own motion
    a = rec[2][:, 0] / np.linalg.norm(rec[2][:, 0])
    o = rec[3][:, 0] if rec[3] is not None else np.zeros(3)
    n = float(np.linalg.norm(dp))
    if n == 0.0:
        return 'other'
    dp = dp / n
    az = np.cross(a, model.vector[setup.pivot] - o)
    if np.linalg.norm(az) > 1e-9 and abs(abs(dp @ az) / np.linalg.norm(az) - 1.0) < 1e-3:
        return 'azimuth'
    if abs(abs(dp @ a) - 1.0) < 1e-3:
        return 'height'
    if abs(dp @ a) < 1e-3:
        return 'across'
    return 'other'


def _label(model: Model, d: dict[str, float]) -> str:
    """
    Name a null direction in words, from what its parameters are (layout, not names).

    The measurement type names those that involve its own parameters (a sensor frame, a
    length at zero reading); a pivot's, a bar's and the chain's are named here.
    """
    own = measurement_of(model).label(model, d)
    if own:
        return own
    lay = model.layout
    params = [lay.param(k) for k in d]
    groups = {p.group for p in params}
    j1 = model.joint_names[0]
    base = _base_joints(model)
    several = model.n_setups > 1
    urdf = model.convention == 'urdf'
    fixed = {cj.name for cj in model.chain if not cj.moves}
    base_angle = [p for p in params if p.group == 'joint' and p.owner in base and p.is_angle]
    base_length = [p for p in params if p.group == 'joint' and p.owner in base
                   and not p.is_angle]
    pivots = [p for p in params if p.group == 'pivot']
    if 'bar' in groups:
        return 'uniform scale of every length (bar length included)'
    if urdf and pivots:
        kind = _pivot_motion(model, d)
        angles = any(p.is_angle for p in params)
        if kind == 'azimuth' and angles:
            return (f'every pivot rotated together with the {j1} offset' if several else
                    f'rotation about {j1} axis (offset against pivot azimuth)')
        if kind == 'height' and not angles:
            return ('every pivot height together with the base height' if several else
                    f'shift along {j1} axis (base height against pivot height)')
        if kind == 'across' and not angles:
            return ('every pivot shifted together with the base origin' if several else
                    'the base origin shifted together with the pivot')
        if angles:
            return 'the arm tilted about a line across its base, against the pivot'
    elif base_angle and any(p.field in ('x', 'y') for p in pivots):
        return (f'every pivot rotated together with the {j1} offset' if several else
                f'rotation about {j1} axis (offset against pivot azimuth)')
    elif any(p.field == 'z' for p in pivots) and (base_length or len(params) == len(pivots)):
        return ('every pivot height together with the base height' if several else
                f'shift along {j1} axis (base height against pivot height)')
    if len(params) == 1:
        p = params[0]
        if p.field in ('theta_offset', 'offset'):
            return f'{p.owner} offset invisible at the ball centre (axis through E)'
        if urdf and p.is_angle:
            return (f'{p.name}: a rotation about an axis through the ball centre (E is a '
                    f'point)')
        return f'{p.name} has no effect on the residual'
    owners = {p.owner for p in params}
    if groups == {'joint'} and len(owners) == 1 and all(p.is_angle for p in params):
        return f'{params[0].owner}: offset and origin rotations about one axis'
    if (groups == {'joint'} and len(owners) == 1 and not any(p.is_angle for p in params)
            and any(p.field == 'offset' for p in params)):
        return f'{params[0].owner}: offset and origin shift along its axis'
    last = model.joint_names[-1]
    if (urdf and 'tool' in groups and owners - {'tool'} == {last}
            and any(p.is_angle for p in params)):
        return f'the ball centre turned about {last} axis, against its offset'
    if urdf and owners & fixed and groups <= {'joint', 'tool'}:
        f = sorted(owners & fixed)
        others = sorted(owners - fixed)
        return (f'fixed joint {", ".join(f)}: its origin against '
                + (', '.join(others) if others else 'the other fixed joints'))
    if groups <= {'joint', 'tool'} and not any(p.is_angle for p in params):
        own = [p for p in params if urdf and _along_own_axis(model, p)]
        if len(owners) == 2 and own:
            a = own[0].owner
            b = next(o for o in sorted(owners) if o != a)
            return f'{a} origin shift along its own axis against {b}'
        return 'shift along one axis shared by ' + ', '.join(sorted(owners))
    if groups <= {'joint', 'tool'} and len(owners) <= 2:
        return 'rotation about one axis shared by ' + ', '.join(sorted(owners))
    return 'parameters not separable by distance data'


def analyse(model: Model, q: np.ndarray, free: list[str] | None = None,
            vector: np.ndarray | None = None, rtol: float = DEFAULT_RTOL,
            consistent: bool = True, setup=None, values=None) -> Identifiability:
    """
    Judge which of the free parameters poses q (of setups, with measured values) determine.

    At a consistent point (see the module's text) unless ``consistent`` is False;
    ``values`` (N, k) what the instrument measured (None: the model's own prediction).
    """
    free = list(model.free if free is None else free)
    if not free:
        return Identifiability([], 0, [], [], [], [], float('nan'), np.zeros(0))
    if consistent:
        qc, vc = consistent_point(model, q, vector, setup=setup, values=values)
    else:
        qc, vc = q, values
    J, scale = scaled_jacobian(model, qc, free, vector, setup, vc)
    zero_col = scale <= ABS_TOL * max(float(scale.max()), 1.0)
    scale = np.where(zero_col, 1.0, scale)
    Js = J / scale
    # the whole right singular basis, without the (m, m) left one
    R = np.linalg.qr(Js, mode='r') if Js.shape[0] > 2 * Js.shape[1] else Js
    _, sv, vt = np.linalg.svd(R, full_matrices=R.shape[0] < R.shape[1])
    sv_full = np.zeros(len(free))
    sv_full[:len(sv)] = sv
    top = sv_full[0] if sv_full[0] > 0 else 1.0
    rank = int(np.sum(sv_full > max(rtol * top, ABS_TOL)))
    null = vt[rank:].T                                      # (n, k), scaled space
    held: list[str] = []
    if null.shape[1]:
        rows = _choose_held(null, free, hold_order(model, free,
                                                   _generic_pivot_order(model, free, rtol)))
        held = [free[i] for i in rows]
        basis = null @ np.linalg.inv(null[rows])           # 1 on each held parameter
    else:
        basis = np.zeros((len(free), 0))
    directions, labels = [], []
    for k in range(basis.shape[1]):
        phys = basis[:, k] / scale                          # back to file units
        phys = phys / np.max(np.abs(phys))
        d = {free[i]: float(f'{phys[i]:.4g}') for i in np.argsort(-np.abs(phys))
             if abs(phys[i]) > 1e-3}
        directions.append(d)
        labels.append(_label(model, d))
    estimated = [n for n in free if n not in held]
    if estimated:
        sub = np.linalg.svd(R[:, [free.index(n) for n in estimated]], compute_uv=False)
        cond = float(sub[0] / sub[-1]) if sub[-1] > 0 else float('inf')
    else:
        cond = float('inf')
    return Identifiability(free, rank, held, estimated, directions, labels, cond, sv_full)


_GENERIC: dict = {}
_GENERIC_ORDER: dict = {}


def _generic_key(model: Model, free, rtol: float) -> tuple:
    return (model.name, model.convention, tuple(model.layout.names), model.measurement,
            model.vector.tobytes(), model.limits.tobytes(), tuple(free), rtol)


def _generic_poses(model: Model, n_free: int):
    """
    Return a sound pose set of the model's instrument: (q, setup, values).

    4 x (free + 10) configurations drawn uniformly over the joint ranges (fixed seed);
    a ball-bar's moved onto the loop (those that close it), another instrument's
    measured by the model itself.
    """
    return measurement_of(model).generic_poses(model, n_free)


def _generic_pivot_order(model: Model, free: list[str], rtol: float) -> np.ndarray:
    """
    Return QR's column order of the free set on the sound pose set of :func:`generic_rank`.

    The held set is chosen in this order (after the priors and, for urdf chains, the
    classes) rather than in the session's own, so that the same robot gets the same held
    set from every session whose poses see what a sound set sees (a session's QR order
    among exactly equivalent parameters is a matter of its noise).
    """
    key = _generic_key(model, free, rtol)
    if key not in _GENERIC_ORDER:
        q, setup, values = _generic_poses(model, len(free))
        J, scale = scaled_jacobian(model, q, free, setup=setup, values=values)
        Js = J / np.where(scale <= ABS_TOL * max(float(scale.max()), 1.0), 1.0, scale)
        R = np.linalg.qr(Js, mode='r') if Js.shape[0] > 2 * Js.shape[1] else Js
        _GENERIC_ORDER[key] = pivot_order(R)
    return _GENERIC_ORDER[key]


def generic_rank(model: Model, rtol: float = DEFAULT_RTOL) -> int:
    """
    Return the rank of the free set from a sound pose set.

    The sound set: 4 x (free + 10) configurations drawn uniformly over the joint ranges
    (fixed seed) and moved onto the loop. Cached per model geometry and free set.
    """
    key = _generic_key(model, model.free, rtol)
    if key not in _GENERIC:
        q, setup, values = _generic_poses(model, len(model.free))
        _GENERIC[key] = analyse(model, q, rtol=rtol, consistent=False, setup=setup,
                                values=values).rank
    return _GENERIC[key]
