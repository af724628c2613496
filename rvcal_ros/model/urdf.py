"""
URDF in, calibrated URDF out.

More in docs/modules.md, ``rvcal_ros/model/urdf.py``.
"""
from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import TextError, UrdfError
from ..geometry import (axis_angle_rad_to_matrix, matrix_to_rpy_rad, rpy_rad_to_matrix,
                        transform)
from .conventions import ROTATION
from .robot import Model, model_from_dict

DEFAULT_BALL_FRAME = 'rvcal_ball'
SUPPORTED = ('revolute', 'continuous', 'prismatic', 'fixed')
M_TO_MM = 1000.0
DIGITS = 12                       # decimals written: 1e-12 m, 1e-12 rad
SAME_POS_M = 1e-11                # an origin this close to the template's is left as is
SAME_ROT_RAD = 1e-11


def _num(x: float) -> str:
    """Format a number for a URDF attribute: shortest repr after rounding to DIGITS decimals."""
    v = round(float(x), DIGITS)
    if v == 0.0:
        return '0'
    s = repr(v)
    return s[:-2] if s.endswith('.0') else s


def _vec_text(v) -> str:
    return ' '.join(_num(x) for x in v)


# ===================================================================== parsing
@dataclass
class UrdfJoint:
    name: str
    type: str
    parent: str
    child: str
    xyz: tuple              # metres
    rpy: tuple              # radians
    axis: tuple             # as written (default 1 0 0)
    limits: tuple | None    # (lower, upper) in q units, None when absent
    mimic: str | None
    element: object         # the lxml <joint> element
    mimic_multiplier: float = 1.0       # <mimic multiplier> (URDF's default 1)
    mimic_offset: float = 0.0           # <mimic offset>, m or rad (default 0)


@dataclass
class UrdfDoc:
    """A parsed URDF: its XML tree (to edit) and its kinematic tree (to read)."""

    source: str
    tree: object            # lxml ElementTree
    name: str
    links: list[str]
    joints: dict[str, UrdfJoint]
    parent_joint: dict[str, str]     # child link -> joint name
    warnings: list[str]
    inertials: dict = None           # link -> (mass kg, centre of mass xyz in m), if given
    shaped: frozenset = frozenset()  # links with a <visual> or <collision>: bodies

    @property
    def root(self):
        return self.tree.getroot()


# xacro's own namespace spellings (the ROS wiki moved: www.ros.org/wiki, ros.org/wiki,
# wiki.ros.org; http or https; a trailing slash), and xacro itself goes by the prefix
XACRO_URI = re.compile(r'^https?://(www\.)?(wiki\.)?ros\.org/(wiki/)?xacro/?$', re.I)
XACRO_EXPRESSION = re.compile(r'\$\{|\$\(')


def _is_xacro(el) -> bool:
    from lxml import etree
    ns = etree.QName(el).namespace
    return el.prefix == 'xacro' or (ns is not None and bool(XACRO_URI.match(ns)))


def _refuse_xacro(root, source: str) -> None:
    """Refuse a file xacro has not processed: xacro elements, or ${...} in a joint."""
    from lxml import etree
    for el in root.iter():
        if not isinstance(el.tag, str):
            continue
        if el is not root and _is_xacro(el):
            raise UrdfError(f'{source}: still contains xacro macros (<xacro:'
                            f'{etree.QName(el).localname}> on line {el.sourceline}): run '
                            f'xacro first (xacro robot.urdf.xacro > robot.urdf)')
    for joint in root:
        if not isinstance(joint.tag, str) or etree.QName(joint).localname != 'joint':
            continue
        for el in joint.iter():
            if not isinstance(el.tag, str):
                continue
            for k, v in el.attrib.items():
                if XACRO_EXPRESSION.search(v):
                    raise UrdfError(f'{source}: joint {joint.get("name")!r} has the xacro '
                                    f'expression {k}="{v}" (line {el.sourceline}): run '
                                    f'xacro first (xacro robot.urdf.xacro > robot.urdf)')


