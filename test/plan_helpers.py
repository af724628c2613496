"""Measures of a plan the tests judge the planner by (the planner needs none of them)."""
from pathlib import Path

import numpy as np

from rvcal_ros.estimation.residual import Weights, project_to_loop, rows
from rvcal_ros.measurement import measurement_of
from rvcal_ros.model.kinematics import forward
from rvcal_ros.planning.plan import (coverage, d_optimal, objective_from_fractions,
                                     prepare_candidates)
from rvcal_ros.planning.reachable import Loop, feasible
from rvcal_ros.yamlfile import load_yaml


def log_det(model, q, names, scale) -> float:
    """
    Return the log det of the weighted, column-scaled information matrix of poses q.

    What the D-optimal planner maximises, computed here from the rows and their noise
    weights (plus the planner's ridge of 1e-6 on the diagonal).
    """
    idx = model.layout.indices(names)
    res = rows(model, q)
    A = Weights(model, res.dr_dq).J(res.dr_dp[:, :, idx]).reshape(-1, len(idx)) / scale
    return float(np.linalg.slogdet(A.T @ A + 1e-6 * np.eye(len(idx)))[1])


def cup_usages(model, q, vector=None, setup: int = 0) -> dict:
    """Per cup of `setup`, (N,) the share of its limit each pose uses (<= 1: inside)."""
    vec = model.vector if vector is None else vector
    kin = forward(model, np.atleast_2d(q), jacobians=False, vector=vec)
    return Loop.of(model, setup, vec).usages(kin.E, kin.R_end)


def reachable_fraction(model, rng, n: int = 2000, setup: int = 0, vector=None) -> float:
    """
    Return the share of uniform joint-space draws that become reachable poses.

    Reachable once the least-motion projection onto the sphere has moved them: how tight
    the cups are (the walk does not need it to be large).
    """
    if not measurement_of(model).closed_loop:
        return 1.0
    lim = model.q_limits
    q = rng.uniform(lim[:, 0], lim[:, 1], size=(n, model.n_joints))
    q = project_to_loop(model, q, vector, iters=12, setup=np.full(n, setup))
    return float(np.mean(feasible(model, q, vector, setup=setup)))


def read_pose_set(path, model) -> np.ndarray:
    """Read a pose set ``rvcal plan`` wrote (a YAML list of {joint: deg}) back to q (rad)."""
    rows_ = load_yaml(Path(path).read_text())
    return model.q_from_file([[float(r[j]) for j in model.joint_names] for r in rows_])


def read_setup_poses(path, model) -> dict:
    """Read ``rvcal plan --poses-out`` back: {setup name: (K, J) rad}."""
    return {str(k): model.q_from_file([[float(r[j]) for j in model.joint_names] for r in v])
            for k, v in load_yaml(Path(path).read_text()).items()}


def sweep_objective(model, q, n: float = 2) -> float:
    """Eq. 13 for a (large) reachable sample q (rad) of one placement."""
    return objective_from_fractions(coverage(model, q).fraction, n)


def optimal_pose_set(model, n: int, rng, n_candidates: int = 5000) -> np.ndarray:
    """(n, J) D-optimal closed-loop poses (rad) chosen from n_candidates reachable ones."""
    cand = prepare_candidates(model, n=max(n_candidates, n), rng=rng)
    return project_to_loop(model, cand.q[d_optimal(model, cand, n)], iters=10, tol=1e-12)
