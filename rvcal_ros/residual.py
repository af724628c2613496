"""The closed-loop constraint residual r_i(p) = |E(q_i; p) - D| - L and its Jacobians.

Columns of ``dr_dp`` follow :meth:`Model.param_names` (every parameter, file units);
callers slice the free columns. ``dr_dq`` is per radian of joint angle, and gives each
pose's residual spread under encoder noise: sigma_r = |dr/dq| * sigma_q.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kinematics import DEG, forward
from .model import Model


@dataclass
class Residual:
    r: np.ndarray               # (N,) mm
    dr_dp: np.ndarray | None    # (N, P) per file unit
    dr_dq: np.ndarray | None    # (N, J) mm per rad
    E: np.ndarray               # (N, 3)


def residual(model: Model, q: np.ndarray, vector: np.ndarray | None = None,
             jacobians: bool = True, columns=None) -> Residual:
    """``columns``: parameter indices whose dr_dp columns are needed (others are zero);
    None for all. dr_dq is always complete."""
    vec = model.vector if vector is None else np.asarray(vector, dtype=float)
    nj = model.n_joints
    kin = forward(model, q, jacobians=jacobians, vector=vec)
    D = vec[5 * nj + 3:5 * nj + 6]
    L = vec[5 * nj + 6]
    diff = kin.E - D
    dist = np.linalg.norm(diff, axis=1)
    r = dist - L
    if not jacobians:
        return Residual(r, None, None, kin.E)
    u = diff / np.maximum(dist, 1e-12)[:, None]
    dp, dr_dq = kin.project(u, columns)
    dr_dp = np.empty((len(r), 5 * nj + 7))
    dr_dp[:, :5 * nj + 3] = dp
    dr_dp[:, 5 * nj + 3:5 * nj + 6] = -u
    dr_dp[:, 5 * nj + 6] = -1.0
    return Residual(r, dr_dp, dr_dq, kin.E)


def pose_sigma(model: Model, dr_dq: np.ndarray, noise_deg: float | None = None) -> np.ndarray:
    """Residual standard deviation of each pose from joint-angle noise (mm)."""
    s = (model.noise_deg if noise_deg is None else noise_deg) * DEG
    return np.maximum(np.linalg.norm(dr_dq, axis=1) * s, 1e-9)


def weighted(model: Model, q: np.ndarray, names: list[str], vector: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
    """Residuals r / sigma_r (N,) and their Jacobian (N, len(names)) for named parameters."""
    idx = [model.index(n) for n in names]
    res = residual(model, q, vector, columns=idx)
    sigma = pose_sigma(model, res.dr_dq)
    return res.r / sigma, res.dr_dp[:, idx] / sigma[:, None]


def project_to_loop(model: Model, q: np.ndarray, vector: np.ndarray | None = None,
                    iters: int = 6, tol: float = 1e-10) -> np.ndarray:
    """Move each pose the least (in joint space) onto the model's sphere |E - D| = L.

    Gauss-Newton on the scalar constraint: q <- q - r g / |g|^2 with g = dr/dq. Used to
    judge identifiability at a consistent point and to close simulated loops.
    """
    q = np.array(q, dtype=float, copy=True)
    for _ in range(iters):
        res = residual(model, q, vector, columns=())
        if np.max(np.abs(res.r)) < tol:
            break
        g = res.dr_dq
        q -= (res.r / np.maximum(np.einsum('nk,nk->n', g, g), 1e-12))[:, None] * g
    return q
