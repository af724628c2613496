"""
Design criteria: what a set of poses at the model's placements is worth.

The predicted 1-sigma distance error between ball centres, RMS over the pose pairs of a
workspace (:class:`DistanceCriterion`, :func:`distance_rms`, :func:`design_rms`; see
:mod:`rvcal_ros.planning.placements` for the derivation), its counterpart for another
instrument's accuracy quantity (:class:`QuantityCriterion`), and the information blocks
of a placement's poses they are computed from. The searches (:mod:`.plan`: one
placement; :mod:`.placements`: several) and the pose files (:mod:`.posefiles`) build on
this module; it imports neither.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..estimation.accuracy import distance_rows
from ..estimation.residual import pose_sigma, residual
from ..measurement import measurement_of
from ..model import Model, model_from_dict
from ..errors import ModelError

CANDIDATE_POSES = 160             # reachable sample per candidate placement
WORKSPACE_POSES = 240             # default workspace: this many poses over the candidates
NULL_RTOL = 1e-10                 # eigenvalues below this x the largest are null


def robot_names(model: Model) -> list[str]:
    """Free parameters of the robot itself (chain and tool): what every setup shares."""
    return [n for n in model.free if model.layout.param(n).group in ('joint', 'tool')]


def pivot_fields(model: Model) -> list[str]:
    """Which of x, y, z of a pivot are free (in any setup of the model)."""
    fields = {model.layout.param(n).field for n in model.free
              if model.layout.param(n).group == 'pivot'}
    return [c for c in 'xyz' if c in fields]


class DistanceCriterion:
    """M = mean over pose pairs of a_ij a_ij^T, for the robot's free parameters."""

    def __init__(self, model: Model, q_workspace: np.ndarray, names: list[str] | None = None,
                 max_poses: int = WORKSPACE_POSES):
        q = np.atleast_2d(np.asarray(q_workspace, dtype=float))
        if len(q) < 2:
            raise ModelError('a workspace needs at least two poses')
        if len(q) > max_poses:
            q = q[np.linspace(0, len(q) - 1, max_poses).astype(int)]
        self.names = robot_names(model) if names is None else list(names)
        self.q = q
        A = distance_rows(model, q, self.names)[0]
        self.M = A.T @ A / len(A)
        self.pairs = len(A)


def _pinv_trace(info: np.ndarray, M: np.ndarray) -> float:
    """
    Return trace(pinv(info)[:m, :m] M) for the leading m = len(M) parameters.

    inf when a null direction of info moves a distance.
    """
    m = len(M)
    d = np.sqrt(np.maximum(np.diag(info), 0.0))
    d = np.where(d > 0, d, 1.0)
    Is = info / np.outer(d, d)
    w, V = np.linalg.eigh(Is)
    keep = w > NULL_RTOL * max(w[-1], 1e-300)
    Ms = M / np.outer(d[:m], d[:m])
    null = V[:m, ~keep]
    if null.size and np.trace(null.T @ Ms @ null) > 1e-9 * max(np.trace(Ms), 1e-300):
        return math.inf
    Vk = V[:m, keep] / np.sqrt(w[keep])
    return float(np.sum((Ms @ Vk) * Vk))


def distance_rms(info: np.ndarray, M: np.ndarray) -> float:
    """
    Return the predicted RMS distance error (mm) of the information matrix info.

    info: robot parameters first, in the order of M; the RMS is over M's workspace.
    """
    t = _pinv_trace(info, M)
    return math.sqrt(max(t, 0.0)) if math.isfinite(t) else math.inf


