r"""
``rvcal import`` and ``rvcal export``: URDF in; calibrated URDF, or UR calibration file, out.

    rvcal import robot.urdf --base base_link --tip tool0 --ball 0,0,120 \
                 --pivot 500,-200,80 --bar 400 --out ur5.yaml
    rvcal export result.yaml --out ur5_calibrated.urdf [--template robot.urdf]
    rvcal export result.yaml --format ur-kinematics --out my_robot_calibration.yaml

Bad input is one line and exit 2, and nothing is written: every check runs before the
output file is created, and the file is written whole (a temporary file renamed).
"""
from __future__ import annotations

import argparse
import errno
import math
import os
import sys
import tempfile
from pathlib import Path

from ..errors import UrdfError, UsageError
from ..measurement import TYPES
from ..model import DEFAULT_INSTRUMENT

TOPIC_TIMEOUT_S = 10.0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        'import', help='a model file from a URDF chain',
        description='Write a convention: urdf model file (mm, deg, free: auto) for the chain '
                    'of a URDF from --base to --tip. Joints off the chain are ignored.')
    p.add_argument('urdf', nargs='?', help="URDF file, or '-' for stdin (or use --topic)")
    p.add_argument('--topic', help='read the URDF from a running graph: a latched '
                   'std_msgs/String such as /robot_description')
    p.add_argument('--timeout', type=float, default=TOPIC_TIMEOUT_S,
                   help='seconds to wait for --topic (default %(default)s)')
    p.add_argument('--base', required=True, help='base link (the pivot is in its frame)')
    p.add_argument('--tip', required=True, help='tip link (the ball is in its frame)')
    p.add_argument('--ball', required=True, metavar='X,Y,Z',
                   help='ball centre E in the tip link frame, mm (point / distance: the '
                        'measured point, a marker or reflector)')
    p.add_argument('--pivot', metavar='X,Y,Z',
                   help='fixed ball centre D in the base link frame, mm (ballbar; distance: '
                        'the station); not for point')
    p.add_argument('--bar', metavar='L', help='bar length, centre to centre, mm (ballbar only)')
    m = p.add_argument_group('the instrument (measurement: in the model file)')
    m.add_argument('--measure', choices=tuple(TYPES), default=DEFAULT_INSTRUMENT,
                   help='; '.join(f'{t.name}: {t.summary}' for t in TYPES.values()))
    m.add_argument('--sigma-mm', type=float, metavar='MM',
                   help=f'an instrument that measures: 1-sigma of one averaged measurement '
                        f'(default {DEFAULT_SIGMA_MM} mm: set your instrument\'s)')
    m.add_argument('--topic-measure', metavar='NAME',
                   help='an instrument that measures: the live measurement topic '
                        '(measurement.topic: ' + ', '.join(
                            t.message_type for t in TYPES.values() if t.message_type) + ')')
    m.add_argument('--length0', type=float, metavar='MM',
                   help='distance: the length at zero reading (default 0)')
    m.add_argument('--relative', action='store_true',
                   help='distance: a relative instrument (a telescoping bar): length0 is '
                        'calibrated')
    for t in TYPES.values():                 # each type's numbers of its own
        for flag, _, text in t.import_options:
            m.add_argument(flag, type=float, metavar='X', help=f'{t.name}: {text}')
    p.add_argument('--name', help='model name (default: the robot name of the URDF)')
    p.add_argument('--noise-deg', type=float, help='1-sigma joint noise of a captured pose')
    p.add_argument('--compliance', action=argparse.BooleanOptionalAction, default=None,
                   help='model each revolute joint\'s compliance under gravity (a '
                        'compliance block: <joint>.compliance in deg/(N m), gravity -z of '
                        'the base link, the bodies below each joint lumped from the URDF\'s '
                        'inertials, off-chain links such as a gripper included). Default: '
                        'modelled when the URDF\'s inertials allow it, and whether to '
                        'estimate it chosen by cross-validation (prior_scale: auto); '
                        '--no-compliance: a geometry-only model')
    p.add_argument('--prior-scale', metavar='S|auto',
                   help='the model\'s prior_scale (default auto: the MAP priors\' scale, and '
                        'whether to estimate the compliance, chosen by 10-fold '
                        'cross-validation on the poses)')
    p.add_argument('--column-bending', metavar='JOINT,AT',
                   help='also model the bending of a lifting column under the arm it '
                        'carries (a column_bending block: <JOINT>.bending in deg/m^2; JOINT '
                        'the column\'s measured prismatic joint, AT the chain joint at its '
                        'top: the tilt grows with the column\'s length and the arm\'s reach)')
    p.add_argument('--massless', metavar='LINK,...',
                   help='--compliance: links with a shape but no <inertial> that weigh '
                        'nothing indeed (otherwise such a link is refused: its mass would '
                        'be taken as zero)')
    p.add_argument('--save-urdf', metavar='FILE',
                   help='keep the URDF read from stdin or --topic in FILE and record it as '
                        'the model\'s source (the template of rvcal export)')
    p.add_argument('--out', required=True, help='model YAML to write')
    p.set_defaults(func=cmd_import)

    e = subparsers.add_parser(
        'export', help='a calibrated URDF, or ur_description\'s calibration file, from a '
                       'result',
        description='Write the calibrated robot for the robot\'s own software. --format urdf '
                    '(default): the template URDF with only the chain joints\' origin values '
                    'changed (encoder offsets folded in; every other byte kept) and a ball '
                    'frame added; a dh/mdh model without a template gives a kinematic URDF. '
                    '--format ur-kinematics: the kinematics_params YAML of Universal Robots\' '
                    'ur_description (a calibrated UR-class URDF chain, base_link to tool0).')
    e.add_argument('result', help='result YAML (rvcal calibrate --out) or a model file')
    e.add_argument('--out', required=True, help="file to write ('-' for stdout)")
    e.add_argument('--format', choices=('urdf', 'ur-kinematics'), default='urdf',
                   help='what to write (default %(default)s)')
    e.add_argument('--template', help='URDF to edit (default: the urdf.source of a urdf model)')
    e.add_argument('--ball-frame', metavar='NAME',
                   help='link added at the ball centre (default rvcal_ball)')
    e.add_argument('--no-ball-frame', action='store_true', help='add no ball frame')
    e.add_argument('--hash', metavar='TEXT',
                   help='ur-kinematics: the file\'s hash (default: rvcal_ and 16 hex digits '
                        'of its numbers; ur_robot_driver compares it with the controller\'s '
                        'calibration checksum and logs an error when they differ)')
    e.set_defaults(func=cmd_export)