def parse_urdf(text, source: str = '<urdf>') -> UrdfDoc:
    """Parse URDF text (str or bytes). Errors are one line that names the problem."""
    from lxml import etree
    from urdf_parser_py import urdf as urdf_model
    from urdf_parser_py.xml_reflection import core as xml_core

    data = text.encode('utf-8') if isinstance(text, str) else bytes(text)
    if not data.strip():
        raise UrdfError(f'{source}: empty, not a URDF')
    parser = etree.XMLParser(remove_blank_text=False, resolve_entities=False,
                             huge_tree=True)
    try:
        tree = etree.ElementTree(etree.fromstring(data, parser))
    except etree.XMLSyntaxError as e:
        line = e.lineno if e.lineno else e.position[0]
        msg = str(e.msg).split(', line')[0]
        if msg.startswith('Namespace prefix xacro '):
            raise UrdfError(f'{source}: still contains xacro macros (line {line}: {msg}): '
                            f'run xacro first (xacro robot.urdf.xacro > robot.urdf)') from None
        raise UrdfError(f'{source}: not XML (line {line}: {msg})') from None
    root = tree.getroot()
    if etree.QName(root).localname != 'robot':
        raise UrdfError(f'{source}: not a URDF (the root element is '
                        f'<{etree.QName(root).localname}>, not <robot>)')
    warnings: list[str] = []
    _refuse_xacro(root, source)
    ns = etree.QName(root).namespace
    if ns is not None:
        # URDF has no namespace, and urdf_parser_py looks for plain tag names: read the
        # robot's own namespace as none (elements of other namespaces stay as they are)
        for el in root.iter():
            if isinstance(el.tag, str) and etree.QName(el).namespace == ns:
                el.tag = etree.QName(el).localname
        warnings.append(f'{source}: the robot\'s namespace {ns!r} was read as none '
                        f'(URDF defines no namespace)')
    saved = xml_core.on_error
    xml_core.on_error = warnings.append          # its default prints to stderr
    try:
        robot = urdf_model.Robot.from_xml(root, xml_core.Path('robot', tree=tree))
    except Exception as e:                        # urdf_parser_py raises ParseError etc.
        raise UrdfError(f'{source}: not a valid URDF ({str(e).splitlines()[0]})') from None
    finally:
        xml_core.on_error = saved
    elements = {el.get('name'): el for el in root if isinstance(el.tag, str)
                and etree.QName(el).localname == 'joint'}
    joints: dict[str, UrdfJoint] = {}
    parent_joint: dict[str, str] = {}
    links = [ln.name for ln in robot.links]
    for j in robot.joints:
        if j.name in joints:
            raise UrdfError(f'{source}: joint {j.name!r} is defined twice')
        if j.parent is None or j.child is None:
            raise UrdfError(f'{source}: joint {j.name!r} lacks a parent or child link')
        o = j.origin
        xyz = tuple(float(x) for x in (o.xyz if o is not None and o.xyz is not None
                                       else (0, 0, 0)))
        rpy = tuple(float(x) for x in (o.rpy if o is not None and o.rpy is not None
                                       else (0, 0, 0)))
        if len(xyz) != 3 or len(rpy) != 3 or not all(map(math.isfinite, xyz + rpy)):
            raise UrdfError(f'{source}: joint {j.name!r}: origin xyz and rpy must be three '
                            f'finite numbers each')
        axis = tuple(float(x) for x in (j.axis if j.axis is not None else (1, 0, 0)))
        lim = None
        if j.limit is not None and j.limit.lower is not None and j.limit.upper is not None:
            lim = (float(j.limit.lower), float(j.limit.upper))
        mimic = j.mimic.joint if j.mimic is not None else None
        mult, moff = 1.0, 0.0
        if j.mimic is not None:
            mult = float(j.mimic.multiplier) if j.mimic.multiplier is not None else 1.0
            moff = float(j.mimic.offset) if j.mimic.offset is not None else 0.0
            if not (mimic and math.isfinite(mult) and math.isfinite(moff)):
                raise UrdfError(f'{source}: joint {j.name!r}: <mimic> needs a joint and '
                                f'finite multiplier and offset')
        if j.child in parent_joint:
            raise UrdfError(f'{source}: link {j.child!r} is the child of two joints '
                            f'({parent_joint[j.child]!r} and {j.name!r})')
        joints[j.name] = UrdfJoint(j.name, str(j.type), j.parent, j.child, xyz, rpy, axis,
                                   lim, mimic, elements.get(j.name), mult, moff)
        parent_joint[j.child] = j.name
    inertials = {}
    for ln in robot.links:
        inert = getattr(ln, 'inertial', None)
        if inert is None or inert.mass is None:
            continue
        o = inert.origin
        xyz = tuple(float(x) for x in (o.xyz if o is not None and o.xyz is not None
                                       else (0, 0, 0)))
        if not (math.isfinite(float(inert.mass)) and float(inert.mass) >= 0
                and all(map(math.isfinite, xyz))):
            raise UrdfError(f'{source}: link {ln.name!r}: inertial mass and origin must be '
                            f'finite (mass not negative)')
        inertials[ln.name] = (float(inert.mass), xyz)
    shaped = frozenset(ln.name for ln in robot.links if getattr(ln, 'visuals', None)
                       or getattr(ln, 'collisions', None))
    return UrdfDoc(source, tree, str(robot.name or ''), links, joints, parent_joint,
                   warnings, inertials, shaped)


def _nearest(name: str, names: list[str]) -> str:
    near = difflib.get_close_matches(name, names, n=3, cutoff=0.4)
    if not near:
        near = sorted(names)[:3]
    return ', '.join(near)


