"""
The closed-loop reachable set: joint configurations a model can take with the bar on.

A configuration of a setup is reachable when the ball centre E lies on the setup's
sphere |E - D| = L, every joint is within its limits, and the bar direction is within
each ball cup's limits (when the model gives ``cups``: see :class:`~rvcal_ros.model.Cup`).
Twist of a ball joint about the bar is not limited: the bar spins freely about its own
axis, so a twist at one end is taken up by the bar.

Sampling (:func:`sample_reachable`). Without cups, uniform draws in the joint limits
moved onto the sphere by the least joint motion fill the set quickly. With real cups
(+-25 deg at both balls) the set is a thin sliver of joint space: on the paper's robot
(at a placement it can reach) not one of 4000 such draws lands inside both cups. There
samples are made in two stages:

1. *seeds*: uniform draws in the joint limits are pushed into the set by a damped
   least-norm Newton iteration on the active constraints (the loop closure, and each cup
   whose limit is exceeded; joints clipped to their limits), vectorised over draws;
2. *a random walk inside the set*: every chain takes steps in the tangent space of the
   sphere constraint (random directions, scaled per joint by its range, with the
   component along dr/dq removed), each step moved back onto the sphere by Gauss-Newton
   and kept only if it stays within the joint and cup limits (otherwise the chain stays
   where it is), with a Metropolis factor |grad r(q)| / |grad r(q')| so that the walk's
   stationary distribution is that of uniform joint-space draws conditioned on the loop
   (the limit of uniform draws within a thin shell about the sphere), restricted to the
   cups. It forgets the seeds' bias towards the boundary within some tens of steps.
   Separate parts of the set (elbow up / down, say) are weighted as the seeds fall, not
   by their size: a walk does not cross between them.

The walk is vectorised over chains (one forward-kinematics pass per Gauss-Newton
iteration for all of them), so a few hundred samples take a fraction of a second.

An instrument without a closed loop (a distance or point instrument, see
:mod:`rvcal_ros.measurement`) can measure any configuration: its reachable set is the
joint limits, sampled uniformly.
"""
from __future__ import annotations

import ctypes
import sys
from dataclasses import dataclass

import numpy as np

from ..measurement import measurement_of
from ..model import Cup, Model
from ..errors import ModelError
from ..model.kinematics import forward

TOL_MM = 1e-6              # loop closure a reachable pose has
SEED_ITERS = 30            # feasibility Newton iterations
SEED_MARGIN = 0.08         # seeds aim this far (fraction of the limit) inside each cup
WALK_STEPS = 40            # random-walk steps per chain
STEP0 = 0.05               # initial step, fraction of each joint's range
GN_ITERS = 5               # Gauss-Newton iterations back onto the sphere per step
KEEP_FREED_BYTES = 256 << 20   # freed heap the sampler's process keeps for reuse
_kept = False


def keep_freed_memory() -> None:
    """
    Let the C heap keep freed memory for reuse (glibc only; elsewhere nothing).

    Every chain walk allocates some tens of (3, N) arrays, kept until the walk ends, and
    frees them together; glibc's default gives the heap's top back to the system as soon
    as 128 kB of it are free, so the next walk faults every page in again: on a UR5e's
    candidate placements that was a quarter of the sampling's time (system time, more
    under load). Raising the trim threshold (and holding arrays up to 32 MB on the heap)
    keeps the pages; what is computed is the same, bit for bit. Once per process.
    """
    global _kept
    if _kept or not sys.platform.startswith('linux'):
        return
    _kept = True
    try:
        libc = ctypes.CDLL(None)
        if hasattr(libc, 'mallopt'):
            libc.mallopt(-1, KEEP_FREED_BYTES)      # M_TRIM_THRESHOLD
            libc.mallopt(-3, 32 << 20)              # M_MMAP_THRESHOLD
    except (OSError, AttributeError):               # not glibc: its default stays
        pass


# ----- cup geometry ---------------------------------------------------------------------------
def cup_tilt_components(cup: Cup, b: np.ndarray) -> np.ndarray:
    """
    Return the (N, 2) tilt of unit bar directions b about the cup frame's x and y axes.

    b: (N, 3), in the cup axis' frame; the tilt in radians: the rotation vector taking
    the axis to b.
    """
    F = cup.frame()
    c = b @ F.T                                        # components along x, y, z
    s = np.hypot(c[:, 0], c[:, 1])
    theta = np.arctan2(s, c[:, 2])
    k = np.where(s > 1e-12, theta / np.maximum(s, 1e-300), 1.0)
    return np.stack((-k * c[:, 1], k * c[:, 0]), axis=1)


