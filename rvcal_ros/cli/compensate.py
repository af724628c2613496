r"""
``rvcal compensate``: joint targets planned with the nominal model, corrected.

    rvcal compensate result.yaml --targets program.yaml --out corrected.yaml
    rvcal compensate result.yaml --targets program.csv --out corrected.csv --tcp 0,0,150

For a controller that keeps its own nominal kinematics. Bad input (a missing joint, a
cell that is not a number, a target that cannot be compensated within tolerance: all
named) is one line and exit 2, and nothing is written.
"""
from __future__ import annotations

import math
import sys

from ..compensation.solve import MAX_CORRECTION_DEG, TOLERANCE_DEG, TOLERANCE_MM
from ..errors import CompensationError


def register(subparsers) -> None:
    c = subparsers.add_parser(
        'compensate', help='correct joint targets planned with the nominal model',
        description='For each target (joint values planned with the nominal model), find '
                    'the joints that put the calibrated arm\'s tool where the nominal model '
                    'says the target is: the position, and the orientation as far as the '
                    'joints determine it (damped least squares within the joint limits). '
                    'Writes the corrected joints and the corrected Cartesian target (the '
                    'nominal forward kinematics of the corrected joints) for a controller '
                    'that does its own IK. Refuses, naming them, targets that cannot be '
                    'compensated within tolerance.')
    c.add_argument('result', help='result YAML of a calibration (rvcal calibrate --out)')
    c.add_argument('--targets', required=True, metavar='FILE',
                   help='.yaml (list of {joint: deg}, mm for prismatic; optional name) or '
                        '.csv (header of joint names, rad / m; optional name column)')
    c.add_argument('--out', required=True, metavar='FILE',
                   help='.yaml (mm, deg) or .csv (rad, m) of the corrected targets')
    c.add_argument('--tcp', metavar='X,Y,Z',
                   help='tool point in the tip frame, mm (default: the calibration\'s ball '
                        'centre)')
    c.add_argument('--position-only', action='store_true',
                   help='match the tool point only, not the tip frame\'s orientation')
    c.add_argument('--tolerance-mm', type=float, default=TOLERANCE_MM,
                   help='position error allowed after compensation (default %(default)s)')
    c.add_argument('--tolerance-deg', type=float, default=TOLERANCE_DEG,
                   help='orientation error allowed, arms of six or more joints (default '
                        '%(default)s)')
    c.add_argument('--max-correction-deg', type=float, default=MAX_CORRECTION_DEG,
                   help='refuse a target whose correction is larger, deg (mm for a prismatic '
                        'joint; default %(default)s)')
    c.add_argument('--against', choices=('nominal', 'geometry-only'), default='nominal',
                   help='what the targets were planned with: the nominal model (default; a '
                        'controller with its own kinematics), or geometry-only: the '
                        'exported URDF of a model with compliance (rvcal export), the '
                        'compliance then the only correction')
    c.set_defaults(func=cmd_compensate)


def parse_tcp(text: str | None):
    """Return the --tcp triple (mm), or None for the ball centre."""
    if text is None:
        return None
    try:
        vals = [float(x) for x in text.replace(',', ' ').split()]
    except ValueError:
        vals = []
    if len(vals) != 3 or not all(map(math.isfinite, vals)):
        raise CompensationError(f'--tcp must be three numbers X,Y,Z (mm), got {text!r}')
    return vals


def _rms(x) -> float:
    return float((x ** 2).mean() ** 0.5)


def geometry_reference(data: dict, source: str):
    """
    Return the exported geometry-only calibration as the full model's layout (no bend).

    What targets planned with ``rvcal export``'s file of a model with compliance assume:
    the full calibrated model with the geometry-only fit's values and every compliance 0.
    """
    from ..output.result import exported_models, result_models
    calibrated, _ = result_models(data, source)
    geo, _, section = exported_models(data, source)
    if section is None:
        raise CompensationError(f'{source}: --against geometry-only is for a calibration '
                                'with compliance (its geometry_only fit); this one has none')
    values = {n: geo.get(n) for n in geo.layout.names if n in calibrated.layout}
    values.update({n: 0.0 for n in calibrated.compliance_names})
    return calibrated.with_values(values, name=f'{calibrated.name}_geometry_only')


def cmd_compensate(args) -> int:
    from ..compensation import compensate
    from ..compensation.targets import corrected_text, file_kind, read_targets
    from ..errors import ModelError
    from ..output.result import result_models
    from ..yamlfile import read_yaml
    from .urdf import write_atomic
    file_kind(args.out, '--out')                  # refused before any work
    from . import check_outputs
    check_outputs([('--out', args.out)], [args.result, args.targets])
    data = read_yaml(args.result, 'result file', ModelError)
    if not isinstance(data, dict) or 'rvcal_result' not in data:
        raise CompensationError(f'{args.result} is not a calibration result (rvcal '
                                f'calibrate --out): a model file has nothing to compensate')
    calibrated, nominal = result_models(data, str(args.result))
    if args.against == 'geometry-only':
        nominal = geometry_reference(data, str(args.result))
    tcp = parse_tcp(args.tcp)
    names, q, ignored = read_targets(args.targets, calibrated)
    if ignored:
        print(f'{args.targets}: columns ignored: {", ".join(ignored)}', file=sys.stderr)
    comp = compensate(calibrated, nominal, q, tcp, orientation=not args.position_only,
                      tolerance_mm=args.tolerance_mm, tolerance_deg=args.tolerance_deg,
                      max_correction_deg=args.max_correction_deg)
    if comp.failed:
        raise CompensationError(comp.refusal(names) + '; nothing written')
    write_atomic(args.out, corrected_text(args.out, calibrated, comp, names,
                                          str(args.result), tcp))
    print(f'{args.out}: {len(names)} targets of {calibrated.name} compensated; predicted '
          f'tool position error {_rms(comp.nominal_error_mm):.3f} mm RMS '
          f'(max {comp.nominal_error_mm.max():.3f}) uncompensated, '
          f'{_rms(comp.error_mm):.2g} mm after; orientation '
          + ('matched' if comp.orientation else 'as far as the joints allow'
             if not args.position_only else 'not matched (--position-only)'),
          file=sys.stderr)
    return 0
