"""
The rows of every pose under the model's measurement, their Jacobians and their weights.

More in docs/modules.md, ``rvcal_ros/estimation/residual.py``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..measurement import Rows, measurement_of, setup_index
from ..measurement import project_to_loop as _ballbar_projection
from ..model import Model

__all__ = ['Residual', 'Rows', 'Weights', 'consistent', 'pose_sigma', 'project_to_loop',
           'residual', 'rows', 'setup_index', 'weighted']


@dataclass
class Residual:
    r: np.ndarray               # (N,) mm
    dr_dp: np.ndarray | None    # (N, P) per file unit
    dr_dq: np.ndarray | None    # (N, J) mm per q unit
    E: np.ndarray               # (N, 3)


def rows(model: Model, q: np.ndarray, vector: np.ndarray | None = None,
         jacobians: bool = True, columns=None, setup=None, values=None) -> Rows:
    """
    Compute the rows of every pose (N, k) under the model's measurement, and their Jacobians.

    ``columns``: parameter indices whose dr_dp columns are needed (the others are not
    computed: zero, or whatever a type fills cheaply); None for all. dr_dq is always
    complete. ``setup``: (N,) setup index of each pose;
    ``values``: (N, k) what the instrument measured (None: the model's own prediction,
    for uses that need only the Jacobians).
    """
    vec = model.vector if vector is None else np.asarray(vector, dtype=float)
    return measurement_of(model).rows(model, q, setup, values, vec, jacobians, columns)


def residual(model: Model, q: np.ndarray, vector: np.ndarray | None = None,
             jacobians: bool = True, columns=None, setup=None, values=None) -> Residual:
    """
    Compute the residual of each pose and its Jacobians (one row per pose).

    For instruments with one row per pose (a ball-bar, a distance); a point instrument's
    three rows are :func:`rows`. Arguments as :func:`rows`.
    """
    kind = measurement_of(model)
    if kind.k != 1:
        raise ValueError(f'a {kind.name} measurement gives {kind.k} rows per pose: use rows()')
    vec = model.vector if vector is None else np.asarray(vector, dtype=float)
    res = kind.rows(model, q, setup, values, vec, jacobians, columns)
    if not jacobians:
        return Residual(res.r[:, 0], None, None, res.E)
    return Residual(res.r[:, 0], res.dr_dp[:, 0, :], res.dr_dq[:, 0, :], res.E)


def _q_sigma(model: Model, noise_deg: float | None) -> np.ndarray:
    sq = model.q_sigma
    if noise_deg is not None:
        sq = np.where(model.prismatic, sq, np.radians(noise_deg))
    return sq


def pose_sigma(model: Model, dr_dq: np.ndarray, noise_deg: float | None = None,
               sigma_mm: float | None = None) -> np.ndarray:
    """
    Residual standard deviation of each pose of a one-row instrument (mm).

    ``dr_dq`` (N, J); ``noise_deg`` overrides the model's revolute-joint noise
    (prismatic: its noise_mm); ``sigma_mm`` the instrument's own (default: the model's).
    """
    sq = _q_sigma(model, noise_deg)
    sm = measurement_of(model).sigma_mm(model) if sigma_mm is None else float(sigma_mm)
    if sm == 0.0:
        return np.maximum(np.linalg.norm(dr_dq * sq, axis=1), 1e-9)
    return np.maximum(np.sqrt(np.sum((dr_dq * sq) ** 2, axis=1) + sm * sm), 1e-9)


class Weights:
    """
    The whitening of every pose's rows, fixed at one set of joint Jacobians.

    ``dr_dq`` (N, k, J). One row per pose: ``sigma`` (N,) and rows divided by it; k rows:
    ``Linv`` (N, k, k), the inverse Cholesky factor of each pose's covariance C_i, and
    rows multiplied by it. ``noise_deg``/``sigma_mm`` override the model's noise;
    ``scale`` multiplies the noise model's 1-sigma and ``floor_mm`` adds an unexplained
    1-sigma to every row (C_i -> scale^2 C_i + floor^2 I).
    """

    def __init__(self, model: Model, dr_dq: np.ndarray, noise_deg: float | None = None,
                 sigma_mm: float | None = None, scale: float = 1.0, floor_mm: float = 0.0):
        self.k = dr_dq.shape[1]
        if self.k == 1:
            sig = pose_sigma(model, dr_dq[:, 0, :], noise_deg, sigma_mm)
            self.sigma = np.sqrt((scale * sig) ** 2 + floor_mm ** 2) if (
                scale != 1.0 or floor_mm) else sig
            self.Linv = None
            return
        sq = _q_sigma(model, noise_deg)
        sm = measurement_of(model).sigma_mm(model) if sigma_mm is None else float(sigma_mm)
        G = dr_dq * sq
        C = G @ G.transpose(0, 2, 1) + (sm * sm + 1e-18) * np.eye(self.k)
        if scale != 1.0 or floor_mm:
            C = scale ** 2 * C + floor_mm ** 2 * np.eye(self.k)
        self.C = C
        self.Linv = np.linalg.inv(np.linalg.cholesky(C))
        self.sigma = np.sqrt(np.trace(C, axis1=1, axis2=2) / self.k)   # per-row RMS

    def noise_variances(self) -> np.ndarray:
        """Return each pose's row covariance (N, k, k), or its variance (N, 1, 1)."""
        if self.Linv is None:
            return (self.sigma ** 2)[:, None, None]
        return self.C

    def take(self, idx) -> 'Weights':
        """Return the weights of some poses."""
        out = object.__new__(Weights)
        out.k, out.sigma = self.k, self.sigma[idx]
        out.Linv = None if self.Linv is None else self.Linv[idx]
        if self.Linv is not None:
            out.C = self.C[idx]
        return out

    def scaled(self, factor: float) -> 'Weights':
        """Return these weights for noise `factor` times as large."""
        out = self.take(slice(None))
        out.sigma = self.sigma * factor
        if self.Linv is not None:
            out.Linv = self.Linv / factor
            out.C = self.C * factor ** 2
        return out

    def r(self, r: np.ndarray) -> np.ndarray:
        """Return the whitened residuals (N k,) of the rows (N, k), pose by pose."""
        if self.Linv is None:
            return r[:, 0] / self.sigma
        return np.einsum('nij,nj->ni', self.Linv, r).reshape(-1)

    def J(self, dr_dp: np.ndarray) -> np.ndarray:
        """Whitened Jacobian (N k, P) of rows' Jacobian dr_dp (N, k, P)."""
        if self.Linv is None:
            return dr_dp[:, 0, :] / self.sigma[:, None]
        n, k, m = dr_dp.shape
        return np.einsum('nij,njp->nip', self.Linv, dr_dp).reshape(n * k, m)

    def unwhiten(self, rw: np.ndarray) -> np.ndarray:
        """Return rows in mm (N, k) from whitened residuals (N k,)."""
        if self.Linv is None:
            return (rw * self.sigma)[:, None]
        L = np.linalg.inv(self.Linv)
        return np.einsum('nij,nj->ni', L, rw.reshape(-1, self.k))


