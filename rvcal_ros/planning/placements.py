"""
Several placements: where to put the pivot (and which bar), and which poses at each.

Both are judged by the predicted distance accuracy over a workspace.

More in docs/modules.md, ``rvcal_ros/planning/placements.py``.
"""
from __future__ import annotations

import math
import string
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from ..errors import ModelError, RvcalError
from ..estimation.residual import weighted
from ..measurement import measurement_of
from ..model import Model, model_from_dict
from .criteria import (CANDIDATE_POSES, WORKSPACE_POSES, Candidate, DistanceCriterion,
                       QuantityCriterion, assemble, candidate_rows, captured_blocks,
                       distance_rms, pivot_fields, robot_names)
from .grid import pivot_grid
from .reachable import sample_placements, sample_reachable

DEFAULT_POSES = 30                # poses per placement


# ----- names -------------------------------------------------------------------------------
def setup_names(n: int) -> list[str]:
    """Return n setup names: A, B, C, ... (then S27, S28, ...)."""
    letters = string.ascii_uppercase
    return [letters[k] if k < len(letters) else f'S{k + 1}' for k in range(n)]


# ----- candidate placements (the criterion and the blocks: .criteria) ----------------------
def default_region(model: Model) -> tuple:
    """
    Return the default grid of placements around the model's (first) pivot.

    x and y +-150 mm (5 and 3 values), heights from -150 to +150 mm (4 values).
    """
    px, py, pz = model.pivot_of(0)
    return ((px - 150.0, px + 150.0, 5), (py - 150.0, py + 150.0, 3),
            (pz - 150.0, pz + 150.0, 4))


def model_bars(model: Model) -> dict[str, float]:
    """Return the bars the model has, by name ('' for a single-placement model's bar)."""
    out = {}
    for k, s in enumerate(model.setups):
        out.setdefault(s.bar, model.bar_of(k))
    return out


def bar_name(length: float, known: dict[str, float]) -> str:
    """Return the name of a bar of ``length`` mm: the model's, else ``b<length>``."""
    for name, x in known.items():
        if abs(x - length) < 1e-6:
            return name or 'bar'
    return f'b{length:g}'.replace('.', '_')


def candidates(model: Model, pivots: np.ndarray, bars: dict[str, float], n: int,
               rng: np.random.Generator, min_poses: int = 20) -> list[Candidate]:
    """Every (pivot, bar) with a reachable sample of n poses under the model's cups."""
    pivots = np.atleast_2d(np.asarray(pivots, dtype=float))
    items = [(p, name, L) for name, L in bars.items() for p in pivots]
    P = np.array([p for p, _, _ in items])
    L = np.array([x for _, _, x in items])
    samples = sample_placements(model, P, L, n, rng)
    out = []
    for (p, name, length), q in zip(items, samples):
        if len(q) >= min_poses:
            out.append(candidate_rows(model, Candidate(p.copy(), float(length), name, q)))
    return out


# ----- choosing placements -------------------------------------------------------------------
def choose_placements(cands: list[Candidate], n_setups: int, k: int, M: np.ndarray,
                      fixed: Sequence[tuple] = (), passes: int = 3) -> tuple[list[int], float]:
    """
    Choose n_setups candidates minimising the predicted distance RMS of k random poses at each.

    Greedy, then exchange; returns their indices. ``fixed``: information blocks of setups
    that are already there (captured poses).
    """
    if len(cands) < n_setups:
        raise ModelError(f'only {len(cands)} candidate placements reach a closed loop under '
                         f'the cups; {n_setups} were asked for (widen the region)')

    def value(chosen):
        return distance_rms(assemble(list(fixed) + [cands[c].info(k) for c in chosen]), M)

    chosen: list[int] = []
    while len(chosen) < n_setups:
        best, best_v = None, math.inf
        for c in range(len(cands)):
            if c in chosen:
                continue
            v = value(chosen + [c])
            if v < best_v:
                best, best_v = c, v
        if best is None:                 # nothing identifiable yet: take pairs
            pair, best_v = None, math.inf
            for a in range(len(cands)):
                for b in range(a + 1, len(cands)):
                    if a in chosen or b in chosen or len(chosen) + 2 > n_setups:
                        continue
                    v = value(chosen + [a, b])
                    if v < best_v:
                        pair, best_v = [a, b], v
            if pair is None:
                best = next(c for c in range(len(cands)) if c not in chosen)
                chosen.append(best)
            else:
                chosen += pair
            continue
        chosen.append(best)
    current = value(chosen)
    for _ in range(passes):
        improved = False
        for pos in range(len(chosen)):
            for c in range(len(cands)):
                if c in chosen:
                    continue
                trial = chosen[:pos] + [c] + chosen[pos + 1:]
                v = value(trial)
                if v < current * (1 - 1e-9):
                    chosen, current, improved = trial, v, True
        if not improved:
            break
    return chosen, current


