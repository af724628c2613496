"""
A pose instrument: a 6-DoF tracker probe, a motion-capture rigid body.

More in docs/modules.md, ``rvcal_ros/measurement/pose.py``.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import MeasurementError
from ..geometry import matrix_to_rpy_deg, rpy_deg_to_matrix
from ..model import InstrumentKeys
from ..model.kinematics import DEG, forward
from .base import M_TO_MM
from .markers import LINE_LIST, MM, color, marker, point_m
from .point import Point, sensor_frame


class _Rotation:
    """scipy's Rotation, imported when first used (scipy.spatial: 0.25 s a process)."""

    def __getattr__(self, name):
        from scipy.spatial.transform import Rotation as R
        return getattr(R, name)


Rotation = _Rotation()

QUAT_TOL = 1e-3                 # |q| of a measured orientation must be within this of 1
TOOL_RPY = ('tool.roll', 'tool.pitch', 'tool.yaw')
AXIS_MM = 50.0                  # drawn length of the measured tool axis


def _left_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    """Return J_l^-1 (N, 3, 3) of rotation vectors phi (N, 3) rad: d log(exp(d) E)/d d."""
    th = np.linalg.norm(phi, axis=1)
    K = np.zeros((len(phi), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -phi[:, 2], phi[:, 1], -phi[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = phi[:, 2], -phi[:, 1], phi[:, 0]
    small = th < 1e-6
    ts = np.where(small, 1.0, th)
    c = np.where(small, 1.0 / 12.0, 1.0 / ts ** 2 - (1 + np.cos(ts)) / (2 * ts * np.sin(ts)))
    return np.eye(3)[None] - 0.5 * K + c[:, None, None] * (K @ K)


def unit_quaternions(v: np.ndarray) -> np.ndarray:
    """Return the orientations (N, 4) of values (N, 7) normalised (checked by the caller)."""
    quat = np.asarray(v, dtype=float)[:, 3:7]
    return quat / np.linalg.norm(quat, axis=1)[:, None]


class Pose(Point):
    """T_frame T_tool(q) = measured at every pose (see the module's text)."""

    name = 'pose'
    k = 6
    value_names = ('x', 'y', 'z', 'qx', 'qy', 'qz', 'qw')
    keys = InstrumentKeys(frozenset({'type', 'topic', 'sigma_mm', 'sigma_deg', 'frame'}),
                          'frame', True, tool_rpy=True)
    accuracy_dims = 3                # the accuracy is the tool point's position
    message_type = 'geometry_msgs/msg/PoseStamped'    # position (m), orientation (x, y, z, w)
    parts = (('<7d', 8),)
    default_topic = '/instrument/pose'
    import_options = (('--sigma-deg', 'sigma_deg',
                       '1-sigma of one averaged orientation, deg (default 0.1)'),)
    summary = 'a 6-DoF tracker probe or motion-capture rigid body (a pose per pose)'

    @property
    def table_scale(self):
        return np.array([M_TO_MM] * 3 + [1.0] * 4)

    @staticmethod
    def scale(model) -> float:
        """Return the orientation rows' scale: sigma_mm / sigma_deg (mm per deg)."""
        spec = model.measurement
        return float(spec.sigma_mm) / spec.option('sigma_deg', 1.0)

    # ----- rows ------------------------------------------------------------------------
    def rows(self, model, q, setup, values, vector, jacobians=True, columns=None):
        v = None if values is None else np.asarray(values, dtype=float)
        out, kin, R = self.point_rows(model, q, None if v is None else v[:, :3], vector,
                                      jacobians, columns)
        s = self.scale(model) / DEG                  # rad -> the rows' scaled deg
        lay = model.layout
        R_tool = rpy_deg_to_matrix(*vector[lay.tool_rpy])
        R_pred = R @ kin.R_end @ R_tool                                   # (N, 3, 3)
        R_m = R_pred if v is None else Rotation.from_quat(unit_quaternions(v)).as_matrix()
        err = np.swapaxes(R_m, 1, 2) @ R_pred
        phi = Rotation.from_matrix(err).as_rotvec()
        out.r = np.concatenate([out.r, phi * s], axis=1)
        if not jacobians:
            return out
        # the angular velocity of the predicted orientation, in the sensor's frame
        w_p, w_q = kin.angular(columns)
        w_p = np.einsum('ij,njp->nip', R, w_p)
        w_q = np.einsum('ij,njp->nip', R, w_q)
        want = None if columns is None else set(int(c) for c in columns)
        _, _, t_axes = sensor_frame(np.r_[0.0, 0.0, 0.0, vector[lay.tool_rpy]], np.arange(6))
        for k, col in enumerate(lay.tool_rpy):
            if want is None or int(col) in want:
                w_p[:, :, col] = np.einsum('ij,njk,k->ni', R, kin.R_end, t_axes[k]) * DEG
        _, _, f_axes = sensor_frame(vector, lay.frame)
        for k, col in enumerate(lay.frame[3:]):
            if want is None or int(col) in want:
                w_p[:, :, col] = f_axes[k] * DEG
        M = s * (_left_jacobian_inv(phi) @ np.swapaxes(R_m, 1, 2))         # (N, 3, 3)
        out.dr_dp = np.concatenate([out.dr_dp, M @ w_p], axis=1)
        out.dr_dq = np.concatenate([out.dr_dq, M @ w_q], axis=1)
        return out

    def predict(self, model, q, setup=None, vector=None):
        vec = model.vector if vector is None else vector
        R, t, _ = sensor_frame(vec, model.layout.frame)
        kin = forward(model, q, jacobians=False, vector=vec)
        R_pred = R @ kin.R_end @ rpy_deg_to_matrix(*vec[model.layout.tool_rpy])
        return np.concatenate([kin.E @ R.T + t, Rotation.from_matrix(R_pred).as_quat()],
                              axis=1)

    def check_values(self, model, n, values):
        v = super().check_values(model, n, values)
        norm = np.linalg.norm(v[:, 3:7], axis=1)
        bad = np.flatnonzero(np.abs(norm - 1.0) > QUAT_TOL)
        if len(bad):
            raise MeasurementError(f'the orientation of pose {int(bad[0])} is not a unit '
                                   f'quaternion (|q| = {norm[bad[0]]:.6g}; qx, qy, qz, qw)')
        return np.concatenate([v[:, :3], unit_quaternions(v)], axis=1)

    # ----- a start, a simulated truth --------------------------------------------------
    def start(self, model, q, setup=None, values=None):
        """Start the frame from the positions and the probe's orientation (``frame: auto``)."""
        if not model.measurement.frame_auto or values is None:
            return model
        v = np.asarray(values, dtype=float)
        started = super().start(model, q, setup, v[:, :3])
        if not all(n in model.free for n in TOOL_RPY):
            return started
        R, _, _ = sensor_frame(started.vector, started.layout.frame)
        R_end = forward(started, q, jacobians=False).R_end
        R_m = Rotation.from_quat(unit_quaternions(v)).as_matrix()
        U, _, Vt = np.linalg.svd(np.sum(np.swapaxes(R @ R_end, 1, 2) @ R_m, axis=0))
        tool = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt     # chordal mean
        return started.with_values(dict(zip(TOOL_RPY, matrix_to_rpy_deg(tool))))

    def true_instrument(self, model, truth, rng):
        """Place the sensor and the probe where the model does not know (``frame: auto``)."""
        out = super().true_instrument(model, truth, rng)
        if model.measurement.frame_auto and all(n in model.free for n in TOOL_RPY):
            r = np.random.default_rng(int(rng.integers(2 ** 32)))
            spec = out.measurement
            out = out.with_values(dict(zip(TOOL_RPY, r.uniform(-30.0, 30.0, 3))))
            out.measurement = dataclasses.replace(spec, frame_auto=False)
        return out

    def simulate_values(self, truth, q_true, setup, rng, sigma_mm=None):
        s = self.sigma_mm(truth) if sigma_mm is None else sigma_mm
        return self.sample_noise(truth, self.predict(truth, q_true, setup), rng, s)

    # ----- accuracy: the tool point's position ----------------------------------------
    def accuracy_rows(self, model, q, names, setup=None, vector=None):
        vec = model.vector if vector is None else vector
        idx = model.layout.indices(names)
        res = self.point_rows(model, q, None, vec, columns=idx)[0]
        return res.dr_dp[:, :, idx], None

    def accuracy_values(self, model, q, setup=None, vector=None):
        return self.predict(model, q, setup, vector)[:, :3]

    # ----- markers ---------------------------------------------------------------------
    def markers(self, model, frame, q=None, setup=None, values=None):
        """Return the point's markers and the measured tool z axis at each pose."""
        if q is None or values is None or not len(q):
            return []
        v = np.asarray(values, dtype=float)
        out = super().markers(model, frame, q, setup, v[:, :3])
        R, t, _ = sensor_frame(model.vector, model.layout.frame)
        p = (v[:, :3] - t) @ R                                  # the base frame
        z = Rotation.from_quat(unit_quaternions(v)).as_matrix()[:, :, 2] @ R
        pts = []
        for a, b in zip(p, p + AXIS_MM * z):
            pts += [point_m(a), point_m(b)]
        out.append(marker(frame, 'measured_axis', 0, LINE_LIST, scale_m=0.5 * MM,
                          color=color(0.2, 1, 0.4), points=pts))
        return out

    # ----- wire side -------------------------------------------------------------------
    def values_of(self, fields):
        f = np.asarray(fields, dtype=float)
        return np.concatenate([f[:3] * M_TO_MM, f[3:7]])

    def fields_of(self, v, like=None):
        return tuple(float(x) for x in np.r_[np.asarray(v[:3]) / M_TO_MM, v[3:7]])

    def problem(self, v):
        if not np.all(np.isfinite(v)):
            return 'a non-finite value'
        n = float(np.linalg.norm(v[3:7]))
        return f'a non-unit quaternion (|q| = {n:.4g})' if abs(n - 1.0) > QUAT_TOL else ''

    def mean(self, v):
        v = np.asarray(v, dtype=float)
        quat = v[:, 3:7] * np.where(v[:, 3:7] @ v[0, 3:7] < 0, -1.0, 1.0)[:, None]
        m = quat.mean(axis=0)
        return np.concatenate([v[:, :3].mean(axis=0), m / np.linalg.norm(m)])

    def motion(self, v):
        return super().motion(np.asarray(v, dtype=float)[:, :3])

    def sample_noise(self, model, v, rng, sigma_mm, uniform=False):
        """Add sigma_mm to the positions and, in proportion, sigma_deg to the orientations."""
        v = np.asarray(v, dtype=float)
        n = len(v)
        deg = sigma_mm / self.scale(model)
        draw = (rng.uniform(-1.0, 1.0, (n, 6)) if uniform else rng.normal(0.0, 1.0, (n, 6)))
        turn = Rotation.from_rotvec(draw[:, 3:] * deg * DEG)
        quat = (Rotation.from_quat(unit_quaternions(v)) * turn).as_quat()
        return np.concatenate([v[:, :3] + draw[:, :3] * sigma_mm, quat], axis=1)

    def frame_moved(self, v, x_mm, yaw_deg):
        out = super().frame_moved(v, x_mm, yaw_deg)
        turn = Rotation.from_euler('z', yaw_deg, degrees=True)
        out[3:7] = (turn * Rotation.from_quat(unit_quaternions(out[None])[0])).as_quat()
        return out

    def import_model(self, d, given, sigma_mm):
        super().import_model(d, given, sigma_mm)
        d['measurement'].setdefault('sigma_deg', 0.1)
