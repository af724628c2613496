"""
ur_description's calibration file from a calibrated UR-class URDF chain.

More in docs/modules.md, ``rvcal_ros/output/ur_kinematics.py``.
"""
from __future__ import annotations

import hashlib
import math
import re
from dataclasses import dataclass, field

import numpy as np

from ..errors import UrKinematicsError
from ..model import Model
from ..model.kinematics import forward
from ..geometry import matrix_to_rpy_rad_near, rpy_rad_to_matrix, transform
from ..model.urdf import joint_origins
from ..yamlfile import dump_yaml, load_yaml

# (URDF joint of ur_macro.xacro, key of the kinematics file), chain order
UR_JOINTS = (('shoulder_pan_joint', 'shoulder'), ('shoulder_lift_joint', 'upper_arm'),
             ('elbow_joint', 'forearm'), ('wrist_1_joint', 'wrist_1'),
             ('wrist_2_joint', 'wrist_2'), ('wrist_3_joint', 'wrist_3'))
BASE_JOINT = 'base_link-base_link_inertia'
BASE_RPY = (0.0, 0.0, math.pi)
# the fixed joints ur_macro.xacro writes after wrist_3 (rpy; xyz 0), and their orders
TIP_RPY = {'wrist_3-flange': (0.0, -math.pi / 2.0, -math.pi / 2.0),
           'flange-tool0': (math.pi / 2.0, 0.0, math.pi / 2.0),
           'wrist_3_link-ft_frame': (math.pi, 0.0, 0.0)}
TIP_ORDERS = (('wrist_3-flange', 'flange-tool0'), ('wrist_3_link-ft_frame',))
FIELDS = ('x', 'y', 'z', 'roll', 'pitch', 'yaw')
HASH_TEXT = re.compile(r'^[A-Za-z0-9_.:-]{1,128}$')
EXACT_M = 1e-12               # a deviation below this is none
EXACT_RAD = 1e-12
CHECK_MM = 1e-6               # the file's forward kinematics against the model's
DIGITS = 12                   # decimals written: 1e-12 m, 1e-12 rad (as rvcal's URDFs)


@dataclass
class UrKinematics:
    """What the file says and what a user must know about it."""

    kinematics: dict            # key -> {x, y, z, roll, pitch, yaw} (m, rad)
    hash: str
    prefix: str                 # tf_prefix of the joint names ('' for none)
    tip_joints: list            # fixed joints after wrist_3 on the model's chain
    tip_link: str               # the model's tip link (the ball's frame)
    ball_mm: np.ndarray         # ball centre in the tip frame of the described arm
    tip_rotation_deg: float     # the described tip frame against the calibrated one
    mount: np.ndarray           # 4x4 (m): base_link in the model's base frame, nominal
    tip: np.ndarray             # 4x4 (m): the described fixed joints after wrist_3
    notes: list = field(default_factory=list)


def _rot_z(a: float) -> np.ndarray:
    return transform(np.zeros(3), rpy_rad_to_matrix(0.0, 0.0, a))


def _chain_product(origins: dict, names) -> np.ndarray:
    T = np.eye(4)
    for n in names:
        T = T @ origins[n]
    return T


