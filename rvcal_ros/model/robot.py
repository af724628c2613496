"""
Robot model files: load, validate, save; the model as a named parameter vector.

More in docs/modules.md, ``rvcal_ros/model/robot.py``.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import yaml

from ..errors import ModelError
from ..yamlfile import dump_yaml, load_yaml, read_yaml
from .conventions import M_TO_MM, ChainJoint, Step, chain_fields, steps_for
from .layout import (ANGLE, ANGLE_XYZ, BENDING, COMPLIANCE_MM, DEG, DH_FIELDS, FRAME_FIELDS,
                     LENGTH, URDF_MAP_PRIOR, URDF_ORIGIN_FIELDS, URDF_TOOL_MAP_PRIOR_MM, XYZ,
                     Layout, Param, build_layout, compliance_params, joint_params)

CONVENTIONS = ('dh', 'mdh', 'urdf')
URDF_JOINT_TYPES = ('revolute', 'continuous', 'prismatic', 'fixed')
_TOP_KEYS = {'rvcal_model', 'name', 'convention', 'joints', 'tool', 'pivot', 'bar_length',
             'free', 'uncertainty', 'noise_deg', 'noise_mm', 'cups', 'description', 'urdf',
             'setups', 'bars', 'measurement', 'length0', 'compliance', 'prior_scale',
             'column_bending', 'backlash'}
_BACKLASH_KEYS = {'joints', 'width', 'sign'}
BACKLASH_SIGNS = ('load', 'approach')
# two poses this close (rad; m, max over the joints) are one pose of an approach table
APPROACH_TOL = 1e-5
# default MAP priors of a joint's backlash (deg; mm prismatic) and the load (N m; N) below
# which its sign turns smoothly (tanh)
BACKLASH_MAP_PRIOR = {'deg': 0.1, 'mm': 0.5}
DEFAULT_BACKLASH_WIDTH = 1.0
_BENDING_KEYS = {'joint', 'at', 'length0', 'gravity', 'value', 'load_gravity'}
_DH_JOINT_KEYS = {'name', 'limits', *DH_FIELDS}
_URDF_JOINT_KEYS = {'name', 'type', 'xyz', 'rpy', 'axis', 'theta_offset', 'offset', 'limits',
                    'mimic', 'off_chain'}
_MIMIC_KEYS = {'joint', 'multiplier', 'offset'}
_SETUP_KEYS = {'name', 'pivot', 'bar', 'cups'}
_STATION_KEYS = {'name', 'pivot', 'length0'}
_CUP_KEYS = {'axis', 'tilt_deg', 'limits_deg', 'ref'}
_URDF_KEYS = {'source', 'base', 'tip'}
_COMPLIANCE_KEYS = {'joints', 'gravity', 'bodies'}
DEFAULT_GRAVITY = (0.0, 0.0, -9.81)     # m/s^2, -z of the base frame
PRIOR_SCALE_AUTO = 'auto'
_RESERVED = {'tool', 'pivot', 'bar', 'bar_length', 'frame', 'length0'}
DEFAULT_CUP_TILT_DEG = 25.0        # paper: +-25 deg about two axes of each ball joint
DEFAULT_NOISE_DEG = 0.01
DEFAULT_NOISE_MM = 0.01            # prismatic joints
FREE_AUTO = 'auto'


@dataclass
class Cup:
    """
    Angular limits of one ball joint (its cup): how far the bar may tilt from ``axis``.

    ``axis`` is in the tool frame for the end ball (E) and in the base frame for the
    fixed ball (D); it points from the ball along the nominal bar direction. The cup's
    frame is x = ``ref`` made normal to the axis (default: the frame's x axis, or its y
    axis when x is within 8 deg of the axis), y = axis x x, z = axis. The bar's tilt is
    the rotation taking z to the bar direction, a rotation vector normal to z (twist
    about the bar is free); ``limits_deg = (a, b)`` bounds its components about x and
    about y, and the allowed set is the ellipse through those four limits:
    (tilt_x / a)^2 + (tilt_y / b)^2 <= 1 (a cone of half-angle a when a == b, which is
    what ``tilt_deg`` gives).
    """

    axis: np.ndarray | None = None          # None: no limit checked
    tilt_deg: float = DEFAULT_CUP_TILT_DEG  # a cone: both limits equal
    limits: tuple[float, float] | None = None   # (about x, about y) deg; None: tilt_deg
    ref: np.ndarray | None = None           # the cup frame's x direction (before making
    #                                         it normal to the axis); None: default

    @property
    def limits_deg(self) -> tuple[float, float]:
        return tuple(self.limits) if self.limits is not None else (self.tilt_deg,
                                                                   self.tilt_deg)

    def frame(self) -> np.ndarray:
        """(3, 3) rows x, y, z of the cup frame, in the frame ``axis`` is given in."""
        z = np.asarray(self.axis, dtype=float)
        z = z / np.linalg.norm(z)
        ref = self.ref
        if ref is None:
            ref = np.eye(3)[0] if abs(z[0]) < math.cos(math.radians(8.0)) else np.eye(3)[1]
        x = np.asarray(ref, dtype=float) - float(np.dot(ref, z)) * z
        x = x / np.linalg.norm(x)
        return np.array([x, np.cross(z, x), z])


@dataclass(frozen=True)
class MeasurementSpec:
    """
    What the model's ``measurement:`` key says: the instrument and its own settings.

    ``type`` names a registered measurement type (:data:`INSTRUMENT_KEYS`, filled by
    :mod:`rvcal_ros.measurement`); ``sigma_mm`` is the 1-sigma of one averaged
    measurement (a fixed ball-bar measures nothing: 0, encoder noise only); ``topic``
    what a live recorder averages; ``relative`` (a type taking it) frees each station's
    length at zero reading; ``frame_auto`` (a type with a sensor frame) starts the frame
    from a closed-form registration of the poses; ``options`` the type's own numbers
    (``(key, value)`` pairs, e.g. a pose's ``sigma_deg``). ``explicit``: the file gave
    the key (it is then written back; a model without it is the default type and stays
    without it).
    """

    type: str = 'ballbar'
    sigma_mm: float = 0.0
    topic: str = ''
    relative: bool = False
    frame_auto: bool = False
    explicit: bool = False
    options: tuple = ()

    def option(self, key: str, default: float = 0.0) -> float:
        """Return one of the type's own numbers (``options``)."""
        return dict(self.options).get(key, default)

    def to_dict(self, frame: dict | None = None) -> dict:
        keys = INSTRUMENT_KEYS[self.type]
        out: dict = {'type': self.type}
        if self.topic:
            out['topic'] = self.topic
        if self.sigma_mm or keys.needs_sigma:
            out['sigma_mm'] = _clean(self.sigma_mm)
        out.update((k, _clean(v)) for k, v in self.options)
        if self.relative:
            out['relative'] = True
        if 'frame' in keys.model_keys:
            out['frame'] = FREE_AUTO if self.frame_auto or frame is None else frame
        return out


class InstrumentKeys(NamedTuple):
    """What the ``measurement:`` mapping of one instrument type takes in a model file."""

    model_keys: frozenset      # keys its mapping takes (beyond the common ones: its options)
    slots: str                 # its own layout slots: bars | stations | frame
    needs_sigma: bool          # the file must give measurement.sigma_mm (and sigma_*) > 0
    tool_rpy: bool = False     # tool.* has roll, pitch, yaw too (an instrument seeing it)


# the keys every measurement mapping may take; any other key of a type is a number of its
# own (an option, e.g. sigma_deg)
COMMON_KEYS = frozenset({'type', 'topic', 'sigma_mm', 'relative', 'frame'})
DEFAULT_INSTRUMENT = 'ballbar'     # a model file without ``measurement:``: a fixed ball-bar
# one entry per measurement type, registered by rvcal_ros.measurement (the package above
# this one): the default's keys are known here so that a model without the key reads alone
INSTRUMENT_KEYS: dict[str, InstrumentKeys] = {
    DEFAULT_INSTRUMENT: InstrumentKeys(frozenset({'type', 'sigma_mm'}), 'bars', False)}


def register_instrument(name: str, keys: InstrumentKeys) -> None:
    """Register what a measurement type's ``measurement:`` mapping takes (its module's)."""
    INSTRUMENT_KEYS[name] = keys


@dataclass(frozen=True, eq=False)
class ComplianceSpec:
    """
    Joint compliance under gravity: what the model's ``compliance:`` key says.

    The effective value of a measured joint j is q_j + c_j F_j(q), c_j its
    ``<joint>.compliance`` (a layout slot: deg/(N m) for a revolute joint, mm/N for a
    prismatic one) and F_j the gravity load on it of every body below it: the torque about
    a revolute joint's axis, the force along a prismatic joint's axis. A joint that drives
    mimic joints carries the load of every segment it drives, each times its multiplier
    (virtual work: F_j = sum_s k_s F_s), and its compliance moves them all. The bodies are
    lumped per moving segment of the chain (``segments``: the chain's moving joints, mimic
    joints included, off-chain sources not): ``mass`` (S,) kg and ``com`` (S, 3) mm, the
    centre of mass of what moves with that segment up to the next moving one (off-chain
    links such as a gripper included), in the frame at the end of that segment's steps (a
    URDF joint's child link). ``gravity`` (3,) m/s^2 in the
    base frame. ``backlash`` (a model with ``backlash:``): each of those joints adds
    ``<joint>.backlash`` b_j (deg; mm prismatic) times tanh(F_j / ``width``) / 2: the load
    holds the gear against one flank, the free play's half on the side it pushes (a sign
    smoothed over ``width`` N m, N prismatic, so that the fit has derivatives).
    ``sign`` 'approach' (``backlash: {sign: approach}``): the flank is instead the one the
    joint approached the pose from: the link lags its encoder, q_j - b_j s_j / 2, s_j the
    sign of the joint's last motion into the pose (+1, -1; 0: not known, no shift), read
    from ``approach`` (:class:`ApproachTable`, per pose: :func:`with_approach`); a pose
    the table does not hold has s = 0.
    ``ref``: the geometry (a layout vector) the torques are computed at, so
    that they depend on q alone: the vector the model was loaded with, kept by every
    model derived from it (a millimetre of geometry changes a torque by a fraction of a
    percent, far below what a compliance is known to).
    """

    joints: tuple                 # joints with a compliance parameter, chain order
    gravity: np.ndarray           # (3,) m/s^2
    mass: np.ndarray              # (S,) kg
    com: np.ndarray               # (S, 3) mm
    ref: np.ndarray               # layout vector the torques are computed at
    auto: bool = False            # the file said `joints: auto`
    segments: tuple = ()          # the bodies' joints (S,): the chain's moving segments
    backlash: tuple = ()          # joints with a backlash parameter (``backlash:``)
    width: float = DEFAULT_BACKLASH_WIDTH    # N m (N): the load where the flank turns
    backlash_auto: bool = False   # the file said `backlash: {joints: auto}`
    sign: str = 'load'            # the flank: 'load' (gravity's) | 'approach' (motion's)
    approach: 'ApproachTable | None' = None   # sign 'approach': each pose's direction

    def key(self) -> bytes:
        """Return bytes that identify the spec (for caches)."""
        return (repr((self.joints, self.segments, self.backlash, self.width,
                      self.sign)).encode()
                + (self.approach.key() if self.approach is not None else b'')
                + self.gravity.tobytes()
                + self.mass.tobytes()
                + self.com.tobytes() + self.ref.tobytes())


class ApproachTable:
    """
    The direction each pose was approached from, per joint: +1, -1 or 0 (not known).

    Per-pose data, not a parameter: held by the model's ``compliance`` spec (built by
    :func:`with_approach`) so that every subset of the poses (a fold, the used poses) finds
    its own signs by its joint values; a pose within ``APPROACH_TOL`` of a row (rad; m)
    takes that row's signs, any other pose 0 (no shift). Never written to the model file.
    """

    def __init__(self, q: np.ndarray, signs: np.ndarray):
        self.q = np.array(q, dtype=float)
        self.s = np.array(signs, dtype=float)
        self._rows = {r.tobytes(): i for i, r in enumerate(self.q)}

    def key(self) -> bytes:
        """Return bytes that identify the table (for caches)."""
        return b'approach' + self.q.tobytes() + self.s.tobytes()

    def follow(self, q_from: np.ndarray, q_to: np.ndarray) -> None:
        """
        Give poses q_to the directions of q_from, row by row (a pose moved onto its loop).

        The same pose, moved a little to close a ball-bar's loop (a consistent point, a
        simulated hold), was approached the same way; rows without a direction are left
        out. The table grows in place: whoever holds the model finds the moved poses.
        """
        s = self.signs(np.asarray(q_from, dtype=float))
        q_to = np.asarray(q_to, dtype=float)
        new = [i for i, r in enumerate(q_to) if s[i].any() and r.tobytes() not in self._rows]
        if not new:
            return
        for i in new:
            self._rows[q_to[i].tobytes()] = len(self.q) + new.index(i)
        self.q = np.vstack([self.q, q_to[new]])
        self.s = np.vstack([self.s, s[new]])

    def signs(self, q: np.ndarray) -> np.ndarray:
        """Return the directions (N, J) of poses q (N, J): a table row's, or 0."""
        out = np.zeros(q.shape)
        for n, r in enumerate(q):
            i = self._rows.get(r.tobytes())
            if i is None:
                d = np.max(np.abs(self.q - r), axis=1) if len(self.q) else np.zeros(0)
                i = int(np.argmin(d)) if len(d) and d.min() <= APPROACH_TOL else None
            if i is not None:
                out[n] = self.s[i]
        return out


def approach_signs(q: np.ndarray) -> np.ndarray:
    """
    Return each pose's approach direction (N, J) from the poses in the order visited.

    sign(q_i - q_{i-1}) per joint; a joint that did not move keeps its last direction (it
    rests on the same flank); the first pose, and a joint not yet moved, 0 (not known).
    """
    q = np.asarray(q, dtype=float)
    s = np.zeros(q.shape)
    for i in range(1, len(q)):
        d = np.sign(q[i] - q[i - 1])
        s[i] = np.where(d == 0, s[i - 1], d)
    return s


def with_approach(model: 'Model', q: np.ndarray, signs: np.ndarray | None = None) -> 'Model':
    """
    Return the model with the approach directions of poses q (``backlash: {sign: approach}``).

    ``signs`` (N, J) +1/-1/0 per pose and measured joint (a table's ``approach.<joint>``
    columns); None: from the order of q (:func:`approach_signs`). Refuses (ModelError) a
    model without an approach backlash, signs of the wrong shape or other values, and two
    poses at the same joint values with different directions (a table keyed by joint
    values cannot tell them apart).
    """
    comp = model.compliance
    if comp is None or not comp.backlash or comp.sign != 'approach':
        raise ModelError(f'{model.name}: approach directions need a backlash block with '
                         'sign: approach')
    q = np.atleast_2d(np.asarray(q, dtype=float))
    if q.shape[1] != model.n_joints:
        raise ModelError(f'approach: {q.shape[1]} joint values per pose, the model has '
                         f'{model.n_joints}')
    s = approach_signs(q) if signs is None else np.asarray(signs, dtype=float)
    if s.shape != q.shape:
        raise ModelError(f'approach: {s.shape[0]} x {s.shape[1] if s.ndim > 1 else 1} '
                         f'signs for {q.shape[0]} poses of {q.shape[1]} joints')
    bad = ~np.isin(s, (-1.0, 0.0, 1.0))
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise ModelError(f'approach.{model.joint_names[j]} of pose {i} is {s[i, j]:g}: a '
                         'direction is +1, -1 or 0')
    seen: dict = {}
    for i, r in enumerate(q):
        k = r.tobytes()
        if k in seen and not np.array_equal(s[seen[k]], s[i]):
            raise ModelError(f'approach: poses {seen[k]} and {i} are at the same joint '
                             'values with different directions')
        seen.setdefault(k, i)
    spec = dataclasses.replace(comp, approach=ApproachTable(q, s))
    return dataclasses.replace(model, compliance=spec, free=list(model.free),
                               uncertainty=dict(model.uncertainty))


@dataclass(frozen=True, eq=False)
class BendingSpec:
    """
    Bending of a prismatic column under the moment of what it carries: ``column_bending:``.

    The column (the measured prismatic ``joint``, vertical: along -``gravity``) is a
    cantilever of length L = q + ``length0`` (m) loaded at its top, the frame at the start
    of chain joint ``at``, by the weight of what it carries at a horizontal reach r (m,
    the measured point's lever from the top, at the ``ref`` geometry so that the bend
    depends on q alone). The top tilts by theta = b L (r x g^) (rad; b the parameter
    ``<joint>.bending`` in deg/m^2, the weight over the flexural rigidity) and shifts by
    (L / 2) theta x a, a the column's axis: a beam's end under an end moment. Everything
    above the top turns with it. ``load`` (``load_gravity:``, None: ``gravity``): the
    gravity the load is under when the robot stands tilted (a registration's gravity
    from a levelled instrument, :func:`rvcal_ros.estimation.register.with_gravity`), the
    column still along -``gravity``: the weight's moment is then r x g^ of the tilted g^,
    and its part across the column, g_perp = g^ - (g^ . a) a, bends the column too, a
    cantilever under an end force: the top tilts by a further b (L^2 / 2) a x g^ and
    shifts by b (L^3 / 3) g_perp (nothing on a level robot).
    """

    joint: str                    # the column's measured prismatic joint
    at: str                       # the chain joint at the column's top
    length0: float                # mm: the column's length at q = 0
    gravity: np.ndarray           # (3,) m/s^2 in the base frame
    ref: np.ndarray               # layout vector the lever is computed at
    step: int                     # index of the first step of `at` (where the bend acts)
    load: np.ndarray | None = None  # (3,) m/s^2: the load's gravity if not ``gravity``

    @property
    def param(self) -> str:
        return f'{self.joint}.bending'

    def key(self) -> bytes:
        """Return bytes that identify the spec (for caches)."""
        return (f'{self.joint}|{self.at}|{self.length0!r}'.encode() + self.gravity.tobytes()
                + self.ref.tobytes()
                + (b'' if self.load is None else b'load' + self.load.tobytes()))


@dataclass
class Setup:
    """One placement: its name ('' alone), its bar's name ('' alone), its cups."""

    name: str
    bar: str
    cups: dict = field(default_factory=dict)


@dataclass
class Model:
    name: str
    convention: str
    chain: list[ChainJoint]                  # every joint of the chain (urdf: fixed too)
    layout: Layout
    steps: list[Step]
    vector: np.ndarray                       # every parameter, file units, layout order
    limits: np.ndarray                       # (J, 2) moving joints, deg (mm: prismatic)
    free: list[str]
    uncertainty: dict[str, float] = field(default_factory=dict)
    noise_deg: float = DEFAULT_NOISE_DEG
    noise_mm: float = DEFAULT_NOISE_MM
    cups: dict[str, Cup] = field(default_factory=dict)
    setups: list[Setup] = field(default_factory=lambda: [Setup('', '')])
    description: str = ''
    urdf: dict | None = None                 # {source, base, tip} of an imported chain
    free_auto: bool = False                  # the file said `free: auto`
    measurement: MeasurementSpec = field(default_factory=MeasurementSpec)
    compliance: ComplianceSpec | None = None    # joint compliance under gravity, or None
    prior_scale: float | str = 1.0          # MAP priors' scale, or 'auto' (cross-validated)
    bending: BendingSpec | None = None      # a column's bending under its load, or None

    # ----- the moving joints (what a JointState carries) --------------------------------
    @property
    def moving(self) -> list[ChainJoint]:
        """Return the measured joints (mimic joints follow them; off-chain sources too)."""
        return [j for j in self.chain if j.measured]

    @property
    def joint_names(self) -> list[str]:
        return [j.name for j in self.chain if j.measured]

    @property
    def n_joints(self) -> int:
        return sum(j.measured for j in self.chain)

    @property
    def prismatic(self) -> np.ndarray:
        """(J,) True for a prismatic joint (its q in metres, its limits in mm)."""
        return np.array([j.prismatic for j in self.moving], dtype=bool)

    @property
    def q_to_file(self) -> np.ndarray:
        """(J,) factor from q units (rad, m) to file units (deg, mm)."""
        return np.where(self.prismatic, M_TO_MM, 180.0 / math.pi)

    @property
    def q_limits(self) -> np.ndarray:
        """(J, 2) joint limits in q units (rad; m for prismatic)."""
        return self.limits / self.q_to_file[:, None]

    @property
    def limits_deg(self) -> np.ndarray:
        """(J, 2) joint limits in file units (deg; mm for prismatic)."""
        return self.limits

    @property
    def joint_units(self) -> list[str]:
        """Each moving joint's file unit: 'mm' for a prismatic joint, 'deg' otherwise."""
        return ['mm' if p else 'deg' for p in self.prismatic]

    def q_file(self, q) -> np.ndarray:
        """Return joint values (..., J) in q units (rad; m) in file units (deg; mm)."""
        return np.asarray(q, dtype=float) * self.q_to_file

    def q_from_file(self, values) -> np.ndarray:
        """Return joint values (..., J) in file units (deg; mm) in q units (rad; m)."""
        return np.asarray(values, dtype=float) / self.q_to_file

    def joint_tolerance(self, deg: float, mm: float) -> np.ndarray:
        """(J,) one tolerance per joint in file units: ``mm`` prismatic, ``deg`` the others."""
        return np.where(self.prismatic, float(mm), float(deg))

    def positions_by_unit(self, q) -> dict[str, dict[str, float]]:
        """
        Return one pose (J,) as {'positions_deg': {joint: deg}, 'positions_mm': {...}}.

        ``positions_mm`` (the prismatic joints) only when the chain has one.
        """
        out: dict[str, dict[str, float]] = {'positions_deg': {}}
        for name, unit, v in zip(self.joint_names, self.joint_units, self.q_file(q)):
            out.setdefault(f'positions_{unit}', {})[name] = round(float(v), 6)
        return out

    def joints_text(self, q, digits: int = 3) -> str:
        """
        Return one pose (J,) in q units as ``name=value ...`` in file units.

        One unit at the end when the joints share it (``J1=10.000 J2=-5.000 deg``),
        otherwise each value's own (``J1=10.000deg slide=120.000mm``).
        """
        units = self.joint_units
        vals = self.q_file(q)
        if len(set(units)) <= 1:
            return ' '.join(f'{n}={v:.{digits}f}' for n, v in zip(self.joint_names, vals)) \
                + (f' {units[0]}' if units else '')
        return ' '.join(f'{n}={v:.{digits}f}{u}' for n, v, u in
                        zip(self.joint_names, vals, units))

    @property
    def q_sigma(self) -> np.ndarray:
        """(J,) 1-sigma of a captured joint value, in q units."""
        return np.where(self.prismatic, self.noise_mm / M_TO_MM, self.noise_deg * DEG)

    # ----- parameter naming -------------------------------------------------------------
    def index(self, name: str) -> int:
        if name not in self.layout:
            raise ModelError(f'unknown parameter name {name!r}')
        return self.layout.index(name)

    def get(self, name: str) -> float:
        return float(self.vector[self.index(name)])

    def is_angle(self, name: str) -> bool:
        return self.layout.kind_of(name) not in (LENGTH, COMPLIANCE_MM)

    def unit(self, name: str) -> str:
        return self.layout.param(name).unit

    def unit_scale(self) -> np.ndarray:
        """Per-parameter factor from file units to internal units (deg -> rad, mm -> mm)."""
        return self.layout.unit_scale.copy()

    def prior(self, name: str) -> float | None:
        """1-sigma of `name`: the model's `uncertainty`, else the layout's default."""
        return self.layout.prior(name, self.uncertainty)

    def map_prior(self, name: str) -> float | None:
        """1-sigma of the MAP prior on `name` (`uncertainty`, else the default), or None."""
        return self.layout.map_prior(name, self.uncertainty)

    @property
    def compliance_names(self) -> list[str]:
        """Return the compliance parameters' names (none without ``compliance:``)."""
        return [p.name for p in self.layout if p.group == 'compliance']

    @property
    def bends(self) -> list[str]:
        """Return the compliance parameters whose value is not zero (the model bends)."""
        return [n for n in self.compliance_names if self.get(n) != 0.0]

    def geometry_only(self) -> 'Model':
        """
        Return this model without its compliance block: what a URDF can carry.

        The same geometry, instrument, free list (less the compliances) and priors; a
        model without a compliance block is returned as it is.
        """
        if self.compliance is None and self.bending is None:
            return self
        d = self.to_dict()
        d.pop('compliance', None)
        d.pop('column_bending', None)
        d.pop('backlash', None)
        drop = set(self.compliance_names)
        if isinstance(d.get('free'), list):
            d['free'] = [n for n in d['free'] if n not in drop]
        if d.get('uncertainty'):
            d['uncertainty'] = {k: x for k, x in d['uncertainty'].items() if k not in drop}
        return model_from_dict(d, f'{self.name} (geometry only)')

    def with_vector(self, vector: np.ndarray, name: str | None = None) -> 'Model':
        m = dataclasses.replace(self, vector=np.asarray(vector, dtype=float).copy(),
                                free=list(self.free), uncertainty=dict(self.uncertainty))
        if name is not None:
            m.name = name
        return m

    def with_values(self, values: dict[str, float], name: str | None = None) -> 'Model':
        v = self.vector.copy()
        for k, x in values.items():
            v[self.index(k)] = float(x)
        return self.with_vector(v, name)

    # ----- geometry ---------------------------------------------------------------------
    @property
    def tool(self) -> np.ndarray:
        return self.vector[self.layout.tool]

    def pivot_of(self, setup: int = 0) -> np.ndarray:
        return self.vector[self.layout.setups[setup].pivot]

    def _setup_value(self, setup: int, slot: str) -> float:
        """Return a setup's ``bar`` or ``length0`` (mm); refuse a model whose setups lack it."""
        k = getattr(self.layout.setups[setup], slot)
        if k < 0:
            raise ModelError(f'model {self.name!r} has no {slot} (its measurement is '
                             f'{self.measurement.type})')
        return float(self.vector[k])

    def bar_of(self, setup: int = 0) -> float:
        """Return a ball-bar setup's bar length (mm)."""
        return self._setup_value(setup, 'bar')

    def length0_of(self, setup: int = 0) -> float:
        """Return a distance station's length at zero reading (mm)."""
        return self._setup_value(setup, 'length0')

    @property
    def frame(self) -> np.ndarray:
        """Return a point instrument's sensor frame: x, y, z (mm), roll, pitch, yaw (deg)."""
        if not len(self.layout.frame):
            raise ModelError(f'model {self.name!r} has no sensor frame (its measurement is '
                             f'{self.measurement.type})')
        return self.vector[self.layout.frame]

    @property
    def pivot(self) -> np.ndarray:
        """Return the pivot of the first (for most models the only) setup."""
        return self.pivot_of(0)

    @property
    def bar_length(self) -> float:
        return self.bar_of(0)

    @property
    def n_setups(self) -> int:
        return len(self.setups)

    @property
    def setup_names(self) -> list[str]:
        return [s.name for s in self.setups]

    def cups_of(self, setup: int = 0) -> dict[str, Cup]:
        """Return the ball-joint limits of a setup: its own cups over the model's."""
        return {**self.cups, **self.setups[setup].cups}

    def setup_index(self, name: str) -> int:
        try:
            return self.setup_names.index(name)
        except ValueError:
            raise ModelError(f'setup {name!r} is not in model {self.name!r} (setups: '
                             f'{", ".join(self.setup_names) or "none"})') from None

    # ----- serialisation ----------------------------------------------------------------
    def to_dict(self) -> dict:
        v = {n: _clean(x) for n, x in zip(self.layout.names, self.vector)}
        joints = []
        limits = iter(self.limits)
        for cj in self.chain:
            entry: dict = {'name': cj.name}
            if self.convention == 'urdf' and cj.off_chain:
                entry['type'] = cj.type
                entry['off_chain'] = True
                entry[cj.offset_field] = v[f'{cj.name}.{cj.offset_field}']
            elif self.convention == 'urdf':
                entry['type'] = cj.type
                entry['xyz'] = [v[f'{cj.name}.{c}'] for c in XYZ]
                entry['rpy'] = [v[f'{cj.name}.{c}'] for c in ('roll', 'pitch', 'yaw')]
                if cj.moves:
                    entry['axis'] = [_clean(x) for x in cj.axis]
                    entry[cj.offset_field] = v[f'{cj.name}.{cj.offset_field}']
                if cj.mimic is not None:
                    # nominal and exact: the relation as the URDF draws it
                    entry['mimic'] = {'joint': cj.mimic[0], 'multiplier': float(cj.mimic[1]),
                                      'offset': float(cj.mimic[2])}
            else:
                for f in DH_FIELDS:
                    if f == 'beta' and v[f'{cj.name}.beta'] == 0.0:
                        continue
                    entry[f] = v[f'{cj.name}.{f}']
            if cj.measured:
                entry['limits'] = [_clean(x) for x in next(limits)]
            joints.append(entry)
        out = {'rvcal_model': 1, 'name': self.name, 'convention': self.convention}
        if self.urdf:
            out['urdf'] = dict(self.urdf)
        out['joints'] = joints
        out['tool'] = {p.field: v[p.name] for p in self.layout if p.group == 'tool'}
        spec = self.measurement
        if spec.explicit or spec.type != DEFAULT_INSTRUMENT:
            frame = ({f: v[f'frame.{f}'] for f in FRAME_FIELDS} if len(self.layout.frame)
                     else None)
            out['measurement'] = spec.to_dict(frame)
        stations = bool(len(self.layout.length0s)) and self.layout.length0s[0] >= 0
        if len(self.layout.frame):
            pass            # a point instrument: its sensor frame is in `measurement`
        elif stations:
            if self.setups[0].name == '':
                out['pivot'] = {c: v[f'pivot.{c}'] for c in XYZ}
                out['length0'] = v['length0']
            else:
                out['setups'] = [{'name': s.name,
                                  'pivot': {c: v[f'{s.name}.pivot.{c}'] for c in XYZ},
                                  'length0': v[f'{s.name}.length0']} for s in self.setups]
        elif self.setups[0].name == '':
            out['pivot'] = {c: v[f'pivot.{c}'] for c in XYZ}
            out['bar_length'] = v['bar_length']
        else:
            bars = dict.fromkeys(s.bar for s in self.setups)
            out['bars'] = {b: v[f'bar.{b}'] for b in bars}
            out['setups'] = []
            for s in self.setups:
                entry = {'name': s.name,
                         'pivot': {c: v[f'{s.name}.pivot.{c}'] for c in XYZ},
                         'bar': s.bar}
                if s.cups:
                    entry['cups'] = _cups_dict(s.cups)
                out['setups'].append(entry)
        if self.compliance is not None:
            out['compliance'] = _compliance_dict(self, v)
            c = self.compliance
            if c.backlash:
                out['backlash'] = {'joints': {j: v[f'{j}.backlash'] for j in c.backlash},
                                   'width': _clean(c.width)}
                if c.sign != 'load':
                    out['backlash']['sign'] = c.sign
        if self.bending is not None:
            b = self.bending
            out['column_bending'] = {'joint': b.joint, 'at': b.at, 'length0': _clean(b.length0),
                                     'gravity': [_clean(x) for x in b.gravity],
                                     'value': v[b.param]}
            if b.load is not None:
                out['column_bending']['load_gravity'] = [_clean(x) for x in b.load]
        out['free'] = FREE_AUTO if self.free_auto else list(self.free)
        if self.prior_scale != 1.0:
            out['prior_scale'] = (self.prior_scale if isinstance(self.prior_scale, str)
                                  else _clean(self.prior_scale))
        out['noise_deg'] = _clean(self.noise_deg)
        if (self.prismatic.any()):
            out['noise_mm'] = _clean(self.noise_mm)
        if self.uncertainty:
            out['uncertainty'] = {k: _clean(x) for k, x in self.uncertainty.items()}
        cups = _cups_dict(self.cups)
        if cups:
            out['cups'] = cups
        if self.description:
            out['description'] = self.description
        return out

    def to_yaml(self) -> str:
        return dump_yaml(self.to_dict(), sort_keys=False, default_flow_style=None,
                         width=100)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_yaml())