def cup_usage(cup: Cup, b: np.ndarray) -> np.ndarray:
    """
    Return (N,) how much of the cup's limit the bar directions b use.

    1 on the limit ellipse, 0 along the axis, above 1 outside.
    """
    t = cup_tilt_components(cup, b)
    a = np.radians(np.asarray(cup.limits_deg, dtype=float))
    return np.sqrt((t[:, 0] / a[0]) ** 2 + (t[:, 1] / a[1]) ** 2)


@dataclass
class Loop:
    """
    What a pose of one placement must satisfy: |E - D| = L, bar within the cups.

    ``D`` and ``L`` may be per pose ((N, 3), (N,)): many placements walked at once.
    """

    D: np.ndarray
    L: np.ndarray | float
    cups: dict

    @classmethod
    def of(cls, model: Model, setup: int = 0, vector: np.ndarray | None = None) -> 'Loop':
        vec = model.vector if vector is None else vector
        s = model.layout.setups[setup]
        cups = {k: c for k, c in model.cups_of(setup).items() if c.axis is not None}
        return cls(np.array(vec[s.pivot], dtype=float), float(vec[s.bar]), cups)

    def take(self, idx) -> 'Loop':
        D = self.D[idx] if self.D.ndim == 2 else self.D
        L = self.L[idx] if np.ndim(self.L) else self.L
        return Loop(D, L, self.cups)

    def usages(self, E: np.ndarray, R_end: np.ndarray) -> dict[str, np.ndarray]:
        return {k: cup_usage(self.cups[k], b) for k, b in self.bar_directions(E, R_end).items()}

    def bar_directions(self, E: np.ndarray, R_end: np.ndarray) -> dict[str, np.ndarray]:
        """Return the unit bar direction at each cup, in the frame its axis is given in."""
        v = self.D - E                                 # from E towards D
        v = v / np.maximum(np.linalg.norm(v, axis=1), 1e-12)[:, None]
        out = {}
        if 'pivot' in self.cups:
            out['pivot'] = -v                          # from D towards E, base frame
        if 'tool' in self.cups:
            out['tool'] = np.einsum('nji,nj->ni', R_end, v)   # E towards D, tool frame
        return out


def _within_limits(model: Model, q: np.ndarray) -> np.ndarray:
    lim = model.q_limits
    return np.all((q >= lim[:, 0]) & (q <= lim[:, 1]), axis=1)


def _feasible(model: Model, q: np.ndarray, vec: np.ndarray, loop: Loop,
              tol_mm: float = TOL_MM, cup_slack: float = 0.0) -> np.ndarray:
    kin = forward(model, q, jacobians=False, vector=vec)
    ok = np.abs(np.linalg.norm(kin.E - loop.D, axis=1) - loop.L) < tol_mm
    ok &= _within_limits(model, q)
    for u in (loop.usages(kin.E, kin.R_end) if loop.cups else {}).values():
        ok &= u <= 1.0 + cup_slack
    return ok