# ===================================================================== reading
def read_topic(topic: str, timeout: float) -> str:
    """
    Return the latest message of a latched std_msgs/String topic.

    (robot_state_publisher's /robot_description is reliable + transient_local.)
    """
    import time

    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    if not timeout > 0:
        raise UsageError(f'--timeout must be positive, got {timeout:g}')
    ctx = Context()
    rclpy.init(context=ctx)
    got: list[str] = []
    seen = ''
    try:
        node = Node(f'rvcal_import_{os.getpid()}', context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        node.create_subscription(String, topic, lambda m: got.append(m.data), qos)
        deadline = time.monotonic() + timeout
        while not got and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=min(0.1, max(deadline - time.monotonic(), 0.0)))
        # a publisher seen but not matched (a volatile one): say so in the refusal
        from ..nodes.common import publishers_note
        seen = '' if got else publishers_note(node, node.resolve_topic_name(topic),
                                              'std_msgs/msg/String', qos)
        ex.shutdown(timeout_sec=1.0)
        node.destroy_node()
    finally:
        ctx.try_shutdown()
    if not got:
        raise UsageError(
            f'no URDF arrived on {topic} within {timeout:g} s (ROS_DOMAIN_ID '
            f'{os.environ.get("ROS_DOMAIN_ID", "0")}; '
            + (seen or 'is robot_state_publisher running?') + ')')
    return got[-1]