def _structure(model: Model) -> tuple[str, list, list, list]:
    """Return (prefix, mounting joints, the six, joints after wrist_3), or refuse."""
    if model.convention != 'urdf':
        raise UrKinematicsError(
            f'model {model.name!r} is {model.convention}: ur_description\'s calibration '
            f'file describes its URDF chain (rvcal import the robot\'s URDF from base_link '
            f'to tool0, calibrate that model, then export)')
    moving = model.moving
    first = moving[0].name
    if not first.endswith(UR_JOINTS[0][0]):
        raise UrKinematicsError(f'joint {first!r} is the first moving joint of model '
                                f'{model.name!r}, where ur_description has '
                                f'{UR_JOINTS[0][0]!r}: not a UR chain')
    prefix = first[:-len(UR_JOINTS[0][0])]
    for k, (ur, _) in enumerate(UR_JOINTS):
        if k >= len(moving):
            raise UrKinematicsError(f'model {model.name!r} ends before joint '
                                    f'{prefix + ur!r}: a UR chain has six moving joints')
        cj = moving[k]
        if cj.name != prefix + ur:
            raise UrKinematicsError(f'joint {cj.name!r} is where ur_description has '
                                    f'{prefix + ur!r}: not a UR chain')
        if cj.type not in ('revolute', 'continuous'):
            raise UrKinematicsError(f'joint {cj.name!r} is {cj.type}; ur_description\'s is '
                                    f'revolute')
        if np.max(np.abs(np.asarray(cj.axis) - (0.0, 0.0, 1.0))) > 1e-9:
            raise UrKinematicsError(f'joint {cj.name!r} has axis '
                                    f'{" ".join(f"{a:g}" for a in cj.axis)}; '
                                    f'ur_description\'s turns about z (0 0 1)')
    if len(moving) > 6:
        raise UrKinematicsError(f'joint {moving[6].name!r} moves after '
                                f'{prefix + UR_JOINTS[-1][0]!r}: a UR chain has six moving '
                                f'joints (end the chain at tool0 or before the gripper)')
    at = [model.chain.index(cj) for cj in moving]
    for a, b in zip(at, at[1:]):
        if b != a + 1:
            raise UrKinematicsError(f'fixed joint {model.chain[a + 1].name!r} lies between '
                                    f'{model.chain[a].name!r} and {model.chain[b].name!r}, '
                                    f'which are consecutive in ur_description')
    pre, post = model.chain[:at[0]], model.chain[at[-1] + 1:]
    if not pre or pre[-1].name != prefix + BASE_JOINT:
        raise UrKinematicsError(
            f'{(pre[-1].name if pre else "nothing")!r} comes before {first!r}, where '
            f'ur_description has the fixed joint {prefix + BASE_JOINT!r}: the model\'s '
            f'chain must start at {prefix}base_link (or above it)')
    known = [j.name[len(prefix):] for j in post if j.name[len(prefix):] in TIP_RPY]
    order = next((o for o in TIP_ORDERS if o[:len(known)] == tuple(known)), None)
    names = [j.name for j in post[:len(known)]]
    if order is None or names != [prefix + n for n in known]:
        bad = next((j.name for j in post if j.name[len(prefix):] in TIP_RPY), post[0].name)
        raise UrKinematicsError(f'fixed joint {bad!r} after {prefix + UR_JOINTS[-1][0]!r} '
                                f'is not where ur_description has it (wrist_3-flange, then '
                                f'flange-tool0; or wrist_3_link-ft_frame)')
    return prefix, pre[:-1], moving, post


