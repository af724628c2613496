"""
Fixture planning and pose guidance (paper section 5, eq. 13).

More in docs/modules.md, ``rvcal_ros/planning/plan.py``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from ..estimation.calibrate import cramer_rao_std
from ..estimation.identifiability import analyse
from ..measurement import measurement_of
from ..model.kinematics import forward
from ..model import Model
from ..errors import ModelError
from .criteria import DistanceCriterion, design_rms
from .grid import grid_values, pivot_grid
from .reachable import Loop, feasible, sample_placements, sample_reachable
from ..estimation.residual import Weights, pose_sigma, project_to_loop, residual, rows

GAP_FRACTION = 0.10


# ----- coverage and the sweep objective ---------------------------------------------------
@dataclass
class Coverage:
    """Per joint, the values the poses reach, in file units (deg; mm for a prismatic joint)."""

    joint_names: list[str]
    low: np.ndarray              # (J,) smallest value reached
    high: np.ndarray             # (J,) largest value reached
    sweep: np.ndarray            # (J,) span minus wide gaps
    fraction: np.ndarray         # (J,) sweep / joint range
    limits: np.ndarray           # (J, 2)
    units: list[str]             # (J,) 'deg', or 'mm' for a prismatic joint

    def rows(self) -> list[tuple[str, float, float, float]]:
        return [(n, float(a), float(b), float(f)) for n, a, b, f in
                zip(self.joint_names, self.low, self.high, self.fraction)]

    def to_dict(self) -> dict:
        """Return {joint: {min_deg, max_deg, fraction}} (min_mm, max_mm: prismatic)."""
        return {n: {f'min_{u}': round(a, 3), f'max_{u}': round(b, 3), 'fraction': round(f, 4)}
                for (n, a, b, f), u in zip(self.rows(), self.units)}


def _sweep(values: np.ndarray, limits: np.ndarray, gap_fraction: float = GAP_FRACTION):
    rng_nom = limits[:, 1] - limits[:, 0]
    if len(values) == 0:
        z = np.zeros(len(limits))
        return z, z, z
    s = np.sort(values, axis=0)
    gaps = np.diff(s, axis=0)
    wide = np.where(gaps > gap_fraction * rng_nom, gaps, 0.0).sum(axis=0)
    sweep = s[-1] - s[0] - wide
    return s[0], s[-1], sweep


def coverage(model: Model, q: np.ndarray, gap_fraction: float = GAP_FRACTION) -> Coverage:
    """Per-joint (min, max) in file units and fraction of the joint range swept by q (rad; m)."""
    values = model.q_file(np.atleast_2d(np.asarray(q, dtype=float)))
    lim = model.limits_deg
    lo, hi, sweep = _sweep(values, lim, gap_fraction)
    frac = np.clip(sweep / (lim[:, 1] - lim[:, 0]), 0.0, 1.0)
    return Coverage(list(model.joint_names), lo, hi, sweep, frac, lim.copy(),
                    model.joint_units)


def objective_from_fractions(fractions: Sequence[float], n: float = 2) -> float:
    """Paper eq. 13: T = (sum_i f_i^(1/n))^n."""
    if n <= 0:
        raise ValueError('the sweep exponent n must be positive')
    f = np.clip(np.asarray(fractions, dtype=float), 0.0, None)
    return float(np.sum(f ** (1.0 / n)) ** n)


# ----- placement search ---------------------------------------------------------------------
@dataclass
class Placement:
    bar_length: float
    pivot: np.ndarray                   # (3,) mm, base frame
    T: float
    coverage: Coverage | None
    max_std: float                      # largest predicted std (file units) over `std`
    condition_number: float
    std: dict[str, float] = field(default_factory=dict)   # predicted std per parameter
    held: list[str] = field(default_factory=list)
    n_reachable: int = 0                # size of the reachable sample behind T
    distance_mm: float = float('nan')   # predicted distance RMS of the n_poses over the
    #                                     placement's own reachable sample (first order)

    def apply(self, model: Model) -> Model:
        """`model` with this bar length and pivot."""
        return model.with_values({'bar_length': self.bar_length, 'pivot.x': self.pivot[0],
                                  'pivot.y': self.pivot[1], 'pivot.z': self.pivot[2]})


class SharedSample:
    """A uniform joint-space sample with its kinematics, shared by every candidate."""

    def __init__(self, model: Model, n: int, rng: np.random.Generator):
        lim = model.q_limits
        self.q = rng.uniform(lim[:, 0], lim[:, 1], size=(n, model.n_joints))
        kin = forward(model, self.q, jacobians=False)
        self.E = kin.E
        self.R_end = kin.R_end

    def select(self, model: Model, pivot: np.ndarray, bar: float, k: int,
               shell_mm: float = 10.0) -> np.ndarray:
        """Return indices of up to k samples nearest to the sphere that satisfy the cup limits."""
        diff = self.E - pivot
        dist = np.sqrt(np.einsum('ni,ni->n', diff, diff))
        r = np.abs(dist - bar)
        ok = r < shell_mm
        if not ok.any():
            return np.zeros(0, dtype=int)
        idx = np.flatnonzero(ok)
        loop = Loop(np.asarray(pivot, dtype=float), float(bar), Loop.of(model).cups)
        keep = np.ones(len(idx), dtype=bool)
        for u in loop.usages(self.E[idx], self.R_end[idx]).values():
            keep &= u <= 1.0
        idx = idx[keep]
        if len(idx) > k:
            idx = idx[np.argpartition(r[idx], k)[:k]]
        return idx


def default_bars() -> tuple:
    return (200.0, 450.0, 10)


def default_pivot_region(model: Model) -> tuple:
    """
    Around the model's pivot: x +-150 mm in 10 steps, y fixed, z -25..+175 mm in 5 steps.

    The pivot's azimuth about J1 is nearly irrelevant (a rotation about J1's axis), so
    the 10 x 10 x 5 default search is 10 bars x 10 radial positions x 5 heights.
    """
    px, py, pz = model.pivot
    return ((px - 150.0, px + 150.0, 10), [py], (pz - 25.0, pz + 175.0, 5))


def evaluate_poses(model: Model, q: np.ndarray) -> tuple[dict[str, float], float, list[str]]:
    """Predicted std (Cramér-Rao, identifiable free set), condition number, held set."""
    if not model.free or len(q) == 0:
        return {}, float('nan'), []
    ident = analyse(model, q)
    if not ident.estimated or len(q) * measurement_of(model).k < len(ident.estimated):
        return {}, float('inf'), ident.held
    std = cramer_rao_std(model, q, ident.estimated)
    return std, ident.condition_number, ident.held


def evaluate_placement(model: Model, q_sample: np.ndarray, n_poses: int,
                       rng: np.random.Generator, n: float = 2) -> Placement:
    """T from a reachable sample of `model`'s placement and predicted std of n_poses of it."""
    cov = coverage(model, q_sample)
    T = objective_from_fractions(cov.fraction, n)
    pick = q_sample[rng.permutation(len(q_sample))[:min(len(q_sample), 3 * n_poses)]]
    pick = project_to_loop(model, pick, iters=10)
    pick = pick[feasible(model, pick)][:n_poses]
    std, cond, held = evaluate_poses(model, pick)
    max_std = max(std.values()) if std else float('inf')
    dist = float('inf')
    if std and len(q_sample) >= 2:
        ws = q_sample[np.linspace(0, len(q_sample) - 1, min(len(q_sample), 120)).astype(int)]
        dist = design_rms(model, pick, None, DistanceCriterion(model, ws))
    return Placement(model.bar_length, model.pivot.copy(), T, cov, max_std, cond, std, held,
                     len(q_sample), dist)