def _read_urdf(args) -> tuple[bytes, str]:
    if args.topic and args.urdf:
        raise UsageError('give a URDF file or --topic, not both')
    if args.topic:
        return read_topic(args.topic, args.timeout).encode('utf-8'), f'topic:{args.topic}'
    if not args.urdf:
        raise UsageError("give a URDF file, '-' for stdin, or --topic /robot_description")
    if args.urdf == '-':
        return sys.stdin.buffer.read(), '<stdin>'
    p = Path(args.urdf)
    if not p.is_file():
        raise UsageError(f'URDF file not found: {p}' if not p.exists() else
                         f'{p} is not a file')
    return p.read_bytes(), str(p)


def write_atomic(path: str | Path, content: str | bytes) -> None:
    """
    Write the whole file or nothing (a temporary file in the same folder, renamed).

    Bytes are written as they are; text as UTF-8, its line endings untouched.
    """
    path = Path(path)
    data = content.encode('utf-8') if isinstance(content, str) else bytes(content)
    if not (path.parent if str(path.parent) else Path('.')).is_dir():
        # the path asked for, as every other --out says, not the temporary file's name
        raise FileNotFoundError(errno.ENOENT, os.strerror(errno.ENOENT), str(path))
    fd, tmp = tempfile.mkstemp(prefix=f'.{path.name}.', dir=path.parent if
                               str(path.parent) else '.')
    try:
        with os.fdopen(fd, 'wb') as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


# ===================================================================== commands
DEFAULT_SIGMA_MM = 0.1       # import --measure distance|point without --sigma-mm


def _check_measure_args(args) -> None:
    """Refuse, in one line, the import flags the chosen instrument does not take."""
    kind = args.measure
    t = TYPES[kind]
    need = t.import_needs
    given = _given(args)
    takes = t.import_flags + tuple(flag for flag, _, _ in t.import_options)
    for flag in need:
        if given[flag] is None:
            raise UsageError(f'--measure {kind} needs {flag}')
    for flag, v in given.items():
        if v is not None and flag not in takes:
            raise UsageError(f'--measure {kind} does not take {flag}')
    if args.sigma_mm is not None and not (args.sigma_mm > 0 and math.isfinite(args.sigma_mm)):
        raise UsageError(f'--sigma-mm must be a positive number (mm), got {args.sigma_mm}')
    if args.length0 is not None and not math.isfinite(args.length0):
        raise UsageError('--length0 must be a finite number (mm)')


def _given(args) -> dict:
    """Return the instrument flags of ``rvcal import`` and their values (None: not given)."""
    out = {'--pivot': args.pivot, '--bar': args.bar, '--sigma-mm': args.sigma_mm,
           '--topic-measure': args.topic_measure, '--length0': args.length0,
           '--relative': args.relative or None}
    for t in TYPES.values():
        for flag, _, _ in t.import_options:
            out[flag] = getattr(args, flag.lstrip('-').replace('-', '_'))
    return out


def _massless_note(doc, base: str, tip: str, massless: list[str]) -> str:
    """Return the import summary's words on the moving links taken as weightless."""
    from ..model.urdf import chain_of, links_without_inertial
    shaped, frames = links_without_inertial(doc, chain_of(doc, base, tip))
    out = ''
    if shaped:
        out += f'; massless as --massless says: {", ".join(shaped)}'
    if frames:
        out += f'; massless frames (no inertial, no shape): {", ".join(frames)}'
    return out


def _import_prior_scale(text) -> float | str:
    """Return an imported model's prior_scale: 'auto' (the default) or a positive number."""
    if text is None or str(text).strip().lower() == 'auto':
        return 'auto'
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (math.isfinite(v) and v > 0):
        raise UsageError(f'--prior-scale must be a positive number or auto, got {text!r}')
    return v


