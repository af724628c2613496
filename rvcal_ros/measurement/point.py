"""
A point instrument: a laser tracker, motion capture, a CMM.

More in docs/modules.md, ``rvcal_ros/measurement/point.py``.
"""
from __future__ import annotations

import numpy as np

from ..geometry import matrix_to_rpy_deg, rpy_deg_to_matrix
from ..model import InstrumentKeys
from ..model.kinematics import DEG, forward
from ..model.layout import FRAME_FIELDS
from .base import Measurement, Rows
from ..errors import MeasurementError
from .markers import BALL_MM, LINE_LIST, MM, SPHERE_LIST, color, marker, point_m

MIN_SPREAD_MM = 1e-3          # the poses' points must span a plane by at least this
TOOL = ('tool.x', 'tool.y', 'tool.z')      # the measured point in the tip frame


def sensor_frame(vec: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple]:
    """Return R, t and the three rotation axes (roll, pitch, yaw) in the sensor frame."""
    x, y, z, roll, pitch, yaw = vec[idx]
    R = rpy_deg_to_matrix(roll, pitch, yaw)
    Rz = rpy_deg_to_matrix(0.0, 0.0, yaw)
    Rzy = rpy_deg_to_matrix(0.0, pitch, yaw)
    axes = (Rzy[:, 0], Rz[:, 1], np.array([0.0, 0.0, 1.0]))
    return R, np.array([x, y, z]), axes


class Point(Measurement):
    """R E + t = p at every pose (see the module's text)."""

    name = 'point'
    k = 3
    value_names = ('x', 'y', 'z')
    keys = InstrumentKeys(frozenset({'type', 'topic', 'sigma_mm', 'frame'}), 'frame', True)
    message_type = 'geometry_msgs/msg/PointStamped'      # x, y, z (m), the sensor's frame
    parts = (('<3d', 8),)
    default_topic = '/instrument/point'
    sim_frame = 'tracker'
    import_flags = ('--sigma-mm', '--topic-measure')
    summary = 'a laser tracker or motion capture (a point per pose, the sensor frame estimated)'

    def import_model(self, d, given, sigma_mm):
        super().import_model(d, given, sigma_mm)
        d.pop('pivot')
        d['measurement']['frame'] = 'auto'
    quantity = 'position'
    pairs = False
    min_poses = 3

    def rows(self, model, q, setup, values, vector, jacobians=True, columns=None) -> Rows:
        return self.point_rows(model, q, values, vector, jacobians, columns)[0]

    def point_rows(self, model, q, values, vector, jacobians=True, columns=None):
        """Return the point's rows (values (N, 3) or None), the chain walk and the frame R."""
        kin = forward(model, q, jacobians=jacobians, vector=vector)
        fi = model.layout.frame
        R, t, axes = sensor_frame(vector, fi)
        P = kin.E @ R.T + t
        r = np.zeros_like(P) if values is None else P - np.asarray(values, dtype=float)
        if not jacobians:
            return Rows(r, None, None, kin.E), kin, R
        dE_dp, dE_dq = kin.jacobians(columns)             # base frame
        dp = np.einsum('ij,njp->nip', R, dE_dp)            # the sensor's frame
        dq = np.einsum('ij,njp->nip', R, dE_dq)
        want = None if columns is None else set(int(c) for c in columns)
        RE = P - t
        for c in range(6):
            col = int(fi[c])
            if want is not None and col not in want:
                dp[:, :, col] = 0.0
                continue
            if c < 3:
                dp[:, :, col] = 0.0
                dp[:, c, col] = 1.0
            else:
                dp[:, :, col] = np.cross(axes[c - 3], RE) * DEG
        return Rows(r, dp, dq, kin.E), kin, R

    def predict(self, model, q, setup=None, vector=None):
        vec = model.vector if vector is None else vector
        R, t, _ = sensor_frame(vec, model.layout.frame)
        return forward(model, q, jacobians=False, vector=vec).E @ R.T + t

    def check_values(self, model, n, values):
        v = super().check_values(model, n, values)
        if n < self.min_poses:
            raise MeasurementError(f'a point model needs at least {self.min_poses} poses '
                                   f'(the sensor frame is fitted to them); got {n}')
        return v

    def start(self, model, q, setup=None, values=None):
        """
        Start the sensor frame from a registration of the points (``frame: auto``).

        With the measured point free (``tool.x|y|z``) and no ``uncertainty`` saying how
        well it is known (a marker or reflector nobody measured: ``--ball 0,0,0``), the
        point is started with the frame (:func:`register_with_point`).
        """
        if not model.measurement.frame_auto or values is None:
            return model
        p = np.asarray(values, dtype=float)
        if all(n in model.free and n not in model.uncertainty for n in TOOL):
            tool, R, t = register_with_point(model, q, p)
            model = model.with_values(dict(zip(TOOL, tool)))
        else:
            R, t = register(forward(model, q, jacobians=False).E, p)
        frame = dict(zip(FRAME_FIELDS, list(t) + list(matrix_to_rpy_deg(R))))
        import dataclasses
        started = model.with_values({f'frame.{k}': v for k, v in frame.items()})
        started.measurement = dataclasses.replace(model.measurement, frame_auto=False)
        return started

    def true_instrument(self, model, truth, rng):
        """Place the simulated sensor somewhere the model does not know (``frame: auto``)."""
        if not model.measurement.frame_auto:
            return truth
        r = np.random.default_rng(int(rng.integers(2 ** 32)))
        frame = {'frame.x': r.uniform(-1500, 1500), 'frame.y': r.uniform(-1500, 1500),
                 'frame.z': r.uniform(-500, 500), 'frame.roll': r.uniform(-180, 180),
                 'frame.pitch': r.uniform(-60, 60), 'frame.yaw': r.uniform(-180, 180)}
        import dataclasses
        out = truth.with_values(frame)
        out.measurement = dataclasses.replace(truth.measurement, frame_auto=False)
        return out

    def frame_moved(self, v, x_mm: float, yaw_deg: float):
        """Return a reading ``v`` as the sensor sees it moved: p' = Rz(yaw) p + (x, 0, 0)."""
        out = np.array(v, dtype=float)
        out[:3] = rpy_deg_to_matrix(0.0, 0.0, yaw_deg) @ out[:3] + [x_mm, 0.0, 0.0]
        return out

    def accuracy_rows(self, model, q, names, setup=None, vector=None):
        vec = model.vector if vector is None else vector
        idx = model.layout.indices(names)
        res = self.rows(model, q, setup, None, vec, columns=idx)
        return res.dr_dp[:, :, idx], None

    def accuracy_values(self, model, q, setup=None, vector=None):
        return self.predict(model, q, setup, vector)

    def label(self, model, direction):
        params = [model.layout.param(k) for k in direction]
        if not any(p.group == 'frame' for p in params):
            return None
        others = [p for p in params if p.group != 'frame']
        j1 = model.joint_names[0]
        if any(p.owner == j1 and p.field == 'theta_offset' for p in others):
            return f'rotation about {j1} axis ({j1} offset against the sensor frame)'
        if others and not any(p.is_angle for p in others):
            return 'the base origin shifted against the sensor frame'
        if others:
            return 'the base pose against the sensor frame (a point does not see where ' \
                   'the arm stands)'
        return 'the sensor frame has no effect on the measured points'

    def held_last(self, model, name):
        return model.layout.param(name).group == 'frame'

    def markers(self, model, frame, q=None, setup=None, values=None) -> list[dict]:
        """Return the measured points (in the base frame) and a line to each predicted one."""
        if q is None or values is None or not len(q):
            return []
        R, t, _ = sensor_frame(model.vector, model.layout.frame)
        measured = (np.asarray(values, dtype=float) - t) @ R      # R^T (p - t), row-wise
        E = forward(model, q, jacobians=False).E
        lines = []
        for a, b in zip(E, measured):
            lines += [point_m(a), point_m(b)]
        return [marker(frame, 'measured', 0, SPHERE_LIST, scale_m=0.6 * BALL_MM * MM,
                       color=color(0.2, 0.7, 1), points=[point_m(p) for p in measured]),
                marker(frame, 'measured', 1, LINE_LIST, scale_m=0.5 * MM,
                       color=color(1, 0.5, 0), points=lines)]


