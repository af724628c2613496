"""
A verify placement for a single ball-bar placement: poses that see what it cannot.

More in docs/modules.md, ``rvcal_ros/planning/verify.py``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model import Model
from ..model.kinematics import forward


@dataclass
class VerifyPlan:
    """The proposed verify placement and its poses."""

    pivot: np.ndarray           # (3,) mm, base frame
    bar: float                  # mm
    q: np.ndarray               # (k, J) q units
    seen: float                 # mean over the poses of sum_d (u . d)^2, in [0, 1]
    here: float                 # the same for the calibration's own poses (what it saw)


def seen_share(model: Model, q: np.ndarray, pivot: np.ndarray, directions) -> np.ndarray:
    """Return per pose sum_d (u . d)^2: how much of ``directions`` its bar measures."""
    D = np.atleast_2d(np.asarray(directions, dtype=float))
    D = D / np.linalg.norm(D, axis=1, keepdims=True)
    u = forward(model, q, jacobians=False).E - np.asarray(pivot, dtype=float)
    u = u / np.maximum(np.linalg.norm(u, axis=1), 1e-12)[:, None]
    return np.sum((u @ D.T) ** 2, axis=1)


def verify_placement(model: Model, directions, k: int, rng: np.random.Generator,
                     pivots: np.ndarray | None = None, samples: int = 300,
                     q_fitted: np.ndarray | None = None) -> VerifyPlan:
    """
    Return the verify placement whose poses see ``directions`` most, and its ``k`` poses.

    ``model`` a single-placement ball-bar model (the calibrated one); ``pivots`` (P, 3)
    the candidates (default: :func:`~.placements.default_region`'s grid); ValueError
    when no candidate reaches ``k`` poses.
    """
    from .placements import candidates, default_region
    from .grid import pivot_grid
    if pivots is None:
        pivots = pivot_grid(default_region(model))
    bar = float(model.bar_of(0))
    cands = [c for c in candidates(model, pivots, {'': bar}, samples, rng, min_poses=k)
             if len(c.q) >= k]
    if not cands:
        raise ValueError(f'no candidate placement reaches {k} poses with the bar {bar:g} mm')
    scored = [(float(np.mean(seen_share(model, c.q, c.pivot, directions))), c)
              for c in cands]
    best, cand = max(scored, key=lambda t: t[0])
    share = seen_share(model, cand.q, cand.pivot, directions)
    spread = 0.1 * float(np.linalg.norm(np.ptp(cand.q, axis=0)))
    chosen: list[int] = []
    for i in np.argsort(share)[::-1]:
        if all(np.linalg.norm(cand.q[i] - cand.q[j]) > spread for j in chosen):
            chosen.append(int(i))
        if len(chosen) == k:
            break
    for i in np.argsort(share)[::-1]:           # too few spread ones: the best of the rest
        if len(chosen) == k:
            break
        if int(i) not in chosen:
            chosen.append(int(i))
    here = (float(np.mean(seen_share(model, q_fitted, model.pivot_of(0), directions)))
            if q_fitted is not None and len(q_fitted) else float('nan'))
    return VerifyPlan(np.asarray(cand.pivot, dtype=float), bar, cand.q[chosen],
                      float(np.mean(share[chosen])), here)


# the live guidance: the verify captures a single ball-bar placement ends with
GUIDE_POSES = 12            # the recorder registers the new pivot on the first of them
GUIDE_SETUP = 'verify'      # the setup name the guidance proposes for the new pivot


def verify_guidance(model: Model, blind: dict | None, q_fitted=None, k: int = GUIDE_POSES,
                    setup: str = GUIDE_SETUP) -> dict | None:
    """
    Return where a single ball-bar placement's verify captures go, for the live status.

    ``model`` the calibrated model, ``blind`` its verdict's directions it cannot see
    (:func:`rvcal_ros.estimation.accuracy.blind_spots`; None: nothing to propose).
    ``{'setup', 'pivot' (mm), 'bar' (mm), 'poses' (k, J) file units, 'seen'}``: the
    recorder's ``setup`` to name it with (role verify: a new pivot, registered on the
    first captures), the pivot and bar of :func:`verify_placement`, its poses; None when
    no placement reaches ``k`` poses.
    """
    if not isinstance(blind, dict) or not blind.get('directions'):
        return None
    try:
        plan = verify_placement(model, blind['directions'], k, np.random.default_rng(0),
                                q_fitted=q_fitted)
    except ValueError:
        return None
    return {'setup': setup, 'pivot': [round(float(x), 1) for x in plan.pivot],
            'bar': round(float(plan.bar), 3),
            'poses': [[round(float(x), 2) for x in row] for row in model.q_file(plan.q)],
            'seen': round(float(plan.seen), 3)}


def guidance_text(plan: dict, register: int) -> str:
    """Say the verify placement the live status proposes (``register``: its first captures)."""
    p = plan['pivot']
    return (f'verify at a new pivot: move the pivot to ({p[0]:.0f}, {p[1]:.0f}, {p[2]:.0f}) '
            f'mm (bar {plan["bar"]:g} mm), then rvcal param set /rvcal/recorder role verify '
            f'and rvcal param set /rvcal/recorder setup {plan["setup"]}: its first '
            f'{register} captures register the pivot, the next are judged; the poses: '
            'verify_target_*')
