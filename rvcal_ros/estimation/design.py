"""
The whitened design of a calibration problem: its rows, their Jacobian and its hat matrix.

Shared by the fit (calibrate), the outlier test and the cross-validation, which reuse the
full fit's Jacobian rather than refit: a module of its own below all three.
"""
from __future__ import annotations

import numpy as np

from ..model import Model
from .estimator import Estimator
from .residual import Weights, rows


def svd_tall(J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Singular values and right vectors of a tall matrix, through its R factor."""
    if J.shape[0] > 2 * J.shape[1]:
        J = np.linalg.qr(J, mode='r')
    _, sv, vt = np.linalg.svd(J, full_matrices=False)
    return sv, vt


def noise_weights(model: Model, dr_dq: np.ndarray) -> Weights:
    """Return the noise model's weights (no priors) at the joint Jacobians ``dr_dq``."""
    return Weights(model, dr_dq)


def design(model: Model, q: np.ndarray, names: list[str], vector: np.ndarray | None = None,
           setup=None, values=None, est: Estimator | None = None
           ) -> tuple[np.ndarray, np.ndarray]:
    """
    Return whitened rows (N k,) and their Jacobian (N k, P) under an estimator.

    The weights at the joint Jacobians of ``vector`` (default the model's); ``est``
    None: the noise model.
    """
    idx = model.layout.indices(names)
    res = rows(model, q, vector, columns=idx, setup=setup, values=values)
    w = est.weights(model, res.dr_dq) if est is not None else noise_weights(model, res.dr_dq)
    return w.r(res.r), w.J(res.dr_dp[:, :, idx])


def projection(J: np.ndarray, est: Estimator | None, use: np.ndarray | None = None):
    """
    Return J (A^T A)^-1/2 for the data rows (the hat matrix is its outer product), and A's SVD.

    A: the data rows ``use`` (default all) with the estimator's prior rows below them.
    """
    Ju = J if use is None else J[use]
    A = est.augment(Ju) if est is not None else Ju
    sv, vt = svd_tall(A)
    keep = sv > 1e-12 * sv[0] if len(sv) else np.zeros(0, dtype=bool)
    return J @ (vt[keep].T / sv[keep]), sv, vt
