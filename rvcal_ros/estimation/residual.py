"""
The closed-loop constraint residual r_i(p) = |E(q_i; p) - D_s| - L_s and its Jacobians.

Pose i belongs to setup s = setup[i] (a placement: its pivot D_s and bar L_s); a model
with one placement has setup 0 for every pose. Columns of ``dr_dp`` follow the model's
layout (every parameter, file units); callers slice the free columns. ``dr_dq`` is per
unit of joint value (radian; metre for a prismatic joint) and gives each pose's residual
spread under encoder noise: sigma_r = |dr/dq * sigma_q|.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model import Model
from ..model.kinematics import forward


@dataclass
class Residual:
    r: np.ndarray               # (N,) mm
    dr_dp: np.ndarray | None    # (N, P) per file unit
    dr_dq: np.ndarray | None    # (N, J) mm per q unit
    E: np.ndarray               # (N, 3)


def setup_index(model: Model, n: int, setup=None) -> np.ndarray:
    """(n,) setup of each pose: None means the first (single-placement models)."""
    if setup is None:
        return np.zeros(n, dtype=int)
    s = np.asarray(setup, dtype=int).reshape(-1)
    if len(s) != n:
        raise ValueError(f'{len(s)} setup indices for {n} poses')
    return s


def residual(model: Model, q: np.ndarray, vector: np.ndarray | None = None,
             jacobians: bool = True, columns=None, setup=None) -> Residual:
    """
    Compute the ball-bar residual of each pose and its Jacobians.

    ``columns``: parameter indices whose dr_dp columns are needed (others are zero);
    None for all. dr_dq is always complete. ``setup``: (N,) setup index of each pose.
    """
    vec = model.vector if vector is None else np.asarray(vector, dtype=float)
    kin = forward(model, q, jacobians=jacobians, vector=vec)
    lay = model.layout
    s = setup_index(model, len(kin.E), setup)
    if len(lay.setups) == 1:
        D = vec[lay.pivots[0]]
        L = vec[lay.bars[0]]
    else:
        D = vec[lay.pivots][s]
        L = vec[lay.bars][s]
    diff = kin.E - D
    dist = np.linalg.norm(diff, axis=1)
    r = dist - L
    if not jacobians:
        return Residual(r, None, None, kin.E)
    u = diff / np.maximum(dist, 1e-12)[:, None]
    dr_dp, dr_dq = kin.project(u, columns)
    rows = np.arange(len(r))
    for c in range(3):
        dr_dp[rows, lay.pivots[s, c]] = -u[:, c]
    dr_dp[rows, lay.bars[s]] = -1.0
    return Residual(r, dr_dp, dr_dq, kin.E)


def pose_sigma(model: Model, dr_dq: np.ndarray, noise_deg: float | None = None) -> np.ndarray:
    """
    Residual standard deviation of each pose from joint noise (mm).

    ``noise_deg`` overrides the model's revolute-joint noise (prismatic: its noise_mm).
    """
    sq = model.q_sigma
    if noise_deg is not None:
        sq = np.where(model.prismatic, sq, np.radians(noise_deg))
    return np.maximum(np.linalg.norm(dr_dq * sq, axis=1), 1e-9)


def weighted(model: Model, q: np.ndarray, names: list[str], vector: np.ndarray | None = None,
             setup=None) -> tuple[np.ndarray, np.ndarray]:
    """Residuals r / sigma_r (N,) and their Jacobian (N, len(names)) for named parameters."""
    idx = model.layout.indices(names)
    res = residual(model, q, vector, columns=idx, setup=setup)
    sigma = pose_sigma(model, res.dr_dq)
    return res.r / sigma, res.dr_dp[:, idx] / sigma[:, None]


def project_to_loop(model: Model, q: np.ndarray, vector: np.ndarray | None = None,
                    iters: int = 6, tol: float = 1e-10, setup=None) -> np.ndarray:
    """
    Move each pose the least (in joint space) onto its setup's sphere |E - D| = L.

    Gauss-Newton on the scalar constraint: q <- q - r g / |g|^2 with g = dr/dq. Used to
    judge identifiability at a consistent point and to close simulated loops.
    """
    q = np.array(q, dtype=float, copy=True)
    for _ in range(iters):
        res = residual(model, q, vector, columns=(), setup=setup)
        if np.max(np.abs(res.r), initial=0.0) < tol:
            break
        g = res.dr_dq
        q -= (res.r / np.maximum(np.einsum('nk,nk->n', g, g), 1e-12))[:, None] * g
    return q
