"""Which free parameters the poses can determine, and what to hold so the rest can be.

Judged on the weighted, column-scaled Jacobian at a *consistent* point: the poses are
first moved onto the model's sphere (see :func:`project_to_loop`). At an inconsistent
iterate a true null direction (for instance the uniform scale of every length, bar
included) shows a small non-zero singular value equal to the residuals themselves, and
the solver can follow it to a shrunken robot.

Each null direction is reported as a parameter combination in file units (deg, mm),
scaled so that its largest coefficient is 1. Held parameters are chosen so that they
remove the null space: first those with the smallest prior 1-sigma (the model's
``uncertainty``, else the default prior: the bar length is measured, so it is the scale
reference and held before anything else), then those that column-pivoted QR puts last
(most dependent).

:func:`generic_rank` is the rank a model's free set reaches from a sound pose set
(random configurations over the joint ranges, on the loop): a session whose poses reach
less is degenerate (too alike), whatever its pose count.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from .model import Model
from .residual import project_to_loop, residual, weighted

DEFAULT_RTOL = 1e-7        # singular values below rtol * largest count as zero
ABS_TOL = 1e-9             # and below this, whatever the largest (weighted, unitless)
# prior 1-sigma of parameters the model's `uncertainty` does not mention: the bar is a
# measured length (the scale reference), everything else is unknown
DEFAULT_PRIOR = {'bar_length': 0.01}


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
                    vector: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Weighted Jacobian of `names` at (q, vector) and its column norms."""
    J = weighted(model, q, names, vector)[1]
    return J, np.linalg.norm(J, axis=0)


def _label(model: Model, d: dict[str, float]) -> str:
    keys = set(d)
    j1 = model.joint_names[0]
    if 'bar_length' in keys:
        return 'uniform scale of every length (bar length included)'
    if f'{j1}.theta_offset' in keys and keys & {'pivot.x', 'pivot.y'}:
        return f'rotation about {j1} axis (offset against pivot azimuth)'
    if 'pivot.z' in keys and (f'{j1}.d' in keys or len(keys) == 1):
        return f'shift along {j1} axis (base height against pivot height)'
    if all(k.endswith('.theta_offset') for k in keys) and len(keys) == 1:
        return 'joint offset invisible at the ball centre (axis through E)'
    if len(keys) == 1:
        return f'{next(iter(keys))} has no effect on the residual'
    return 'parameters not separable by distance data'


def analyse(model: Model, q: np.ndarray, free: list[str] | None = None,
            vector: np.ndarray | None = None, rtol: float = DEFAULT_RTOL,
            consistent: bool = True) -> Identifiability:
    free = list(model.free if free is None else free)
    if not free:
        return Identifiability([], 0, [], [], [], [], float('nan'), np.zeros(0))
    qc = project_to_loop(model, q, vector) if consistent else q
    J, scale = scaled_jacobian(model, qc, free, vector)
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
        prior = {**{k: v for k, v in DEFAULT_PRIOR.items() if k in free},
                 **{k: v for k, v in model.uncertainty.items() if k in free}}
        order = sorted(prior, key=lambda n: prior[n])
        piv = scipy.linalg.qr(R, pivoting=True, mode='r')[1]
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
    key = (model.convention, model.vector.tobytes(), model.limits_deg.tobytes(),
           tuple(model.free), rtol)
    if key not in _GENERIC:
        lim = np.radians(model.limits_deg)
        rng = np.random.default_rng(20240917)
        q = rng.uniform(lim[:, 0], lim[:, 1], size=(4 * (len(model.free) + 10), len(lim)))
        q = project_to_loop(model, q, iters=12)
        q = q[np.abs(residual(model, q, jacobians=False).r) < 1e-6]   # on the loop only
        _GENERIC[key] = analyse(model, q, rtol=rtol, consistent=False).rank
    return _GENERIC[key]
