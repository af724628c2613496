"""
A simulated hand-guided session of a robot whose geometry differs from its model.

More in docs/modules.md, ``rvcal_ros/simulate.py``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import SimulationError
from .estimation.identifiability import analyse
from .measurement import measurement_of
from .model.kinematics import DEG
from .model import Model
from .model.robot import with_approach
from .planning.reachable import feasible, sample_reachable, seed_feasible
from .estimation.residual import project_to_loop, residual, rows

START_NS = 1_760_000_000 * 10**9          # a fixed epoch so sessions are reproducible


@dataclass
class SimSession:
    truth: Model
    t: np.ndarray                 # (S,) seconds from start
    q: np.ndarray                 # (S, J) reported joint angles, rad
    holds: np.ndarray             # (H, 2) sample index ranges [start, stop) of each hold
    true_poses: np.ndarray        # (H, J) truth configuration of each hold, rad
    gross: np.ndarray             # indices of holds with a gross error
    setup: np.ndarray | None = None       # (H,) setup index of each hold
    true_q: np.ndarray | None = None      # (S, J) the true path (no encoder noise), rad
    on_loop: np.ndarray | None = None     # (S,) setup whose loop a sample is on, -1: none
    values: np.ndarray | None = None      # (H, k) what the instrument measured per hold
    reported_poses: np.ndarray | None = None   # (H, J) encoder values at each hold, no noise
    unmodelled: 'Unmodelled | None' = None

    @property
    def hold_setup(self) -> np.ndarray:
        return np.zeros(len(self.holds), dtype=int) if self.setup is None else self.setup

    def hold_means(self) -> np.ndarray:
        """Return what an ideal still-window capture gives: the mean of each hold."""
        return np.array([self.q[a:b].mean(axis=0) for a, b in self.holds])


ORIGIN_DEG = 0.1            # 1-sigma of a urdf truth's origin rotations (roll, pitch, yaw)
POINT_MASS_KG = 2.0         # a simulated link without a mass model: a point mass per joint


@dataclass(frozen=True)
class Unmodelled:
    """Errors a simulated truth has and the estimator does not model (module text)."""

    backlash_deg: float = 0.0       # free play of every revolute joint (deg)
    compliance: float = 0.0         # deg/(N m) of every revolute joint under gravity
    bent_link_deg: float = 0.0      # the default bent link's twist (deg)
    bent_link: tuple = ()           # ((parameter name, added value), ...) instead

    @property
    def any(self) -> bool:
        return bool(self.backlash_deg or self.compliance or self.bent_link_deg
                    or self.bent_link)

    def describe(self) -> str:
        out = []
        if self.backlash_deg:
            out.append(f'backlash {self.backlash_deg:g} deg')
        if self.compliance:
            out.append(f'compliance {self.compliance:g} deg/(N m)')
        if self.bent_link_deg:
            out.append(f'bent link {self.bent_link_deg:g} deg')
        out += [f'{n} {v:+g}' for n, v in self.bent_link]
        return ', '.join(out)


def parse_bent_link(text: str) -> tuple[float, tuple]:
    """
    Read ``--bent-link``: a twist in degrees (the default link), or NAME=VALUE[,NAME=VALUE].

    Returns (degrees, ((name, value), ...)); refuses what is neither.
    """
    text = str(text).strip()
    if not text:
        return 0.0, ()
    try:
        return float(text), ()
    except ValueError:
        pass
    out = []
    for part in text.split(','):
        name, eq, value = part.partition('=')
        try:
            out.append((name.strip(), float(value)))
        except ValueError:
            eq = ''
        if not eq or not name.strip():
            raise SimulationError(f'--bent-link takes a twist in degrees or NAME=VALUE '
                                  f'(a parameter that is not free, file units), got {part!r}')
    return 0.0, tuple(out)


def default_bent_link(model: Model) -> str:
    """
    Return the parameter a default bent link twists: a non-free beta near the chain's middle.

    dh/mdh chains only (Hayati's beta: a twist about the link's y axis that the free set
    does not calibrate); a urdf chain names its own (``NAME=VALUE``).
    """
    if model.convention == 'urdf':
        raise SimulationError('a urdf chain has no parameter the convention leaves out: give '
                              'the bent link as NAME=VALUE of an origin parameter that is not '
                              'free (with free: auto every origin is free, and a bent link '
                              'would be calibrated)')
    names = model.joint_names
    order = sorted(range(len(names)), key=lambda i: abs(i - (len(names) - 1) / 2))
    for i in order:
        p = f'{names[i]}.beta'
        if p not in model.free:
            return p
    raise SimulationError('every beta of the chain is free: a bent link would be calibrated; '
                          'give --bent-link NAME=VALUE of a parameter that is not free')


def point_mass_bodies(model: Model) -> dict:
    """Return a compliance block's bodies: a point mass at each joint's frame, one at the tool."""
    out = {}
    names = model.joint_names
    for i, n in enumerate(names):
        com = [float(x) for x in model.tool] if i == len(names) - 1 else [0.0, 0.0, 0.0]
        out[n] = {'mass': POINT_MASS_KG * (2.0 if i == len(names) - 1 else 1.0), 'com': com}
    return out


def _bodies(model: Model) -> dict:
    """Return the bodies a simulated compliance uses (see docs/modules.md)."""
    if model.compliance is not None:
        c = model.compliance
        return {n: {'mass': float(m), 'com': [float(x) for x in com]}
                for n, m, com in zip(c.segments, c.mass, c.com) if m > 0}
    if model.convention == 'urdf' and model.urdf and model.urdf.get('source'):
        from pathlib import Path
        from .model.urdf import chain_bodies, chain_of, parse_urdf
        src = Path(model.urdf['source'])
        if src.is_file():
            doc = parse_urdf(src.read_bytes(), str(src))
            bodies = chain_bodies(doc, chain_of(doc, model.urdf['base'], model.urdf['tip']))
            if bodies:
                return bodies
    return point_mass_bodies(model)


def with_unmodelled(model: Model, truth: Model, un: Unmodelled) -> Model:
    """
    Return the truth with the compliance and bent link of ``un`` (backlash is per hold).

    The model's free set decides what a bent link may touch: only a parameter that is not
    free (else it would be calibrated, not unmodelled).
    """
    if not (un.compliance or un.bent_link_deg or un.bent_link):
        return truth
    d = truth.to_dict()
    if un.compliance:
        revolute = [j.name for j in truth.moving if not j.prismatic]
        comp = d.get('compliance') or {'gravity': [0.0, 0.0, -9.81], 'bodies': _bodies(model)}
        comp['joints'] = {j: float(un.compliance) for j in revolute}
        d['compliance'] = comp
    bent = list(un.bent_link)
    if un.bent_link_deg:
        bent.append((default_bent_link(model), float(un.bent_link_deg)))
    out = _from_dict(d, truth)
    values = {}
    for name, add in bent:
        if name not in out.layout:
            raise SimulationError(f'--bent-link: {name!r} is not a parameter of model '
                                  f'{model.name!r}')
        if name in model.free:
            raise SimulationError(f'--bent-link: {name} is free: the calibration would '
                                  f'estimate it (a bent link is what the model cannot)')
        values[name] = out.get(name) + add
    return out.with_values(values, name=truth.name) if values else out


def _from_dict(d: dict, like: Model) -> Model:
    from .model import model_from_dict
    m = model_from_dict(d, f'{like.name}.yaml')
    m.urdf = like.urdf
    return m


def backlash_offsets(model: Model, poses: np.ndarray, backlash_deg: float,
                     rng: np.random.Generator) -> np.ndarray:
    """
    Return what each hold's encoders read beyond its link angles: +-b/2 per revolute joint.

    The sign is that of the joint's last motion into the hold (poses in the order
    visited); the first hold's is drawn at random. Prismatic joints: none.
    """
    if not backlash_deg or not len(poses):
        return np.zeros_like(poses)
    half = 0.5 * backlash_deg * DEG
    s = np.sign(np.diff(poses, axis=0))
    first = rng.choice([-1.0, 1.0], size=(1, poses.shape[1]))
    s = np.vstack([first, s])
    for h in range(1, len(s)):           # a joint that did not move keeps its direction
        s[h] = np.where(s[h] == 0, s[h - 1], s[h])
    return np.where(model.prismatic[None, :], 0.0, s * half)


def perturb(model: Model, rng: np.random.Generator, offset_deg: float = 0.5,
            length_mm: float = 1.0, poses: np.ndarray | None = None,
            origins: bool | None = None, origin_deg: float = ORIGIN_DEG,
            setup: np.ndarray | None = None) -> Model:
    """
    Make a 'true' robot: the model's identifiable free parameters moved at random.

    Parameters the data cannot separate (held by the identifiability analysis) keep
    their nominal value, so that a calibration can be compared with the truth one to one.

    ``origins`` (default: for urdf chains) perturbs instead every joint origin of the
    chain (x, y, z by ``length_mm``; roll, pitch, yaw by ``origin_deg``) and every
    encoder zero (by ``offset_deg``), held or not, plus the free tool and pivot: a real
    arm errs everywhere, and a calibration can then be judged only by what the data
    sees (ball-centre distances), not parameter by parameter.
    With several setups the analysis sees poses of every setup.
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
        return measurement_of(model).true_instrument(
            model, model.with_values(values, name=f'{model.name}_truth'), rng)
    if poses is None:
        r = np.random.default_rng(12345)
        per = max(60 // model.n_setups, 30) if model.n_setups > 1 else 60
        poses = np.concatenate([sample_reachable(model, per, r, setup=k)
                                for k in range(model.n_setups)])
        setup = np.repeat(np.arange(model.n_setups), per)
    est = analyse(model, poses, setup=setup).estimated
    values = {}
    for name in est:
        sd = offset_deg if model.is_angle(name) else length_mm
        values[name] = model.get(name) + rng.normal(0.0, sd)
    return measurement_of(model).true_instrument(
        model, model.with_values(values, name=f'{model.name}_truth'), rng)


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


def _segment_ok(truth: Model, a: np.ndarray, b: np.ndarray, setup: int, n: int = 24) -> bool:
    s = np.linspace(0, 1, n)[1:-1, None]
    path = project_to_loop(truth, a + s * (b - a), iters=8, setup=np.full(len(s), setup))
    return bool(feasible(truth, path, tol_mm=1e-6, setup=setup).all())


def _waypoints(truth: Model, a: np.ndarray, b: np.ndarray, setup: int, depth: int = 4
               ) -> list[np.ndarray] | None:
    """
    Return reachable configurations [a, ..., b] whose straight path stays reachable.

    The straight (projected) path through them stays in the truth's reachable set (cups
    and joint limits included); None when none is found within ``depth`` halvings.
    """
    if _segment_ok(truth, a, b, setup):
        return [a, b]
    if depth == 0:
        return None
    mid = project_to_loop(truth, 0.5 * (a + b)[None], iters=8, setup=np.full(1, setup))
    if not feasible(truth, mid, setup=setup)[0]:
        mid = seed_feasible(truth, mid, setup=setup)
        if not feasible(truth, mid, setup=setup)[0]:
            return None
    left = _waypoints(truth, a, mid[0], setup, depth - 1)
    right = _waypoints(truth, mid[0], b, setup, depth - 1) if left is not None else None
    return None if right is None else left[:-1] + right


def _along(points: list[np.ndarray], s: np.ndarray) -> np.ndarray:
    """Positions at fractions s of the polyline's length (joint space)."""
    P = np.array(points)
    seg = np.linalg.norm(np.diff(P, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = cum[-1] if cum[-1] > 0 else 1.0
    x = s.reshape(-1) * total
    k = np.clip(np.searchsorted(cum, x, side='right') - 1, 0, len(seg) - 1)
    f = ((x - cum[k]) / np.maximum(seg[k], 1e-300))[:, None]
    return P[k] + f * (P[k + 1] - P[k])


def simulate_session(model: Model, n_poses: int = 50, seed: int = 0, *,
                     truth: Model | None = None, rate_hz: float = 100.0,
                     hold_s: float = 2.0, speed_deg_s: float = 30.0,
                     sample_noise_deg: float | None = None, n_gross: int = 0,
                     gross_mm: tuple[float, float] = (2.0, 4.0),
                     return_to_start: bool = False,
                     setups: list[int] | None = None,
                     unmodelled: Unmodelled | None = None) -> SimSession:
    """
    Simulate ``n_poses`` holds per setup in ``setups``.

    ``setups``: setup indices of the model; default: every setup in turn. The poses are
    drawn from the truth's reachable set of each. ``unmodelled``: errors the truth has
    beyond its parameters (see docs/modules.md); the session's ``truth`` carries its
    compliance and bent link.
    """
    rng = np.random.default_rng(seed)
    if truth is None:
        truth = perturb(model, rng)
    un = unmodelled if unmodelled is not None and unmodelled.any else None
    if un is not None:
        truth = with_unmodelled(model, truth, un)
    setups = list(range(model.n_setups)) if setups is None else list(setups)
    if not setups or any(not 0 <= k < model.n_setups for k in setups):
        raise ValueError(f'setups must be indices 0..{model.n_setups - 1}')
    if len(setups) == 1:
        poses = _order_nearest(sample_reachable(truth, n_poses, rng, setup=setups[0]))
    else:
        poses = np.concatenate([_order_nearest(sample_reachable(truth, n_poses, rng, setup=k))
                                for k in setups])
    hold_setup = np.repeat(np.array(setups, dtype=int), n_poses)
    total = len(poses)
    sig_s = (model.noise_deg if sample_noise_deg is None else sample_noise_deg) * DEG
    n_avg = max(int(hold_s * rate_hz * 0.5), 1)
    sig_h = np.sqrt(max((model.noise_deg * DEG) ** 2 - sig_s ** 2 / n_avg, 0.0))
    # per joint in its own unit: a prismatic joint's (a column's) noise is noise_mm, in m
    unit = model.q_sigma / (model.noise_deg * DEG)
    sig_s, sig_h = sig_s * unit, sig_h * unit
    gross = np.sort(rng.choice(total, size=n_gross, replace=False)) if n_gross else \
        np.zeros(0, dtype=int)
    # a slipped bar: that hold sits off the sphere by 2-4 mm; moves blend into it
    offsets = np.zeros_like(poses)
    kind = measurement_of(truth)
    for h in gross:
        if kind.k == 1:
            g = residual(truth, poses[h][None], setup=hold_setup[h:h + 1]).dr_dq[0]
            mm = rng.uniform(*gross_mm) * rng.choice([-1.0, 1.0])
            offsets[h] = g * mm / float(g @ g)
        else:       # the least joint error that moves the measured point 2-4 mm
            G = rows(truth, poses[h][None], setup=hold_setup[h:h + 1]).dr_dq[0]
            u = rng.normal(size=kind.k)
            offsets[h] = np.linalg.pinv(G) @ (u / np.linalg.norm(u) * rng.uniform(*gross_mm))
    play = backlash_offsets(truth, poses, un.backlash_deg if un else 0.0,
                            np.random.default_rng(seed + 7919))
    offsets = offsets + play
    dt = 1.0 / rate_hz
    cupped = any(c.axis is not None for k in setups for c in truth.cups_of(k).values())

    def move(a: int, b: int) -> tuple[np.ndarray, np.ndarray, int]:
        """
        Return the samples strictly between hold a and hold b (true, reported).

        On the truth's loop when both are of one setup.
        """
        dist = np.max(np.abs(poses[b] - poses[a])) / DEG
        n_move = max(int(np.ceil(max(dist / speed_deg_s, 1.0) * rate_hz)), 2)
        s = _min_jerk(np.linspace(0, 1, n_move + 1)[1:-1])[:, None]
        loop = int(hold_setup[a]) if hold_setup[a] == hold_setup[b] and kind.closed_loop \
            else -1
        path = poses[a] + s * (poses[b] - poses[a])
        if loop >= 0 and cupped:
            # within the cups along a chain of straight pieces; where the set does not
            # join a to b that way, the bar is taken off for the move (off any loop)
            way = _waypoints(truth, poses[a], poses[b], loop)
            if way is None:
                loop = -1
            else:
                path = _along(way, s)
        if loop >= 0:
            path = project_to_loop(truth, path, iters=8, setup=np.full(len(path), loop))
            if cupped:
                off = ~feasible(truth, path, setup=loop)
                if off.any():        # a piece's sample between the checked ones
                    path[off] = seed_feasible(truth, path[off], setup=loop)
        true = path.copy()
        path = path + (1 - s) * offsets[a] + s * offsets[b]
        return true, path + rng.normal(0, sig_s, path.shape), loop

    chunks, true_chunks, loops, holds = [], [], [], []
    count = 0
    for h, target in enumerate(poses):
        if h > 0:
            true, rep, loop = move(h - 1, h)
            chunks.append(rep)
            true_chunks.append(true)
            loops.append(np.full(len(rep), loop))
            count += len(rep)
        n_hold = max(int(hold_s * rate_hz), 2)
        err = rng.normal(0, sig_h, model.n_joints)
        hold = target + offsets[h] + err + rng.normal(0, sig_s, (n_hold, model.n_joints))
        chunks.append(hold)
        true_chunks.append(np.repeat(target[None], n_hold, axis=0))
        loops.append(np.full(n_hold, hold_setup[h]))
        holds.append((count, count + n_hold))
        count += n_hold
    if return_to_start and total > 1:
        true, rep, loop = move(total - 1, 0)     # so that a looped session has no jump
        chunks.append(rep)
        true_chunks.append(true)
        loops.append(np.full(len(rep), loop))
    q = np.concatenate(chunks)
    t = np.arange(len(q)) * dt
    comp = truth.compliance
    if comp is not None and comp.backlash and comp.sign == 'approach':
        # a modelled approach backlash: each hold's flank from the order of the holds
        truth = with_approach(truth, poses)
    values = kind.simulate_values(truth, poses, hold_setup, rng)
    return SimSession(truth, t, q, np.array(holds), poses, gross, hold_setup,
                      np.concatenate(true_chunks), np.concatenate(loops), values,
                      poses + play, un)


def hold_captures(sim: SimSession) -> np.ndarray:
    """Return what a recorder captures at each hold: the mean of its second half."""
    out = []
    for a, b in sim.holds:
        out.append(sim.q[(a + b) // 2:b].mean(axis=0))
    return np.array(out)


def instrument_stream(sim: SimSession, model: Model):
    """
    Return what a distance or point instrument publishes along a simulated session, or None.

    (topic, the measurement type, values (S, width) in model units per JointState sample,
    frame_id per
    sample). At a hold every sample is the hold's measured value (``sim.values``: the
    truth's at the true pose plus the instrument's noise) plus the instrument noise
    ``sigma_mm`` again, per sample; between holds the truth's value along the true path
    (without the unmodelled errors, which matter only where the arm is still) plus that
    noise. A sample's frame_id is its setup (the hold it is in, or the next one).
    """
    from .measurement import measurement_of
    kind = measurement_of(model)
    if not kind.value_names or sim.values is None:
        return None
    n = len(sim.t)
    holds = np.asarray(sim.holds, dtype=int).reshape(-1, 2)
    h_of = np.minimum(np.searchsorted(holds[:, 1], np.arange(n), side='right'),
                      max(len(holds) - 1, 0))
    setup = sim.hold_setup[h_of] if len(holds) else np.zeros(n, dtype=int)
    path = sim.true_q if sim.true_q is not None else sim.q
    mm = np.asarray(kind.predict(sim.truth, path, setup), dtype=float).reshape(n, -1)
    for h, (a, b) in enumerate(holds):
        mm[a:b] = sim.values[h]
    rng = np.random.default_rng([n, len(holds), 7])
    mm = kind.sample_noise(sim.truth, mm, rng, kind.sigma_mm(sim.truth))
    frames = [model.setup_names[int(k)] for k in setup]
    topic = model.measurement.topic or kind.default_topic
    return topic, kind, mm, frames


def write_session(sim: SimSession, model: Model, out, topic: str = '/joint_states',
                  captures: bool = False, session_id: str | None = None) -> None:
    """
    Write the stream as a rosbag2-compatible MCAP (a bag folder, or a .mcap file).

    ``captures``: also write what the recorder writes at each hold (``/rvcal/poses`` with
    ``header.frame_id`` = the setup name, ``/rvcal/events`` with a ``session_start`` and a
    ``capture`` event per hold carrying ``"setup"``), as the agreed protocol says.
    """
    import json
    from pathlib import Path
    from .bag import EVENTS_TOPIC, JOINT_STATE, POSES_TOPIC, STRING, SessionWriter
    from .bag.cdr import encode_joint_state, encode_string
    from .bag.measurements import MEASUREMENTS_TOPIC
    names = list(model.joint_names)
    session = session_id or Path(str(out)).name.removesuffix('.mcap')
    with SessionWriter(out, metadata={'rvcal_model': {'yaml': model.to_yaml()}}) as w:
        w.add_topic(topic, JOINT_STATE, qos='reliable_volatile')
        if captures:
            w.add_topic(POSES_TOPIC, JOINT_STATE, qos='reliable_transient_local')
            w.add_topic(EVENTS_TOPIC, STRING, qos='reliable_transient_local')
            setup0 = model.setup_names[int(sim.hold_setup[0])] if len(sim.holds) else ''
            w.write(EVENTS_TOPIC, encode_string(json.dumps(
                {'event': 'session_start', 'session': session, 'time_ns': START_NS,
                 'recorder': '/rvcal/sim', 'model': model.name, 'setup': setup0})),
                START_NS, START_NS)
        means = hold_captures(sim) if captures else None
        ends = {int(b) - 1: h for h, (_, b) in enumerate(sim.holds)}
        instrument = instrument_stream(sim, model)
        if instrument is not None:
            m_topic, kind, stream, frames = instrument
            encode = kind.encode
            w.add_topic(m_topic, kind.message_type, qos='reliable_volatile')
            if captures:
                w.add_topic(MEASUREMENTS_TOPIC, kind.message_type,
                            qos='reliable_transient_local')
        for i in range(len(sim.t)):
            stamp = START_NS + int(round(sim.t[i] * 1e9))
            w.write(topic, encode_joint_state(stamp, names, sim.q[i]), stamp, stamp)
            if instrument is not None:
                w.write(m_topic, encode(stamp, stream[i], frames[i]), stamp, stamp)
            if captures and i in ends:
                h = ends[i]
                sname = model.setup_names[int(sim.hold_setup[h])]
                if instrument is not None:      # what the recorder averaged and logged
                    a, b = sim.holds[h]
                    w.write(MEASUREMENTS_TOPIC, encode(stamp, kind.mean(
                        stream[(a + b) // 2:b]), sname), stamp, stamp)
                w.write(POSES_TOPIC, encode_joint_state(stamp, names, means[h],
                                                        frame_id=sname), stamp, stamp)
                a, b = sim.holds[h]
                w.write(EVENTS_TOPIC, encode_string(json.dumps(
                    {'event': 'capture', 'session': session, 'index': h, 'setup': sname,
                     'stamp_ns': stamp, **model.positions_by_unit(means[h]),
                     'samples': int(b - (a + b) // 2), 'time_ns': stamp})), stamp, stamp)