def _compliance_dict(model: Model, v: dict) -> dict:
    """Return the model file's ``compliance`` mapping (values as calibrated)."""
    c = model.compliance
    bodies = {}
    for name, m, com in zip(c.segments, c.mass, c.com):
        if m > 0:
            bodies[name] = {'mass': _clean(m), 'com': [_clean(x) for x in com]}
    return {'joints': {j: v[f'{j}.compliance'] for j in c.joints},
            'gravity': [_clean(x) for x in c.gravity], 'bodies': bodies}


def _cups_dict(cups: dict) -> dict:
    out = {}
    for k, c in cups.items():
        if c.axis is None:
            continue
        entry = {'axis': [_clean(x) for x in c.axis]}
        if c.limits is not None:
            entry['limits_deg'] = [_clean(x) for x in c.limits]
        else:
            entry['tilt_deg'] = _clean(c.tilt_deg)
        if c.ref is not None:
            entry['ref'] = [_clean(x) for x in c.ref]
        out[k] = entry
    return out


def _clean(x: float) -> float:
    """Make a float for YAML: plain Python float, rounded to 1e-9 so files stay readable."""
    return float(round(float(x), 9))


def all_param_names(joint_names: list[str]) -> list[str]:
    """Parameter names of a single-placement dh/mdh model with these joints."""
    names = [f'{j}.{f}' for j in joint_names for f in DH_FIELDS]
    return names + ['tool.x', 'tool.y', 'tool.z', 'pivot.x', 'pivot.y', 'pivot.z',
                    'bar_length']


