"""
Rotations, one module: roll-pitch-yaw, axis-angle, rotation vectors; the unit in every name.

rpy is URDF's: fixed axes X, then Y, then Z, R = Rz(yaw) Ry(pitch) Rx(roll). A model
file gives angles in degrees (a point instrument's sensor frame), a URDF in radians.

More in docs/modules.md, ``rvcal_ros/geometry.py``.
"""
from __future__ import annotations

import math

import numpy as np


def rpy_rad_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Return R = Rz(yaw) Ry(pitch) Rx(roll), angles in radians."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch),
                              math.sin(pitch), math.cos(yaw), math.sin(yaw))
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def rpy_deg_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Return R = Rz(yaw) Ry(pitch) Rx(roll), angles in degrees."""
    return rpy_rad_to_matrix(math.radians(roll), math.radians(pitch), math.radians(yaw))


def axis_angle_rad_to_matrix(axis, angle: float) -> np.ndarray:
    """Return the rotation by ``angle`` (rad) about ``axis`` (any length; Rodrigues)."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * (K @ K)


def transform(xyz, R) -> np.ndarray:
    """Return the 4x4 homogeneous transform of a translation xyz and a rotation R."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = xyz
    return T


def matrix_to_rpy_rad(R: np.ndarray) -> tuple[float, float, float]:
    """
    Return the rpy angles (rad) of a rotation R, also at and near pitch +-90 deg.

    rpy_rad_to_matrix(*matrix_to_rpy_rad(R)) == R to 1e-15. The closed form loses
    digits near the lock (roll and yaw come from atan2 of numbers of the size
    cos(pitch)); two Gauss-Newton steps on the rotation error restore them.
    """
    cp = math.hypot(R[0, 0], R[1, 0])
    p = math.atan2(-R[2, 0], cp)
    if cp > 1e-3:
        rpy = np.array([math.atan2(R[2, 1], R[2, 2]), p, math.atan2(R[1, 0], R[0, 0])])
    else:
        # near the lock roll is known to ~1e-16 / cos(pitch), but only roll -+ yaw shows
        # in R; take roll (0 at the lock) and solve R01, R11 for yaw given roll and pitch
        r = math.atan2(R[2, 1], R[2, 2]) if cp > 1e-12 else 0.0
        sp, cr, sr = math.sin(p), math.cos(r), math.sin(r)
        sy, cy = np.linalg.solve([[-cr, sp * sr], [sp * sr, cr]], [R[0, 1], R[1, 1]])
        rpy = np.array([r, p, math.atan2(sy, cy)])
    for _ in range(2):
        C = rpy_rad_to_matrix(*rpy)
        E = R @ C.T                                    # remaining rotation, world frame
        w = 0.5 * np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
        if np.max(np.abs(w)) < 1e-17:
            break
        Rz = rpy_rad_to_matrix(0.0, 0.0, rpy[2])
        Rzy = Rz @ rpy_rad_to_matrix(0.0, rpy[1], 0.0)
        J = np.column_stack((Rzy[:, 0], Rz[:, 1], [0.0, 0.0, 1.0]))   # d w / d(r, p, y)
        rpy = rpy + np.linalg.lstsq(J, w, rcond=1e-12)[0]
    return float(rpy[0]), float(rpy[1]), float(rpy[2])


def _wrap_near(a: float, ref: float) -> float:
    return a + 2.0 * math.pi * round((ref - a) / (2.0 * math.pi))


def matrix_to_rpy_rad_near(R: np.ndarray, ref) -> tuple[float, float, float]:
    """
    Return the rpy (rad) of R nearest to ``ref`` (rad), of the two sets every rotation has.

    (r, p, y) and (r + pi, pi - p, y + pi) give the same R; the one nearest a nominal
    origin's rpy reads like it (wrist_3's 1.5708 3.1416 3.1416, not -1.5708 0 0).
    """
    r, p, y = matrix_to_rpy_rad(R)
    best = None
    for cand in ((r, p, y), (r + math.pi, math.pi - p, y + math.pi)):
        c = tuple(_wrap_near(a, b) for a, b in zip(cand, ref))
        d = sum((a - b) ** 2 for a, b in zip(c, ref))
        if best is None or d < best[0] - 1e-12:
            best = (d, c)
    return best[1]


def matrix_to_rpy_deg(R: np.ndarray) -> tuple[float, float, float]:
    """Return (roll, pitch, yaw) in degrees of R = Rz(yaw) Ry(pitch) Rx(roll) (scipy)."""
    from scipy.spatial.transform import Rotation      # scipy is slow to import
    yaw, pitch, roll = Rotation.from_matrix(R).as_euler('ZYX', degrees=True)
    return float(roll), float(pitch), float(yaw)


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Return the rotation vectors (N, 3), rad, of rotations (N, 3, 3) (angles below pi)."""
    w = 0.5 * np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0],
                        R[:, 1, 0] - R[:, 0, 1]], axis=1)
    s = np.linalg.norm(w, axis=1)
    c = np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arctan2(s, c)
    scale = np.where(s > 1e-300, angle / np.where(s > 1e-300, s, 1.0), 1.0)
    return w * scale[:, None]