def cmd_import(args) -> int:
    from ..model import model_from_dict
    from ..model.urdf import model_dict_from_urdf, parse_urdf
    from . import check_outputs             # never over the URDF it reads
    check_outputs([('--out', args.out)], [args.urdf])
    check_outputs([('--out', args.out), ('--save-urdf', args.save_urdf)])
    data, where = _read_urdf(args)
    doc = parse_urdf(data, where)
    if args.save_urdf:
        source = str(Path(args.save_urdf).resolve())
    elif where.startswith('topic:') or where == '<stdin>':
        source = where
    else:
        source = str(Path(where).resolve())
    kind = args.measure
    _check_measure_args(args)
    massless = [n.strip() for n in (args.massless or '').split(',') if n.strip()]
    if args.massless is not None and not massless:
        raise UsageError('--massless needs link names (LINK,LINK,...)')

    def chain_dict(compliance: bool) -> dict:
        return model_dict_from_urdf(doc, args.base, args.tip, args.ball,
                                    args.pivot if args.pivot is not None else '0,0,0',
                                    args.bar if args.bar is not None else 1.0,
                                    name=args.name, source=source, noise_deg=args.noise_deg,
                                    compliance=compliance, massless=massless)
    no_compliance = ''
    if args.compliance is None:     # the default: modelled when the inertials allow it
        try:
            d = chain_dict(True)
        except UrdfError as e:
            d = chain_dict(False)
            no_compliance = str(e).replace('--compliance: ', '').replace(
                '--compliance needs', 'compliance needs')
    else:
        d = chain_dict(bool(args.compliance))
    # the default model is chosen on held-out evidence: the prior scale, and whether the
    # compliance is estimated, by cross-validation (docs/real-robots.md)
    d['prior_scale'] = _import_prior_scale(args.prior_scale)
    TYPES[kind].import_model(d, _given(args), args.sigma_mm if args.sigma_mm is not None
                             else DEFAULT_SIGMA_MM)
    if args.column_bending is not None:
        parts = [x.strip() for x in args.column_bending.split(',')]
        if len(parts) != 2 or not all(parts):
            raise UsageError('--column-bending takes JOINT,AT: the column\'s prismatic joint '
                             'and the chain joint at its top')
        d['column_bending'] = {'joint': parts[0], 'at': parts[1], 'value': 0.0}
    model = model_from_dict(d, where)        # validates what the file will say
    out = Path(args.out)
    if args.save_urdf:
        write_atomic(args.save_urdf, data)
    write_atomic(out, model.to_yaml())
    n_fixed = sum(not j.moves for j in model.chain)
    if TYPES[kind].keys.needs_sigma and args.sigma_mm is None:
        print(f'{out}: measurement.sigma_mm is {DEFAULT_SIGMA_MM} mm, the default: set your '
              'instrument\'s (--sigma-mm, or edit the file)', file=sys.stderr)
    mimics = [j for j in model.chain if j.mimic is not None]
    print(f'{out}: {model.name}, chain {args.base} -> {args.tip}: {model.n_joints} moving '
          f'joints' + (f' and {n_fixed} fixed' if n_fixed else '')
          + (f' ({len(mimics)} mimic joint{"s" if len(mimics) > 1 else ""} driven by '
             f'{", ".join(dict.fromkeys(j.mimic[0] for j in mimics))})' if mimics else '')
          + f', {len(model.free)} free parameters (free: auto)'
          + (f'; compliance of {len(model.compliance.joints)} revolute joints under gravity, '
             f'{sum(model.compliance.mass > 0)} bodies from the URDF\'s inertials'
             + _massless_note(doc, args.base, args.tip, massless)
             if model.compliance is not None else ''), file=sys.stderr)
    if no_compliance:
        print(f'note: no compliance block (a geometry-only model): {no_compliance}',
              file=sys.stderr)
    if source.startswith('topic:') or source == '<stdin>':
        print(f'note: the URDF came from {where}; rvcal export will need --template '
              f'(or import with --save-urdf FILE)', file=sys.stderr)
    return 0