# ----- loading and validation -----------------------------------------------------------
def load_model(path: str | Path) -> Model:
    data = read_yaml(path, 'model file', ModelError)
    if isinstance(data, dict) and 'rvcal_result' in data and 'model' in data:
        data = data['model']          # a result file is loadable as its calibrated model
    model = model_from_dict(data, source=str(path))
    if model.urdf and model.urdf.get('source'):
        # a relative urdf.source is relative to the model file; kept absolute from here on
        # so that result files written elsewhere still find it
        src = Path(model.urdf['source'])
        if not src.is_absolute() and ':' not in str(src) and not str(src).startswith('<'):
            model.urdf['source'] = str((Path(path).resolve().parent / src))
    return model


def model_from_yaml(text: str, source: str = '<yaml>') -> Model:
    try:
        data = load_yaml(text)
    except yaml.YAMLError:
        raise ModelError(f'{source}: not valid YAML') from None
    return model_from_dict(data, source)


class _Reader:
    """Validating accessors that name the key and the file in every error."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, text: str):
        raise ModelError(f'{self.source}: {text}')

    def num(self, value, key: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(f'{key} must be a number, got {value!r}')
        x = float(value)
        if not math.isfinite(x):
            self.fail(f'{key} must be finite, got {value!r}')
        return x

    def triple(self, value, key: str) -> list[float]:
        if not isinstance(value, (list, tuple)) or len(value) != 3:
            self.fail(f'{key} must be a list of three numbers, got {value!r}')
        return [self.num(x, key) for x in value]

    def xyz(self, value, key: str) -> list[float]:
        if not isinstance(value, dict):
            self.fail(f'{key} must be a mapping with x, y, z')
        unknown = set(value) - set(XYZ)
        if unknown:
            self.fail(f'unknown key {key}.{sorted(unknown)[0]}')
        return [self.num(value.get(c, 0.0), f'{key}.{c}') for c in XYZ]

    def name(self, value, key: str) -> str:
        if not isinstance(value, str) or not value or '.' in value or ' ' in value:
            self.fail(f'{key} must be a non-empty string without dots or spaces, '
                      f'got {value!r}')
        return value

    def limits(self, value, key: str, default) -> list[float]:
        lim = default if value is None else value
        if not isinstance(lim, (list, tuple)) or len(lim) != 2:
            self.fail(f'{key} must be [min, max]')
        lo, hi = (self.num(x, key) for x in lim)
        if not lo < hi:
            self.fail(f'{key} must have min < max')
        return [lo, hi]

    def cups(self, data, key: str) -> dict[str, Cup]:
        out = {}
        if data is None:
            return out
        if not isinstance(data, dict):
            self.fail(f'{key} must be a mapping with tool and/or pivot')
        for k, c in data.items():
            if k not in ('tool', 'pivot'):
                self.fail(f'unknown key {key}.{k} (expected tool or pivot)')
            if not isinstance(c, dict) or set(c) - _CUP_KEYS:
                self.fail(f'{key}.{k} takes axis: [x, y, z] and limits_deg: [a, b] (or '
                          f'tilt_deg), and optionally ref: [x, y, z]')
            ax = np.array(self.triple(c.get('axis'), f'{key}.{k}.axis'))
            if not np.linalg.norm(ax) > 1e-12:
                self.fail(f'{key}.{k}.axis must not be zero')
            ax = ax / np.linalg.norm(ax)
            if 'tilt_deg' in c and 'limits_deg' in c:
                self.fail(f'{key}.{k}: give limits_deg or tilt_deg, not both')
            tilt = self.num(c.get('tilt_deg', DEFAULT_CUP_TILT_DEG), f'{key}.{k}.tilt_deg')
            if not 0 < tilt <= 180:
                self.fail(f'{key}.{k}.tilt_deg must be in (0, 180] deg, got {tilt:g}')
            limits = None
            if 'limits_deg' in c:
                lim = c['limits_deg']
                if not isinstance(lim, (list, tuple)) or len(lim) != 2:
                    self.fail(f'{key}.{k}.limits_deg must be [a, b]: the tilt limits (deg) '
                              f'about the cup frame\'s x and y axes')
                limits = tuple(self.num(x, f'{key}.{k}.limits_deg') for x in lim)
                if not all(0 < x <= 180 for x in limits):
                    self.fail(f'{key}.{k}.limits_deg must be two angles in (0, 180] deg, '
                              f'got [{limits[0]:g}, {limits[1]:g}]')
            ref = None
            if 'ref' in c:
                ref = np.array(self.triple(c['ref'], f'{key}.{k}.ref'))
                n = np.linalg.norm(ref)
                if not n > 1e-12 or np.linalg.norm(np.cross(ref / n, ax)) < 1e-3:
                    self.fail(f'{key}.{k}.ref must be a direction not along the axis')
                ref = ref / n
            out[k] = Cup(ax, tilt, limits, ref)
        return out


def _dh_joint(rd: _Reader, i: int, j: dict) -> tuple[ChainJoint, dict, list]:
    bad = set(j) - _DH_JOINT_KEYS
    if bad:
        rd.fail(f'unknown key joints[{i}].{sorted(bad)[0]}')
    jn = rd.name(j.get('name'), f'joints[{i}].name')
    values = {f: rd.num(j.get(f, 0.0), f'{jn}.{f}') for f in DH_FIELDS}
    return ChainJoint(jn), values, rd.limits(j.get('limits'), f'{jn}.limits', [-180, 180])


def _urdf_joint(rd: _Reader, i: int, j: dict) -> tuple[ChainJoint, dict, list | None]:
    bad = set(j) - _URDF_JOINT_KEYS
    if bad:
        rd.fail(f'unknown key joints[{i}].{sorted(bad)[0]}')
    jn = rd.name(j.get('name'), f'joints[{i}].name')
    kind = j.get('type', 'revolute')
    if kind not in URDF_JOINT_TYPES:
        rd.fail(f'{jn}.type must be one of {", ".join(URDF_JOINT_TYPES)}, got {kind!r} '
                f'(floating and planar joints are not supported on the chain)')
    if j.get('off_chain', False) is not False:
        return _off_chain_joint(rd, jn, kind, j)
    mimic = None
    if 'mimic' in j:
        if kind == 'fixed':
            rd.fail(f'{jn} is a fixed joint: it takes no mimic')
        mimic = _mimic(rd, jn, j['mimic'])
        if 'limits' in j:
            rd.fail(f'{jn} mimics {mimic[0]!r}: its limits are its source\'s, it takes none')
    xyz = rd.triple(j.get('xyz', [0, 0, 0]), f'{jn}.xyz')
    rpy = rd.triple(j.get('rpy', [0, 0, 0]), f'{jn}.rpy')
    values = dict(zip(URDF_ORIGIN_FIELDS, xyz + rpy))
    if kind == 'fixed':
        for k in ('axis', 'theta_offset', 'offset', 'limits'):
            if k in j:
                rd.fail(f'{jn} is a fixed joint: it takes no {k}')
        return ChainJoint(jn, 'fixed'), values, None
    axis = np.array(rd.triple(j.get('axis', [1, 0, 0]), f'{jn}.axis'))
    if not np.linalg.norm(axis) > 1e-12:
        rd.fail(f'{jn}.axis must not be zero')
    axis = axis / np.linalg.norm(axis)
    cj = ChainJoint(jn, kind, tuple(float(x) for x in axis), mimic)
    wrong = 'theta_offset' if cj.prismatic else 'offset'
    if wrong in j:
        rd.fail(f'{jn} is {kind}: its encoder zero is {cj.offset_field}, not {wrong}')
    values[cj.offset_field] = rd.num(j.get(cj.offset_field, 0.0), f'{jn}.{cj.offset_field}')
    if mimic is not None:
        return cj, values, None
    default = [-360.0, 360.0] if kind == 'continuous' else [-180.0, 180.0]
    if cj.prismatic and j.get('limits') is None:
        rd.fail(f'{jn}.limits is required for a prismatic joint ([min, max] in mm)')
    return cj, values, rd.limits(j.get('limits'), f'{jn}.limits', default)


def _mimic(rd: _Reader, jn: str, m) -> tuple:
    """Read a joint's ``mimic: {joint, multiplier, offset}`` (offset in its file unit)."""
    if not isinstance(m, dict) or set(m) - _MIMIC_KEYS or 'joint' not in m:
        rd.fail(f'{jn}.mimic must be a mapping joint: SOURCE, multiplier: M, offset: O '
                f'(O in mm or deg, this joint\'s unit)')
    src = rd.name(m['joint'], f'{jn}.mimic.joint')
    mult = rd.num(m.get('multiplier', 1.0), f'{jn}.mimic.multiplier')
    if mult == 0.0:
        rd.fail(f'{jn}.mimic.multiplier must not be zero (the joint would not move)')
    return src, mult, rd.num(m.get('offset', 0.0), f'{jn}.mimic.offset')