@dataclass
class Candidate:
    pivot: np.ndarray                 # (3,) mm, base frame
    bar: float                        # mm
    bar_name: str
    q: np.ndarray                     # (n, J) reachable sample, rad
    R: np.ndarray | None = None       # (n, Pr) weighted rows, robot parameters
    V: np.ndarray | None = None       # (n, F) weighted rows, this pivot's free fields
    setup_name: str = ''              # a setup of the model this placement is, if any

    def info(self, k: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Blocks of the information of k poses drawn at random from the sample."""
        s = k / len(self.q)
        return s * self.R.T @ self.R, s * self.R.T @ self.V, s * self.V.T @ self.V


def placement_model(model: Model, pivot, bar: float) -> Model:
    """Return a single-placement view of `model` at (pivot, bar): what rows are computed on."""
    d = model.to_dict()
    for k in ('setups', 'bars'):
        d.pop(k, None)
    d['pivot'] = {c: float(v) for c, v in zip('xyz', pivot)}
    d['bar_length'] = float(bar)
    d['free'] = robot_names(model) + [f'pivot.{c}' for c in pivot_fields(model)]
    d['uncertainty'] = {}
    d.pop('cups', None)
    m = model_from_dict(d, f'{model.name} placement')
    m.cups = dict(model.cups_of(0))
    return m


_TEMPLATES: dict = {}              # the last few models' placement views (candidate_rows)


def _placement_template(model: Model):
    """
    Return the single-placement view of `model` rows are computed on, built once per model.

    (view, robot names, column indices of robot and pivot fields, pivot slots, bar slot):
    a candidate placement is the view with its pivot and bar put in the parameter vector,
    so that the advice's tens of candidates build no model each. Keyed by the model's
    identity, parameter vector and free set (a model changed in place gets a new view).
    """
    key = (id(model), np.asarray(model.vector, dtype=float).tobytes(), tuple(model.free))
    hit = _TEMPLATES.get(key)
    if hit is not None and hit[0] is model:
        return hit[1]
    m = placement_model(model, model.pivot_of(0), model.bar_of(0))
    rn = robot_names(model)
    idx = m.layout.indices(rn + [f'pivot.{c}' for c in pivot_fields(model)])
    s = m.layout.setups[0]
    out = (m, rn, idx, np.asarray(s.pivot), s.bar)
    if len(_TEMPLATES) >= 8:
        _TEMPLATES.pop(next(iter(_TEMPLATES)))
    _TEMPLATES[key] = (model, out)
    return out


def candidate_rows(model: Model, cand: Candidate) -> Candidate:
    """Weighted Jacobian rows (model noise) of the candidate's sample."""
    m, rn, idx, pivot_slots, bar_slot = _placement_template(model)
    vec = np.array(m.vector, dtype=float)
    vec[pivot_slots] = [float(v) for v in cand.pivot]
    vec[bar_slot] = float(cand.bar)
    res = residual(m, cand.q, vector=vec, columns=idx)
    J = res.dr_dp[:, idx] / pose_sigma(m, res.dr_dq)[:, None]
    cand.R, cand.V = J[:, :len(rn)], J[:, len(rn):]
    return cand


def assemble(blocks: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> np.ndarray:
    """Information over [robot | pivot 1 | pivot 2 | ...] from per-setup blocks."""
    pr = blocks[0][0].shape[0]
    f = blocks[0][2].shape[0]
    n = pr + f * len(blocks)
    info = np.zeros((n, n))
    for k, (rr, rv, vv) in enumerate(blocks):
        a = pr + f * k
        info[:pr, :pr] += rr
        info[:pr, a:a + f] = rv
        info[a:a + f, :pr] = rv.T
        info[a:a + f, a:a + f] = vv
    return info


def captured_blocks(model: Model, q: np.ndarray, setup: np.ndarray, sigma_scale: float = 1.0
                    ) -> tuple[list[tuple], list[int], list[np.ndarray]]:
    """
    Return the information blocks of captured poses per setup of `model`.

    Only setups with poses; also the setup indices, and each one's rows. ``sigma_scale``
    scales the noise.
    """
    blocks, used, rows = [], [], []
    setup = np.zeros(len(q), dtype=int) if setup is None else np.asarray(setup, dtype=int)
    for k in range(model.n_setups):
        sel = setup == k
        if not sel.any():
            continue
        c = candidate_rows(model, Candidate(model.pivot_of(k), model.bar_of(k),
                                            model.setups[k].bar, q[sel]))
        f = 1.0 / max(sigma_scale, 1e-12)
        c.R, c.V = c.R * f, c.V * f
        blocks.append(c.info(len(c.q)))
        used.append(k)
        rows.append(c)
    return blocks, used, rows


class QuantityCriterion:
    """M = mean over the elements of the instrument's accuracy quantity of A^T A."""

    def __init__(self, model: Model, q_workspace: np.ndarray, names: list[str],
                 max_poses: int = WORKSPACE_POSES):
        q = np.atleast_2d(np.asarray(q_workspace, dtype=float))
        if len(q) > max_poses:
            q = q[np.linspace(0, len(q) - 1, max_poses).astype(int)]
        self.names, self.q = list(names), q
        A, _ = measurement_of(model).accuracy_rows(model, q, self.names)
        self.M = np.einsum('ndp,ndq->pq', A, A) / len(A)
        self.pairs = len(A)


def design_rms(model: Model, q: np.ndarray, setup: np.ndarray | None, crit: DistanceCriterion
               ) -> float:
    """
    Return the predicted distance RMS (first order, model noise) of poses q.

    Poses q of the model's setups, over the criterion's workspace.
    """
    blocks = captured_blocks(model, q, setup)[0]
    return distance_rms(assemble(blocks), crit.M) if blocks else math.inf
