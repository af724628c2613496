"""Which free parameters the poses can determine, and what to hold so the rest can be.

Judged on the weighted, column-scaled Jacobian at a *consistent* point: the poses are
first moved onto the model's sphere (see :func:`project_to_loop`). At an inconsistent
iterate a true null direction (for instance the uniform scale of every length, bar
included) shows a small non-zero singular value equal to the residuals themselves, and
the solver can follow it to a shrunken robot.

Each null direction is reported as a parameter combination in file units (deg, mm),
scaled so that its largest coefficient is 1. Held parameters are chosen so that they
remove the null space: first those with the smallest prior 1-sigma (the model's
``uncertainty``, else the layout's default prior: a bar length is measured, so it is the
scale reference and held before anything else), then those that column-pivoted QR puts
last (most dependent).

:func:`generic_rank` is the rank a model's free set reaches from a sound pose set
(random configurations over the joint ranges, on the loop): a session whose poses reach
less is degenerate (too alike), whatever its pose count.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..model import Model
from .residual import project_to_loop, residual, weighted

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


def scaled_jacobian(model: Model, q: np.ndarray, names: list[str],
                    vector: np.ndarray | None = None, setup=None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Weighted Jacobian of `names` at (q, vector) and its column norms."""
    J = weighted(model, q, names, vector, setup=setup)[1]
    return J, np.linalg.norm(J, axis=0)


def pivot_order(A: np.ndarray) -> np.ndarray:
    """Column order of QR with column pivoting (LAPACK geqp3's choice: at each step the
    column with the largest norm orthogonal to those already taken).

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


def _label(model: Model, d: dict[str, float]) -> str:
    """A null direction in words, from what its parameters are (layout, not names)."""
    lay = model.layout
    params = [lay.param(k) for k in d]
    groups = {p.group for p in params}
    j1 = model.joint_names[0]
    base = _base_joints(model)
    several = model.n_setups > 1
    base_angle = [p for p in params if p.group == 'joint' and p.owner in base and p.is_angle]
    base_length = [p for p in params if p.group == 'joint' and p.owner in base
                   and not p.is_angle]
    pivots = [p for p in params if p.group == 'pivot']
    if 'bar' in groups:
        return 'uniform scale of every length (bar length included)'
    if base_angle and any(p.field in ('x', 'y') for p in pivots):
        return (f'every pivot rotated together with the {j1} offset' if several else
                f'rotation about {j1} axis (offset against pivot azimuth)')
    if any(p.field == 'z' for p in pivots) and (base_length or len(params) == len(pivots)):
        return ('every pivot height together with the base height' if several else
                f'shift along {j1} axis (base height against pivot height)')
    if len(params) == 1:
        p = params[0]
        if p.field in ('theta_offset', 'offset'):
            return f'{p.owner} offset invisible at the ball centre (axis through E)'
        return f'{p.name} has no effect on the residual'
    owners = {p.owner for p in params}
    if groups == {'joint'} and len(owners) == 1 and all(p.is_angle for p in params):
        return f'{params[0].owner}: offset and origin rotations about one axis'
    if groups <= {'joint', 'tool'} and not any(p.is_angle for p in params):
        return 'shift along one axis shared by ' + ', '.join(sorted(owners))
    if groups <= {'joint', 'tool'} and len(owners) <= 2:
        return 'rotation about one axis shared by ' + ', '.join(sorted(owners))
    return 'parameters not separable by distance data'


def analyse(model: Model, q: np.ndarray, free: list[str] | None = None,
            vector: np.ndarray | None = None, rtol: float = DEFAULT_RTOL,
            consistent: bool = True, setup=None) -> Identifiability:
    free = list(model.free if free is None else free)
    if not free:
        return Identifiability([], 0, [], [], [], [], float('nan'), np.zeros(0))
    qc = project_to_loop(model, q, vector, setup=setup) if consistent else q
    J, scale = scaled_jacobian(model, qc, free, vector, setup)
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
        prior = {k: model.prior(k) for k in free if model.prior(k) is not None}
        order = sorted(prior, key=lambda n: prior[n])
        piv = pivot_order(R)
        order += [free[i] for i in piv[::-1] if free[i] not in order]
        rows: list[int] = []
        for name in order:
            trial = rows + [free.index(name)]
            if np.linalg.matrix_rank(null[trial], tol=1e-6) == len(trial):
                rows = trial
                held.append(name)
            if len(rows) == null.shape[1]:
                break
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


def generic_rank(model: Model, rtol: float = DEFAULT_RTOL) -> int:
    """Rank of the free set from a sound pose set: 4 x (free + 10) configurations drawn
    uniformly over the joint ranges (fixed seed) and moved onto the loop. Cached per
    model geometry and free set."""
    key = (model.name, model.convention, tuple(model.layout.names),
           model.vector.tobytes(), model.limits.tobytes(), tuple(model.free), rtol)
    if key not in _GENERIC:
        lim = model.q_limits
        rng = np.random.default_rng(20240917)
        n = 4 * (len(model.free) + 10) * model.n_setups
        q = rng.uniform(lim[:, 0], lim[:, 1], size=(n, len(lim)))
        setup = np.arange(n) % model.n_setups
        q = project_to_loop(model, q, iters=12, setup=setup)
        ok = np.abs(residual(model, q, jacobians=False, setup=setup).r) < 1e-6
        _GENERIC[key] = analyse(model, q[ok], rtol=rtol, consistent=False,
                                setup=setup[ok]).rank
    return _GENERIC[key]
