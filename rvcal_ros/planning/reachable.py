"""The closed-loop reachable set: joint configurations a model can take with the bar on.

A configuration is reachable when the ball centre E lies on the sphere |E - D| = L,
every joint is within its limits, and the bar direction is within each ball cup's tilt
limit (when the model gives ``cups``). Samples are drawn uniformly within the joint
limits and moved onto the loop by the least joint motion (:func:`project_to_loop`).

Twist of a ball joint about the bar is not checked: the bar spins freely about its own
axis, so a twist at one end is taken up by the bar.
"""
from __future__ import annotations

import numpy as np

from ..model import Model, ModelError
from ..model.kinematics import forward
from ..estimation.residual import project_to_loop, residual


def cup_tilts_deg(model: Model, q: np.ndarray, vector: np.ndarray | None = None,
                  setup: int = 0) -> dict[str, np.ndarray]:
    """Angle (deg) between the bar and each cup's axis, per pose (poses of one setup)."""
    vec = model.vector if vector is None else vector
    kin = forward(model, q, jacobians=False, vector=vec)
    D = vec[model.layout.setups[setup].pivot]
    bar = D - kin.E                                   # from E towards D
    bar /= np.maximum(np.linalg.norm(bar, axis=1), 1e-12)[:, None]
    out = {}
    cups = model.cups_of(setup)
    if 'tool' in cups and cups['tool'].axis is not None:
        ax_world = np.einsum('nij,j->ni', kin.R_end, cups['tool'].axis)
        out['tool'] = np.degrees(np.arccos(np.clip(np.sum(ax_world * bar, 1), -1, 1)))
    if 'pivot' in cups and cups['pivot'].axis is not None:
        ax = cups['pivot'].axis
        out['pivot'] = np.degrees(np.arccos(np.clip(-bar @ ax, -1, 1)))
    return out


def feasible(model: Model, q: np.ndarray, vector: np.ndarray | None = None,
             tol_mm: float = 1e-6, setup: int = 0) -> np.ndarray:
    """Boolean mask: pose closes the loop of `setup`, is within joint and cup limits."""
    q = np.atleast_2d(q)
    ok = np.abs(residual(model, q, vector, jacobians=False,
                         setup=np.full(len(q), setup)).r) < tol_mm
    lim = model.q_limits
    ok &= np.all((q >= lim[:, 0]) & (q <= lim[:, 1]), axis=1)
    cups = model.cups_of(setup)
    for name, tilt in cup_tilts_deg(model, q, vector, setup).items():
        ok &= tilt <= cups[name].tilt_deg
    return ok


def sample_reachable(model: Model, n: int, rng: np.random.Generator,
                     vector: np.ndarray | None = None, max_batches: int = 200,
                     batch: int = 4000, setup: int = 0) -> np.ndarray:
    """n reachable configurations of `setup` (q units), uniform draws projected onto
    the loop."""
    lim = model.q_limits
    found: list[np.ndarray] = []
    count = 0
    for _ in range(max_batches):
        q = rng.uniform(lim[:, 0], lim[:, 1], size=(batch, model.n_joints))
        S = np.full(batch, setup)
        q = project_to_loop(model, q, vector, iters=12, setup=S)
        good = q[feasible(model, q, vector, setup=setup)]
        found.append(good)
        count += len(good)
        if count >= n:
            break
    allq = np.concatenate(found) if found else np.zeros((0, model.n_joints))
    if len(allq) < n:
        raise ModelError(f'could find only {len(allq)} of {n} closed-loop poses for model '
                         f'{model.name!r}: check pivot, bar_length, limits and cups')
    return allq[:n]