def _off_chain_joint(rd: _Reader, jn: str, kind: str, j: dict):
    """Read a measured joint off the chain that drives mimic joints on it."""
    if j['off_chain'] is not True:
        rd.fail(f'{jn}.off_chain must be true or left out')
    if kind == 'fixed':
        rd.fail(f'{jn} is off the chain and fixed: only a moving joint drives mimic joints')
    bad = set(j) & {'xyz', 'rpy', 'mimic'}
    if bad:
        rd.fail(f'{jn} is off the chain: it takes no {sorted(bad)[0]} (its origin is not '
                f'on the chain; the mimic joints it drives carry the geometry)')
    cj = ChainJoint(jn, kind, (1.0, 0.0, 0.0), None, True)
    wrong = 'theta_offset' if cj.prismatic else 'offset'
    if wrong in j:
        rd.fail(f'{jn} is {kind}: its encoder zero is {cj.offset_field}, not {wrong}')
    values = {cj.offset_field: rd.num(j.get(cj.offset_field, 0.0), f'{jn}.{cj.offset_field}')}
    if cj.prismatic and j.get('limits') is None:
        rd.fail(f'{jn}.limits is required for a prismatic joint ([min, max] in mm)')
    default = [-360.0, 360.0] if kind == 'continuous' else [-180.0, 180.0]
    return cj, values, rd.limits(j.get('limits'), f'{jn}.limits', default)