def weighted(model: Model, q: np.ndarray, names: list[str], vector: np.ndarray | None = None,
             setup=None, values=None, scale: float = 1.0, floor_mm: float = 0.0
             ) -> tuple[np.ndarray, np.ndarray]:
    """
    Whitened rows (N k,) and their Jacobian (N k, len(names)) for named parameters.

    Pose-major: the k rows of pose i are rows i k .. i k + k - 1. ``scale``, ``floor_mm``
    as :class:`Weights` (default: the noise model).
    """
    idx = model.layout.indices(names)
    res = rows(model, q, vector, columns=idx, setup=setup, values=values)
    w = Weights(model, res.dr_dq, scale=scale, floor_mm=floor_mm)
    return w.r(res.r), w.J(res.dr_dp[:, :, idx])


def project_to_loop(model: Model, q: np.ndarray, vector: np.ndarray | None = None,
                    iters: int = 6, tol: float = 1e-10, setup=None) -> np.ndarray:
    """
    Move each pose the least (in joint space) onto its setup's sphere |E - D| = L.

    Gauss-Newton on the scalar constraint: q <- q - r g / |g|^2 with g = dr/dq. Used to
    judge identifiability at a consistent point and to close simulated loops. Only a
    closed-loop instrument (a fixed ball-bar) constrains the poses: for any other, the
    poses are returned as they are.
    """
    if not measurement_of(model).closed_loop:
        return np.array(q, dtype=float, copy=True)
    return _ballbar_projection(model, q, vector, iters, tol, setup)


def consistent(model: Model, q: np.ndarray, vector: np.ndarray | None = None, setup=None,
               values=None) -> tuple[np.ndarray, np.ndarray | None]:
    """
    Return poses and values at which every residual is zero (a consistent point).

    A fixed ball-bar: the poses moved onto their spheres; an instrument that measures:
    the poses kept, the values replaced by the model's prediction.
    """
    return measurement_of(model).consistent(model, q, setup, values, vector)
