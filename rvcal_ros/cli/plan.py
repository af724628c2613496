"""`rvcal plan` and `rvcal report`: subcommands that rvcal_ros.cli registers."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from ..errors import ModelError, PlanInputError
from ..measurement import measurement_of
from ..model import load_model
from ..planning import posefiles
from ..yamlfile import read_yaml


# ----- argument parsing helpers -------------------------------------------------------------
def _float(text: str, what: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise PlanInputError(f'{what}: {text!r} is not a number') from None


def parse_range(text: str, what: str):
    """'lo:hi:count' -> (lo, hi, count); 'a,b,c' -> [a, b, c]; 'a' -> [a]."""
    text = text.strip()
    if ':' in text:
        parts = text.split(':')
        if len(parts) != 3:
            raise PlanInputError(f'{what}: expected lo:hi:count, got {text!r}')
        lo, hi = _float(parts[0], what), _float(parts[1], what)
        try:
            n = int(parts[2])
        except ValueError:
            raise PlanInputError(f'{what}: count must be an integer, got {parts[2]!r}') \
                from None
        if n < 1 or hi < lo:
            raise PlanInputError(f'{what}: need lo <= hi and count >= 1 in {text!r}')
        return (lo, hi, n)
    vals = [_float(t, what) for t in text.split(',') if t.strip()]
    if not vals:
        raise PlanInputError(f'{what}: empty')
    return vals


def parse_region(text: str):
    parts = text.split(',')
    if len(parts) != 3:
        raise PlanInputError('--pivot-region: expected X,Y,Z with each lo:hi:count or a '
                             f'value (e.g. 300:500:10,0,0:200:5), got {text!r}')
    return tuple(parse_range(p, f'--pivot-region {c}') for p, c in zip(parts, 'xyz'))


def load_holes(path: str) -> np.ndarray:
    p = Path(path)
    data = read_yaml(p, 'pivots file', PlanInputError)
    if isinstance(data, dict):
        data = data.get('holes', data.get('pivots'))
    if not isinstance(data, list) or not data:
        raise PlanInputError(f'{p}: expected a list of holes, [x, y, z] or {{x:, y:, z:}}')
    out = []
    for i, h in enumerate(data):
        if isinstance(h, dict):
            h = [h.get('x', 0.0), h.get('y', 0.0), h.get('z', 0.0)]
        if not isinstance(h, (list, tuple)) or len(h) != 3 or \
                not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in h):
            raise PlanInputError(f'{p}: hole {i} must be [x, y, z] numbers in mm')
        out.append([float(v) for v in h])
    return np.array(out)


def _progress(done: int, total: int) -> None:
    if done == total or done % max(total // 20, 1) == 0:
        print(f'\rplan: {done}/{total} placements', end='\n' if done == total else '',
              file=sys.stderr, flush=True)


# ----- rvcal plan ---------------------------------------------------------------------------
def _table(placements, joint_names, top: int) -> str:
    head = (f'{"rank":>4} {"bar mm":>8} {"pivot x":>8} {"y":>7} {"z":>7} {"T":>7} '
            f'{"max std":>9} {"cond":>8} {"dist mm":>8}  '
            + ' '.join(f'{j[:8]:>8}' for j in joint_names))
    lines = [
        'T: joint sweep, (sum over the joints of share**(1/n))**n with n = 2 (Moghaddam et '
        'al., eq. 13; higher is better); max std: the largest',
        'predicted 1-sigma of a free parameter (deg or mm) from --n-poses poses there; cond: '
        'condition number of that pose set;',
        'dist mm: predicted distance error between ball centres (1 sigma RMS, first order); '
        'then each joint\'s share of its range.',
        'Ranked by T; placements within 0.1 % of the best T count as a tie, won by the lower '
        'max std.', '', head, '-' * len(head)]
    for k, p in enumerate(placements[:top]):
        fr = p.coverage.fraction if p.coverage is not None else np.zeros(len(joint_names))
        lines.append(f'{k + 1:>4} {p.bar_length:8.2f} {p.pivot[0]:8.1f} {p.pivot[1]:7.1f} '
                     f'{p.pivot[2]:7.1f} {p.T:7.3f} {p.max_std:9.4g} '
                     f'{p.condition_number:8.3g} {p.distance_mm:8.3g}  '
                     + ' '.join(f'{100 * f:7.0f}%' for f in fr))
    return '\n'.join(lines)


def _std_table(p) -> str:
    lines = ['predicted std (Cramér-Rao, at the model noise) of the best placement:']
    lines += [f'  {k:24s} {v:.4g}' for k, v in p.std.items()]
    if p.held:
        lines.append(f'  held: {", ".join(p.held)}')
    return '\n'.join(lines)


def _plan_next(args, model, rng) -> int:
    from ..planning import plan
    from ..poses.setups import SessionPart, combine
    from . import load_one
    poses, rec, _ = load_one(args.next, model, args)     # a bag, .mcap or pose table
    captured = np.asarray(poses.q, dtype=float)
    combined = combine(model, [SessionPart(str(args.next), captured, rec)],
                       None, allow_missing=True)
    cand = plan.prepare_candidates(model, n=args.candidates, rng=rng)
    targets = plan.next_targets(model, captured, args.k, candidates=cand)
    units = model.joint_units
    unit = units[0] if len(set(units)) == 1 else 'deg; mm for a prismatic joint'
    if args.out:                        # the file first, then what it holds
        posefiles.write_pose_set(args.out, model, targets)
    print(f'{len(captured)} poses captured; next {len(targets)} targets ({unit}):')
    print('  ' + ' '.join(f'{j + (" mm" if u == "mm" and unit != "mm" else ""):>10}'
                          for j, u in zip(model.joint_names, units)))
    for t in targets:
        print('  ' + ' '.join(f'{v:10.2f}' for v in model.q_file(t)))
    print(f'uncovered reachable ranges ({unit}):')
    for jn, iv in zip(model.joint_names, plan.uncovered_ranges(model, captured, cand.q)):
        print(f'  {jn}: ' + (', '.join(f'[{a:.0f}, {b:.0f}]' for a, b in iv) or 'none'))
    _advice(args, model, combined, rng)
    return 0


def _advice(args, model, combined, rng) -> None:
    """Another pose here, or move the pivot? By the predicted distance accuracy."""
    from ..planning import placements
    region = parse_region(args.pivot_region) if args.pivot_region else None
    if args.pivots_file:
        region = load_holes(args.pivots_file)
    workspace = posefiles.read_workspace(args.workspace, model) if args.workspace else None
    used = [model.setup_names.index(n) for n in combined.model.setup_names]
    S = np.array([used[k] for k in combined.setup], dtype=int)
    try:
        adv = placements.advise_next(model, combined.q, S, k=args.k, region=region,
                                     bars=_bars_arg(args, model), workspace=workspace,
                                     rng=rng)
    except ModelError as exc:
        print(f'placement advice: none ({exc})')
        return
    print('placement advice (predicted distance error, first order, model noise):')
    print(f'  {adv.text()}')


def _say(text: str) -> None:
    print(f'plan: {text}', file=sys.stderr, flush=True)


def _bars_arg(args, model) -> dict | None:
    from ..planning import placements
    if not args.bars:
        return None
    spec = parse_range(args.bars, '--bars')
    lengths = np.linspace(spec[0], spec[1], spec[2]) if isinstance(spec, tuple) else spec
    if any(x <= 0 for x in lengths):
        raise PlanInputError('--bars: lengths must be positive')
    known = placements.model_bars(model)
    return {placements.bar_name(float(x), known): float(x) for x in lengths}


def _plan_setups(args, model, rng) -> int:
    from ..estimation.calibrate import cramer_rao_std
    from ..planning import placements, plan
    if args.setups < 1:
        raise PlanInputError('--setups must be at least 1')
    if not args.out:
        raise PlanInputError('--setups N needs --out PLAN.yaml (the model with the N setups)')
    k = 30 if args.poses is None else args.poses
    if k < 2:
        raise PlanInputError('--poses must be at least 2 per setup')
    region = parse_region(args.pivot_region) if args.pivot_region else None
    if args.pivots_file:
        region = load_holes(args.pivots_file)
    workspace = posefiles.read_workspace(args.workspace, model) if args.workspace else None
    res = placements.search_setups(model, args.setups, k, region=region,
                                   bars=_bars_arg(args, model), workspace=workspace,
                                   rng=rng, progress=_say)
    try:              # the placements' model: its rank, known now (nothing written)
        placements.check_pose_count(res.model, k)
    except ModelError as e:
        raise PlanInputError(str(e)) from None
    names = list(res.poses)
    q_all = np.concatenate([res.poses[n] for n in names])
    S = np.concatenate([np.full(len(res.poses[n]), i) for i, n in enumerate(names)])
    std = cramer_rao_std(res.model, q_all, setup=S)
    res.model.save(args.out)            # the files first, then the table
    if args.poses_out:
        posefiles.write_setup_poses(args.poses_out, model, res.poses)
    head = (f'{"setup":>6} {"pivot x":>8} {"y":>7} {"z":>7} {"bar":>8} {"mm":>7} '
            f'{"poses":>5} {"T":>6}  ' + ' '.join(f'{j[:7]:>7}' for j in model.joint_names))
    print(head)
    print('-' * len(head))
    for i, st in enumerate(res.per_setup):
        cov = plan.coverage(model, st['reachable'])
        T = plan.objective_from_fractions(cov.fraction)
        p = st['pivot']
        print(f'{st["name"]:>6} {p[0]:8.1f} {p[1]:7.1f} {p[2]:7.1f} {st["bar"]:>8} '
              f'{st["bar_length"]:7.1f} {len(res.poses[st["name"]]):5d} {T:6.3f}  '
              + ' '.join(f'{100 * f:6.0f}%' for f in cov.fraction))
    ws = ('your workspace' if res.workspace_source == 'user' else
          'what the candidate placements reach under the cups')
    print(f'predicted distance error (first order, 1 sigma, RMS over the pairs of '
          f'{res.workspace_poses} poses of {ws}): {res.predicted_rms_mm:.3g} mm '
          f'({res.random_rms_mm:.3g} mm with {k} random poses at the same placements)')
    if std:
        worst = max(std, key=std.get)
        print(f'predicted max std {std[worst]:.4g} ({worst}); {res.candidates} candidate '
              f'placements reach a closed loop')
    print(f'plan written to {args.out}')
    if args.poses_out:
        print(f'poses written to {args.poses_out}')
    return 0


def plan_handler(args) -> int:
    from ..planning import plan
    from ..output.report import write_coverage_plot
    from . import check_outputs
    check_outputs([('--out', args.out), ('--plot', args.plot),
                   ('--poses-out', args.poses_out)],
                  [args.model, args.next, args.workspace, args.pivots_file],
                  figures=('--plot',))
    model = load_model(args.model)
    rng = np.random.default_rng(args.seed)
    if args.verify:
        return _plan_verify(args, model, rng)
    if args.setups is not None:
        if args.next:
            raise PlanInputError('--setups and --next are separate questions: give one')
        return _plan_setups(args, model, rng)
    if args.poses_out:
        raise PlanInputError('--poses-out goes with --setups N')
    if args.next:
        return _plan_next(args, model, rng)
    if args.poses is not None:
        if args.poses < 1:
            raise PlanInputError('--poses must be at least 1')
        if not args.out:
            raise PlanInputError('--poses N needs --out POSES.yaml')
        from ..planning import placements
        workspace = posefiles.read_workspace(args.workspace, model) if args.workspace else None
        poses, pred, crit = placements.plan_poses(model, args.poses, rng,
                                                  n_candidate=args.candidates,
                                                  workspace=workspace)
        names = list(poses)
        q = np.concatenate([poses[n] for n in names])
        S = np.concatenate([np.full(len(poses[n]), k) for k, n in enumerate(names)])
        if model.n_setups > 1:
            posefiles.write_setup_poses(args.out, model, poses)
        else:
            posefiles.write_pose_set(args.out, model, q)
        cov = plan.coverage(model, q)
        if args.plot:
            write_coverage_plot(args.plot, cov, f'{model.name}: coverage of {len(q)} poses')
        per = f' ({args.poses} per setup)' if model.n_setups > 1 else ''
        print(f'wrote {len(q)} poses to {args.out}{per}')
        ws = 'your workspace' if workspace is not None else 'what the placement reaches' \
            if model.n_setups == 1 else 'what the placements reach'
        kind = measurement_of(model)
        over = 'the pairs of ' if kind.pairs else ''
        print(f'predicted {kind.quantity} error (first order, 1 sigma, RMS over {over}'
              f'{len(crit.q)} poses of {ws}): {pred:.3g} mm')
        std, cond, held = plan.evaluate_poses(model, q) if model.n_setups == 1 else \
            (plan.cramer_rao_std(model, q, setup=S), float('nan'), [])
        if std:
            print(f'predicted max std {max(std.values()):.4g}'
                  + (f', condition number {cond:.3g}' if np.isfinite(cond) else ''))
        return 0
    bars = parse_range(args.bars, '--bars') if args.bars else None
    if args.pivots_file:
        pivots = load_holes(args.pivots_file)
    elif args.pivot_region:
        pivots = parse_region(args.pivot_region)
    else:
        pivots = None
    res = plan.search_placements(model, bars=bars, pivots=pivots,
                                 n_candidates=args.samples, n_poses=args.n_poses, rng=rng,
                                 progress=_progress)
    best = res[0]
    if best.T > 0:                      # the files first, then the tables
        if args.out:
            best.apply(model).save(args.out)
        if args.plot:
            write_coverage_plot(args.plot, best.coverage,
                                f'{model.name}: bar {best.bar_length:.1f} mm, pivot '
                                f'({best.pivot[0]:.0f}, {best.pivot[1]:.0f}, '
                                f'{best.pivot[2]:.0f})')
    print(_table(res, model.joint_names, args.top))
    if best.T <= 0:
        raise PlanInputError('no placement in the search has a reachable closed loop')
    print(_std_table(best))
    if args.out:
        print(f'best placement written to {args.out}')
    return 0


# ----- rvcal report -------------------------------------------------------------------------
def _plan_verify(args, model, rng) -> int:
    """Propose a verify placement and poses that see what one ball-bar placement cannot."""
    from ..planning.verify import verify_placement
    from ..yamlfile import load_yaml
    if args.setups is not None or args.next:
        raise PlanInputError('--verify is a question of its own: without --setups or --next')
    if not args.out:
        raise PlanInputError('--verify needs --out POSES.yaml (the verify poses)')
    data = load_yaml(open(args.model).read())
    verdict = data.get('verdict') if isinstance(data, dict) else None
    blind = verdict.get('blind') if isinstance(verdict, dict) else None
    if not isinstance(blind, dict) or not blind.get('directions'):
        raise PlanInputError(f'{args.model}: not the result of a single ball-bar placement '
                             '(its verdict names no directions it cannot see): any poses '
                             'kept out of the fit verify it (recorder role verify)')
    k = args.poses if args.poses is not None else 20
    if k < 1:
        raise PlanInputError('--poses must be at least 1')
    pivots = load_holes(args.pivots_file) if args.pivots_file else (
        parse_region(args.pivot_region) if args.pivot_region else None)
    if isinstance(pivots, tuple):
        from ..planning.grid import pivot_grid
        pivots = pivot_grid(pivots)
    try:
        plan_ = verify_placement(model, blind['directions'], k, rng, pivots)
    except ValueError as e:
        raise PlanInputError(str(e)) from None
    posefiles.write_pose_set(args.out, model, plan_.q)
    p = plan_.pivot
    print(f'verify placement: the pivot at ({p[0]:.0f}, {p[1]:.0f}, {p[2]:.0f}) mm, bar '
          f'{plan_.bar:g} mm; {len(plan_.q)} poses written to {args.out}: their bars carry '
          f'{100 * plan_.seen:.0f} % of the directions one placement cannot see '
          + ', '.join('(' + ', '.join(f'{x:.2f}' for x in d) + ')' for d in blind['directions'])
          + '; capture them there as verify captures at a new pivot (rvcal param set '
          '/rvcal/recorder role verify, then setup verify: its first register_captures '
          'captures register the pivot, the next are judged)')
    return 0


def _targets(text):
    if text is None:
        return None
    if '=' not in text:
        return _float(text, '--target-std')
    out = {}
    for item in text.split(','):
        k, _, v = item.partition('=')
        out[k.strip()] = _float(v, f'--target-std {k}')
    return out


def report_handler(args) -> int:
    from ..output.report import load_result, write_report
    from . import check_outputs
    check_outputs([('--out', args.out)], [args.result, *args.session], figures=('--out',))
    data = load_result(args.result)
    q = None
    if args.session:                   # every session's poses, in the order given
        from ..model import model_from_dict
        from . import load_one
        model = model_from_dict(data['model'])
        parts = [np.asarray(load_one(path, model, args, split_verify=False)[0].q,
                            dtype=float).reshape(-1, model.n_joints) for path in args.session]
        q = np.concatenate(parts)
    if args.target_accuracy is not None and not args.target_accuracy > 0:
        raise PlanInputError('--target-accuracy must be positive (mm)')
    out = write_report(data, args.out, session_q=q, targets=_targets(args.target_std),
                       target_accuracy=args.target_accuracy)
    print(f'report written to {out}')
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        'plan', help='plan the placement, the poses, several placements, or the next poses',
        description='Search bar length and pivot position for the placement maximising the '
                    'joint-sweep objective T (how much of each joint\'s range the closed loop '
                    'lets the hand sweep: Moghaddam et al., eq. 13); or write N poses chosen '
                    'for the predicted distance accuracy at the model\'s placement (--poses N '
                    '--out POSES.yaml); or propose N placements and their poses '
                    'by the predicted distance accuracy (--setups N --out PLAN.yaml '
                    '[--poses-out POSES.yaml]); or propose the next poses of a session and '
                    'say whether moving the pivot would help more (--next SESSION).')
    p.add_argument('--model', required=True, help='model file (YAML)')
    p.add_argument('--bars', help='bar lengths, lo:hi:count (mm) or a list a,b,c '
                                  '(default 200:450:10)')
    p.add_argument('--pivot-region', help='pivot grid X,Y,Z, each lo:hi:count or a value, mm '
                                          '(default: pivot.x +-150 in 10, pivot.y, '
                                          'pivot.z -25..+175 in 5)')
    p.add_argument('--pivots-file', help='YAML list of threaded holes [x, y, z] (mm)')
    p.add_argument('--out', help='best placement as a model file; with --poses / --next, '
                                 'the pose set (YAML list of {joint: deg}, mm for a '
                                 'prismatic joint)')
    p.add_argument('--plot', help='PNG of the per-joint coverage against the limits')
    p.add_argument('--poses', type=int,
                   help='write N poses to --out, chosen (I-optimal) for the predicted '
                        'distance accuracy at the model\'s placement(s); with --setups: '
                        'poses per setup')
    p.add_argument('--next', metavar='SESSION', help='propose the next poses for a session '
                   '(a bag, .mcap or pose table .csv)')
    p.add_argument('--columns', metavar='NAME=COLUMN,...',
                   help='--next with a pose table: read the model\'s NAME (a joint, x, y, z, '
                        'distance, setup) from the table\'s COLUMN')
    p.add_argument('-k', type=int, default=5, help='how many next poses (default 5)')
    p.add_argument('--n-poses', type=int, default=50,
                   help='poses per placement for the predicted std (default 50)')
    p.add_argument('--samples', type=int, default=1500,
                   help='reachable sample per placement for T (default 1500)')
    p.add_argument('--candidates', type=int, default=5000,
                   help='candidate poses for --poses / --next (default 5000)')
    p.add_argument('--top', type=int, default=10, help='rows of the ranked table')
    p.add_argument('--setups', type=int, metavar='N',
                   help='propose N complementary placements (pivot positions and heights '
                        'on --pivot-region or --pivots-file, bar from --bars or the '
                        'model\'s) and --poses K poses at each (default 30), minimising '
                        'the predicted distance error; --out PLAN.yaml gets a model file '
                        'with the N setups')
    p.add_argument('--workspace', metavar='W.yaml',
                   help='your task poses (YAML list of {joint: deg}, mm: prismatic): the distance '
                        'accuracy predicted is judged over them (default: what the candidate '
                        'placements reach under the cups)')
    p.add_argument('--poses-out', metavar='POSES.yaml',
                   help='with --setups: each setup\'s poses, setup name -> list of '
                        '{joint: deg}')
    p.add_argument('--seed', type=int, default=0, help='random seed (default 0)')
    p.add_argument('--verify', action='store_true',
                   help='with --model RESULT.yaml of one ball-bar placement and --out '
                   'POSES.yaml: a verify placement (pivot) and --poses N (default 20) poses '
                   'whose bars see what that placement cannot (across its bar)')
    p.set_defaults(func=plan_handler)

    r = subparsers.add_parser('report', help='figure of a calibration result',
                              description='One PNG (or PDF) with residuals per pose, joint '
                                          'coverage, correlation matrix, std vs target and '
                                          'the predicted distance error per pose.')
    r.add_argument('result', help='RESULT.yaml written by rvcal calibrate')
    r.add_argument('session', nargs='*', metavar='SESSION',
                   help='sessions (bags, .mcap files or pose tables), for the coverage panel: '
                        'their poses together, as calibrate and verify take several')
    r.add_argument('--out', required=True, help='output figure (.png or .pdf)')
    r.add_argument('--target-std', help='one value, or name=value,... (default 0.02 deg, '
                                        '0.05 mm)')
    r.add_argument('--target-accuracy', type=float, metavar='MM',
                   help='target distance error for the predicted-accuracy panel (default: '
                        'the one the calibration was judged against)')
    r.set_defaults(func=report_handler)