def _check_mimics(rd: _Reader, chain: list[ChainJoint]) -> None:
    """Refuse a mimic whose source is not a measured joint, an unused off-chain joint."""
    by_name = {cj.name: cj for cj in chain}
    used = set()
    for cj in chain:
        if cj.mimic is None:
            continue
        src = by_name.get(cj.mimic[0])
        if src is None:
            rd.fail(f'{cj.name} mimics {cj.mimic[0]!r}, which is not in joints (a source '
                    f'off the chain is listed with off_chain: true)')
        if not src.measured:
            rd.fail(f'{cj.name} mimics {src.name!r}, which is '
                    + ('fixed' if not src.moves else 'a mimic itself')
                    + ': the source must be a measured joint')
        used.add(src.name)
    for cj in chain:
        if cj.off_chain and cj.name not in used:
            rd.fail(f'{cj.name} is off the chain but no joint mimics it')
    if all(cj.off_chain or not cj.moves for cj in chain):
        rd.fail('the chain has no moving joint')


def _measurement(rd: _Reader, data: dict):
    """
    Read ``measurement:``: its spec, the instrument type's keys and a point's frame values.

    The type decides which keys it takes (``model_keys``) and which slots of the layout
    it has (bars, stations or a frame).
    """
    m = data.get('measurement')
    if m is None:
        return MeasurementSpec(), INSTRUMENT_KEYS[DEFAULT_INSTRUMENT], None
    if not isinstance(m, dict):
        rd.fail('measurement must be a mapping (type: ' + ' | '.join(INSTRUMENT_KEYS) + ', ...)')
    kind = m.get('type', DEFAULT_INSTRUMENT)
    if kind not in INSTRUMENT_KEYS:
        rd.fail(f'measurement.type must be one of {", ".join(INSTRUMENT_KEYS)}, got {kind!r}')
    mtype = INSTRUMENT_KEYS[kind]
    bad = set(m) - set(mtype.model_keys)
    if bad:
        rd.fail(f'unknown key measurement.{sorted(bad)[0]} (a {kind} measurement takes '
                f'{", ".join(sorted(mtype.model_keys))})')
    if 'sigma_mm' in m:
        sigma = rd.num(m['sigma_mm'], 'measurement.sigma_mm')
    elif mtype.needs_sigma:
        rd.fail(f'measurement.sigma_mm is required for a {kind} measurement (the 1-sigma '
                f'of one averaged measurement, mm)')
    else:
        sigma = 0.0
    if sigma < 0 or (mtype.needs_sigma and sigma == 0):
        rd.fail(f'measurement.sigma_mm must be positive, got {m["sigma_mm"]!r}'
                if mtype.needs_sigma else
                f'measurement.sigma_mm must not be negative, got {m["sigma_mm"]!r}')
    topic = m.get('topic', '')
    if not isinstance(topic, str) or ('topic' in m and not topic.strip()):
        rd.fail(f'measurement.topic must be a topic name, got {topic!r}')
    relative = m.get('relative', False)
    if not isinstance(relative, bool):
        rd.fail(f'measurement.relative must be true or false, got {relative!r}')
    frame, auto = None, False
    if 'frame' in mtype.model_keys:
        f = m.get('frame', FREE_AUTO)
        if f == FREE_AUTO:
            auto = True
        elif isinstance(f, dict):
            unknown = set(f) - set(FRAME_FIELDS)
            if unknown:
                rd.fail(f'unknown key measurement.frame.{sorted(unknown)[0]} (x, y, z in mm; '
                        f'roll, pitch, yaw in deg)')
            frame = [rd.num(f.get(c, 0.0), f'measurement.frame.{c}') for c in FRAME_FIELDS]
        else:
            rd.fail('measurement.frame must be auto or a mapping x, y, z (mm), roll, '
                    'pitch, yaw (deg)')
    options = []
    for key in sorted(set(mtype.model_keys) - COMMON_KEYS):
        if key not in m:
            if mtype.needs_sigma and key.startswith('sigma_'):
                rd.fail(f'measurement.{key} is required for a {kind} measurement')
            continue
        x = rd.num(m[key], f'measurement.{key}')
        if x <= 0:
            rd.fail(f'measurement.{key} must be positive, got {m[key]!r}')
        options.append((key, x))
    spec = MeasurementSpec(kind, sigma, topic.strip(), relative, auto, True, tuple(options))
    return spec, mtype, frame