def feasible(model: Model, q: np.ndarray, vector: np.ndarray | None = None,
             tol_mm: float = TOL_MM, setup: int = 0, cup_slack: float = 0.0) -> np.ndarray:
    """
    Boolean mask: pose closes the loop of `setup`, is within joint and cup limits.

    ``cup_slack``: the share of a cup's limit a pose may exceed it by (0: none).
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    if not measurement_of(model).closed_loop:
        return _within_limits(model, q)
    vec = model.vector if vector is None else vector
    return _feasible(model, q, vec, Loop.of(model, setup, vec), tol_mm, cup_slack)


# ----- stage 1: seeds -----------------------------------------------------------------------
def _constraint_values(model: Model, q: np.ndarray, vec: np.ndarray, loop: Loop,
                       target: float) -> np.ndarray:
    """
    Return (N, 1 + cups): the closure residual (mm) and each cup's excess over `target`.

    The excess is scaled to mm by the bar length: usage is a share of an angle.
    """
    kin = forward(model, q, jacobians=False, vector=vec)
    cols = [np.linalg.norm(kin.E - loop.D, axis=1) - loop.L]
    for u in (loop.usages(kin.E, kin.R_end) if loop.cups else {}).values():
        cols.append(np.maximum(u - target, 0.0) * loop.L)
    return np.stack(cols, axis=1)


def seed_feasible(model: Model, q0: np.ndarray, vector: np.ndarray | None = None,
                  setup: int = 0, iters: int = SEED_ITERS, loop: Loop | None = None
                  ) -> np.ndarray:
    """
    Push configurations q0 (N, J) into the reachable set of `setup`.

    Damped least-norm Newton steps on the active constraints, joints clipped to their
    limits. Returns the moved configurations (check them with :func:`feasible`: some do
    not make it). Rows that are in the set stop moving; rows still far from it after a
    third of the iterations are given up (they keep their last value).
    """
    vec = model.vector if vector is None else vector
    loop = Loop.of(model, setup, vec) if loop is None else loop
    lim = model.q_limits
    q = np.clip(np.array(q0, dtype=float, copy=True), lim[:, 0], lim[:, 1])
    nj = q.shape[1]
    h = 1e-6
    target = 1.0 - SEED_MARGIN
    rows = np.arange(len(q))
    for it in range(iters):
        if not len(rows):
            break
        lp = loop.take(rows)
        qa = q[rows]
        n = len(rows)
        c = _constraint_values(model, qa, vec, lp, target)             # (n, m)
        m = c.shape[1]
        bad = np.abs(c).max(axis=1)
        live = bad >= TOL_MM
        if it == iters // 3:
            live &= bad < 0.2 * np.asarray(lp.L if np.ndim(lp.L) else
                                           np.full(n, lp.L))
        rows, qa, c = rows[live], qa[live], c[live]
        if not len(rows):
            break
        lp = loop.take(rows)
        n = len(rows)
        rep = lp.take(np.tile(np.arange(n), nj)) if lp.D.ndim == 2 else lp
        qs = np.repeat(qa[None], nj, axis=0) + h * np.eye(nj)[:, None, :]   # (J, n, J)
        cj = _constraint_values(model, qs.reshape(-1, nj), vec, rep, target)
        Jc = ((cj.reshape(nj, n, m) - c[None]) / h).transpose(1, 2, 0)   # (n, m, J)
        active = np.abs(c) > 0
        active[:, 0] = True
        Jc = Jc * active[:, :, None]
        norm = np.linalg.norm(Jc, axis=2)
        scale = np.where(norm > 1e-12, 1.0 / np.maximum(norm, 1e-300), 0.0)
        Jn = Jc * scale[:, :, None]
        cn = c * scale
        A = Jn @ Jn.transpose(0, 2, 1) + 1e-6 * np.eye(m)
        dq = -np.einsum('nmj,nm->nj', Jn, np.linalg.solve(A, cn[:, :, None])[:, :, 0])
        big = np.max(np.abs(dq), axis=1)
        dq *= np.minimum(1.0, 0.5 / np.maximum(big, 1e-12))[:, None]
        q[rows] = np.clip(qa + dq, lim[:, 0], lim[:, 1])
    return _close(model, q, vec, loop, iters=8)[0]


# ----- stage 2: the walk -------------------------------------------------------------------
def _close(model: Model, q: np.ndarray, vec: np.ndarray, loop: Loop, iters: int = GN_ITERS
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Move poses onto the sphere by Gauss-Newton.

    Returns q, dr/dq at the last iterate, and the mask of poses that are reachable
    (closed, within joint and cup limits). Only poses not yet closed are iterated.
    """
    q = q.copy()
    n = len(q)
    g = np.zeros_like(q)
    ok = np.zeros(n, dtype=bool)
    rows = np.arange(n)
    for k in range(iters + 1):
        lp = loop.take(rows)
        kin = forward(model, q[rows], jacobians=True, vector=vec)
        diff = kin.E - lp.D
        dist = np.linalg.norm(diff, axis=1)
        r = dist - lp.L
        gk = kin.project(diff / np.maximum(dist, 1e-12)[:, None], columns=())[1]
        g[rows] = gk
        done = np.abs(r) < 0.1 * TOL_MM
        if k == iters:
            done |= np.abs(r) < TOL_MM
        if done.any():
            ok_d = _within_limits(model, q[rows[done]])
            for u in (lp.take(np.flatnonzero(done)).usages(kin.E[done], kin.R_end[done])
                      if lp.cups else {}).values():      # R_end stacked only for cups
                ok_d &= u <= 1.0
            ok[rows[done]] = ok_d
        if k == iters:
            break
        step = (r / np.maximum(np.einsum('nk,nk->n', gk, gk), 1e-12))[:, None] * gk
        rows, step = rows[~done], step[~done]
        if not len(rows):
            break
        q[rows] -= step
    return q, g, ok