def register_with_point(model, q: np.ndarray, p: np.ndarray, rounds: int = 200,
                        tol_mm: float = 1e-6) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return the measured point in the tip frame (mm) and the frame (R, t) that fit it best.

    Alternating the rigid registration of the model's points (:func:`register`) with
    the linear least squares of the point given the frame (E = E0 + R_end tool), from
    the model's own point, until the point moves less than ``tol_mm``.
    """
    tool = np.array([model.get(n) for n in TOOL])
    for _ in range(rounds):
        kin = forward(model.with_values(dict(zip(TOOL, tool))), q, jacobians=False)
        R, t = register(kin.E, p)
        E0 = kin.E - np.einsum('nij,j->ni', kin.R_end, tool)
        A = np.einsum('ij,njk->nik', R, kin.R_end).reshape(-1, 3)
        new = np.linalg.lstsq(A, (p - E0 @ R.T - t).reshape(-1), rcond=None)[0]
        done = float(np.max(np.abs(new - tool))) < tol_mm
        tool = new
        if done:
            break
    R, t = register(forward(model.with_values(dict(zip(TOOL, tool))), q,
                            jacobians=False).E, p)
    return tool, R, t


def register(E: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """
    Return R, t minimising sum |R E_i + t - p_i|^2 (a rigid registration, no scale).

    Kabsch / Umeyama through scipy's ``Rotation.align_vectors`` on the centred points.
    Refuses points that do not span a plane (every pose's point on one line): the
    rotation about that line is then not determined.
    """
    from scipy.spatial.transform import Rotation
    E = np.asarray(E, dtype=float)
    p = np.asarray(p, dtype=float)
    if len(E) < 3:
        raise MeasurementError(f'a point model needs at least 3 poses (the sensor frame '
                               f'is fitted to them); got {len(E)}')
    ce, cp = E.mean(axis=0), p.mean(axis=0)
    sv = np.linalg.svd(E - ce, compute_uv=False)
    if sv[1] < MIN_SPREAD_MM:
        raise MeasurementError('the poses\' points lie on one line: the sensor frame cannot '
                               'be registered (capture poses that move the point around)')
    rot, _ = Rotation.align_vectors(p - cp, E - ce)
    R = rot.as_matrix()
    return R, cp - R @ ce
