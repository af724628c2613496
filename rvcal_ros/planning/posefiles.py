"""
Pose files: YAML lists of {joint: value} maps, in the model's file units.

Degrees for a revolute joint, millimetres for a prismatic one (``Model.q_to_file``); q
units (rad, m) in and out. Written by ``rvcal plan`` (``--out``, ``--poses-out``), read
back by it and by ``--workspace``.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..model import Model
from ..errors import ModelError
from ..yamlfile import dump_yaml


def pose_set_to_yaml(model: Model, q: np.ndarray) -> str:
    """Return a YAML list of {joint name: value} maps (deg; mm for a prismatic joint)."""
    rows = [{jn: float(x) for jn, x in zip(model.joint_names, qi)}
            for qi in model.q_file(np.atleast_2d(q))]
    return dump_yaml(rows, sort_keys=False, default_flow_style=True, width=200)


def write_pose_set(path: str | Path, model: Model, q: np.ndarray) -> None:
    Path(path).write_text(pose_set_to_yaml(model, q))


def write_setup_poses(path: str | Path, model: Model, poses: dict) -> None:
    """Write {setup name: [{joint: deg (mm: prismatic)}, ...]} for a plan of several setups."""
    data = {name: [{jn: float(x) for jn, x in zip(model.joint_names, qi)}
                   for qi in model.q_file(np.atleast_2d(q))] for name, q in poses.items()}
    Path(path).write_text(dump_yaml(data, sort_keys=False, default_flow_style=None,
                                    width=200))


def _poses_from(rows, model: Model, where: str, check_limits: bool = False) -> np.ndarray:
    if not isinstance(rows, list) or not rows or not all(isinstance(r, dict) for r in rows):
        raise ModelError(f'{where}: expected a non-empty YAML list of joint: degrees maps')
    names, units = model.joint_names, model.joint_units
    out = []
    for i, r in enumerate(rows):
        extra = [k for k in r if k not in names]
        if extra:
            raise ModelError(f'{where}: pose {i} names joint {extra[0]!r}, which model '
                             f'{model.name!r} does not have (joints: {", ".join(names)})')
        missing = [j for j in names if j not in r]
        if missing:
            raise ModelError(f'{where}: pose {i} lacks joint {missing[0]!r}')
        vals = []
        for j, unit in zip(names, units):
            v = r[j]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ModelError(f'{where}: pose {i} {j} must be a number ({unit}), got {v!r}')
            vals.append(float(v))
        out.append(vals)
    values = np.array(out)
    if check_limits:
        lim = model.limits_deg
        for i, row in enumerate(values):
            for j, (v, (lo, hi)) in enumerate(zip(row, lim)):
                if not lo - 1e-9 <= v <= hi + 1e-9:
                    raise ModelError(f'{where}: pose {i} {names[j]} = {v:g} {units[j]} is '
                                     f'outside its limits [{lo:g}, {hi:g}]')
    return model.q_from_file(values)


def read_workspace(path: str | Path, model: Model) -> np.ndarray:
    """
    Read the user's task poses (a YAML list of {joint: deg}, or {poses: [...]}) in q units.

    Every pose must name exactly the model's joints, within their limits.
    """
    from ..yamlfile import read_yaml
    data = read_yaml(Path(path), 'workspace file', ModelError)
    if isinstance(data, dict) and 'poses' in data:
        data = data['poses']
    q = _poses_from(data, model, f'{path}', check_limits=True)
    if len(q) < 2:
        raise ModelError(f'{path}: a workspace needs at least two poses (a distance is '
                         f'between two)')
    return q