def _setup_list(rd: _Reader, setups_in, keys: set, what: str, read, hint: str = '') -> list:
    """
    Read a list of setups (ballbar placements or distance stations): [read(i, name, entry)].

    Each entry must be a mapping of ``keys`` only (``hint`` follows the unknown-key
    message) with a name of its own that is not reserved, and a pivot; ``read`` reads the
    rest of an entry, in turn. ``what`` ends the message for a missing or empty list.
    """
    if not isinstance(setups_in, list) or not setups_in:
        rd.fail(f'setups must be a non-empty list {what}')
    out, seen = [], set()
    for i, s in enumerate(setups_in):
        if not isinstance(s, dict):
            rd.fail(f'setups[{i}] must be a mapping')
        bad = set(s) - keys
        if bad:
            rd.fail(f'unknown key setups[{i}].{sorted(bad)[0]}{hint}')
        name = rd.name(s.get('name'), f'setups[{i}].name')
        if name in seen or name in _RESERVED:
            rd.fail(f'setup name {name!r} is ' + ('used twice' if name in seen
                                                  else 'reserved'))
        seen.add(name)
        if 'pivot' not in s:
            rd.fail(f'setup {name} has no pivot')
        out.append(read(i, name, s))
    return out


def _stations(rd: _Reader, data: dict) -> list[tuple[str, list[float], float]]:
    """Read a distance instrument's stations: [(setup name, pivot xyz, length0)]."""
    for k in ('bar_length', 'bars', 'cups'):
        if k in data:
            rd.fail(f'{k} belongs to a ballbar measurement; a distance measurement has '
                    f'stations: pivot and length0 (its length at zero reading), or setups '
                    f'with them')
    if 'setups' in data:
        for k in ('pivot', 'length0'):
            if k in data:
                rd.fail(f'{k} cannot be given with setups (each station has its own)')

        def station(i: int, name: str, s: dict):
            return (name, rd.xyz(s['pivot'], f'{name}.pivot'),
                    rd.num(s.get('length0', 0.0), f'{name}.length0'))

        return _setup_list(rd, data.get('setups'), _STATION_KEYS, 'of stations', station,
                           ' (a distance station takes name, pivot, length0)')
    if 'pivot' not in data:
        rd.fail('missing key pivot (the station of the distance measurement)')
    return [('', rd.xyz(data['pivot'], 'pivot'), rd.num(data.get('length0', 0.0), 'length0'))]


