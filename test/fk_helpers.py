"""
Forward kinematics written for the tests, independent of rvcal_ros.model.kinematics.

Plain numpy and scipy.spatial.transform.Rotation, one pose at a time, from a model's
dict (its file: ``Model.to_dict()`` or the YAML), straight from the conventions' words
(rvcal_ros/model/conventions.py):

    dh   : Rz(theta) Tz(d) Tx(a) Rx(alpha) Ry(beta)       theta = q + theta_offset
    mdh  : Rx(alpha) Ry(beta) Tx(a) Rz(theta) Tz(d)
    urdf : <origin xyz rpy> (rpy fixed-axis X, Y, Z), then a rotation by q + theta_offset
           about the joint's axis (revolute, continuous) or a translation by
           q (metres) * 1000 + offset (mm) along it (prismatic); fixed joints: the origin

then the tool point (tool.x, y, z) in the last frame. The tests judge the product's
kinematics, calibrations and compensations with these, never with the product's own.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

AXES = {'alpha': 'x', 'beta': 'y', 'theta': 'z'}


def _steps(convention: str, joint: dict, q_rad: float) -> list:
    """Return the joint's elementary motions: ('R', axis, deg) or ('T', vector)."""
    theta = np.degrees(q_rad) + joint.get('theta_offset', 0.0)
    rot = {'alpha': ('R', 'x', joint.get('alpha', 0.0)),
           'beta': ('R', 'y', joint.get('beta', 0.0)),
           'theta': ('R', 'z', theta)}
    a = ('T', np.array([joint.get('a', 0.0), 0.0, 0.0]))
    d = ('T', np.array([0.0, 0.0, joint.get('d', 0.0)]))
    if convention == 'dh':
        return [rot['theta'], d, a, rot['alpha'], rot['beta']]
    if convention == 'mdh':
        return [rot['alpha'], rot['beta'], a, rot['theta'], d]
    raise ValueError(f'fk_helpers: no convention {convention!r} here')


def _urdf_steps(joint: dict, q) -> list:
    rpy = joint.get('rpy', [0.0, 0.0, 0.0])
    steps = [('T', np.asarray(joint.get('xyz', [0.0, 0.0, 0.0]), dtype=float)),
             ('M', Rotation.from_euler('xyz', rpy, degrees=True))]
    if joint.get('type', 'revolute') == 'fixed':
        return steps
    axis = np.asarray(joint['axis'], dtype=float)
    axis = axis / np.linalg.norm(axis)
    if joint['type'] == 'prismatic':
        return steps + [('T', axis * (1000.0 * q + joint.get('offset', 0.0)))]
    angle = np.radians(np.degrees(q) + joint.get('theta_offset', 0.0))
    return steps + [('M', Rotation.from_rotvec(axis * angle))]


def _joint_steps(model: dict, q_row) -> list:
    """Return every joint's elementary motions, fixed URDF joints taking no variable."""
    if model.get('convention', 'mdh') != 'urdf':
        return [s for joint, qj in zip(model['joints'], q_row)
                for s in _steps(model.get('convention', 'mdh'), joint, float(qj))]
    out, k = [], 0
    for joint in model['joints']:
        moves = joint.get('type', 'revolute') != 'fixed'
        out += _urdf_steps(joint, float(q_row[k]) if moves else 0.0)
        k += moves
    return out


def chain(model: dict, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the tool points (N, 3) mm and the last frames' rotations (N, 3, 3)."""
    tool = np.array([model['tool'][c] for c in 'xyz'], dtype=float)
    points, frames = [], []
    for row in np.atleast_2d(q):
        R, p = Rotation.identity(), np.zeros(3)
        for step in _joint_steps(model, row):
            if step[0] == 'R':
                R = R * Rotation.from_euler(step[1], step[2], degrees=True)
            elif step[0] == 'M':
                R = R * step[1]
            else:
                p = p + R.apply(step[1])
        points.append(p + R.apply(tool))
        frames.append(R.as_matrix())
    return np.array(points), np.array(frames)


def tool_point(model: dict, q: np.ndarray) -> np.ndarray:
    """Return the tool points (N, 3) in mm."""
    return chain(model, q)[0]


def angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Return the angle (deg) of the rotation between each pair of frames (N, 3, 3)."""
    rel = Rotation.from_matrix(Ra) * Rotation.from_matrix(Rb).inv()
    return np.degrees(rel.magnitude())


def _from_dict(model: dict):
    """Return a parameter reader (name -> value) of a model dict's instrument parameters."""
    def get(name: str) -> float:
        head, _, field = name.rpartition('.')
        if head == 'frame':
            return model['measurement']['frame'][field]
        if head == 'pivot':
            return model['pivot'][field]
        return model.get(name, 0.0)
    return get


def instrument_errors(model: dict, q: np.ndarray, values, get=None) -> np.ndarray:
    """
    Return each pose's error (N, k) mm: the instrument's prediction minus its reading.

    point: the tool point in the instrument's frame (R = Rz(yaw) Ry(pitch) Rx(roll),
    then + x, y, z) minus the reading; distance: its distance from the pivot minus
    (length0 + the reading); ball-bar: the distance minus bar_length. ``get``: name ->
    value of frame.*, pivot.*, length0, bar_length (default: read from ``model``; a
    product model's ``Model.get``, where its dict says 'auto').
    """
    get = get or _from_dict(model)
    E = tool_point(model, q)
    kind = (model.get('measurement') or {}).get('type', 'ballbar')
    if kind == 'point':
        R = Rotation.from_euler('xyz', [get(f'frame.{c}') for c in ('roll', 'pitch', 'yaw')],
                                degrees=True)
        return R.apply(E) + np.array([get(f'frame.{c}') for c in 'xyz']) - values
    L = np.linalg.norm(E - np.array([get(f'pivot.{c}') for c in 'xyz']), axis=1)
    if kind == 'distance':
        return (L - (get('length0') + np.asarray(values)[:, 0]))[:, None]
    return (L - get('bar_length'))[:, None]


def joint_fd(model, q: np.ndarray, h: float = 1e-7) -> np.ndarray:
    """Return dE/dq (N, 3, J) of the product's tool point by central differences."""
    from rvcal_ros.model.kinematics import forward
    out = np.empty((len(q), 3, model.n_joints))
    for j in range(model.n_joints):
        qp, qm = q.copy(), q.copy()
        qp[:, j] += h
        qm[:, j] -= h
        out[:, :, j] = (forward(model, qp, False).E - forward(model, qm, False).E) / (2 * h)
    return out