def chain_of(doc: UrdfDoc, base: str, tip: str) -> list[UrdfJoint]:
    """
    Return the joints from base link to tip link, in order.

    Refuses what rvcal cannot model.
    """
    for what, link in (('base', base), ('tip', tip)):
        if link not in doc.links:
            raise UrdfError(f'{doc.source}: {what} link {link!r} does not exist (nearest: '
                            f'{_nearest(link, doc.links)})')
    if base == tip:
        raise UrdfError(f'{doc.source}: base and tip are the same link {base!r}')
    path: list[UrdfJoint] = []
    link = tip
    while link != base:
        jn = doc.parent_joint.get(link)
        if jn is None:
            raise UrdfError(f'{doc.source}: tip {tip!r} is not below base {base!r} (going '
                            f'up from {tip!r} reaches the root {link!r}'
                            + (f' through {path[-1].name!r}' if path else '') + ')')
        j = doc.joints[jn]
        path.append(j)
        link = j.parent
        if len(path) > len(doc.joints):
            raise UrdfError(f'{doc.source}: the joints above {tip!r} form a loop')
    path.reverse()
    moving = 0
    for j in path:
        if j.type not in SUPPORTED:
            raise UrdfError(f'{doc.source}: joint {j.name!r} on the chain is {j.type}: '
                            f'unsupported (the chain may have revolute, continuous, '
                            f'prismatic and fixed joints)')
        if j.mimic is not None:
            _check_mimic(doc, j)
        if j.type != 'fixed':
            moving += 1
            if not np.linalg.norm(j.axis) > 1e-12:
                raise UrdfError(f'{doc.source}: joint {j.name!r} has a zero axis '
                                f'({_vec_text(j.axis)})')
            if j.mimic is not None:
                continue                  # its limits are its source's
            if j.type != 'continuous' and j.limits is None:
                raise UrdfError(f'{doc.source}: joint {j.name!r} is {j.type} but has no '
                                f'<limit lower=... upper=...> (the URDF spec requires it)')
            if j.limits is not None and j.type != 'continuous' and not j.limits[0] < j.limits[1]:
                raise UrdfError(f'{doc.source}: joint {j.name!r}: limit lower '
                                f'{j.limits[0]:g} is not below upper {j.limits[1]:g}')
    if not moving:
        raise UrdfError(f'{doc.source}: the chain from {base!r} to {tip!r} has no moving '
                        f'joint')
    return path


def _check_mimic(doc: UrdfDoc, j: UrdfJoint) -> None:
    """Refuse a chain joint's mimic whose source is missing, fixed, or a mimic itself."""
    src = doc.joints.get(j.mimic)
    if j.type == 'fixed':
        raise UrdfError(f'{doc.source}: joint {j.name!r} is fixed but mimics {j.mimic!r}')
    if src is None:
        raise UrdfError(f'{doc.source}: joint {j.name!r} mimics {j.mimic!r}, which does '
                        f'not exist (nearest: {_nearest(j.mimic, list(doc.joints))})')
    if src.type not in ('revolute', 'continuous', 'prismatic'):
        raise UrdfError(f'{doc.source}: joint {j.name!r} mimics {src.name!r}, which is '
                        f'{src.type}: the source must be a revolute, continuous or '
                        f'prismatic joint')
    if src.mimic is not None:
        raise UrdfError(f'{doc.source}: joint {j.name!r} mimics {src.name!r}, which mimics '
                        f'{src.mimic!r} itself: chained mimics are unsupported')
    if not np.linalg.norm(src.axis) > 1e-12:
        raise UrdfError(f'{doc.source}: joint {src.name!r} has a zero axis')
    if src.type != 'continuous' and src.limits is None:
        raise UrdfError(f'{doc.source}: joint {src.name!r} (the source of mimic '
                        f'{j.name!r}) is {src.type} but has no <limit lower=... upper=...>')


def chain_entries(chain: list[UrdfJoint], doc: UrdfDoc) -> list[dict]:
    """
    Return the model-file joints of a chain: each joint's entry, in order.

    A mimic's source that is not on the chain (a column's actuator driving its stages)
    is a measured joint all the same: an ``off_chain`` entry before the first joint it
    drives.
    """
    on = {j.name for j in chain}
    out, listed = [], set()
    for j in chain:
        if j.mimic is not None and j.mimic not in on and j.mimic not in listed:
            src = doc.joints[j.mimic]
            e = joint_entry(src)
            out.append({'name': e['name'], 'type': e['type'], 'off_chain': True,
                        **{k: e[k] for k in ('offset', 'theta_offset', 'limits') if k in e}})
            listed.add(j.mimic)
        out.append(joint_entry(j, doc.joints.get(j.mimic) if j.mimic else None))
    return out


# ===================================================================== import
def _parse_triple(value, what: str) -> list[float]:
    if isinstance(value, str):
        parts = [p for p in value.replace(',', ' ').split()]
    else:
        parts = list(value)
    try:
        vals = [float(p) for p in parts]
    except (TypeError, ValueError):
        vals = []
    if len(vals) != 3 or not all(map(math.isfinite, vals)):
        raise UrdfError(f'{what} must be three numbers X,Y,Z (mm), got {value!r}')
    return vals


def joint_entry(j: UrdfJoint, source: UrdfJoint | None = None) -> dict:
    """
    Make a model-file joint (mm, deg) from a URDF joint (m, rad).

    A mimic (``source`` its source joint) keeps its relation: the multiplier as URDF
    gives it, the offset in this joint's file unit; it has no limits of its own.
    """
    e = {'name': j.name, 'type': j.type,
         'xyz': [float(round(x * M_TO_MM, 9)) for x in j.xyz],
         'rpy': [float(round(math.degrees(x), 9)) for x in j.rpy]}
    if j.type == 'fixed':
        return e
    e['axis'] = [float(x) for x in j.axis]
    if j.mimic is not None:
        e['offset' if j.type == 'prismatic' else 'theta_offset'] = 0.0
        off = j.mimic_offset * (M_TO_MM if j.type == 'prismatic' else 180.0 / math.pi)
        e['mimic'] = {'joint': j.mimic, 'multiplier': float(j.mimic_multiplier),
                      'offset': float(round(off, 9))}
        return e
    if j.type == 'prismatic':
        e['offset'] = 0.0
        e['limits'] = [float(round(x * M_TO_MM, 9)) for x in j.limits]
    else:
        e['theta_offset'] = 0.0
        e['limits'] = ([-360.0, 360.0] if j.type == 'continuous' else
                       [float(round(math.degrees(x), 9)) for x in j.limits])
    return e