def cmd_export(args) -> int:
    if args.format == 'ur-kinematics':
        return _export_ur(args)
    if args.hash is not None:
        raise UsageError('--hash belongs to --format ur-kinematics')
    from ..model.urdf import DEFAULT_BALL_FRAME, export_urdf, template_path
    data, model, _, geometry = _export_models(args.result)
    if args.template:
        tpath = Path(args.template)
    else:
        tpath = template_path(model, args.result)
        if tpath is not None and (str(tpath).startswith('topic:') or str(tpath) == '<stdin>'):
            raise UsageError(f'the URDF of model {model.name!r} came from {tpath}: give '
                             f'--template FILE')
    from . import check_outputs            # never over the URDF it starts from
    check_outputs([('--out', args.out)], [args.result, tpath])
    template = None
    if tpath is not None:
        if not tpath.is_file():
            raise UsageError(f'template URDF not found: {tpath}'
                             + ('' if args.template else ' (the model\'s urdf.source; '
                                'give --template FILE)'))
        template = tpath.read_bytes()
    frame = None if args.no_ball_frame else (args.ball_frame or DEFAULT_BALL_FRAME)
    urdf = export_urdf(model, template, frame, template_source=str(tpath), as_bytes=True)
    _write(args.out, urdf)
    if args.out != '-':
        what = f'template {tpath}' if template is not None else 'a kinematic URDF'
        print(f'{args.out}: calibrated URDF of {model.name} ({what}'
              + (f', ball frame {frame}' if frame else '') + ')', file=sys.stderr)
    _geometry_note(data, geometry, model)
    return 0


def _export_models(path: str):
    """Return (the file's dict, calibrated, nominal, geometry_only or None) to export."""
    from ..errors import ModelError
    from ..output.result import exported_models
    from ..yamlfile import read_yaml
    data = read_yaml(path, 'result file', ModelError)
    if isinstance(data, dict) and 'rvcal_result' in data and \
            not isinstance(data.get('model'), dict):
        raise UsageError(f'{path}: a result file without its model')
    return (data, *exported_models(data, str(path)))


def _geometry_note(data, geometry, model, target: str = 'a URDF') -> None:
    """Say what an export of a model that bends wrote, beside the full model's figures."""
    from ..output.result import geometry_line
    if geometry is not None:
        print(f'note: {geometry_line(data, geometry, target)}', file=sys.stderr)
        return
    bent = model.bends
    if bent:            # a model file (no fit): its geometry as it is
        print(f'note: the exported file has no compliance: the {len(bent)} joint '
              f'compliances under gravity of the model file ({", ".join(bent)}) are left '
              'out', file=sys.stderr)


def _write(out: str, data: bytes) -> None:
    if out == '-':
        sys.stdout.buffer.write(data)
        sys.stdout.flush()
    else:
        write_atomic(out, data)


def _export_ur(args) -> int:
    """``--format ur-kinematics``: ur_description's kinematics_params file."""
    from ..output.ur_kinematics import ur_kinematics, ur_kinematics_yaml
    for flag, given in (('--template', args.template), ('--ball-frame', args.ball_frame),
                        ('--no-ball-frame', args.no_ball_frame)):
        if given:
            raise UsageError(f'{flag} belongs to --format urdf (the ur-kinematics file '
                             f'has no template and no ball frame)')
    from . import check_outputs
    check_outputs([('--out', args.out)], [args.result])
    data, calibrated, nominal, geometry = _export_models(args.result)
    kin = ur_kinematics(calibrated, nominal, args.hash)
    _write(args.out, ur_kinematics_yaml(kin, str(args.result)).encode('utf-8'))
    if args.out != '-':
        print(f'{args.out}: ur_description kinematics of {calibrated.name} (hash {kin.hash}); '
              f'ball centre in {kin.tip_link}: '
              f'{", ".join(f"{x:.3f}" for x in kin.ball_mm)} mm', file=sys.stderr)
        for note in kin.notes:
            print(f'note: {note}', file=sys.stderr)
    _geometry_note(data, geometry, calibrated, 'the ur-kinematics file')
    return 0
