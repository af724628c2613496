"""
Kinematic conventions as data: each writes a chain as a list of elementary motions.

A :class:`Step` is one rotation or translation along an axis of the current frame, by
a parameter's value plus (for a joint's own motion) the joint variable. The forward
kinematics (:mod:`.kinematics`) walks the steps; no convention is written there.

More in docs/modules.md, ``rvcal_ros/model/conventions.py``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .layout import DH_FIELDS, Layout, URDF_ORIGIN_FIELDS

ROTATION, TRANSLATION = 'R', 'T'
M_TO_MM = 1000.0          # prismatic joint variables: metres in ROS, millimetres inside


@dataclass(frozen=True)
class Step:
    kind: str                    # ROTATION or TRANSLATION
    axis: int                    # 0, 1, 2: local axis (times `sign`); -1: along `vec`
    sign: float = 1.0
    vec: tuple | None = None     # unit vector in the current frame (axis == -1)
    param: int = -1              # vector index whose value is added (deg or mm), or -1
    joint: int = -1              # joint variable (column of q) driving it, or -1
    q_scale: float = 1.0         # q units -> step units (rad: 1, m -> mm: 1000)
    end_of: int = -1             # moving joint whose steps end here (its link's frame), or -1
    const: float = 0.0           # a mimic's nominal offset, added to the value (deg or mm)
    src_param: int = -1          # a mimic's source joint's offset parameter, or -1 ...
    src_scale: float = 0.0       # ... and what one unit of it adds here (its multiplier)
    owner: str = ''              # a joint motion's chain joint (a mimic's own name)


@dataclass(frozen=True)
class ChainJoint:
    """
    A joint of the chain as the model file gives it (urdf keeps type and axis).

    ``mimic``: (source joint, multiplier, offset) of a URDF ``<mimic>`` joint, which moves
    by multiplier * q_source + offset (the multiplier as in URDF, per SI unit of the
    source; the offset in this joint's file unit, mm or deg) and is not measured itself.
    ``off_chain``: a measured joint that is not on the chain but drives mimic joints on
    it (a lifting column's actuator): no origin, only its encoder zero and its limits.
    """

    name: str
    type: str = 'revolute'       # revolute | continuous | prismatic | fixed
    axis: tuple = (0.0, 0.0, 1.0)
    mimic: tuple | None = None
    off_chain: bool = False

    @property
    def moves(self) -> bool:
        return self.type != 'fixed'

    @property
    def measured(self) -> bool:
        """Tell whether the joint is a joint variable (in JointState): moving, no mimic."""
        return self.moves and self.mimic is None

    @property
    def file_per_si(self) -> float:
        """File units (mm, deg) per SI unit (m, rad) of this joint's variable."""
        return M_TO_MM if self.prismatic else 180.0 / np.pi

    @property
    def prismatic(self) -> bool:
        return self.type == 'prismatic'

    @property
    def offset_field(self) -> str | None:
        if self.type == 'fixed':
            return None
        return 'offset' if self.prismatic else 'theta_offset'


_DH_ORDER = {
    # (field, kind, local axis)
    'dh': (('theta_offset', ROTATION, 2), ('d', TRANSLATION, 2), ('a', TRANSLATION, 0),
           ('alpha', ROTATION, 0), ('beta', ROTATION, 1)),
    'mdh': (('alpha', ROTATION, 0), ('beta', ROTATION, 1), ('a', TRANSLATION, 0),
            ('theta_offset', ROTATION, 2), ('d', TRANSLATION, 2)),
}


def dh_steps(convention: str, layout: Layout, joints: list[ChainJoint]) -> list[Step]:
    steps = []
    last = len(_DH_ORDER[convention]) - 1
    for j, cj in enumerate(joints):
        for k, (field, kind, ax) in enumerate(_DH_ORDER[convention]):
            steps.append(Step(kind, ax, param=layout.index(f'{cj.name}.{field}'),
                              joint=j if field == 'theta_offset' else -1,
                              owner=cj.name if field == 'theta_offset' else '',
                              end_of=j if k == last else -1))
    return steps


def axis_step(kind: str, axis, **kw) -> Step:
    """Make a step along a unit vector: a signed local axis when it is one, else general."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    k = int(np.argmax(np.abs(a)))
    if abs(abs(a[k]) - 1.0) < 1e-15:
        return Step(kind, k, sign=float(np.sign(a[k])), **kw)
    return Step(kind, -1, vec=tuple(float(x) for x in a), **kw)


def urdf_steps(layout: Layout, joints: list[ChainJoint]) -> list[Step]:
    """
    Write a urdf chain as steps: each joint's origin, then its motion along its axis.

    A mimic joint's motion is driven by its source's column of q, scaled by the
    multiplier, plus the mimic's nominal offset; the source's own encoder offset adds
    through the multiplier too (``src_param``). An off-chain joint has no steps.
    """
    steps = []
    measured = [cj for cj in joints if cj.measured]
    column = {cj.name: q for q, cj in enumerate(measured)}
    by_name = {cj.name: cj for cj in joints}
    for cj in joints:
        if cj.off_chain:
            continue
        idx = {f: layout.index(f'{cj.name}.{f}') for f in URDF_ORIGIN_FIELDS}
        steps += [Step(TRANSLATION, 0, param=idx['x']), Step(TRANSLATION, 1, param=idx['y']),
                  Step(TRANSLATION, 2, param=idx['z']), Step(ROTATION, 2, param=idx['yaw']),
                  Step(ROTATION, 1, param=idx['pitch']), Step(ROTATION, 0, param=idx['roll'])]
        if not cj.moves:
            continue
        kind = TRANSLATION if cj.prismatic else ROTATION
        own = layout.index(f'{cj.name}.{cj.offset_field}')
        si_to_step = M_TO_MM if cj.prismatic else 1.0
        if cj.mimic is None:
            steps.append(axis_step(kind, cj.axis, param=own, joint=column[cj.name],
                                   q_scale=si_to_step, end_of=column[cj.name],
                                   owner=cj.name))
            continue
        src, mult, off = cj.mimic
        scj = by_name[src]
        steps.append(axis_step(kind, cj.axis, param=own, joint=column[src],
                               q_scale=mult * si_to_step, const=float(off),
                               src_param=layout.index(f'{src}.{scj.offset_field}'),
                               src_scale=mult * cj.file_per_si / scj.file_per_si,
                               owner=cj.name))
    return steps


def chain_fields(convention: str, cj: ChainJoint) -> tuple[str, ...]:
    """Return the parameter fields of one chain joint, in storage order."""
    if convention in _DH_ORDER:
        return DH_FIELDS
    if cj.off_chain:
        return (cj.offset_field,)
    return URDF_ORIGIN_FIELDS + ((cj.offset_field,) if cj.moves else ())


def steps_for(convention: str, layout: Layout, joints: list[ChainJoint]) -> list[Step]:
    if convention in _DH_ORDER:
        return dh_steps(convention, layout, joints)
    return urdf_steps(layout, joints)