def model_dict_from_urdf(doc: UrdfDoc, base: str, tip: str, ball, pivot, bar: float,
                         name: str | None = None, source: str | None = None,
                         noise_deg: float | None = None, compliance: bool = False,
                         massless=()) -> dict:
    """
    Return the model-file dict of the chain base -> tip (see :func:`model_from_urdf`).

    ``compliance``: add a ``compliance`` block (every revolute joint, gravity -z of the
    base link, the bodies from the URDF's inertials: :func:`chain_bodies`). A link that
    moves with the chain and has a shape (a ``<visual>`` or ``<collision>``) but no
    ``<inertial>`` is refused unless named in ``massless``: taken as weightless, it
    would make every compliance come out wrong. Links without inertial or shape (frames
    such as flange, tool0) weigh nothing.
    """
    chain = chain_of(doc, base, tip)
    b = _parse_triple(ball, '--ball')
    p = _parse_triple(pivot, '--pivot')
    try:
        bar = float(bar)
    except (TypeError, ValueError):
        raise UrdfError(f'--bar must be a number (mm), got {bar!r}') from None
    if not (math.isfinite(bar) and bar > 0):
        raise UrdfError(f'--bar must be a positive length (mm), got {bar!r}')
    d = {'rvcal_model': 1, 'name': name or doc.name or 'robot', 'convention': 'urdf',
         'urdf': {'source': source or doc.source, 'base': base, 'tip': tip},
         'joints': chain_entries(chain, doc),
         'tool': dict(zip('xyz', b)), 'pivot': dict(zip('xyz', p)), 'bar_length': bar,
         'free': 'auto', 'uncertainty': {'bar_length': 0.01}}
    if noise_deg is not None:
        d['noise_deg'] = float(noise_deg)
    if massless and not compliance:
        raise UrdfError('--massless belongs to --compliance')
    unknown = [n for n in massless if n not in doc.links]
    if unknown:
        raise UrdfError(f'--massless: {doc.source} has no link {unknown[0]!r}')
    if compliance:
        bodies_missing, _ = links_without_inertial(doc, chain)
        left = [n for n in bodies_missing if n not in massless]
        if left:
            raise UrdfError(
                f'{doc.source}: --compliance: link{"s" if len(left) > 1 else ""} '
                f'{", ".join(left)} move{"" if len(left) > 1 else "s"} with the chain and '
                f'{"have" if len(left) > 1 else "has"} a shape but no <inertial>: weighing '
                'nothing, every compliance would come out wrong; add the inertials, or say '
                f'they are massless: --massless {",".join(left)}')
        bodies = chain_bodies(doc, chain)
        if not bodies:
            raise UrdfError(f'{doc.source}: --compliance needs the links\' <inertial> masses, '
                            f'and no link below the chain\'s moving joints has one')
        d['compliance'] = {'joints': 'auto', 'gravity': [0.0, 0.0, -9.81], 'bodies': bodies}
    return d


def model_from_urdf(text, base: str, tip: str, ball, pivot, bar: float,
                    name: str | None = None, source: str = '<urdf>',
                    noise_deg: float | None = None) -> Model:
    """
    Make a ``convention: urdf`` model of the chain base -> tip of a URDF string.

    ``ball``: ball centre E in the tip link's frame (mm), ``pivot``: ball centre D in the
    base link's frame (mm), ``bar``: centre-to-centre length (mm). ``free: auto``.
    """
    doc = parse_urdf(text, source)
    d = model_dict_from_urdf(doc, base, tip, ball, pivot, bar, name, source, noise_deg)
    return model_from_dict(d, source)


def links_without_inertial(doc: UrdfDoc, chain: list[UrdfJoint]
                           ) -> tuple[list[str], list[str]]:
    """
    Return the links that move with the chain's moving joints and have no ``<inertial>``.

    (shaped, frames): those with a ``<visual>`` or ``<collision>`` (bodies whose mass is
    missing) and those without (frames), in the order :func:`chain_bodies` meets them.
    """
    children: dict[str, list[UrdfJoint]] = {}
    for j in doc.joints.values():
        children.setdefault(j.parent, []).append(j)
    moving = [j for j in chain if j.type != 'fixed']
    stop = {j.name for j in moving}
    inertials = doc.inertials or {}
    seen: list[str] = []
    for j in moving:
        todo = [j.child]
        while todo:
            link = todo.pop()
            if link not in inertials and link not in seen:
                seen.append(link)
            todo.extend(k.child for k in children.get(link, []) if k.name not in stop)
    return ([n for n in seen if n in doc.shaped], [n for n in seen if n not in doc.shaped])


