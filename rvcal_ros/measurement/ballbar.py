"""
The fixed ball-bar: a rigid bar between the end ball E and a fixed ball D (the paper's).

One row per pose, nothing measured: r = |E - D_s| - L_s (the pivot D_s and the bar L_s
of the pose's setup). Noise: encoder noise only (``sigma_mm`` 0 unless the model says),
so each pose's weight is today's 1 / |dr/dq sigma_q|. Own parameters: the pivots and
the bars (``pivot.x|y|z``, ``bar_length``; ``<setup>.pivot.*``, ``bar.<name>``). A
consistent point moves each pose the least, in joint space, onto its sphere. Accuracy:
the distance between the ball centres of two poses. Markers: the pivots and the bar
spheres.
"""
from __future__ import annotations

import numpy as np

from ..model import InstrumentKeys
from ..model.kinematics import forward
from .base import Measurement, Rows, setup_index
from .markers import MM, PIVOT_MM, SPHERE, TEXT_VIEW_FACING, color, marker


def sphere_rows(model, q, setup, vec: np.ndarray, lengths: np.ndarray, extra,
                jacobians: bool, columns) -> Rows:
    """
    Return the rows r = |E - D_s| - (L_s + extra) of a sphere constraint, E at joints q.

    The one residual of a ball-bar and a distance instrument: D_s the pivot of each pose's
    setup (``setup``, as :func:`~.base.setup_index` takes it), ``lengths`` (S,) the layout
    indices of each setup's radius (a bar, or a station's length at zero reading);
    ``extra`` (N,) is added to the radius (a distance reading) or None.
    """
    kin = forward(model, q, jacobians=jacobians, vector=vec)
    s = setup_index(model, len(kin.E), setup)
    pivots = model.layout.pivots
    if len(pivots) == 1:
        D = vec[pivots[0]]
        L = vec[lengths[0]]
    else:
        D = vec[pivots][s]
        L = vec[lengths][s]
    if extra is not None:
        L = L + np.asarray(extra, dtype=float).reshape(len(s), 1)[:, 0]
    diff = kin.E - D
    dist = np.linalg.norm(diff, axis=1)
    r = dist - L
    if not jacobians:
        return Rows(r[:, None], None, None, kin.E)
    u = diff / np.maximum(dist, 1e-12)[:, None]
    dr_dp, dr_dq = kin.project(u, columns)
    rows = np.arange(len(r))
    for c in range(3):
        dr_dp[rows, pivots[s, c]] = -u[:, c]
    dr_dp[rows, lengths[s]] = -1.0
    return Rows(r[:, None], dr_dp[:, None, :], dr_dq[:, None, :], kin.E)


def pivot_markers(model, frame, ns: str, rgb: tuple, unnamed: str) -> list[dict]:
    """Return a sphere per setup's pivot (a ball-bar's or a station's) and its name."""
    out = []
    for k, name in enumerate(model.setup_names):
        D = model.pivot_of(k)
        out.append(marker(frame, ns, k, SPHERE, D, PIVOT_MM * MM, color(*rgb)))
        out.append(marker(frame, ns, 1000 + k, TEXT_VIEW_FACING,
                          D + np.array([0.0, 0.0, 2 * PIVOT_MM]), 0.03, color(1, 1, 1),
                          text=name or unnamed))
    return out


class BallBar(Measurement):
    """A fixed ball-bar: |E - D_s| = L_s at every pose (see the module's text)."""

    name = 'ballbar'
    k = 1
    value_names = ()
    keys = InstrumentKeys(frozenset({'type', 'sigma_mm'}), 'bars', False)
    import_needs = ('--pivot', '--bar')
    import_flags = ('--pivot', '--bar')
    summary = 'a fixed bar (the default)'
    closed_loop = True
    blind_across = True

    def rows(self, model, q, setup, values, vector, jacobians=True, columns=None) -> Rows:
        return sphere_rows(model, q, setup, vector, model.layout.bars, None, jacobians,
                           columns)

    def consistent(self, model, q, setup=None, values=None, vector=None):
        return project_to_loop(model, q, vector, setup=setup), None

    def generic_poses(self, model, n_free: int):
        """
        Return the generic configurations that close the loop.

        4 x (free + 10) configurations drawn uniformly over the joint ranges (fixed seed),
        moved onto the loop; those that close it.
        """
        lim = model.q_limits
        rng = np.random.default_rng(20240917)
        n = 4 * (n_free + 10) * model.n_setups
        q = rng.uniform(lim[:, 0], lim[:, 1], size=(n, len(lim)))
        setup = np.arange(n) % model.n_setups
        q = project_to_loop(model, q, iters=12, setup=setup)
        vec = model.vector
        ok = np.abs(self.rows(model, q, setup, None, vec, jacobians=False).r[:, 0]) < 1e-6
        return q[ok], setup[ok], None

    def markers(self, model, frame, q=None, setup=None, values=None) -> list[dict]:
        """Return a sphere per setup's pivot D (and its name), and its bar sphere."""
        return pivot_markers(model, frame, 'pivots', (0.2, 0.4, 1), 'pivot') + [
            marker(frame, 'bar_sphere', k, SPHERE, model.pivot_of(k), 2 * model.bar_of(k) * MM,
                   color(0.6, 0.6, 0.9, 0.12)) for k in range(len(model.setup_names))]


def project_to_loop(model, q: np.ndarray, vector: np.ndarray | None = None,
                    iters: int = 6, tol: float = 1e-10, setup=None) -> np.ndarray:
    """
    Move each pose the least (in joint space) onto its setup's sphere |E - D| = L.

    Gauss-Newton on the scalar constraint: q <- q - r g / |g|^2 with g = dr/dq. Used to
    judge identifiability at a consistent point and to close simulated loops.
    """
    q = np.array(q, dtype=float, copy=True)
    vec = model.vector if vector is None else np.asarray(vector, dtype=float)
    kind = BallBar()
    comp = getattr(model, 'compliance', None)
    table = comp.approach if comp is not None else None    # a backlash by approach
    for _ in range(iters):
        res = kind.rows(model, q, setup, None, vec, columns=())
        r = res.r[:, 0]
        if np.max(np.abs(r), initial=0.0) < tol:
            break
        g = res.dr_dq[:, 0, :]
        step = (r / np.maximum(np.einsum('nk,nk->n', g, g), 1e-12))[:, None] * g
        if table is not None:           # the moved pose keeps its approach direction
            before = q.copy()
            q -= step
            table.follow(before, q)
        else:
            q -= step
    return q