def _compliance(rd: _Reader, data: dict, chain: list[ChainJoint]):
    """
    Read ``compliance:``: (joint names, their values, gravity, mass (J,), com (J, 3), auto).

    ``joints``: auto (every measured revolute joint), a list of measured joints, or a
    mapping joint: compliance (deg/(N m) revolute, mm/N prismatic); ``gravity`` [x, y, z]
    m/s^2 in the base frame (default -z); ``bodies``: moving segment (a mimic joint too):
    {mass (kg), com [x, y, z] (mm, in the frame at the end of that joint)}. Returns
    (joints, values, gravity, mass (S,), com (S, 3), auto, segments).
    """
    c = data['compliance']
    if not isinstance(c, dict):
        rd.fail('compliance must be a mapping with joints, gravity and bodies')
    bad = set(c) - _COMPLIANCE_KEYS
    if bad:
        rd.fail(f'unknown key compliance.{sorted(bad)[0]} (compliance takes joints, gravity, '
                f'bodies)')
    measured = [cj for cj in chain if cj.measured]
    names = [cj.name for cj in measured]
    revolute = [cj.name for cj in measured if not cj.prismatic]
    segments = [cj.name for cj in chain if cj.moves and not cj.off_chain]
    js = c.get('joints', FREE_AUTO)
    auto = js == FREE_AUTO
    values = ({j: 0.0 for j in revolute} if auto else _joint_values(
        rd, js, 'compliance', 'compliance (deg/(N m) revolute, mm/N prismatic)'))
    for j in values:
        if j not in names:
            rd.fail(f'compliance.joints: {j!r} is a mimic joint (a mimic joint bends with '
                    f'its source: name the source)' if j in segments else
                    f'compliance.joints: {j!r} is not a moving joint of the chain')
    grav = np.array(rd.triple(c.get('gravity', list(DEFAULT_GRAVITY)), 'compliance.gravity'))
    mass = np.zeros(len(segments))
    com = np.zeros((len(segments), 3))
    bodies = c.get('bodies', {}) or {}
    if not isinstance(bodies, dict):
        rd.fail('compliance.bodies must be a mapping moving joint: {mass (kg), com [x, y, z] '
                '(mm)}')
    for j, b in bodies.items():
        if j not in segments:
            rd.fail(f'compliance.bodies: {j!r} is not a moving joint of the chain'
                    + (' (an off-chain joint carries no body)' if j in names else ''))
        if not isinstance(b, dict) or set(b) - {'mass', 'com'}:
            rd.fail(f'compliance.bodies.{j} takes mass (kg) and com [x, y, z] (mm)')
        k = segments.index(j)
        mass[k] = rd.num(b.get('mass', 0.0), f'compliance.bodies.{j}.mass')
        if mass[k] < 0:
            rd.fail(f'compliance.bodies.{j}.mass must not be negative')
        com[k] = rd.triple(b.get('com', [0.0, 0.0, 0.0]), f'compliance.bodies.{j}.com')
    order = [j for j in names if j in values]
    return order, values, grav, mass, com, auto, segments


def backlash_params(joints, prismatic) -> list[Param]:
    """Return the joints' backlash parameters (deg; mm prismatic; weak MAP priors)."""
    return [Param(f'{j}.backlash', LENGTH if j in prismatic else ANGLE, 'compliance', j,
                  'backlash', map_prior=BACKLASH_MAP_PRIOR['mm' if j in prismatic else 'deg'])
            for j in joints]


def _backlash(rd: _Reader, data: dict, chain: list[ChainJoint]):
    """
    Read ``backlash:``: (joint names, their values, width, auto, sign).

    ``joints``: auto (every measured revolute joint), a list of measured joints or a
    mapping joint: backlash (deg; mm prismatic); ``width`` (N m; N prismatic, default 1):
    the load over which the flank turns. The loads are the ``compliance:`` block's (its
    gravity and bodies), which must be given. ``sign``: load (default: the flank the
    gravity load pushes to) or approach (the flank of the last motion, per pose).
    """
    b = data['backlash']
    if 'compliance' not in data:
        rd.fail('backlash needs a compliance block (joints may be []): its gravity and '
                'bodies give the load that decides which flank each joint rests on')
    if not isinstance(b, dict) or set(b) - _BACKLASH_KEYS:
        rd.fail('backlash must be a mapping with joints (auto, a list or joint: value), '
                'width (N m) and sign (load or approach)')
    measured = [cj for cj in chain if cj.measured]
    names = [cj.name for cj in measured]
    js = b.get('joints', FREE_AUTO)
    auto = js == FREE_AUTO
    values = ({cj.name: 0.0 for cj in measured if not cj.prismatic} if auto else
              _joint_values(rd, js, 'backlash', 'backlash (deg; mm prismatic)'))
    for j in values:
        if j not in names:
            rd.fail(f'backlash.joints: {j!r} is not a measured joint of the chain')
    width = rd.num(b.get('width', DEFAULT_BACKLASH_WIDTH), 'backlash.width')
    if not width > 0:
        rd.fail('backlash.width must be positive (N m)')
    sign = b.get('sign', 'load')
    if sign not in BACKLASH_SIGNS:
        rd.fail(f'backlash.sign must be load or approach, got {sign!r}')
    return [j for j in names if j in values], values, width, auto, sign


def _joint_values(rd: _Reader, js, block: str, what: str) -> dict:
    """Read ``<block>.joints`` given as a list of joints or a mapping joint: value."""
    if isinstance(js, list):
        values = {}
        for j in js:
            if not isinstance(j, str):
                rd.fail(f'{block}.joints must name joints, got {j!r}')
            if j in values:
                rd.fail(f'{block}.joints lists {j!r} twice')
            values[j] = 0.0
        return values
    if isinstance(js, dict):
        return {j: rd.num(x, f'{block}.joints.{j}') for j, x in js.items()}
    rd.fail(f'{block}.joints must be auto, a list of measured joints or a mapping '
            f'joint: {what}')


def _no_placements(rd: _Reader, data: dict) -> None:
    """Refuse a pivot, bar, station or cups in a point model (it has a sensor frame)."""
    for k in ('pivot', 'bar_length', 'bars', 'setups', 'length0', 'cups'):
        if k in data:
            rd.fail(f'{k} belongs to a ballbar or distance measurement; a point '
                    f'measurement has none (the sensor frame is measurement.frame)')


def _placements(rd: _Reader, data: dict):
    """Read the placements: [(setup name, bar name, pivot xyz, cups)], {bar name: length}."""
    if 'length0' in data:
        rd.fail('length0 belongs to a distance measurement (measurement: {type: distance})')
    if 'setups' in data or 'bars' in data:
        for k in ('pivot', 'bar_length'):
            if k in data:
                rd.fail(f'{k} cannot be given with setups/bars (each setup has its pivot, '
                        f'each bar its length)')
        bars_in = data.get('bars')
        if not isinstance(bars_in, dict) or not bars_in:
            rd.fail('bars must be a mapping name: length (mm) when setups are given')
        bars = {}
        for b, length in bars_in.items():
            rd.name(b, f'bars name {b!r}')
            x = rd.num(length, f'bar.{b}')
            if x <= 0:
                rd.fail(f'bar.{b} must be positive')
            bars[b] = x

        def placement(i: int, name: str, s: dict):
            bar = s.get('bar')
            if bar not in bars:
                rd.fail(f'setup {name}: bar {bar!r} is not in bars '
                        f'({", ".join(map(str, bars))})')
            return (name, bar, rd.xyz(s['pivot'], f'{name}.pivot'),
                    rd.cups(s.get('cups'), f'setups[{i}].cups'))

        out = _setup_list(rd, data.get('setups'), _SETUP_KEYS, 'when bars are given',
                          placement)
        unused = [b for b in bars if b not in {s[1] for s in out}]
        if unused:
            rd.fail(f'bar {unused[0]!r} is used by no setup')
        return out, bars
    if 'pivot' not in data:
        rd.fail('missing key pivot')
    pivot = rd.xyz(data['pivot'], 'pivot')
    if 'bar_length' not in data:
        rd.fail('missing key bar_length')
    bar = rd.num(data['bar_length'], 'bar_length')
    if bar <= 0:
        rd.fail('bar_length must be positive')
    return [('', '', pivot, {})], {'': bar}