def chain_bodies(doc: UrdfDoc, chain: list[UrdfJoint]) -> dict:
    """
    Return the lumped bodies of the chain's moving joints, for a model's ``compliance``.

    Per moving joint: the mass (kg) and centre of mass (mm, in the joint's child link
    frame) of every link that moves with it until the next moving joint of the chain:
    its child link, the links below it through fixed joints, and the links off the
    chain below it (a gripper, its fingers: at their zero position), from the URDF's
    ``<inertial>``. Joints whose bodies weigh nothing are left out.
    """
    children: dict[str, list[UrdfJoint]] = {}
    for j in doc.joints.values():
        children.setdefault(j.parent, []).append(j)
    moving = [j for j in chain if j.type != 'fixed']
    stop = {j.name for j in moving}
    out = {}
    inertials = doc.inertials or {}
    for j in moving:
        total, moment = 0.0, np.zeros(3)
        todo = [(j.child, np.eye(4))]
        while todo:
            link, T = todo.pop()
            if link in inertials:
                m, c = inertials[link]
                total += m
                moment += m * (T @ np.array([*c, 1.0]))[:3]
            for k in children.get(link, []):
                if k.name in stop:
                    continue                 # the next moving joint of the chain
                todo.append((k.child, T @ transform(np.array(k.xyz), rpy_rad_to_matrix(*k.rpy))))
        if total > 0:
            com = moment / total * M_TO_MM
            out[j.name] = {'mass': float(round(total, 9)),
                           'com': [float(round(x, 6)) for x in com]}
    return out


# ===================================================================== export
def joint_origins(model: Model) -> list[tuple[str, np.ndarray]]:
    """
    Return (joint name, 4x4 origin in metres) of each chain joint of a urdf model.

    With the encoder offset folded in: origin . Rot(axis, theta_offset) for a revolute
    joint, origin . Trans(axis * offset) for a prismatic one.
    """
    out = []
    for cj in model.chain:
        if cj.off_chain:
            continue                # its offset is folded into the mimics it drives
        g = {f: model.get(f'{cj.name}.{f}') for f in ('x', 'y', 'z', 'roll', 'pitch', 'yaw')}
        T = transform(np.array([g['x'], g['y'], g['z']]) / M_TO_MM,
                      rpy_rad_to_matrix(*np.radians([g['roll'], g['pitch'], g['yaw']])))
        if cj.moves:
            off = model.get(f'{cj.name}.{cj.offset_field}') + mimic_source_offset(model, cj)
            if cj.prismatic:
                M = transform(np.asarray(cj.axis) * off / M_TO_MM, np.eye(3))
            else:
                M = transform(np.zeros(3), axis_angle_rad_to_matrix(cj.axis, math.radians(off)))
            T = T @ M
        out.append((cj.name, T))
    return out


def mimic_source_offset(model: Model, cj) -> float:
    """
    Return what a mimic joint's source's encoder offset adds to it (its file unit), or 0.

    multiplier x the source's offset, in this joint's unit: the mimic relation is kept
    nominal on export, so the calibrated source offset goes into the mimic's origin.
    """
    if cj.mimic is None:
        return 0.0
    src = next(c for c in model.chain if c.name == cj.mimic[0])
    return (cj.mimic[1] * cj.file_per_si / src.file_per_si
            * model.get(f'{src.name}.{src.offset_field}'))


def _on_chain(model: Model) -> list:
    """Return the model's chain joints that are on the URDF chain (not off-chain sources)."""
    return [cj for cj in model.chain if not cj.off_chain]


def _template_chain(model: Model, doc: UrdfDoc) -> list[UrdfJoint]:
    """
    Return the template's joints for the model's chain.

    Refuses a template that differs.
    """
    missing = [cj.name for cj in model.chain if cj.name not in doc.joints]
    on_chain = _on_chain(model)
    if missing:
        raise UrdfError(f'{doc.source}: the template has no joint {missing[0]!r} of model '
                        f'{model.name!r}' + (f' (nor {len(missing) - 1} more)'
                                             if len(missing) > 1 else '')
                        + f'; its joints: {_nearest(missing[0], list(doc.joints))} ...')
    if model.urdf and model.urdf.get('base') and model.urdf.get('tip'):
        base, tip = model.urdf['base'], model.urdf['tip']
    else:
        base = doc.joints[on_chain[0].name].parent
        tip = doc.joints[on_chain[-1].name].child
    try:
        chain = chain_of(doc, base, tip)
    except UrdfError as e:
        raise UrdfError(f'the template\'s chain differs from the model\'s: {e}') from None
    names = [j.name for j in chain]
    if names != [cj.name for cj in on_chain]:
        raise UrdfError(f'{doc.source}: the template\'s chain {base} -> {tip} differs '
                        f'from model {model.name!r}: template joints {names}, model '
                        f'{[cj.name for cj in on_chain]}')
    for j, cj in zip(chain, on_chain):
        if (j.mimic or None) != (cj.mimic[0] if cj.mimic else None) or (
                cj.mimic and (abs(j.mimic_multiplier - cj.mimic[1]) > 1e-12 or abs(
                    j.mimic_offset * cj.file_per_si - cj.mimic[2]) > 1e-6)):
            raise UrdfError(f'{doc.source}: joint {j.name!r} has another <mimic> in the '
                            f'template than in model {model.name!r}')
        if j.element is None:
            raise UrdfError(f'{doc.source}: joint {j.name!r} is not a child of <robot>')
        if j.type != cj.type:
            raise UrdfError(f'{doc.source}: joint {j.name!r} is {j.type} in the template '
                            f'but {cj.type} in model {model.name!r}')
        if cj.moves:
            a = np.asarray(j.axis) / np.linalg.norm(j.axis)
            if np.max(np.abs(a - np.asarray(cj.axis))) > 1e-9:
                raise UrdfError(f'{doc.source}: joint {j.name!r} has axis '
                                f'{_vec_text(j.axis)} in the template but '
                                f'{_vec_text(cj.axis)} in model {model.name!r}')
    return chain


