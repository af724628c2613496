"""A simulated hand-guided ball-bar session of a robot whose true geometry differs from
its model.

The true robot closes the loop at every sample: holds are closed-loop poses drawn from
the reachable set of the truth, moves are minimum-jerk joint paths between them, each
sample moved back onto the truth's sphere. What the encoders report is the truth plus,
per hold, a constant error (what a captured pose carries even after averaging) and,
per sample, white noise. A few holds can carry a gross error (the bar slipped in its
cup): the reported angles are shifted so that the loop is off by 2-4 mm.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .estimation.identifiability import analyse
from .model.kinematics import DEG
from .model import Model
from .planning.reachable import sample_reachable
from .estimation.residual import project_to_loop, residual

START_NS = 1_760_000_000 * 10**9          # a fixed epoch so sessions are reproducible


@dataclass
class SimSession:
    truth: Model
    t: np.ndarray                 # (S,) seconds from start
    q: np.ndarray                 # (S, J) reported joint angles, rad
    holds: np.ndarray             # (H, 2) sample index ranges [start, stop) of each hold
    true_poses: np.ndarray        # (H, J) truth configuration of each hold, rad
    gross: np.ndarray             # indices of holds with a gross error

    def hold_means(self) -> np.ndarray:
        """What an ideal still-window capture gives: the mean of each hold."""
        return np.array([self.q[a:b].mean(axis=0) for a, b in self.holds])


ORIGIN_DEG = 0.1            # 1-sigma of a urdf truth's origin rotations (roll, pitch, yaw)


def perturb(model: Model, rng: np.random.Generator, offset_deg: float = 0.5,
            length_mm: float = 1.0, poses: np.ndarray | None = None,
            origins: bool | None = None, origin_deg: float = ORIGIN_DEG) -> Model:
    """A 'true' robot: the model's identifiable free parameters moved at random.

    Parameters the data cannot separate (held by the identifiability analysis) keep
    their nominal value, so that a calibration can be compared with the truth one to one.

    ``origins`` (default: for urdf chains) perturbs instead every joint origin of the
    chain (x, y, z by ``length_mm``; roll, pitch, yaw by ``origin_deg``) and every
    encoder zero (by ``offset_deg``), held or not, plus the free tool and pivot: a real
    arm errs everywhere, and a calibration can then be judged only by what the data
    sees (ball-centre distances), not parameter by parameter.
    """
    if origins is None:
        origins = model.convention == 'urdf'
    values = {}
    if origins:
        for p in model.layout:
            if p.group == 'joint':
                sd = (offset_deg if p.field in ('theta_offset',) else
                      origin_deg if p.is_angle else length_mm)
            elif p.group in ('tool', 'pivot') and p.name in model.free:
                sd = length_mm
            else:
                continue
            values[p.name] = model.get(p.name) + rng.normal(0.0, sd)
        return model.with_values(values, name=f'{model.name}_truth')
    if poses is None:
        poses = sample_reachable(model, 60, np.random.default_rng(12345))
    est = analyse(model, poses).estimated
    for name in est:
        sd = offset_deg if model.is_angle(name) else length_mm
        values[name] = model.get(name) + rng.normal(0.0, sd)
    return model.with_values(values, name=f'{model.name}_truth')


def _order_nearest(q: np.ndarray) -> np.ndarray:
    """Greedy nearest-neighbour tour in joint space, as a person would move."""
    left = list(range(1, len(q)))
    order = [0]
    while left:
        d = np.linalg.norm(q[left] - q[order[-1]], axis=1)
        order.append(left.pop(int(np.argmin(d))))
    return q[order]


def _min_jerk(s: np.ndarray) -> np.ndarray:
    return 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5


def simulate_session(model: Model, n_poses: int = 50, seed: int = 0, *,
                     truth: Model | None = None, rate_hz: float = 100.0,
                     hold_s: float = 2.0, speed_deg_s: float = 30.0,
                     sample_noise_deg: float | None = None, n_gross: int = 0,
                     gross_mm: tuple[float, float] = (2.0, 4.0),
                     return_to_start: bool = False) -> SimSession:
    rng = np.random.default_rng(seed)
    if truth is None:
        truth = perturb(model, rng)
    poses = _order_nearest(sample_reachable(truth, n_poses, rng))
    sig_s = (model.noise_deg if sample_noise_deg is None else sample_noise_deg) * DEG
    n_avg = max(int(hold_s * rate_hz * 0.5), 1)
    sig_h = np.sqrt(max((model.noise_deg * DEG) ** 2 - sig_s ** 2 / n_avg, 0.0))
    gross = np.sort(rng.choice(n_poses, size=n_gross, replace=False)) if n_gross else \
        np.zeros(0, dtype=int)
    # a slipped bar: that hold sits off the sphere by 2-4 mm; moves blend into it
    offsets = np.zeros_like(poses)
    for h in gross:
        g = residual(truth, poses[h][None]).dr_dq[0]
        mm = rng.uniform(*gross_mm) * rng.choice([-1.0, 1.0])
        offsets[h] = g * mm / float(g @ g)
    dt = 1.0 / rate_hz

    def move(a: int, b: int) -> np.ndarray:
        """Samples strictly between hold a and hold b, on the truth's loop."""
        dist = np.max(np.abs(poses[b] - poses[a])) / DEG
        n_move = max(int(np.ceil(max(dist / speed_deg_s, 1.0) * rate_hz)), 2)
        s = _min_jerk(np.linspace(0, 1, n_move + 1)[1:-1])[:, None]
        path = project_to_loop(truth, poses[a] + s * (poses[b] - poses[a]), iters=8)
        path += (1 - s) * offsets[a] + s * offsets[b]
        return path + rng.normal(0, sig_s, path.shape)

    chunks, holds = [], []
    count = 0
    for h, target in enumerate(poses):
        if h > 0:
            chunks.append(move(h - 1, h))
            count += len(chunks[-1])
        n_hold = max(int(hold_s * rate_hz), 2)
        err = rng.normal(0, sig_h, model.n_joints)
        hold = target + offsets[h] + err + rng.normal(0, sig_s, (n_hold, model.n_joints))
        chunks.append(hold)
        holds.append((count, count + n_hold))
        count += n_hold
    if return_to_start and n_poses > 1:
        chunks.append(move(n_poses - 1, 0))     # so that a looped session has no jump
    q = np.concatenate(chunks)
    t = np.arange(len(q)) * dt
    return SimSession(truth, t, q, np.array(holds), poses, gross)


def write_session(sim: SimSession, model: Model, out, topic: str = '/joint_states') -> None:
    """Write the stream as a rosbag2-compatible MCAP (a bag folder, or a .mcap file)."""
    from .bag import SessionWriter
    from .cdr import encode_joint_state
    names = list(model.joint_names)
    with SessionWriter(out, metadata={'rvcal_model': {'yaml': model.to_yaml()}}) as w:
        w.add_topic(topic, 'sensor_msgs/msg/JointState', qos='reliable_volatile')
        for i in range(len(sim.t)):
            stamp = START_NS + int(round(sim.t[i] * 1e9))
            w.write(topic, encode_joint_state(stamp, names, sim.q[i]), stamp, stamp)