# ----- choosing poses ---------------------------------------------------------------------
def full_rows(cands: list[Candidate], chosen: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """
    Return the rows of every chosen candidate's sample in the assembled parameter space.

    And the setup (position in `chosen`) of each row.
    """
    pr = cands[chosen[0]].R.shape[1]
    f = cands[chosen[0]].V.shape[1]
    rows, owner = [], []
    for k, c in enumerate(chosen):
        cd = cands[c]
        A = np.zeros((len(cd.q), pr + f * len(chosen)))
        A[:, :pr] = cd.R
        A[:, pr + f * k:pr + f * (k + 1)] = cd.V
        rows.append(A)
        owner.append(np.full(len(cd.q), k))
    return np.concatenate(rows), np.concatenate(owner)


def i_optimal(A: np.ndarray, owner: np.ndarray, quota: Sequence[int], M: np.ndarray,
              I0: np.ndarray | None = None, passes: int = 4) -> np.ndarray:
    """
    Return row indices of A (quota[s] rows of each setup s) minimising trace(C M).

    C is the inverse of I0 + the chosen rows' information: greedy, then exchange within a
    setup.

    Columns are scaled to unit RMS and a small ridge keeps C finite while the design is
    still short of rank; the ridge is far below any row's information.
    """
    n, p = A.shape
    m = len(M)
    s = np.sqrt(np.mean(A ** 2, axis=0))
    s = np.where(s > 0, s, 1.0)
    As = A / s
    Ms = np.zeros((p, p))
    Ms[:m, :m] = M / np.outer(s[:m], s[:m])
    base = 1e-8 * np.eye(p) * len(A) if I0 is None else I0 / np.outer(s, s) + 1e-8 * np.eye(p)
    Minv = np.linalg.inv(base)
    chosen: list[int] = []
    left = np.array(quota, dtype=int).copy()
    taken = np.zeros(n, dtype=bool)
    while left.sum() > 0:
        G = As @ Minv
        gain = np.einsum('ij,jk,ik->i', G, Ms, G) / (1.0 + np.einsum('ij,ij->i', G, As))
        gain[taken | (left[owner] <= 0)] = -np.inf
        j = int(np.argmax(gain))
        chosen.append(j)
        taken[j] = True
        left[owner[j]] -= 1
        v = Minv @ As[j]
        Minv -= np.outer(v, v) / (1.0 + As[j] @ v)
    for _ in range(passes):
        improved = False
        for pos in range(len(chosen)):
            i = chosen[pos]
            a = As[i]
            v = Minv @ a
            Mi = Minv + np.outer(v, v) / (1.0 - a @ v)          # without row i
            G = As @ Mi
            gain = np.einsum('ij,jk,ik->i', G, Ms, G) / (1.0 + np.einsum('ij,ij->i', G, As))
            gain[taken | (owner != owner[i])] = -np.inf
            gi = Mi @ a
            own = (gi @ Ms @ gi) / (1.0 + a @ gi)
            j = int(np.argmax(gain))
            if gain[j] > own * (1 + 1e-9) + 1e-15:
                taken[i], taken[j] = False, True
                chosen[pos] = j
                v = Mi @ As[j]
                Minv = Mi - np.outer(v, v) / (1.0 + As[j] @ v)
                improved = True
        if not improved:
            break
    return np.array(chosen, dtype=int)


# ----- the plan ------------------------------------------------------------------------------
@dataclass
class SetupPlan:
    model: Model                              # loadable: the chosen setups and bars
    poses: dict[str, np.ndarray]              # setup name -> (K, J) rad
    predicted_rms_mm: float                   # first order, over the workspace pairs
    random_rms_mm: float                      # the same placements, K random poses each
    workspace_poses: int
    workspace_source: str                     # 'user' or 'reachable'
    candidates: int                           # placements that reach a closed loop
    per_setup: list[dict] = field(default_factory=list)


def with_setups(model: Model, placements: Sequence[tuple[str, np.ndarray, str, float]]
                ) -> Model:
    """
    Return `model` with its placements replaced by (setup name, pivot, bar name, bar length).

    One tuple for each setup: the robot's free set and every setup's pivot fields the
    model frees; the model's pivot uncertainty goes to the first setup (it fixes the gauge
    the same way), a bar length's to each bar.
    """
    d = model.to_dict()
    for k in ('pivot', 'bar_length', 'setups', 'bars'):
        d.pop(k, None)
    bars: dict[str, float] = {}
    for _, _, bname, length in placements:
        bars.setdefault(bname, float(length))
    d['bars'] = bars
    d['setups'] = [{'name': name, 'pivot': {c: float(v) for c, v in zip('xyz', pivot)},
                    'bar': bname} for name, pivot, bname, _ in placements]
    pf = pivot_fields(model)
    d['free'] = robot_names(model) + [f'{name}.pivot.{c}' for name, _, _, _ in placements
                                      for c in pf]
    unc = {}
    first = placements[0][0]
    for k, v in model.uncertainty.items():
        p = model.layout.param(k)
        if p.group == 'pivot':
            if p.owner == model.setups[0].name:
                unc[f'{first}.pivot.{p.field}'] = v
        elif p.group == 'bar':
            for b in bars:
                unc[f'bar.{b}'] = v
        else:
            unc[k] = v
    d['uncertainty'] = unc
    return model_from_dict(d, f'{model.name} plan')


def workspace_sample(cands: list[Candidate], n: int, rng: np.random.Generator) -> np.ndarray:
    """Return n configurations drawn evenly from the candidates' samples (a workspace)."""
    per = max(int(math.ceil(n / max(len(cands), 1))), 2)
    q = np.concatenate([c.q[rng.permutation(len(c.q))[:per]] for c in cands])
    return q[rng.permutation(len(q))[:n]]


def search_setups(model: Model, n_setups: int, n_poses: int = DEFAULT_POSES,
                  region=None, bars: dict[str, float] | None = None,
                  workspace: np.ndarray | None = None,
                  rng: np.random.Generator | None = None, n_candidate: int = CANDIDATE_POSES,
                  progress: Callable[[str], None] | None = None) -> SetupPlan:
    """
    N placements and K poses at each minimising the predicted distance error.

    region: pivot grid ((x0, x1, nx), (y...), (z...)) or an (P, 3) array (default
    :func:`default_region`); bars: {name: length} to choose from (default: the model's);
    workspace: (W, J) task poses (rad), default a sample of everything the candidate
    placements reach under the cups.
    """
    _ballbar_only(model, 'planning placements')
    rng = np.random.default_rng() if rng is None else rng
    if n_setups < 1:
        raise ModelError('the number of setups must be at least 1')
    if n_poses < 2:
        raise ModelError('the number of poses per setup must be at least 2')
    if not robot_names(model):
        raise ModelError('the model frees no robot parameter: nothing to plan for')
    region = default_region(model) if region is None else region
    piv = np.asarray(region, dtype=float) if not isinstance(region, tuple) else \
        pivot_grid(region)
    if piv.ndim != 2 or piv.shape[1] != 3:
        raise ModelError('pivots must be an (N, 3) list of x, y, z positions')
    bars = model_bars(model) if bars is None else dict(bars)
    if any(v <= 0 for v in bars.values()):
        raise ModelError('bar lengths must be positive')
    say = progress or (lambda text: None)
    say(f'sampling {len(piv) * len(bars)} candidate placements ...')
    cands = candidates(model, piv, bars, n_candidate, rng)
    if not cands:
        raise ModelError('no candidate placement reaches a closed loop under the cups '
                         '(check the region, the bars and the cups)')
    if workspace is None:
        q_ws, source = workspace_sample(cands, WORKSPACE_POSES, rng), 'reachable'
    else:
        q_ws, source = np.atleast_2d(workspace), 'user'
    crit = DistanceCriterion(model, q_ws)
    say(f'{len(cands)} placements reach a closed loop; choosing {n_setups} ...')
    return plan_from(model, cands, crit, n_setups, n_poses, source)


def plan_from(model: Model, cands: list[Candidate], crit: DistanceCriterion, n_setups: int,
              n_poses: int, source: str = 'reachable') -> SetupPlan:
    """Make the plan from candidates already sampled and a criterion already formed."""
    chosen, random_rms = choose_placements(cands, n_setups, n_poses, crit.M)
    A, owner = full_rows(cands, chosen)
    pick = i_optimal(A, owner, [n_poses] * n_setups, crit.M)
    names = setup_names(n_setups)
    poses = {}
    rows = A[pick]
    pred = distance_rms(rows.T @ rows, crit.M)
    offset = np.cumsum([0] + [len(cands[c].q) for c in chosen])
    per_setup = []
    placements = []
    for k, c in enumerate(chosen):
        sel = pick[owner[pick] == k] - offset[k]
        poses[names[k]] = cands[c].q[np.sort(sel)]
        bname = bar_name(cands[c].bar, model_bars(model))
        placements.append((names[k], cands[c].pivot, bname, cands[c].bar))
        per_setup.append({'name': names[k], 'pivot': [float(x) for x in cands[c].pivot],
                          'bar': bname, 'bar_length': cands[c].bar,
                          'reachable': cands[c].q})
    out = with_setups(model, placements)
    return SetupPlan(out, poses, pred, random_rms, len(crit.q), source, len(cands), per_setup)


def random_setups(model: Model, cands: list[Candidate], n_setups: int, n_poses: int,
                  M: np.ndarray, rng: np.random.Generator, optimal_poses: bool = False
                  ) -> float:
    """
    Return the predicted distance RMS of n_setups placements drawn at random.

    Drawn from the candidates, with n_poses random poses at each (or I-optimal ones): the
    baseline a plan beats.
    """
    chosen = list(rng.choice(len(cands), n_setups, replace=False))
    A, owner = full_rows(cands, chosen)
    if optimal_poses:
        pick = i_optimal(A, owner, [n_poses] * n_setups, M)
    else:
        offset = np.cumsum([0] + [len(cands[c].q) for c in chosen])
        pick = np.concatenate([offset[k] + rng.choice(len(cands[c].q), n_poses, False)
                               for k, c in enumerate(chosen)])
    rows = A[pick]
    return distance_rms(rows.T @ rows, M)


# ----- guidance: another pose here, or another placement ----------------------------------
@dataclass
class NextAdvice:
    now_mm: float                 # predicted distance RMS of the captured poses
    here_mm: float                # ... with k more poses at the current placement(s)
    move_mm: float                # ... with k poses at the best new placement instead
    k: int
    pivot: np.ndarray | None      # the best new placement's pivot
    bar: float | None
    bar_name: str | None
    targets: np.ndarray           # (k, J) best poses here (rad)
    move_targets: np.ndarray      # (k, J) poses at the new placement (rad)
    setup_name: str = ''          # the new placement is this setup of the model
    quantity: str = 'distance'    # what the predictions are of (the instrument's)
    searched: bool = True         # False: no other placement was searched

    @property
    def move(self) -> bool:
        return self.move_mm < self.here_mm

    def text(self) -> str:
        here = (f'{self.k} more poses here: predicted {self.quantity} error '
                f'{_fmt(self.now_mm)} -> {_fmt(self.here_mm)} mm')
        if self.pivot is None:
            if not self.searched:
                return here
            return here + ' (no other placement in the region reaches a closed loop)'
        move = (f'{self.k} poses with the pivot moved to '
                + (f'setup {self.setup_name} ' if self.setup_name else '')
                + f'({self.pivot[0]:.0f}, {self.pivot[1]:.0f}, {self.pivot[2]:.0f}) mm'
                + (f' on bar {self.bar_name}' if self.bar_name else '')
                + f': {_fmt(self.move_mm)} mm')
        verdict = 'move the pivot' if self.move else 'stay: another pose here helps more'
        return f'{here}; {move}: {verdict}'


def _fmt(x: float) -> str:
    return f'{x:.3g}' if math.isfinite(x) else 'not identifiable'


def advise_next(model: Model, q: np.ndarray, setup: np.ndarray | None = None, k: int = 10,
                region=None, bars: dict[str, float] | None = None,
                workspace: np.ndarray | None = None,
                rng: np.random.Generator | None = None, sigma_scale: float = 1.0,
                n_candidate: int = 120) -> NextAdvice:
    """
    Advise k more poses at the current placement(s) or k poses at a new placement.

    Whichever lowers the predicted distance error more. Workspace: the task poses, else
    the captured poses together with what the candidate placements reach.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    q = np.atleast_2d(np.asarray(q, dtype=float))
    setup = np.zeros(len(q), dtype=int) if setup is None else np.asarray(setup, dtype=int)
    if not measurement_of(model).closed_loop:
        return _advise_here(model, q, setup, k, workspace, rng, sigma_scale, n_candidate)
    blocks, used, _ = captured_blocks(model, q, setup, sigma_scale)
    if not blocks:
        raise ModelError('no captured poses to advise on')
    region = default_region(model) if region is None else region
    piv = np.asarray(region, dtype=float) if not isinstance(region, tuple) else \
        pivot_grid(region)
    bars = model_bars(model) if bars is None else bars
    cands = candidates(model, piv, bars, n_candidate, rng)
    # the model's own setups that have no poses yet come first: they are planned
    spare = [s for s in range(model.n_setups) if s not in used]
    if spare:
        own = sample_placements(model, np.array([model.pivot_of(s) for s in spare]),
                                np.array([model.bar_of(s) for s in spare]), n_candidate, rng)
        mine = []
        for s, qs in zip(spare, own):
            if len(qs) >= 20:
                c = candidate_rows(model, Candidate(model.pivot_of(s).copy(), model.bar_of(s),
                                                    model.setups[s].bar, qs))
                c.setup_name = model.setup_names[s]
                mine.append(c)
        cands = mine + cands
    # the current placements' own reachable samples (for poses here)
    here = [candidate_rows(model, Candidate(model.pivot_of(s), model.bar_of(s),
                                            model.setups[s].bar, qs))
            for s, qs in zip(used, sample_placements(
                model, np.array([model.pivot_of(s) for s in used]),
                np.array([model.bar_of(s) for s in used]), n_candidate, rng))]
    if workspace is None:
        pool = [c.q for c in here]
        if cands:
            pool.append(workspace_sample(cands, WORKSPACE_POSES // 2, rng))
        q_ws = np.concatenate([q] + pool)
    else:
        q_ws = np.atleast_2d(workspace)
    crit = DistanceCriterion(model, q_ws)
    I_now = assemble(blocks)
    now = distance_rms(I_now, crit.M)
    # k more poses here: I-optimal among the current placements' samples
    here_ok = [c for c in here if len(c.q)]
    pr = len(crit.M)
    f = blocks[0][2].shape[0]
    targets = np.zeros((0, model.n_joints))
    here_v = now
    if here_ok:
        A = []
        for j, c in enumerate(here):
            if not len(c.q):
                continue
            block = np.zeros((len(c.q), pr + f * len(blocks)))
            block[:, :pr] = c.R
            block[:, pr + f * j:pr + f * (j + 1)] = c.V
            A.append(block)
        A = np.concatenate(A)
        pick = i_optimal(A, np.zeros(len(A), dtype=int), [min(k, len(A))], crit.M, I0=I_now)
        here_v = distance_rms(I_now + A[pick].T @ A[pick], crit.M)
        targets = np.concatenate([c.q for c in here_ok])[pick]
    # k poses at a new placement
    best_v, best_c = math.inf, None
    move_targets = np.zeros((0, model.n_joints))
    for ci, c in enumerate(cands):
        if any(np.allclose(c.pivot, model.pivot_of(s)) and abs(c.bar - model.bar_of(s)) < 1e-9
               for s in used):
            continue
        v = distance_rms(assemble(blocks + [c.info(k)]), crit.M)
        if v < best_v:
            best_v, best_c = v, ci
    if best_c is not None:
        c = cands[best_c]
        n_now = I_now.shape[0]
        A = np.zeros((len(c.q), n_now + f))
        A[:, :pr] = c.R
        A[:, n_now:] = c.V
        I0 = np.zeros((n_now + f, n_now + f))
        I0[:n_now, :n_now] = I_now
        pick = i_optimal(A, np.zeros(len(A), dtype=int), [min(k, len(A))], crit.M, I0=I0)
        best_v = distance_rms(I0 + A[pick].T @ A[pick], crit.M)
        move_targets = c.q[pick]
        return NextAdvice(now, here_v, best_v, k, c.pivot, c.bar, c.bar_name, targets,
                          move_targets, c.setup_name)
    return NextAdvice(now, here_v, math.inf, k, None, None, None, targets, move_targets)


def advice_for(res, workspace: np.ndarray | None = None) -> NextAdvice | None:
    """
    Return the advice for a calibration result (:func:`advise_next`), or None (none found).

    The one source of advice: ``rvcal calibrate`` and the live calibrator both pass it to
    the verdict (:func:`rvcal_ros.estimation.accuracy.verdict`), so that the summary, the
    reply, the result file and the status say the same. ``k``: as many more poses as
    each placement has (at least 10).
    """
    used = np.asarray(res.used)
    setup = (np.zeros(len(used), dtype=int) if res.setup is None
             else np.asarray(res.setup, dtype=int)[used])
    from ..estimation.blas import one_thread
    try:
        with one_thread():             # small products: one BLAS thread (estimation.blas)
            return advise_next(res.nominal, res.poses[used], setup,
                               k=max(10, len(used) // max(len(set(setup.tolist())), 1)),
                               workspace=workspace, rng=np.random.default_rng(0),
                               sigma_scale=res.sigma_scale)
    except RvcalError:
        return None          # no other placement reachable: the verdict says what helps


def _ballbar_only(model: Model, what: str) -> None:
    if not measurement_of(model).closed_loop:
        raise ModelError(f'{what} is for a fixed ball-bar; model {model.name!r} measures '
                         f'with a {model.measurement.type} instrument')


def i_optimal_blocks(A: np.ndarray, n: int, M: np.ndarray, I0: np.ndarray,
                     owner: np.ndarray | None = None, quota: Sequence[int] | None = None
                     ) -> np.ndarray:
    """
    Return n poses (blocks of A, (C, k, P)) that most lower trace(C M), C = (I0 + info)^-1.

    Greedy on the whole pose: adding block a lowers trace(C M) by
    trace(G^T S^-1 G M) with G = a C, S = I + a C a^T. Columns scaled to unit RMS, a
    small ridge keeps C finite while the design is short of rank. ``owner`` (C,) and
    ``quota``: at most quota[s] poses of owner s (then n is their sum).
    """
    C, k, p = A.shape
    owner = np.zeros(C, dtype=int) if owner is None else np.asarray(owner, dtype=int)
    left = np.array([n] if quota is None else quota, dtype=int)
    n = int(left.sum())
    s = np.sqrt(np.mean(A.reshape(-1, p) ** 2, axis=0))
    s = np.where(s > 0, s, 1.0)
    As = A / s
    Ms = M / np.outer(s, s)
    Minv = np.linalg.inv(I0 / np.outer(s, s) + 1e-8 * np.eye(p))
    chosen: list[int] = []
    for _ in range(min(n, C)):
        G = As @ Minv                                            # (C, k, P)
        S = G @ As.transpose(0, 2, 1) + np.eye(k)                # (C, k, k)
        GM = G @ Ms                                              # (C, k, P)
        gain = np.einsum('cij,cji->c', np.linalg.solve(S, GM), G.transpose(0, 2, 1))
        gain[chosen] = -np.inf
        gain[left[owner] <= 0] = -np.inf
        j = int(np.argmax(gain))
        chosen.append(j)
        left[owner[j]] -= 1
        V = Minv @ As[j].T
        Minv = Minv - V @ np.linalg.solve(np.eye(k) + As[j] @ V, V.T)
    return np.array(chosen, dtype=int)


def _advise_here(model: Model, q: np.ndarray, setup: np.ndarray, k: int, workspace,
                 rng: np.random.Generator, sigma_scale: float, n_candidate: int
                 ) -> NextAdvice:
    """
    Advise k more poses for an instrument other than a fixed ball-bar (no move searched).

    The information of the captured poses and of candidates over the joint limits, each
    pose's rows one block; the criterion the instrument's accuracy quantity over the
    workspace (default: the captured poses and the candidates).
    """
    from ..estimation.identifiability import analyse
    kind = measurement_of(model)
    names = analyse(model, q, setup=setup).estimated
    if not names:
        raise ModelError('no free parameter is identifiable from the captured poses')
    f = 1.0 / max(sigma_scale, 1e-12)
    J = weighted(model, q, names, setup=setup)[1] * f
    I_now = J.T @ J
    cand = sample_reachable(model, max(n_candidate, 2 * k), rng)
    A = weighted(model, cand, names)[1].reshape(len(cand), kind.k, len(names)) * f
    q_ws = np.concatenate([q, cand]) if workspace is None else np.atleast_2d(workspace)
    Aw, _ = kind.accuracy_rows(model, q_ws[np.linspace(0, len(q_ws) - 1, min(
        len(q_ws), WORKSPACE_POSES)).astype(int)], names)
    Mw = np.einsum('ndp,ndq->pq', Aw, Aw) / len(Aw)
    now = distance_rms(I_now, Mw)
    pick = i_optimal_blocks(A, min(k, len(A)), Mw, I_now)
    sel = A[pick].reshape(-1, len(names))
    here = distance_rms(I_now + sel.T @ sel, Mw)
    return NextAdvice(now, here, math.inf, k, None, None, None, cand[pick],
                      np.zeros((0, model.n_joints)), quantity=kind.quantity, searched=False)


def _plan_poses_any(model: Model, k: int, rng: np.random.Generator, n_candidate: int,
                    workspace) -> tuple[dict[str, np.ndarray], float, QuantityCriterion]:
    """Plan k poses at each setup (station) of an instrument without a closed loop."""
    from ..estimation.identifiability import analyse
    kind = measurement_of(model)
    qs = [sample_reachable(model, max(n_candidate, k), rng) for _ in range(model.n_setups)]
    q = np.concatenate(qs)
    S = np.repeat(np.arange(model.n_setups), [len(x) for x in qs])
    sub = np.linspace(0, len(q) - 1, min(len(q), 400)).astype(int)
    names = analyse(model, q[sub], setup=S[sub]).estimated
    if not names:
        raise ModelError('no free parameter is identifiable from the reachable set')
    A = weighted(model, q, names, setup=S)[1].reshape(len(q), kind.k, len(names))
    crit = QuantityCriterion(model, q if workspace is None else workspace, names)
    pick = i_optimal_blocks(A, k * model.n_setups, crit.M, np.zeros((len(names),) * 2),
                            owner=S, quota=[k] * model.n_setups)
    rows = A[pick].reshape(-1, len(names))
    out = {name: q[np.sort(pick[S[pick] == s])] for s, name in enumerate(model.setup_names)}
    return out, distance_rms(rows.T @ rows, crit.M), crit


# ----- poses for the model's own placements ---------------------------------------------


def check_pose_count(model: Model, k: int) -> None:
    """
    Refuse (ModelError) k poses per placement too few to calibrate the model from.

    As :func:`rvcal_ros.estimation.calibrate.calibrate` does: the rows must outnumber the
    combinations the model identifies from a sound pose set, so that a residual is left
    to judge the fit (a plan of fewer predicts an infinite error).
    """
    from ..estimation.identifiability import generic_rank
    rows = measurement_of(model).k
    setups = model.n_setups
    expected = generic_rank(model)
    if k * setups * rows > expected:
        return
    least = math.ceil(math.ceil((expected + 1) / rows) / setups)
    better = math.ceil(math.ceil(3 * expected / rows) / setups)
    per = ' per setup' if setups > 1 else ''
    raise ModelError(f'--poses {k}{per} is too few for the {expected} parameter '
                     f'combinations model {model.name!r} identifies: plan at least {least}'
                     f'{per}, better {better}, so that a residual is left to judge the fit')


def plan_poses(model: Model, k: int, rng: np.random.Generator, n_candidate: int = 1500,
               workspace: np.ndarray | None = None) -> tuple[dict[str, np.ndarray], float,
                                                             DistanceCriterion]:
    """
    Plan k poses at each of the model's own placements.

    Minimising the predicted distance error (I-optimal) over the workspace (default: what
    those placements reach). Returns {setup name: (k, J) rad}, the predicted RMS and the
    criterion. For an instrument other than a fixed ball-bar the candidates are drawn
    over the joint limits (no closed loop), each pose's rows one block, and the criterion
    is the instrument's accuracy quantity (:func:`_plan_poses_any`).
    """
    check_pose_count(model, k)
    if not measurement_of(model).closed_loop:
        return _plan_poses_any(model, k, rng, n_candidate, workspace)
    piv = np.array([model.pivot_of(s) for s in range(model.n_setups)])
    bars = np.array([model.bar_of(s) for s in range(model.n_setups)])
    samples = sample_placements(model, piv, bars, n_candidate, rng)
    cands = []
    for s, qs in enumerate(samples):
        if len(qs) < k:
            name = model.setup_names[s]
            raise ModelError(f'setup {name or "(the placement)"} reaches only {len(qs)} '
                             f'closed-loop poses under the cups; asked for {k}')
        cands.append(candidate_rows(model, Candidate(piv[s].copy(), float(bars[s]),
                                                     model.setups[s].bar, qs)))
    q_ws = workspace_sample(cands, WORKSPACE_POSES, rng) if workspace is None else workspace
    crit = DistanceCriterion(model, q_ws)
    chosen = list(range(len(cands)))
    A, owner = full_rows(cands, chosen)
    pick = i_optimal(A, owner, [k] * len(cands), crit.M)
    rows = A[pick]
    offset = np.cumsum([0] + [len(c.q) for c in cands])
    out = {}
    for s in chosen:
        sel = np.sort(pick[owner[pick] == s] - offset[s])
        out[model.setup_names[s]] = cands[s].q[sel]
    return out, distance_rms(rows.T @ rows, crit.M), crit