def ur_kinematics(model: Model, nominal: Model | None = None,
                  hash_text: str | None = None) -> UrKinematics:
    """
    Return ur_description's kinematics of a calibrated UR-class URDF chain.

    ``nominal``: the model before calibration (a result's ``parameters`` nominal values),
    whose mounting joints above base_link are what the user's description keeps; None:
    the model itself. ``hash_text``: the file's ``hash`` (default: ``rvcal_`` and 16 hex
    digits of the numbers' SHA-256).
    """
    prefix, mount, six, post = _structure(model)
    nominal = model if nominal is None else nominal
    if nominal.layout.names != model.layout.names:
        raise UrKinematicsError(f'the nominal model of {model.name!r} has other parameters')
    cal_o = dict(joint_origins(model))
    nom_o = dict(joint_origins(nominal))
    mount_names = [j.name for j in mount]
    base = transform(np.zeros(3), rpy_rad_to_matrix(*BASE_RPY))
    origins = [cal_o[cj.name] for cj in six]
    origins[0] = (np.linalg.inv(base) @ np.linalg.inv(_chain_product(nom_o, mount_names))
                  @ _chain_product(cal_o, mount_names) @ cal_o[prefix + BASE_JOINT] @ origins[0])
    # after wrist_3: the calibrated fixed joints against those the description will have
    post_names = [j.name for j in post]
    A_cal = _chain_product(cal_o, post_names)
    A0 = np.eye(4)
    for n in post_names:
        short = n[len(prefix):]
        A0 = A0 @ (transform(np.zeros(3), rpy_rad_to_matrix(*TIP_RPY[short])) if short in TIP_RPY
                   else nom_o[n])
    D = A_cal @ np.linalg.inv(A0)
    mount_nom = _chain_product(nom_o, mount_names)
    ball = np.asarray(model.tool, dtype=float)
    notes = []
    tip_deg = 0.0
    exact = (np.max(np.abs(D[:3, :3] - np.eye(3))) < EXACT_RAD
             and np.max(np.abs(D[:3, 3])) < EXACT_M)
    if not exact:
        gamma = math.atan2(D[1, 0], D[0, 0])
        about_z = (np.max(np.abs(D[:3, :3] - rpy_rad_to_matrix(0.0, 0.0, gamma))) < EXACT_RAD
                   and np.max(np.abs(D[:2, 3])) < EXACT_M)
        if about_z:
            origins[5] = origins[5] @ D
            notes.append(f'the calibrated joints after {six[-1].name} ('
                         f'{", ".join(post_names)}) turn and shift along its axis only: '
                         f'folded into wrist_3')
        else:
            e = np.linalg.inv(A0) @ A_cal @ np.append(ball / 1000.0, 1.0)
            ball = e[:3] * 1000.0
            c = np.clip((np.trace(D[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
            tip_deg = math.degrees(math.acos(c))
            notes.append(f'the calibrated joints after {six[-1].name} '
                         f'({", ".join(post_names)}) differ from ur_description\'s fixed '
                         f'ones: the file reproduces the ball centre (at '
                         f'{", ".join(f"{x:.4f}" for x in ball)} mm in the tip frame), the '
                         f'tip frame\'s orientation is off by {tip_deg:.4f} deg')
    kin = {}
    for (_, key), T, cj in zip(UR_JOINTS, origins, six):
        ref = [math.radians(nominal.get(f'{cj.name}.{f}')) for f in ('roll', 'pitch', 'yaw')]
        values = (*T[:3, 3], *matrix_to_rpy_rad_near(T[:3, :3], ref))
        kin[key] = dict(zip(FIELDS, (float(round(v, DIGITS)) + 0.0 for v in values)))
    if hash_text is None:
        digest = hashlib.sha256(repr(sorted((k, tuple(v.values())) for k, v in kin.items()))
                                .encode()).hexdigest()
        hash_text = f'rvcal_{digest[:16]}'
    if not HASH_TEXT.match(hash_text):
        raise UrKinematicsError(f'--hash must be letters, digits and _.:- (one word), got '
                                f'{hash_text!r}')
    tip_link = (model.urdf or {}).get('tip') or 'the tip link'
    out = UrKinematics(kin, hash_text, prefix, post_names, tip_link, ball, tip_deg,
                       mount_nom, A0, notes)
    _check(model, out)
    return out


def described_ball(k: UrKinematics, q: np.ndarray) -> np.ndarray:
    """
    Return the ball centre (N, 3) in mm that the file's description gives for joints q (rad).

    The description's own chain, in the model's base frame: the nominal mounting of
    base_link, base_link_inertia (rpy 0 0 pi), the six origins with their joints, the
    fixed joints after wrist_3, and the ball in the tip frame. It checks the file.
    """
    q = np.atleast_2d(q)
    out = np.empty((len(q), 3))
    start = k.mount @ transform(np.zeros(3), rpy_rad_to_matrix(*BASE_RPY))
    steps = [transform([e['x'], e['y'], e['z']],
                       rpy_rad_to_matrix(e['roll'], e['pitch'], e['yaw']))
             for e in (k.kinematics[key] for _, key in UR_JOINTS)]
    ball = np.append(k.ball_mm / 1000.0, 1.0)
    for i, row in enumerate(q):
        T = start
        for S, qi in zip(steps, row):
            T = T @ S @ _rot_z(qi)
        out[i] = (T @ k.tip @ ball)[:3] * 1000.0
    return out


def _check(model: Model, k: UrKinematics) -> None:
    """Refuse a file whose forward kinematics are not the calibrated model's."""
    q = np.random.default_rng(0).uniform(-math.pi, math.pi, (16, 6))
    err = float(np.max(np.linalg.norm(described_ball(k, q)
                                      - forward(model, q, jacobians=False).E, axis=1)))
    if not err < CHECK_MM:
        raise UrKinematicsError(f'the ur-kinematics file would put the ball {err:.3g} mm '
                                f'from the calibrated model\'s: not written')


def ur_kinematics_yaml(k: UrKinematics, source: str = '') -> str:
    """Return the file's text: a header of comments, then ``kinematics:`` as the xacro reads it."""
    head = ['# ur_description kinematics_params, written by rvcal export --format '
            'ur-kinematics' + (f' from {source}' if source else '') + '.',
            '# Metres and radians; encoder offsets folded into the origins (the '
            'description takes the',
            '# driver\'s raw joint readings). Use it as kinematics_params (ur.urdf.xacro) '
            'or',
            '# kinematics_params_file:=THIS_FILE (ur_robot_driver\'s launch files).',
            f'# Ball centre in {k.tip_link}: {", ".join(f"{x:.6f}" for x in k.ball_mm)} mm.']
    head += [f'# Note: {n}.' for n in k.notes]
    if k.prefix:
        head.append(f'# Joint names of the calibrated chain carry the prefix {k.prefix!r} '
                    f'(tf_prefix); the file has none.')
    body = dump_yaml({'kinematics': {**k.kinematics, 'hash': k.hash}}, sort_keys=False,
                     default_flow_style=False, width=100)
    text = '\n'.join(head) + '\n' + body
    back = load_yaml(text)['kinematics']          # what xacro.load_yaml will read
    for key, e in k.kinematics.items():
        if any(back[key][f] != e[f] or not isinstance(back[key][f], float) for f in FIELDS):
            raise UrKinematicsError(f'the YAML of {key} does not read back as its numbers')
    return text