def walk(model: Model, q: np.ndarray, rng: np.random.Generator, steps: int = WALK_STEPS,
         vector: np.ndarray | None = None, setup: int = 0, step0: float = STEP0,
         record: bool = False, loop: Loop | None = None):
    """
    Random walk of chains starting at reachable configurations q (N, J).

    Returns the final configurations (and, with ``record``, the (steps + 1, N, J) path of
    every chain: consecutive states are joined by a small move inside the set).
    """
    vec = model.vector if vector is None else vector
    loop = Loop.of(model, setup, vec) if loop is None else loop
    lim = model.q_limits
    w = (lim[:, 1] - lim[:, 0])                          # per-joint scale
    q, g, ok = _close(model, np.array(q, dtype=float), vec, loop)
    if not ok.all():
        raise ModelError('walk: a starting configuration is not reachable')
    n = len(q)
    s = np.full(n, step0)
    path = [q.copy()] if record else None
    for _ in range(steps):
        z = rng.standard_normal(q.shape)
        gw = g * w                                       # gradient in scaled coordinates
        gg = np.maximum(np.einsum('nk,nk->n', gw, gw), 1e-300)
        z -= (np.einsum('nk,nk->n', z, gw) / gg)[:, None] * gw
        z /= np.sqrt(max(q.shape[1] - 1, 1))
        trial, g_t, ok_t = _close(model, q + (s[:, None] * z) * w, vec, loop)
        # Metropolis factor for the density 1 / |grad r| on the manifold: the limit of
        # uniform joint-space draws within a thin shell about the sphere
        gn_t = np.sqrt(np.einsum('nk,nk->n', g_t * w, g_t * w))
        ok_t &= rng.random(n) * gn_t <= np.sqrt(gg)
        q[ok_t] = trial[ok_t]
        g[ok_t] = g_t[ok_t]
        s = np.clip(np.where(ok_t, s * 1.15, s * 0.8), 1e-3, 0.5)
        if record:
            path.append(q.copy())
    return (q, np.array(path)) if record else q


def _no_pose_error(model: Model, setup: int) -> ModelError:
    cups = model.cups_of(setup)
    what = ', '.join(f'{k} cup limits {c.limits_deg[0]:g}/{c.limits_deg[1]:g} deg'
                     for k, c in cups.items() if c.axis is not None)
    name = model.setup_names[setup]
    return ModelError(f'no closed-loop pose found for model {model.name!r}'
                      + (f' setup {name}' if name else '') + ': check the pivot, bar '
                      'length, joint limits' + (f' and {what}' if what else ''))


def sample_reachable(model: Model, n: int, rng: np.random.Generator,
                     vector: np.ndarray | None = None, max_batches: int = 10,
                     batch: int = 4000, setup: int = 0, steps: int = WALK_STEPS
                     ) -> np.ndarray:
    """
    Sample n reachable configurations of `setup` (q units).

    Where the set is wide (no cups, loose cups), uniform draws moved onto the sphere by
    the least joint motion fill it quickly and are returned as they are (at most
    ``max_batches`` batches of ``batch``). Where they do not (tight cups), seeds are
    pushed into the set by Newton's method and walk inside it (see the module's text).
    """
    from ..estimation.residual import project_to_loop
    lim = model.q_limits
    if not measurement_of(model).closed_loop:      # any configuration is measured
        return rng.uniform(lim[:, 0], lim[:, 1], size=(n, model.n_joints))
    keep_freed_memory()
    vec = model.vector if vector is None else vector
    loop = Loop.of(model, setup, vec)
    found: list[np.ndarray] = []
    count = 0
    for b in range(max_batches):
        q = rng.uniform(lim[:, 0], lim[:, 1], size=(batch, model.n_joints))
        q = project_to_loop(model, q, vector, iters=12, setup=np.full(batch, setup))
        good = q[_feasible(model, q, vec, loop)]
        found.append(good)
        count += len(good)
        if count >= n:
            return np.concatenate(found)[:n]
        if count * max_batches < n * (b + 1):       # too slow at this rate: walk
            break
    seeds = np.concatenate(found + [newton_seeds(model, n - count, rng, vec, loop)])
    if len(seeds) == 0:
        raise _no_pose_error(model, setup)
    start = seeds[rng.permutation(len(seeds))] if len(seeds) >= n else \
        seeds[rng.integers(0, len(seeds), n)]
    return walk(model, start[:n], rng, steps, vec, loop=loop)


