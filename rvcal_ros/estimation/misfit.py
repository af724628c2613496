"""
Misfit is not an outlier: what the outlier test flags, judged before anything is rejected.

More in docs/modules.md, ``rvcal_ros/estimation/misfit.py``.
"""
from __future__ import annotations

import math

import numpy as np

from ..measurement import measurement_of
from .crossval import DEFAULT_FOLDS, fold_of, held_out_rows

GAP = 2             # captures at most this far apart (in one setup) are consecutive
NEAR = 1.0          # times the median nearest-neighbour distance: nearby configurations
MIN_GROUP = 3       # flagged poses that make a group: systematic misfit
SAME_WAY = 0.8      # or two whose rows (several per pose) point the same way


def groups(model, q: np.ndarray, setup: np.ndarray, flagged: np.ndarray,
           r: np.ndarray | None = None) -> list[np.ndarray]:
    """
    Return the linked flagged poses, at least MIN_GROUP of them: each a sorted index array.

    ``r`` (N, k) the rows: with several rows per pose, a linked pair whose rows point the
    same way (cosine above :data:`SAME_WAY`) is a group too: two gross errors of a
    3-D instrument seldom agree in direction, a misfit's neighbours do.
    """
    flagged = np.sort(np.asarray(flagged, dtype=int))
    if len(flagged) < 2:
        return []
    lim = np.asarray(model.q_limits, dtype=float)
    w = np.maximum(lim[:, 1] - lim[:, 0], 1e-9)
    X = q / w
    near = NEAR * float(np.sqrt(np.median(_nearest2(X)))) if len(X) > 1 else 0.0
    parent = list(range(len(flagged)))

    def root(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a
    for a in range(len(flagged)):
        for b in range(a + 1, len(flagged)):
            i, j = flagged[a], flagged[b]
            linked = (abs(int(j) - int(i)) <= GAP and setup[i] == setup[j]) or \
                float(np.linalg.norm(X[i] - X[j])) <= near
            if linked:
                parent[root(a)] = root(b)
    comps: dict[int, list[int]] = {}
    for a in range(len(flagged)):
        comps.setdefault(root(a), []).append(int(flagged[a]))

    def same_way(c):
        if r is None or r.shape[1] < 2 or len(c) != 2:
            return False
        a, b = r[c[0]], r[c[1]]
        den = float(np.linalg.norm(a) * np.linalg.norm(b))
        return den > 0 and float(a @ b) / den > SAME_WAY
    return [np.array(sorted(c)) for c in comps.values()
            if len(c) >= MIN_GROUP or same_way(sorted(c))]


def _nearest2(X: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Return each row's squared distance to its nearest other row (in chunks of rows)."""
    sq = np.sum(X * X, axis=1)
    out = np.empty(len(X))
    for a in range(0, len(X), chunk):
        d2 = sq[a:a + chunk, None] + sq[None, :] - 2.0 * X[a:a + chunk] @ X.T
        d2[np.arange(len(d2)), np.arange(a, a + len(d2))] = np.inf
        out[a:a + chunk] = np.maximum(d2.min(axis=1), 0.0)
    return out


def region(model, q: np.ndarray, group: np.ndarray, setup: np.ndarray | None = None) -> str:
    """
    Return where in joint space a group sits: the joints that set it apart.

    The joint whose end of the range the group holds ("column above 3.87 m": fewer poses
    at or above its least value there than anywhere else, and fewer than half) and the
    joint whose range it fills least (its span holding under half the poses).
    """
    qf = np.asarray(model.q_file(q), dtype=float)
    if len(group) == len(q):
        return 'no one region of joint space'
    end, narrow = (None, 0.5, ''), (None, 0.5)
    for j in range(qf.shape[1]):
        lo, hi = float(qf[group, j].min()), float(qf[group, j].max())
        above = float(np.mean(qf[:, j] >= lo - 1e-9))      # the poses at or above its least
        below = float(np.mean(qf[:, j] <= hi + 1e-9))
        for share, text in ((above, f'above {lo:.4g}'), (below, f'below {hi:.4g}')):
            if share < end[1] - 1e-12:
                end = (j, share, text)
        span = float(np.mean((qf[:, j] >= lo - 1e-9) & (qf[:, j] <= hi + 1e-9)))
        if span < narrow[1] - 1e-12:
            narrow = (j, span)
    out = []
    if end[0] is not None:
        out.append(f'{model.joint_names[end[0]]} {end[2]} {model.joint_units[end[0]]}')
    j = narrow[0]
    if j is not None and j != end[0]:
        lo, hi = float(qf[group, j].min()), float(qf[group, j].max())
        out.append(f'{model.joint_names[j]} {lo:.4g} to {hi:.4g} {model.joint_units[j]}')
    if setup is not None and model.n_setups > 1 and len(set(setup[group].tolist())) == 1:
        out.append(f'setup {model.setup_names[int(setup[group[0]])]}')
    return ', '.join(out) or 'no one region of joint space'


def ranges(indices) -> str:
    """Return sorted indices as runs: 199–203, 234–237, 255."""
    idx = sorted(int(i) for i in indices)
    runs, start = [], None
    for a, b in zip(idx, idx[1:] + [None]):
        start = a if start is None else start
        if b is None or b != a + 1:
            runs.append(f'{start}' if start == a else f'{start}–{a}')
            start = None
    return ', '.join(runs)


def misfit_line(group: dict) -> str:
    """Return the summary's line for one group of the result's ``misfit``."""
    lo, hi = group['residual_mm']
    signed = group.get('signed', True)
    size = (f'{lo:+.3g} to {hi:+.3g} mm' if signed else f'{lo:.3g} to {hi:.3g} mm')
    return (f'systematic misfit, kept (not outliers): poses {ranges(group["poses"])}: '
            f'{size}, {group["region"]}: the model lacks something there')


def cv_rms(model, q, names, S, V, est, vector, index, scored: np.ndarray,
           folds: int = DEFAULT_FOLDS) -> float:
    """Return the k-fold held-out RMS (mm, norm of each pose's rows) over ``scored`` poses."""
    e = held_out_rows(model, q, names, S, V, est, fold_of(index, folds), vector)
    per = np.linalg.norm(e, axis=1)[scored]
    return float(np.sqrt(np.mean(per ** 2))) if len(per) else math.nan


def judge(model, q: np.ndarray, names: list[str], x: np.ndarray, used: np.ndarray, opts,
          S: np.ndarray, V, est, refit, info: dict):
    """
    Keep the flagged groups (misfit), reject the isolated rest only when CV improves.

    ``x``: the fit on ``used`` (the outlier test's inliers); ``refit(rows, x0)`` fits
    the poses ``rows`` from x0 and returns the solver's result. Returns (x, used, info:
    the outlier test's record with ``misfit`` and ``cross_validation``).
    """
    n = len(q)
    flagged = np.setdiff1d(np.arange(n), used)
    if not len(flagged):
        return x, used, info
    k = measurement_of(model).k
    idx = model.layout.indices(names)
    from .residual import rows

    def vec(xx):
        v = model.vector.copy()
        v[idx] = xx
        return v

    def score(members, xx, scored):
        sub = np.asarray(members, dtype=int)
        pos = np.searchsorted(sub, scored)
        return cv_rms(model, q[sub], names, S[sub], None if V is None else V[sub], est,
                      vec(xx), sub, pos, opts.folds)

    def fitted(members, x0):
        sol = refit(np.asarray(members, dtype=int), x0)
        return sol.x if sol.converged and np.all(np.isfinite(sol.x)) else None

    r = rows(model, q, vec(x), jacobians=False, setup=S, values=V).r
    per = r[:, 0] if k == 1 else np.linalg.norm(r, axis=1)
    grps = groups(model, q, S, flagged, r)
    misfit = np.array(sorted(int(i) for g in grps for i in g), dtype=int)
    isolated = np.setdiff1d(flagged, misfit)
    base = np.union1d(used, misfit)
    x_all = fitted(np.arange(n), x)
    info = dict(info)
    info['misfit'] = [{'poses': [int(i) for i in g],
                       'residual_mm': [round(float(per[g].min()), 4),
                                       round(float(per[g].max()), 4)],
                       'signed': k == 1, 'region': region(model, q, g, S)} for g in grps]
    if len(grps) > 1:           # the groups together: where all of them sit
        info['misfit_together'] = {'poses': [int(i) for i in misfit],
                                   'region': region(model, q, misfit, S)}
    cv = {'folds': int(opts.folds), 'scored_on': 'the poses the outlier test did not flag',
          'score': 'RMS over those poses of the norm of their held-out rows (mm)'}
    if x_all is not None:       # what rejecting every flagged pose did, both ways
        rej_used = score(used, x, used)
        cv['rejecting_every_flagged_mm'] = round(rej_used, 5)
        cv['keeping_every_flagged_mm'] = round(score(np.arange(n), x_all, used), 5)
        # on every pose: a rejected pose is held out of that fit already
        every = np.arange(n)
        rej_all = math.sqrt((rej_used ** 2 * len(used) + float(np.sum(
            np.linalg.norm(r[flagged], axis=1) ** 2))) / n)
        cv['every_pose_rejecting_mm'] = round(rej_all, 5)
        cv['every_pose_keeping_mm'] = round(score(every, x_all, every), 5)
    x_base = x if not len(misfit) else fitted(base, x)
    if x_base is None:          # the fit with the misfit kept failed: the test's answer
        cv['decision'] = 'the fit keeping the misfit did not converge: flagged poses rejected'
        info['misfit'] = []
        info['cross_validation'] = cv
        return x, used, info
    chosen_x, chosen = x_base, base
    if len(isolated):
        # judged where the model fits (the misfit out of both): does an isolated pose
        # harm the prediction of the poses no test doubts?
        with_iso = np.union1d(used, isolated)
        x_iso = x_all if len(with_iso) == n else fitted(with_iso, x)
        rej = score(used, x, used)
        keep = score(with_iso, x_iso, used) if x_iso is not None else math.inf
        cv['isolated'] = [int(i) for i in isolated]
        cv['rejecting_isolated_mm'] = round(rej, 5)
        cv['keeping_isolated_mm'] = round(keep, 5) if math.isfinite(keep) else None
        if rej < keep:
            cv['decision'] = (f'{len(isolated)} isolated gross error'
                              f'{"s" if len(isolated) != 1 else ""} rejected: held out '
                              f'{keep:.4g} -> {rej:.4g} mm')
        else:
            chosen = np.union1d(base, isolated)
            chosen_x = x_all if len(chosen) == n else fitted(chosen, x_base)
            chosen_x = x_base if chosen_x is None else chosen_x
            cv['decision'] = (f'{len(isolated)} isolated flagged pose'
                              f'{"s" if len(isolated) != 1 else ""} kept: rejecting '
                              f'{"them" if len(isolated) != 1 else "it"} does not improve '
                              f'the held-out error ({keep:.4g} -> {rej:.4g} mm)')
    else:
        cv['decision'] = 'nothing isolated to reject'
    info['cross_validation'] = cv
    return chosen_x, chosen, info


def together_line(test: dict) -> str:
    """Return the summary's line for several misfit groups taken together, or ''."""
    t = test.get('misfit_together') if isinstance(test, dict) else None
    if not isinstance(t, dict):
        return ''
    return f'the misfit together ({len(t["poses"])} poses): {t["region"]}'


def decision_line(test: dict) -> str:
    """Return the summary's line of the rejection's cross-validated decision, or ''."""
    cv = test.get('cross_validation') if isinstance(test, dict) else None
    if not isinstance(cv, dict):
        return ''
    out = f'outlier decision ({cv.get("folds")}-fold cross-validation): {cv.get("decision")}'
    a, b = cv.get('keeping_every_flagged_mm'), cv.get('rejecting_every_flagged_mm')
    if a is not None and b is not None:
        out += (f'; held out on the unflagged poses: every flagged pose kept {a:.4g} mm, '
                f'all rejected {b:.4g} mm; on every pose: kept '
                f'{cv["every_pose_keeping_mm"]:.4g} mm, rejected '
                f'{cv["every_pose_rejecting_mm"]:.4g} mm')
    return out


def misfit_poses(res) -> np.ndarray:
    """Return the used poses a calibration named as systematic misfit (kept), sorted."""
    test = getattr(res, 'outliers', None)
    groups_ = test.get('misfit') if isinstance(test, dict) else None
    if not groups_:
        return np.zeros(0, dtype=int)
    named = {int(i) for g in groups_ for i in g.get('poses', [])}
    used = getattr(res, 'used', None)
    if used is None:
        return np.zeros(0, dtype=int)
    return np.array(sorted(named & {int(i) for i in np.asarray(used)}), dtype=int)


def pose_floors(res, q: np.ndarray | None = None, point: float | None = None,
                upper: float | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """
    Return each pose's unexplained 1-sigma per row (mm): its point estimate and 95 % bound.

    The floor of the goodness of fit is one figure for every pose; when the fit named
    systematic misfit (a group of poses the model cannot fit, kept), that group's part
    is where the group sits, not at every pose. So the floor is split: the poses not
    named give the floor of every pose (chi^2 of their rows = their share of the residual
    degrees of freedom), the misfit its own (never below), carried to the poses of the
    misfit region: the named poses themselves (``q`` None: the used poses), or a pose
    within the misfit test's own reach of a named one (:data:`NEAR` times the median
    nearest-neighbour distance of the used poses, in joint space over the limits).
    ``point``/``upper``: the fit's floor (default its point estimate and bound); None
    when nothing was named (the one floor holds).
    """
    from .estimator import FLOOR_CONFIDENCE, solve_floor
    from .residual import Weights, rows
    from .stats import chi2_ppf
    fitq = getattr(res, 'fit', None)
    mis = misfit_poses(res)
    used = np.asarray(res.used, dtype=int)
    if fitq is None or getattr(res, 'poses', None) is None or not len(mis) or \
            len(mis) >= len(used) or not fitq.dof > 0:
        return None
    point = float(fitq.floor_point_mm) if point is None else float(point)
    upper = max(float(fitq.floor_upper_mm), point) if upper is None else float(upper)
    if not point > 0 and not upper > 0:
        return None
    model = res.calibrated
    S = None if res.setup is None else np.asarray(res.setup)[used]
    V = None if res.values is None else np.asarray(res.values)[used]
    r = rows(model, res.poses[used], columns=(), setup=S, values=V)
    C = Weights(model, r.dr_dq).noise_variances() * float(fitq.scale) ** 2
    named = np.isin(used, mis)

    def floors(sel):
        dof = float(fitq.dof) * np.count_nonzero(sel) / len(used)     # its share
        if not dof > 0:
            return point, upper
        f = solve_floor(r.r[sel], C[sel], dof)
        return f, max(solve_floor(r.r[sel], C[sel], chi2_ppf(1.0 - FLOOR_CONFIDENCE, dof)),
                      f)
    f_o, u_o = floors(~named)
    f_m, u_m = floors(named)
    # the split never below the fit's floor where the fit's floor is all there is: the
    # others' floor at most the fit's, the misfit's at least the others'
    f_o, u_o = min(f_o, point), min(u_o, upper)
    f_m, u_m = max(f_m, f_o), max(u_m, u_o)
    if q is None:
        inside = named
    else:
        lim = np.asarray(model.q_limits, dtype=float)
        w = np.maximum(lim[:, 1] - lim[:, 0], 1e-9)
        X = res.poses[used] / w
        reach = NEAR * float(np.sqrt(np.median(_nearest2(X)))) if len(X) > 1 else 0.0
        Y = np.atleast_2d(np.asarray(q, dtype=float)) / w
        d2 = np.min(np.sum((Y[:, None, :] - X[named][None, :, :]) ** 2, axis=2), axis=1)
        inside = d2 <= reach * reach
    return np.where(inside, f_m, f_o), np.where(inside, u_m, u_o)
