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


def _rot(axis: int, ang: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices about local axis 0/1/2 by angles ang (N,)."""
    c, s = np.cos(ang), np.sin(ang)
    n = ang.shape[0]
    r = np.zeros((n, 3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r[:, axis, axis] = 1.0
    r[:, i, i] = c
    r[:, j, j] = c
    r[:, i, j] = -s
    r[:, j, i] = s
    return r


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (N, 3) arrays (np.cross is slow for small N)."""
    out = np.empty_like(v)
    out[:, 0] = u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1]
    out[:, 1] = u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2]
    out[:, 2] = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
    return out


@dataclass
class Kin:
    """Result of one chain walk over N poses."""
    E: np.ndarray                   # (N, 3) ball centre in the base frame, mm
    R_end: np.ndarray               # (N, 3, 3) orientation of the last joint frame
    dE_dp: np.ndarray | None        # (N, 3, 5J+3) per file unit: joint table then tool
    dE_dq: np.ndarray | None        # (N, 3, J) per radian of joint angle


def forward(model: Model, q: np.ndarray, jacobians: bool = True,
            vector: np.ndarray | None = None) -> Kin:
    """Ball centre E(q; p) for joint angles q (N, J) in radians.

    ``vector`` overrides the model's parameter vector (same layout), which is how the
    solver evaluates trial points without building models.
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    n, nj = q.shape
    if nj != model.n_joints:
        raise ValueError(f'expected {model.n_joints} joint angles per pose, got {nj}')
    vec = model.vector if vector is None else vector
    table = vec[:5 * nj].reshape(nj, 5)
    tool = vec[5 * nj:5 * nj + 3]
    chain = _CHAINS[model.convention]

    R = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    o = np.zeros((n, 3))
    # recorded per elementary motion: (column index or -1, kind, axis_world, origin copy)
    records = []
    for j in range(nj):
        for field, kind, ax in chain:
            val = table[j, field]
            col = 5 * j + field
            if kind == 'R':
                ang = np.full(n, val * DEG)
                if field == _TH:
                    ang = ang + q[:, j]
                if jacobians:
                    records.append((col, 'R', R[:, :, ax].copy(), o.copy(),
                                    j if field == _TH else -1))
                if field == _TH or val != 0.0:
                    R = R @ _rot(ax, ang)
            else:
                if jacobians:
                    records.append((col, 'T', R[:, :, ax].copy(), None, -1))
                if val != 0.0:
                    o = o + val * R[:, :, ax]
    E = o + np.einsum('nij,j->ni', R, tool)
    if not jacobians:
        return Kin(E, R, None, None)

    dE_dp = np.zeros((n, 3, 5 * nj + 3))
    dE_dq = np.zeros((n, 3, nj))
    for col, kind, u, org, qj in records:
        if kind == 'R':
            g = _cross(u, E - org)
            dE_dp[:, :, col] = g * DEG
            if qj >= 0:
                dE_dq[:, :, qj] = g
        else:
            dE_dp[:, :, col] = u
    dE_dp[:, :, 5 * nj:] = R                     # dE/dtool = R_end
    return Kin(E, R, dE_dp, dE_dq)


def ball_centre(model: Model, q: np.ndarray, vector: np.ndarray | None = None) -> np.ndarray:
    """E(q; p), (N, 3) mm, without Jacobians."""
    return forward(model, q, jacobians=False, vector=vector).E