def _origin_tag(joint_el):
    from lxml import etree
    return next((c for c in joint_el if isinstance(c.tag, str)
                 and etree.QName(c).localname == 'origin'), None)


class _Patch:
    """The edits of one export: origins of the chain joints, and the ball frame."""

    def __init__(self, doc: UrdfDoc, text: str):
        from . import urdf_text
        self.doc, self.text, self.t = doc, text, urdf_text
        self.scan = urdf_text.scan(text)
        self.elements = [el for el in doc.root.iter() if isinstance(el.tag, str)]
        try:
            self.tags = urdf_text.locate(self.scan, self.elements)
        except TextError as e:
            raise UrdfError(f'{doc.source}: {e}') from None
        self.nl = urdf_text.line_ending(text)
        root_tag = self.tags[doc.root]
        self.prefix = root_tag.name[:-len(root_tag.localname)]    # 'u:' of <u:robot>
        self.edits: list = []

    def _child_elements(self, el) -> list:
        return [c for c in el if isinstance(c.tag, str)]

    def set_origin(self, j: UrdfJoint, T: np.ndarray) -> None:
        """Give joint j the origin T (metres): only the xyz / rpy text that changes."""
        xyz, R = T[:3, 3], T[:3, :3]
        values = {}
        if np.max(np.abs(xyz - np.asarray(j.xyz))) >= SAME_POS_M:
            values['xyz'] = _vec_text(xyz)
        if np.max(np.abs(R - rpy_rad_to_matrix(*j.rpy))) >= SAME_ROT_RAD:
            values['rpy'] = _vec_text(matrix_to_rpy_rad(R))
        if not values:
            return
        origin = _origin_tag(j.element)
        if origin is not None:
            self.edits += self.t.set_attributes(self.text, self.tags[origin], values)
            return
        # no <origin>: a new one as the joint's first child, on its own line when the
        # children are on lines of their own
        tag = self.tags[j.element]
        qt = next((a.quote for a in tag.attrs.values()), '"')      # the joint's quotes
        new = (f'<{self.prefix}origin xyz={qt}{_vec_text(xyz)}{qt} '
               f'rpy={qt}{_vec_text(matrix_to_rpy_rad(R))}{qt}/>')
        kids = self._child_elements(j.element)
        if kids:
            at = self.tags[kids[0]].start
            ind = self.t.indent_before(self.text, at)
            self.edits.append(self.t.Edit(at, at, new + (self.nl + ind if ind is not None
                                                         else '')))
        elif tag.empty:
            raise UrdfError(f'{self.doc.source}: joint {j.name!r} is an empty element')
        else:
            self.edits.append(self.t.Edit(tag.end, tag.end, new))

    def _indent_step(self) -> str:
        """Return the indentation a joint's children have beyond the joint's own."""
        for j in self.doc.joints.values():
            kids = self._child_elements(j.element) if j.element is not None else []
            if not kids:
                continue
            outer = self.t.indent_before(self.text, self.tags[j.element].start)
            inner = self.t.indent_before(self.text, self.tags[kids[0]].start)
            if outer is not None and inner is not None and len(inner) > len(outer) \
                    and inner.startswith(outer):
                return inner[len(outer):]
        return '  '

    def add_ball_frame(self, tip: str, frame: str, xyz) -> None:
        """Insert a link and a fixed joint tip -> frame before the root's end tag."""
        from xml.sax.saxutils import quoteattr
        root = self.doc.root
        end = self.scan.ends[-1] if self.scan.ends else None
        if end is None or end.name != self.tags[root].name:
            raise UrdfError(f'{self.doc.source}: the end tag of <{self.tags[root].name}> '
                            f'was not found')
        kids = self._child_elements(root)
        ind = self.t.indent_before(self.text, self.tags[kids[-1]].start) if kids else None
        ind = '' if ind is None else ind
        step = self._indent_step()
        p = self.prefix
        lines = ['<!-- ball centre of the rvcal ball-bar (added by rvcal export) -->',
                 f'<{p}link name={quoteattr(frame)}/>',
                 f'<{p}joint name={quoteattr(frame + "_joint")} type="fixed">',
                 f'{step}<{p}parent link={quoteattr(tip)}/>',
                 f'{step}<{p}child link={quoteattr(frame)}/>',
                 f'{step}<{p}origin xyz="{_vec_text(xyz)}" rpy="0 0 0"/>',
                 f'</{p}joint>']
        block = ''.join(ind + ln + self.nl for ln in lines)
        if self.t.indent_before(self.text, end.start) is not None:
            at = self.t.line_start(self.text, end.start)
        else:                                    # </robot> follows other text on its line
            at, block = end.start, self.nl + block
        self.edits.append(self.t.Edit(at, at, block))

    def result(self) -> str:
        try:
            return self.t.apply(self.text, self.edits)
        except TextError as e:
            raise UrdfError(f'{self.doc.source}: {e}') from None


