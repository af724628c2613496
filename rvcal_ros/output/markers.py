"""
The live picture of a calibration as plain data: what /rvcal/markers shows.

More in docs/modules.md, ``rvcal_ros/output/markers.py``.
"""
from __future__ import annotations

import numpy as np

from ..estimation.residual import Weights, rows
from ..measurement import measurement_of
from ..measurement.markers import (BALL_MM, MM, SPHERE, SPHERE_LIST, TEXT_VIEW_FACING, color,
                                   marker, point_m)
from ..model import Model
from ..model.kinematics import forward


def base_frame(model: Model) -> str:
    """Return the model's base frame: the URDF base link of an imported chain, else base_link."""
    return (model.urdf or {}).get('base') or 'base_link'


def residual_color(r_mm: float, scale_mm: float) -> dict:
    """Green at 0, yellow at scale, red at 2 x scale and beyond."""
    t = min(abs(float(r_mm)) / max(scale_mm, 1e-12), 2.0) / 2.0
    return color(min(2.0 * t, 1.0), min(2.0 * (1.0 - t), 1.0), 0.0)


def markers(model: Model, q: np.ndarray | None = None, setup: np.ndarray | None = None,
            residual_mm: np.ndarray | None = None, next_q: np.ndarray | None = None,
            next_setup: int = 0, residual_scale_mm: float | None = None,
            frame_id: str | None = None, values: np.ndarray | None = None) -> list[dict]:
    """
    Markers of the instrument, the captured ball centres and the next target.

    ``q``: captured poses (N, J) in q units, ``setup``: (N,) their setups, ``values``:
    (N, k) what the instrument measured (None: the model's own prediction; a ball-bar
    measures nothing), ``residual_mm``: (N,) their residuals (default: under ``model``;
    a point's: the norm of its rows); ``next_q``: a suggested pose (J,) of setup
    ``next_setup``; ``residual_scale_mm``: the residual drawn yellow (default: 3 x the
    model's expected residual spread, from its noise).
    """
    frame = frame_id or base_frame(model)
    kind = measurement_of(model)
    if q is not None and len(q):
        q = np.atleast_2d(np.asarray(q, dtype=float))
    out: list[dict] = kind.markers(model, frame, q, setup, values)
    if q is not None and len(q):
        S = np.zeros(len(q), dtype=int) if setup is None else np.asarray(setup, dtype=int)
        E = forward(model, q, jacobians=False).E
        if residual_mm is None:
            res = rows(model, q, jacobians=False, setup=S, values=values).r
            r = res[:, 0] if kind.k == 1 else np.linalg.norm(res, axis=1)
        else:
            r = np.asarray(residual_mm, dtype=float)
        if residual_scale_mm is None:
            sig = Weights(model, rows(model, q, columns=(), setup=S, values=values).dr_dq).sigma
            residual_scale_mm = 3.0 * float(np.median(sig)) * np.sqrt(kind.k)
        for k in range(model.n_setups):
            sel = np.flatnonzero(S == k)
            if not len(sel):
                continue
            out.append(marker(frame, 'balls', k, SPHERE_LIST, scale_m=BALL_MM * MM,
                              color=color(1, 1, 1),
                              points=[point_m(E[i]) for i in sel],
                              colors=[residual_color(r[i], residual_scale_mm)
                                      for i in sel]))
    if next_q is not None:
        En = forward(model, np.atleast_2d(next_q), jacobians=False).E[0]
        out.append(marker(frame, 'next', 0, SPHERE, En, 1.5 * BALL_MM * MM,
                          color(1.0, 0.0, 1.0, 0.9)))
        out.append(marker(frame, 'next', 1, TEXT_VIEW_FACING,
                          En + np.array([0.0, 0.0, 2 * BALL_MM]), 0.025, color(1, 0, 1),
                          text='next' + (f' ({model.setup_names[next_setup]})'
                                         if model.setup_names[next_setup] else '')))
    return out