def model_from_dict(data, source: str = '<model>') -> Model:
    rd = _Reader(source)
    if not isinstance(data, dict):
        rd.fail('a model file must be a YAML mapping')
    unknown = set(data) - _TOP_KEYS
    if unknown:
        rd.fail(f'unknown key {sorted(unknown)[0]!r}')
    if data.get('rvcal_model') != 1:
        rd.fail('missing or unsupported rvcal_model version (expected rvcal_model: 1)')
    conv = data.get('convention', 'mdh')
    if conv not in CONVENTIONS:
        rd.fail(f'convention must be one of {CONVENTIONS}, got {conv!r}')
    joints_in = data.get('joints')
    if not isinstance(joints_in, list) or not joints_in:
        rd.fail('joints must be a non-empty list')
    chain, values, limits = [], {}, []
    for i, j in enumerate(joints_in):
        if not isinstance(j, dict):
            rd.fail(f'joints[{i}] must be a mapping')
        cj, vals, lim = (_urdf_joint if conv == 'urdf' else _dh_joint)(rd, i, j)
        if cj.name in {c.name for c in chain} or cj.name in _RESERVED:
            rd.fail(f'joint name {cj.name!r} ' + ('appears twice' if cj.name in
                                                  {c.name for c in chain} else 'is reserved'))
        chain.append(cj)
        values.update({f'{cj.name}.{f}': x for f, x in vals.items()})
        if lim is not None:
            limits.append(lim)
    if not limits:
        rd.fail('the chain has no moving joint')
    if conv == 'urdf':
        _check_mimics(rd, chain)
    urdf = data.get('urdf')
    if urdf is not None:
        if conv != 'urdf':
            rd.fail('urdf: {source, base, tip} belongs to a convention: urdf model')
        if not isinstance(urdf, dict) or set(urdf) - _URDF_KEYS:
            rd.fail('urdf must be a mapping with source, base and tip')
        urdf = {k: str(v) for k, v in urdf.items()}
    spec, mtype, frame = _measurement(rd, data)
    tool_in = data.get('tool', {})
    rpy = {}
    if mtype.tool_rpy and isinstance(tool_in, dict):
        rpy = {c: rd.num(tool_in[c], f'tool.{c}') for c in ANGLE_XYZ if c in tool_in}
        tool_in = {c: x for c, x in tool_in.items() if c not in ANGLE_XYZ}
    tool = rd.xyz(tool_in, 'tool')
    values.update(zip(('tool.x', 'tool.y', 'tool.z'), tool))
    if mtype.tool_rpy:
        values.update({f'tool.{c}': rpy.get(c, 0.0) for c in ANGLE_XYZ})
    if mtype.slots == 'bars':
        placements, bars = _placements(rd, data)
        for b, length in bars.items():
            values['bar_length' if b == '' else f'bar.{b}'] = length
    elif mtype.slots == 'stations':
        stations = _stations(rd, data)
        placements, bars = [(n, '', piv, {}) for n, piv, _ in stations], {}
        for n, _, l0 in stations:
            values['length0' if n == '' else f'{n}.length0'] = l0
    else:
        _no_placements(rd, data)
        placements, bars = [('', '', None, {})], {}
        values.update({f'frame.{c}': x for c, x in zip(FRAME_FIELDS, frame or [0.0] * 6)})
    for name, _, pivot, _ in placements:
        if pivot is None:
            continue
        prefix = 'pivot' if name == '' else f'{name}.pivot'
        values.update({f'{prefix}.{c}': x for c, x in zip(XYZ, pivot)})
    chain_params = []
    urdf_priors = URDF_MAP_PRIOR if conv == 'urdf' else None
    for cj in chain:
        chain_params += joint_params(cj.name, chain_fields(conv, cj), urdf_priors)
    bend = _bending(rd, data, chain, conv) if 'column_bending' in data else None
    comp = None
    if 'compliance' in data:
        comp = _compliance(rd, data, chain)
        values.update({f'{j}.compliance': x for j, x in comp[1].items()})
    play = _backlash(rd, data, chain) if 'backlash' in data else None
    if play is not None:
        values.update({f'{j}.backlash': x for j, x in play[1].items()})
    prismatic = {cj.name for cj in chain if cj.prismatic}
    layout = build_layout(chain_params, [(n, b) for n, b, _, _ in placements], list(bars),
                          slots=mtype.slots, tool_rpy=mtype.tool_rpy,
                          tool_map_prior=URDF_TOOL_MAP_PRIOR_MM if conv == 'urdf' else None,
                          compliance=((compliance_params(comp[0], prismatic) if comp else [])
                                      + ([Param(f'{bend[0]}.bending', BENDING, 'compliance',
                                                bend[0], 'bending')] if bend else [])
                                      + (backlash_params(play[0], prismatic) if play
                                         else [])))
    if bend is not None:
        values[f'{bend[0]}.bending'] = bend[4]
    vector = np.array([values[n] for n in layout.names], dtype=float)
    compliance = None
    if comp is not None:
        compliance = ComplianceSpec(tuple(comp[0]), comp[2], comp[3], comp[4],
                                    vector.copy(), comp[5], tuple(comp[6]),
                                    *((tuple(play[0]), play[2], play[3], play[4]) if play else ()))
    free_auto = data.get('free', []) == FREE_AUTO
    # what the instrument frees by itself: a relative instrument's length0, an auto frame;
    # and a compliance model its compliances
    own = [p.name for p in layout if (p.group == 'length0' and spec.relative)
           or (p.group == 'frame' and spec.frame_auto) or p.group == 'compliance']
    if free_auto:
        free = [p.name for p in layout if p.group not in ('bar', 'length0')
                or p.name in own]
    else:
        free = data.get('free', [])
        if not isinstance(free, list) or not all(isinstance(f, str) for f in free):
            rd.fail('free must be a list of parameter names, or auto')
        for f in free:
            if f not in layout:
                rd.fail(f'unknown parameter name in free: {f!r}')
        if len(set(free)) != len(free):
            rd.fail('free lists a parameter twice')
        free = list(free) + [n for n in own if n not in free]
    unc = data.get('uncertainty', {}) or {}
    if not isinstance(unc, dict):
        rd.fail('uncertainty must be a mapping name: 1-sigma')
    uncertainty = {}
    for k, x in unc.items():
        if k not in layout:
            rd.fail(f'unknown parameter name in uncertainty: {k!r}')
        s = rd.num(x, f'uncertainty.{k}')
        if s < 0:
            rd.fail(f'uncertainty.{k} must not be negative')
        uncertainty[k] = s
    noise = rd.num(data.get('noise_deg', DEFAULT_NOISE_DEG), 'noise_deg')
    noise_mm = rd.num(data.get('noise_mm', DEFAULT_NOISE_MM), 'noise_mm')
    if noise <= 0 or noise_mm <= 0:
        rd.fail('noise_deg and noise_mm must be positive')
    name = data.get('name', Path(source).stem)
    if not isinstance(name, str):
        rd.fail('name must be a string')
    prior_scale = data.get('prior_scale', 1.0)
    if prior_scale != PRIOR_SCALE_AUTO:
        prior_scale = rd.num(prior_scale, 'prior_scale')
        if not prior_scale > 0:
            rd.fail('prior_scale must be a positive number (it multiplies every MAP prior '
                    '1-sigma) or auto (chosen by cross-validation)')
    steps = steps_for(conv, layout, chain)
    bending = None
    if bend is not None:
        bending = BendingSpec(bend[0], bend[1], bend[2], bend[3], vector.copy(),
                              _first_step(chain, bend[1]), bend[5])
    return Model(name=name, convention=conv, chain=chain, layout=layout, steps=steps,
                 vector=vector, limits=np.array(limits, dtype=float), free=list(free),
                 uncertainty=uncertainty, noise_deg=noise, noise_mm=noise_mm,
                 cups=rd.cups(data.get('cups'), 'cups'),
                 setups=[Setup(n, b, c) for n, b, _, c in placements],
                 description=str(data.get('description', '')), urdf=urdf,
                 free_auto=free_auto, measurement=spec, compliance=compliance,
                 prior_scale=prior_scale, bending=bending)


def _first_step(chain: list[ChainJoint], at: str) -> int:
    """Return the index of the first step of urdf chain joint ``at`` (its origin's)."""
    k = 0
    for cj in chain:
        if cj.name == at:
            return k
        if not cj.off_chain:
            k += 6 + cj.moves
    raise ValueError(at)


def _bending(rd: _Reader, data: dict, chain: list[ChainJoint], conv: str):
    """Read ``column_bending:``: (joint, at, length0 mm, gravity, value deg/m^2, load)."""
    b = data['column_bending']
    if conv != 'urdf':
        rd.fail('column_bending belongs to a convention: urdf model')
    if not isinstance(b, dict) or set(b) - _BENDING_KEYS:
        rd.fail('column_bending must be a mapping joint: COLUMN (its measured prismatic '
                'joint), at: JOINT (the chain joint at its top), length0 (mm), gravity '
                '[x, y, z], value (deg/m^2)')
    by = {cj.name: cj for cj in chain}
    j = by.get(b.get('joint'))
    if j is None or not j.measured or not j.prismatic:
        rd.fail(f'column_bending.joint must be a measured prismatic joint of the chain, got '
                f'{b.get("joint")!r}')
    at = by.get(b.get('at'))
    if at is None or at.off_chain:
        rd.fail(f'column_bending.at must be a joint on the chain (the column\'s top is its '
                f'parent link), got {b.get("at")!r}')
    later = [cj.name for cj in chain[chain.index(at):]]
    drives = [cj.name for cj in chain if cj.name == j.name and not cj.off_chain] + [
        cj.name for cj in chain if cj.mimic is not None and cj.mimic[0] == j.name]
    if any(n in later for n in drives):
        rd.fail(f'column_bending.at {at.name!r} must come after the column '
                f'{j.name!r} (and every stage it drives) on the chain')
    grav = np.array(rd.triple(b.get('gravity', list(DEFAULT_GRAVITY)),
                              'column_bending.gravity'))
    if not np.linalg.norm(grav) > 1e-9:
        rd.fail('column_bending.gravity must not be zero')
    load = None
    if b.get('load_gravity') is not None:
        load = np.array(rd.triple(b['load_gravity'], 'column_bending.load_gravity'))
        if not np.linalg.norm(load) > 1e-9:
            rd.fail('column_bending.load_gravity must not be zero')
    return (j.name, at.name, rd.num(b.get('length0', 0.0), 'column_bending.length0'), grav,
            rd.num(b.get('value', 0.0), 'column_bending.value'), load)