def search_placements(model: Model, bars=None, pivots=None, n_candidates: int = 1500,
                      n_poses: int = 50, rng: np.random.Generator | None = None,
                      progress: Callable[[int, int], None] | None = None,
                      n_shared: int = 200_000, n: float = 2) -> list[Placement]:
    """
    Rank (bar length, pivot) placements by eq. 13's T.

    bars: (lo, hi, count) or a list of lengths (default 200..450 mm, 10 lengths).
    pivots: (N, 3) array of positions, or a region ((x0, x1, nx), (y...), (z...)) where
    each axis is a (lo, hi, n) tuple or a list (default :func:`default_pivot_region`).
    n_candidates: size of each placement's reachable sample used for T (nearest shared
    samples to its sphere). Placements with no reachable pose get T = 0.
    """
    if not measurement_of(model).closed_loop:
        raise ModelError(f'the placement search is for a fixed ball-bar (bar length and '
                         f'pivot); model {model.name!r} measures with a '
                         f'{model.measurement.type} instrument')
    rng = np.random.default_rng() if rng is None else rng
    bar_values = grid_values(default_bars() if bars is None else bars)
    if pivots is None:
        pivots = default_pivot_region(model)
    piv = np.asarray(pivots, dtype=float) if not isinstance(pivots, tuple) else \
        pivot_grid(pivots)
    if piv.ndim != 2 or piv.shape[1] != 3:
        raise ModelError('pivots must be an (N, 3) list of x, y, z positions')
    if np.any(bar_values <= 0):
        raise ModelError('bar lengths must be positive')
    shared = SharedSample(model, n_shared, rng)
    total = len(bar_values) * len(piv)
    items = [(float(bar), p) for bar in bar_values for p in piv]
    picks = [shared.select(model, p, bar, n_candidates) for bar, p in items]
    few = [k for k, idx in enumerate(picks) if len(idx) < max(n_poses // 2, 5)]
    walked = {}
    if few and Loop.of(model).cups:
        # tight cups: the shared sample hardly reaches the caps; walk inside them instead
        got = sample_placements(model, np.array([items[k][1] for k in few]),
                                np.array([items[k][0] for k in few]),
                                min(n_candidates, 400), rng)
        walked = dict(zip(few, got))
    out: list[Placement] = []
    done = 0
    for k, (bar, p) in enumerate(items):
        m = model.with_values({'bar_length': bar, 'pivot.x': p[0], 'pivot.y': p[1],
                               'pivot.z': p[2]})
        qs = walked.get(k, shared.q[picks[k]])
        if len(qs) < max(n_poses // 2, 5):
            pl = Placement(float(bar), p.copy(), 0.0, coverage(m, qs),
                           float('inf'), float('inf'), {}, [], len(qs))
        else:
            pl = evaluate_placement(m, qs, n_poses, rng, n)
        out.append(pl)
        done += 1
        if progress is not None:
            progress(done, total)
    return rank_placements(out)


T_TIE = 1e-3       # placements whose T is within 0.1 % of each other are a tie


def rank_placements(placements: list[Placement], tie: float = T_TIE) -> list[Placement]:
    """
    Rank placements by T, a near-tie going to the lower predicted max std.

    Sorted by T (highest first); then, from the top, every placement whose T is within
    ``tie`` (relative) of the best one not yet ranked forms a tie group, ranked by max std
    (lowest first) and then T. So rank 1 is, of the placements within 0.1 % of the best
    T, the one whose parameters are predicted best known.
    """
    rest = sorted(placements, key=lambda pl: (-pl.T, pl.max_std))
    out: list[Placement] = []
    while rest:
        lead = rest[0].T
        group = [pl for pl in rest if pl.T >= lead - tie * abs(lead)]
        rest = rest[len(group):]
        out += sorted(group, key=lambda pl: (pl.max_std, -pl.T))
    return out


# ----- D-optimal pose choice ------------------------------------------------------------------
@dataclass
class Candidates:
    """Candidate poses with their weighted, column-scaled information rows (reusable)."""

    q: np.ndarray                  # (C, J) rad
    names: list[str]               # identifiable free parameters
    scale: np.ndarray              # (P,) column scale
    rows: np.ndarray               # (C, P) weighted, scaled Jacobian rows; (C, k, P) for
    #                                an instrument with k rows per pose


def _weighted_rows(model: Model, q: np.ndarray, names: list[str]) -> np.ndarray:
    """Return the whitened Jacobian rows of poses q: (N, P), or (N, k, P) for k rows."""
    idx = [model.index(k) for k in names]
    if measurement_of(model).k == 1:
        res = residual(model, q)
        return res.dr_dp[:, idx] / pose_sigma(model, res.dr_dq)[:, None]
    res = rows(model, q)
    J = Weights(model, res.dr_dq).J(res.dr_dp[:, :, idx])
    return J.reshape(len(q), -1, len(idx))


def _rows(model: Model, q: np.ndarray, names: list[str], scale: np.ndarray) -> np.ndarray:
    return _weighted_rows(model, q, names) / scale


def prepare_candidates(model: Model, candidates_q: np.ndarray | None = None, n: int = 2000,
                       rng: np.random.Generator | None = None) -> Candidates:
    """Sample (or take) candidate poses once; next_targets can reuse the result."""
    if candidates_q is None:
        candidates_q = sample_reachable(model, n, np.random.default_rng() if rng is None
                                        else rng)
    q = np.asarray(candidates_q, dtype=float)
    # the identifiable set from a spread subset: analyse's full SVD is O(C^2) in memory
    names = analyse(model, q[np.linspace(0, len(q) - 1, min(len(q), 400)).astype(int)]
                    ).estimated
    if not names:
        raise ModelError('no free parameter is identifiable from the reachable set')
    J = _weighted_rows(model, q, names)
    flat = J.reshape(-1, J.shape[-1])
    scale = np.sqrt(np.mean(flat ** 2, axis=0))
    scale = np.where(scale > 0, scale, 1.0)
    return Candidates(q, names, scale, J / scale)


def _as_candidates(model: Model, c) -> Candidates:
    return c if isinstance(c, Candidates) else prepare_candidates(model, c)


def _greedy(A: np.ndarray, n: int, Minv: np.ndarray) -> tuple[list[int], np.ndarray]:
    """Add n rows of A one by one, each the largest gain in log det (a^T M^-1 a)."""
    if A.ndim == 3:
        return _greedy_blocks(A, n, Minv)
    Minv = Minv.copy()
    chosen: list[int] = []
    for _ in range(min(n, len(A))):
        d = np.einsum('ij,jk,ik->i', A, Minv, A)
        d[chosen] = -np.inf
        j = int(np.argmax(d))
        chosen.append(j)
        v = Minv @ A[j]
        Minv -= np.outer(v, v) / (1.0 + A[j] @ v)
    return chosen, Minv


def _block_gains(A: np.ndarray, Minv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return per block A_j (C, k, P): det(I + A_j M^-1 A_j^T) and I + A_j M^-1 A_j^T."""
    G = A @ Minv                                        # (C, k, P)
    S = G @ A.transpose(0, 2, 1) + np.eye(A.shape[1])   # (C, k, k)
    return np.linalg.det(S), S


def _add_block(Minv: np.ndarray, a: np.ndarray, sign: float = 1.0) -> np.ndarray:
    """Return (M + sign a^T a)^-1 from M^-1 (Woodbury), a: (k, P)."""
    V = Minv @ a.T                                      # (P, k)
    S = np.eye(len(a)) + sign * (a @ V)
    return Minv - sign * V @ np.linalg.solve(S, V.T)


def _greedy_blocks(A: np.ndarray, n: int, Minv: np.ndarray) -> tuple[list[int], np.ndarray]:
    """Add n poses (blocks of A, (C, k, P)) one by one, each the largest gain in log det."""
    Minv = Minv.copy()
    chosen: list[int] = []
    for _ in range(min(n, len(A))):
        d, _ = _block_gains(A, Minv)
        d[chosen] = -np.inf
        j = int(np.argmax(d))
        chosen.append(j)
        Minv = _add_block(Minv, A[j])
    return chosen, Minv


def _exchange_blocks(A: np.ndarray, chosen: list[int], Minv: np.ndarray,
                     passes: int) -> np.ndarray:
    """Fedorov exchange of whole poses: swap a chosen block for one that raises det most."""
    for _ in range(passes):
        improved = False
        for pos in range(len(chosen)):
            i = chosen[pos]
            without = _add_block(Minv, A[i], -1.0)
            d, _ = _block_gains(A, without)
            own = d[i]
            d[chosen] = -np.inf
            j = int(np.argmax(d))
            if d[j] > own * (1.0 + 1e-9):
                chosen[pos] = j
                Minv = _add_block(without, A[j])
                improved = True
        if not improved:
            break
    return np.array(chosen, dtype=int)


def greedy_exchange(A: np.ndarray, n: int, M0: np.ndarray, passes: int = 10) -> np.ndarray:
    """Pick n rows of A maximising log det(M0 + sum a a^T): greedy, then Fedorov exchange."""
    chosen, Minv = _greedy(A, n, np.linalg.inv(M0))
    if A.ndim == 3:
        return _exchange_blocks(A, chosen, Minv, passes)
    for _ in range(passes):
        improved = False
        for pos in range(n):
            i = chosen[pos]
            G = A @ Minv                                # (C, P)
            d = np.einsum('ij,ij->i', G, A)             # d(j)
            dij = G @ A[i]                              # d(i, j)
            di = d[i]
            ratio = (1 + d) * (1 - di) + dij ** 2       # det(M - a_i a_i^T + a_j a_j^T)/det M
            ratio[chosen] = -np.inf
            j = int(np.argmax(ratio))
            if ratio[j] > 1.0 + 1e-9:
                chosen[pos] = j
                M = np.linalg.inv(Minv) - np.outer(A[i], A[i]) + np.outer(A[j], A[j])
                Minv = np.linalg.inv(M)
                improved = True
        if not improved:
            break
    return np.array(chosen, dtype=int)


def _ridge(p: int) -> np.ndarray:
    return 1e-6 * np.eye(p)


def d_optimal(model: Model, candidates_q, n: int, start: np.ndarray | None = None
              ) -> np.ndarray:
    """
    Return indices of n candidate poses maximising log det of the information matrix.

    candidates_q: (C, J) rad, or a :class:`Candidates`. start: poses already captured
    (rad), whose information is included and kept fixed.
    """
    cand = _as_candidates(model, candidates_q)
    if n > len(cand.q):
        raise ModelError(f'asked for {n} poses from {len(cand.q)} candidates')
    p = len(cand.names)
    M0 = _ridge(p)
    if start is not None and len(start):
        S = _rows(model, np.atleast_2d(start), cand.names, cand.scale)
        S = S.reshape(-1, S.shape[-1])
        M0 = M0 + S.T @ S
    return greedy_exchange(cand.rows, n, M0)


def next_targets(model: Model, captured_q: np.ndarray, k: int,
                 rng: np.random.Generator | None = None, candidates=None) -> np.ndarray:
    """
    (k, J) configurations (rad) that, added to captured_q, most raise log det.

    candidates: a :class:`Candidates` (from :func:`prepare_candidates`, reuse it between
    calls: this is what keeps the call cheap), an (C, J) array, or None (2000 sampled).
    """
    if candidates is None:
        candidates = prepare_candidates(model, n=2000, rng=rng)
    cand = _as_candidates(model, candidates)
    captured = np.zeros((0, model.n_joints)) if captured_q is None else \
        np.atleast_2d(np.asarray(captured_q, dtype=float))
    p = len(cand.names)
    M0 = _ridge(p)
    if len(captured):
        S = _rows(model, captured, cand.names, cand.scale)
        S = S.reshape(-1, S.shape[-1])
        M0 = M0 + S.T @ S
    chosen, _ = _greedy(cand.rows, k, np.linalg.inv(M0))   # greedy only: cheap
    return cand.q[chosen]


def uncovered_ranges(model: Model, captured_q: np.ndarray, reachable_q: np.ndarray,
                     bin_width: float | None = None) -> list[list[list[float]]]:
    """
    Per joint, the [lo, hi] intervals the reachable set reaches but no capture has.

    In file units (deg; mm for a prismatic joint). The joint range is cut into bins of
    ``bin_width`` (default 1/36 of the range); a bin is reachable when
    a reachable sample falls in it, covered when a captured pose falls in it or in a
    neighbouring bin. Consecutive reachable, uncovered bins merge into one interval.
    """
    lim = model.limits_deg
    cap = model.q_file(np.atleast_2d(captured_q)) if captured_q is not None and \
        len(captured_q) else np.zeros((0, model.n_joints))
    rea = model.q_file(np.atleast_2d(reachable_q))
    out = []
    for j in range(model.n_joints):
        lo, hi = lim[j]
        w = bin_width or (hi - lo) / 36.0
        nb = max(int(math.ceil((hi - lo) / w)), 1)
        edges = lo + w * np.arange(nb + 1)

        def hit(x):
            b = np.clip(((x - lo) / w).astype(int), 0, nb - 1)
            m = np.zeros(nb, dtype=bool)
            m[b] = True
            return m
        reach = hit(rea[:, j])
        cov = hit(cap[:, j]) if len(cap) else np.zeros(nb, dtype=bool)
        cov = cov | np.r_[cov[1:], False] | np.r_[False, cov[:-1]]
        gap = reach & ~cov
        intervals: list[list[float]] = []
        b = 0
        while b < nb:
            if gap[b]:
                e = b
                while e + 1 < nb and gap[e + 1]:
                    e += 1
                intervals.append([float(edges[b]), float(min(edges[e + 1], hi))])
                b = e + 1
            else:
                b += 1
        out.append(intervals)
    return out