def newton_seeds(model: Model, n: int, rng: np.random.Generator, vec: np.ndarray,
                 loop: Loop, batch: int = 1000, max_batches: int = 8) -> np.ndarray:
    """Return up to about n feasible configurations: uniform draws Newton-moved onto the loop."""
    lim = model.q_limits
    found: list[np.ndarray] = []
    count = 0
    want = max(min(n, 64), 1)
    for b in range(max_batches):
        q = rng.uniform(lim[:, 0], lim[:, 1], size=(batch, model.n_joints))
        q = seed_feasible(model, q, vec, loop=loop)
        good = q[_feasible(model, q, vec, loop)]
        found.append(good)
        count += len(good)
        if count >= want and (count >= n or b >= 2):
            break
    return np.concatenate(found) if found else np.zeros((0, model.n_joints))


def sample_placements(model: Model, pivots: np.ndarray, bars: np.ndarray, n: int,
                      rng: np.random.Generator, draws: int = 200, steps: int = WALK_STEPS,
                      vector: np.ndarray | None = None) -> list[np.ndarray]:
    """
    Sample n reachable configurations (q units) for each of many placements.

    Placements: pivot (P, 3), bar (P,), under the model's cups, all walked at once: one
    forward-kinematics pass per iteration for every placement. A placement with no
    reachable pose gets (0, J). Computed once per model, placements, sizes and generator
    state (:mod:`.cache`: the same samples and generator state after, from memory or disk).
    """
    from .cache import cached, key
    vec = model.vector if vector is None else vector
    pivots = np.atleast_2d(np.asarray(pivots, dtype=float))
    bars = np.broadcast_to(np.asarray(bars, dtype=float), (len(pivots),))
    name = key('sample_placements', model, rng, pivots, bars, vec, n=int(n),
               draws=int(draws), steps=int(steps))
    return cached(name, rng, lambda: _sample_placements(model, pivots, bars, n, rng, draws,
                                                        steps, vec))


def _sample_placements(model: Model, pivots: np.ndarray, bars: np.ndarray, n: int,
                       rng: np.random.Generator, draws: int, steps: int,
                       vec: np.ndarray) -> list[np.ndarray]:
    """Sample the placements (:func:`sample_placements` without its cache)."""
    keep_freed_memory()
    cups = Loop.of(model, 0, vec).cups
    P, nj = len(pivots), model.n_joints
    lim = model.q_limits
    owner = np.repeat(np.arange(P), draws)
    loop = Loop(pivots[owner], bars[owner], cups)
    q = rng.uniform(lim[:, 0], lim[:, 1], size=(P * draws, nj))
    q0, _, ok0 = _close(model, q, vec, loop, iters=12)
    q1 = seed_feasible(model, q, vec, loop=loop)
    ok1 = _feasible(model, q1, vec, loop)
    seeds_q = np.concatenate([q0[ok0], q1[ok1]])
    seeds_owner = np.concatenate([owner[ok0], owner[ok1]])
    start, start_owner = [], []
    for k in range(P):
        mine = np.flatnonzero(seeds_owner == k)
        if len(mine) == 0:
            continue
        pick = mine[rng.permutation(len(mine))] if len(mine) >= n else \
            mine[rng.integers(0, len(mine), n)]
        start.append(seeds_q[pick[:n]])
        start_owner.append(np.full(n, k))
    out = [np.zeros((0, nj)) for _ in range(P)]
    if not start:
        return out
    start_owner = np.concatenate(start_owner)
    walked = walk(model, np.concatenate(start), rng, steps, vec,
                  loop=Loop(pivots[start_owner], bars[start_owner], cups))
    for k in range(P):
        out[k] = walked[start_owner == k]
    return out