def _ball_frame(patch: _Patch, doc: UrdfDoc, tip: str, frame: str, ball_mm) -> None:
    """
    Add a fixed joint ``<frame>_joint`` from the tip to link ``frame`` at the ball centre.

    An existing one (a template that is an earlier export) is moved, not duplicated.
    """
    jname = f'{frame}_joint'
    xyz = np.asarray(ball_mm, dtype=float) / M_TO_MM
    if frame in doc.links:
        j = doc.joints.get(jname)
        if j is None or j.parent != tip or j.type != 'fixed' or j.child != frame:
            raise UrdfError(f'{doc.source}: a link named {frame!r} exists already: choose '
                            f'another --ball-frame NAME')
        patch.set_origin(j, transform(xyz, np.eye(3)))
        return
    if jname in doc.joints:
        raise UrdfError(f'{doc.source}: a joint named {jname!r} exists already: choose '
                        f'another --ball-frame NAME')
    patch.add_ball_frame(tip, frame, xyz)


def _check_export(out: bytes, source: str, wanted: dict, n_joints: int) -> None:
    """
    Refuse an export whose text does not read back as the calibrated origins.

    ``wanted``: joint name -> 4x4 origin (metres); ``n_joints``: joints the file must have.
    """
    doc = parse_urdf(out, f'the export of {source}')
    if len(doc.joints) != n_joints:
        raise UrdfError(f'{source}: the export has {len(doc.joints)} joints, expected '
                        f'{n_joints}: not written')
    for name, T in wanted.items():
        j = doc.joints.get(name)
        if j is None or not (np.max(np.abs(np.asarray(j.xyz) - T[:3, 3])) < 1e-10 and
                             np.max(np.abs(rpy_rad_to_matrix(*j.rpy) - T[:3, :3])) < 1e-10):
            raise UrdfError(f'{source}: joint {name!r} of the export does not read back as '
                            f'the calibrated origin: not written')


def export_urdf(model: Model, template=None, ball_frame: str | None = DEFAULT_BALL_FRAME,
                template_source: str = '<template>', as_bytes: bool = False):
    """
    Return the calibrated URDF of `model`: a str, or with ``as_bytes`` the file's bytes.

    Bytes are in the template's own encoding (UTF-8 without a template).

    With ``template`` (URDF text, str or bytes), the template's own text with only the
    ``xyz``/``rpy`` values of the chain joints' ``<origin>`` changed (offsets folded in;
    an origin added where a joint had none) and, unless ``ball_frame`` is None, a fixed
    joint from the tip to a link ``ball_frame`` at the ball centre, in the template's line
    ending and indentation. Every other byte is the template's (CDATA, character
    references, comments, quotes, attribute order). Without a template, a kinematic URDF
    whose forward kinematics equal the model's (any convention).
    """
    if ball_frame is not None:
        _check_frame_name(ball_frame)
    if template is None:
        text = kinematic_urdf(model, ball_frame)
        return text.encode('utf-8') if as_bytes else text
    data = template.encode('utf-8') if isinstance(template, str) else bytes(template)
    doc = parse_urdf(data, template_source)
    if model.convention != 'urdf':
        missing = [n for n in model.joint_names if n not in doc.joints]
        if missing:
            raise UrdfError(f'{template_source}: the template has no joint {missing[0]!r} '
                            f'of {model.convention} model {model.name!r}: export it '
                            f'without --template for a kinematic URDF')
        raise UrdfError(f'{template_source}: model {model.name!r} is {model.convention}, '
                        f'whose joint frames are not the template\'s link frames: export it '
                        f'without --template (a kinematic URDF), or import the template '
                        f'(rvcal import) and calibrate that model')
    chain = _template_chain(model, doc)
    encoding = doc.tree.docinfo.encoding or 'UTF-8'
    try:
        text = data.decode(encoding)
    except (LookupError, UnicodeDecodeError):
        raise UrdfError(f'{template_source}: cannot decode the template as its declared '
                        f'encoding {encoding}') from None
    patch = _Patch(doc, text)
    wanted = {}
    for (name, T), j in zip(joint_origins(model), chain):
        patch.set_origin(j, T)
        wanted[name] = T
    n_joints = len(doc.joints)
    if ball_frame is not None:
        _ball_frame(patch, doc, chain[-1].child, ball_frame, model.tool)
        n_joints += f'{ball_frame}_joint' not in doc.joints
        wanted[f'{ball_frame}_joint'] = transform(model.tool / M_TO_MM, np.eye(3))
    out = patch.result()
    raw = out.encode(encoding)
    if patch.edits:
        _check_export(raw, template_source, wanted, n_joints)
    return raw if as_bytes else out


def _check_frame_name(name: str) -> None:
    if not name or any(c.isspace() for c in name) or any(c in name for c in '<>&"\''):
        raise UrdfError(f'--ball-frame must be a link name without spaces or markup, '
                        f'got {name!r}')


# ----- kinematic URDF (dh / mdh, or a urdf model without its file) ----------------------
def _step_matrix(kind: str, axis: np.ndarray, value: float) -> np.ndarray:
    """4x4 of one elementary step: value in rad (rotation) or m (translation)."""
    if kind == ROTATION:
        return transform(np.zeros(3), axis_angle_rad_to_matrix(axis, value))
    return transform(axis * value, np.eye(3))


def _step_axis(st) -> np.ndarray:
    if st.axis >= 0:
        a = np.zeros(3)
        a[st.axis] = st.sign
        return a
    return np.asarray(st.vec, dtype=float)


