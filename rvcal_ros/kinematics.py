"""Forward kinematics of the ball centre E, vectorised over poses, with analytic Jacobians.

One implementation for both conventions. A joint is a product of elementary motions:

    dh  : Rz(theta) Tz(d) Tx(a) Rx(alpha) Ry(beta)
    mdh : Rx(alpha) Ry(beta) Tx(a) Rz(theta) Tz(d)

with theta = q + theta_offset. Walking the chain once gives, for every elementary
motion, its axis u and origin o in the base frame; then for the ball centre E

    rotation about u through o :  dE/dx = u x (E - o)
    translation along u        :  dE/dx = u

which is the whole Jacobian (columns for every joint parameter and the tool point, and
for the joint angles q). Angles inside are radians; parameter Jacobian columns are per
file unit (per degree for angle parameters, per millimetre for lengths).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .model import Model

DEG = math.pi / 180.0
# field index in a joint row: theta_offset, d, a, alpha, beta
_TH, _D, _A, _AL, _BE = range(5)
# elementary motions per convention: (field, kind, local axis)
_CHAINS = {
    'dh': ((_TH, 'R', 2), (_D, 'T', 2), (_A, 'T', 0), (_AL, 'R', 0), (_BE, 'R', 1)),
    'mdh': ((_AL, 'R', 0), (_BE, 'R', 1), (_A, 'T', 0), (_TH, 'R', 2), (_D, 'T', 2)),
}


# Inside, vectors over poses are (3, N) arrays: contiguous rows make each operation one
# pass over memory.
def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Cross product of (3, N) arrays, pose by pose."""
    return np.stack((u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2],
                     u[0] * v[1] - u[1] * v[0]))


def _dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


@dataclass
class Kin:
    """Result of one chain walk over N poses.

    ``records`` keeps, per elementary motion, (parameter column, 'R' or 'T', axis in the
    base frame (N, 3), origin (N, 3) or None, joint index for theta or -1): all that the
    Jacobians need. :meth:`project` gives u . dE/dp and u . dE/dq for a direction u per
    pose (the bar direction, for the residual) without forming the (N, 3, P) array.
    """
    E: np.ndarray                   # (N, 3) ball centre in the base frame, mm
    cols: tuple                     # three (3, N) columns of the last joint frame
    records: list
    n_joints: int

    @property
    def R_end(self) -> np.ndarray:
        return np.stack(self.cols, axis=1).transpose(2, 0, 1)

    def project(self, u: np.ndarray, columns=None) -> tuple[np.ndarray, np.ndarray]:
        """u . dE/dp (N, 5J+3) per file unit and u . dE/dq (N, J) per radian.

        ``columns``: the parameter columns wanted (others are left zero); None for all.
        """
        nj = self.n_joints
        want = None if columns is None else set(int(c) for c in columns)
        u = np.ascontiguousarray(np.asarray(u, dtype=float).T)
        E = self.E.T
        dp = np.zeros((5 * nj + 3, len(self.E)))
        dq = np.zeros((nj, len(self.E)))
        for col, kind, axis, org, qj in self.records:
            if want is not None and col not in want and qj < 0:
                continue
            if kind == 'R':
                g = _dot(axis, _cross(E - org, u))       # u . (axis x (E - o))
                dp[col] = g * DEG
                if qj >= 0:
                    dq[qj] = g
            else:
                dp[col] = _dot(axis, u)
        for k in range(3):
            dp[5 * nj + k] = _dot(self.cols[k], u)
        return dp.T, dq.T


def forward(model: Model, q: np.ndarray, jacobians: bool = True,
            vector: np.ndarray | None = None) -> Kin:
    """Ball centre E(q; p) for joint angles q (N, J) in radians.

    ``vector`` overrides the model's parameter vector (same layout), which is how the
    solver evaluates trial points without building models. The frame is kept as three
    column arrays: a rotation about a local axis mixes two of them, a translation adds
    one to the origin, so no batched 3x3 products are needed.
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    n, nj = q.shape
    if nj != model.n_joints:
        raise ValueError(f'expected {model.n_joints} joint angles per pose, got {nj}')
    vec = model.vector if vector is None else vector
    table = vec[:5 * nj].reshape(nj, 5)
    tool = vec[5 * nj:5 * nj + 3]
    chain = _CHAINS[model.convention]

    cols = [np.zeros((3, n)) for _ in range(3)]
    for k in range(3):
        cols[k][k] = 1.0
    o = np.zeros((3, n))
    qt = np.ascontiguousarray(q.T)
    records = []
    for j in range(nj):
        for field, kind, ax in chain:
            val = table[j, field]
            col = 5 * j + field
            if kind == 'R':
                if jacobians:
                    records.append((col, 'R', cols[ax], o, j if field == _TH else -1))
                if field == _TH:
                    ang = qt[j] + val * DEG
                    c, s = np.cos(ang), np.sin(ang)
                elif val != 0.0:
                    c, s = math.cos(val * DEG), math.sin(val * DEG)
                else:
                    continue
                a, b = [(1, 2), (2, 0), (0, 1)][ax]
                ca, cb = cols[a], cols[b]
                if field != _TH and val in (90.0, -90.0):     # a quarter turn: swap axes
                    cols[a], cols[b] = (cb, -ca) if val > 0 else (-cb, ca)
                else:
                    na = ca * c
                    na += s * cb
                    nb = cb * c
                    nb -= s * ca
                    cols[a], cols[b] = na, nb
            else:
                if jacobians:
                    records.append((col, 'T', cols[ax], None, -1))
                if val != 0.0:
                    o = o + val * cols[ax]
    E = o + tool[0] * cols[0] + tool[1] * cols[1] + tool[2] * cols[2]
    return Kin(E.T, tuple(cols), records, nj)