def kinematic_urdf(model: Model, ball_frame: str | None = DEFAULT_BALL_FRAME) -> str:
    """
    Return a URDF of the model's kinematics only.

    ``base_link``, one link per joint frame (``<joint>_link``), a fixed ``tool0`` at the
    end of the chain and the ball frame.

    Walks the model's elementary steps: the static ones accumulate into the next joint's
    origin; a joint's own motion becomes its axis, with its offset folded into the
    origin. The joint frame is the frame in which the joint turns or slides.
    """
    from xml.sax.saxutils import quoteattr
    vec = model.vector
    M = np.eye(4)
    joints_xml = []
    parent = 'base_link'
    links = ['base_link']
    limits = dict(zip(model.joint_names, model.limits))
    by_name = {cj.name: cj for cj in model.chain}
    names = iter(model.joint_names)

    def joint_xml(name, kind, parent, child, T, axis, lim, mimic=''):
        return (f'  <joint name={quoteattr(name)} type="{kind}">\n'
                f'    <parent link={quoteattr(parent)}/>\n    <child link={quoteattr(child)}/>\n'
                f'    <origin xyz="{_vec_text(T[:3, 3])}" '
                f'rpy="{_vec_text(matrix_to_rpy_rad(T[:3, :3]))}"/>\n'
                f'    <axis xyz="{_vec_text(axis)}"/>{lim}{mimic}\n  </joint>')

    def limit_xml(name, kind):
        if kind == 'continuous' or name not in limits:
            return ''
        lo, hi = limits[name]
        s = 1.0 / M_TO_MM if kind == 'prismatic' else math.pi / 180.0
        return (f'\n    <limit lower="{_num(lo * s)}" upper="{_num(hi * s)}" effort="0" '
                f'velocity="0"/>')

    for cj in model.chain:
        if cj.off_chain:        # a mimic's source off the chain: a joint of its own
            links.append(f'{cj.name}_link')
            joints_xml.append(joint_xml(cj.name, cj.type, 'base_link', f'{cj.name}_link',
                                        np.eye(4), np.array([1.0, 0.0, 0.0]),
                                        limit_xml(cj.name, cj.type)))
    for st in model.steps:
        axis = _step_axis(st)
        val = vec[st.param] if st.param >= 0 else 0.0
        scale = math.pi / 180.0 if st.kind == ROTATION else 1.0 / M_TO_MM
        if st.joint < 0:
            M = M @ _step_matrix(st.kind, axis, val * scale)
            continue
        name = st.owner or next(names)
        cj = by_name[name]
        mimic = ''
        if cj.mimic is not None:
            val = val + vec[st.src_param] * st.src_scale       # the source's offset
            mimic = (f'\n    <mimic joint={quoteattr(cj.mimic[0])} '
                     f'multiplier="{float(cj.mimic[1])!r}" '          # exact: nominal
                     f'offset="{float(cj.mimic[2] / cj.file_per_si)!r}"/>')
        T = M @ _step_matrix(st.kind, axis, val * scale)       # offset folded in
        child = f'{name}_link'
        kind = 'prismatic' if st.kind != ROTATION else (
            'continuous' if cj.type == 'continuous' else 'revolute')
        joints_xml.append(joint_xml(name, kind, parent, child, T, axis,
                                    limit_xml(name, kind), mimic))
        links.append(child)
        parent = child
        M = np.eye(4)
    joints_xml.append(
        f'  <joint name="tool0_joint" type="fixed">\n    <parent link={quoteattr(parent)}/>\n'
        f'    <child link="tool0"/>\n'
        f'    <origin xyz="{_vec_text(M[:3, 3])}" '
        f'rpy="{_vec_text(matrix_to_rpy_rad(M[:3, :3]))}"/>\n'
        f'  </joint>')
    links.append('tool0')
    if ball_frame is not None:
        if ball_frame in links:
            raise UrdfError(f'--ball-frame {ball_frame!r} is a link of the kinematic URDF: '
                            f'choose another name')
        joints_xml.append(
            f'  <joint name={quoteattr(ball_frame + "_joint")} type="fixed">\n'
            f'    <parent link="tool0"/>\n    <child link={quoteattr(ball_frame)}/>\n'
            f'    <origin xyz="{_vec_text(model.tool / M_TO_MM)}" rpy="0 0 0"/>\n  </joint>')
        links.append(ball_frame)
    body = '\n'.join(f'  <link name={quoteattr(n)}/>' for n in links)
    return (f'<?xml version="1.0"?>\n<!-- kinematic URDF of {_xml_comment(model.name)} '
            f'({model.convention}), written by rvcal export: one link per joint frame, '
            f'encoder offsets folded into the origins -->\n'
            f'<robot name={quoteattr(model.name)}>\n{body}\n' + '\n'.join(joints_xml)
            + '\n</robot>\n')


def _xml_comment(s: str) -> str:
    return s.replace('--', '- -')


def template_path(model: Model, relative_to: str | Path | None = None) -> Path | None:
    """Return the model's urdf.source as a path (relative ones against `relative_to`'s folder)."""
    if not model.urdf or not model.urdf.get('source'):
        return None
    p = Path(model.urdf['source'])
    if not p.is_absolute() and relative_to is not None:
        cand = Path(relative_to).resolve().parent / p
        if cand.exists():
            return cand
    return p
