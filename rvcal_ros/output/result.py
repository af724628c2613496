"""The result file and the paper's Table 3 layout, from a CalibrationResult."""
from __future__ import annotations

import hashlib
import math
import re

import numpy as np

from ..estimation.calibrate import CalibrationResult
from ..model import ANGLE_FIELDS, INSTRUMENT_KEYS, Model, model_from_dict
from ..errors import ModelError, UrdfError
from ..model.urdf import DEFAULT_BALL_FRAME, export_urdf, template_path
from ..planning.plan import coverage
from ..yamlfile import dump_yaml

CORRELATION_REPORT = 0.9
DIGEST_DECIMALS = 9        # joint values rounded to 1e-9 rad (m) before a pose is digested
DIGEST_HEX = 12            # hex digits of a pose's digest kept


def pose_digests(q) -> list[str]:
    """
    Return each pose's digest: the first DIGEST_HEX hex digits of the SHA-256 of its joints.

    The joint values (rad, m) rounded to DIGEST_DECIMALS; the same pose read from a bag or
    its pose table gives the same digest. What ``rvcal verify`` tells fitted poses by.
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    out = []
    for row in np.round(q, DIGEST_DECIMALS) + 0.0:          # + 0.0: no negative zero
        out.append(hashlib.sha256(row.astype('<f8').tobytes()).hexdigest()[:DIGEST_HEX])
    return out


def _f(x: float, digits: int = 6) -> float:
    """Round a finite float for the file; NaN never reaches a result."""
    x = float(x)
    if not math.isfinite(x):
        raise ValueError('non-finite value in a calibration result')
    return float(round(x, digits))


def result_to_dict(res: CalibrationResult, q: np.ndarray | None = None, poses=None,
                   accuracy=None, verdict=None, sessions: list[dict] | None = None,
                   target_accuracy: float | None = None, baseline=None) -> dict:
    """
    Return the result file's content.

    ``poses`` (a :class:`rvcal_ros.poses.session.SessionPoses`, optional): pose indices become
    positions in the session's pose list (rows of q are its usable poses), and the poses
    skipped before calibrating are listed with their reason; per-pose residuals are then
    per pose-list position, null for a skipped pose. ``accuracy``: an
    :class:`~rvcal_ros.estimation.accuracy.Accuracy` (None: predicted here, over the
    captured poses; False: left out); ``verdict``: its
    :class:`~rvcal_ros.estimation.accuracy.Verdict` (None: judged against
    ``target_accuracy`` when one is given); ``sessions``: what each session gave;
    ``baseline``: the nominal robot's fit (:func:`rvcal_ros.estimation.calibrate.
    instrument_baseline`'s (model, rows)), written as ``baseline`` when given.

    The model records its ``measurement:`` (a fixed ball-bar's only when the model file
    gave it), per-pose residuals are the row itself (one row per pose) or the norm of a
    point's three rows (and ``after_rms_axis_mm`` its RMS per axis), and ``accuracy``
    carries the instrument's own keys (``distance_rms_mm`` or ``position_rms_mm``).
    """
    ident = res.ident
    idx = list(range(res.n_poses)) if poses is None else [int(i) for i in poses.indices]
    if len(idx) != res.n_poses:
        raise ValueError('poses.indices does not match the poses calibrated')
    total = res.n_poses if poses is None else int(poses.total)

    def per_pose(values, digits):
        out = [None] * total if poses is not None else [0.0] * res.n_poses
        for i, x in zip(idx, values):
            out[i] = _f(x, digits)
        return out
    params = {}
    priors = res.estimator.priors() if res.estimator is not None else {}
    for name in ident.free:
        entry = {'nominal': _f(res.nominal.get(name)),
                 'calibrated': _f(res.calibrated.get(name))}
        if name in res.std:
            entry['std'] = _f(res.std[name], 6)
            entry['status'] = 'estimated'
            if name in priors:
                entry['prior'] = _f(priors[name], 6)
        else:
            entry['status'] = 'held'
        params[name] = entry
    est = ident.estimated
    pairs = {}
    for i in range(len(est)):
        for j in range(i + 1, len(est)):
            rho = res.correlation[i, j]
            if abs(rho) > CORRELATION_REPORT:
                pairs[f'{est[i]}~{est[j]}'] = _f(rho, 4)
    cond = ident.condition_number
    out = {
        'rvcal_result': 1,
        'model': res.calibrated.to_dict(),
        'parameters': params,
        'identifiability': {
            'rank': int(ident.rank),
            'free': len(ident.free),
            'condition_number': _f(cond, 3) if math.isfinite(cond) else None,
            'held': list(ident.held),
            'unidentifiable': [dict(d) for d in ident.null_directions],
            'unidentifiable_labels': list(ident.labels),
            'correlations': pairs,
        },
        'poses': {'total': total, 'used': int(len(res.used)),
                  'rejected': [idx[r.index] for r in res.rejected]},
        'rejections': [{'index': idx[r.index], 'residual_mm': _f(r.residual_mm, 4),
                        'z': _f(r.z, 2)} for r in res.rejected],
        'residuals_mm': {
            'before_rms': _f(res.rms_before, 4),
            'after_rms': _f(res.rms_after, 5),
            'after_max': _f(res.max_after, 5),
            'leave_one_out_rms': _f(res.loo_rms_mm, 5),
            'before_per_pose': per_pose(res.residual_before, 5),
            'after_per_pose': per_pose(res.residual_after, 5),
        },
        'noise': {'sigma_scale': _f(res.sigma_scale, 4),
                  'noise_deg': _f(res.nominal.noise_deg, 6), **_instrument_noise(res)},
        **_fit_sections(res, idx),
        'correlation': {'names': list(est),
                        'matrix': [[_f(x, 4) for x in row] for row in res.correlation]},
        'solver': {'iterations': int(res.iterations), 'message': res.message},
    }
    if res.rows_after is not None and res.rows_after.shape[1] > 1:
        ra = res.rows_after[np.asarray(res.used)]
        out['residuals_mm']['after_rms_axis_mm'] = [_f(x, 5) for x in
                                                    np.sqrt(np.mean(ra ** 2, axis=0))]
    if baseline is not None:
        b_model, b_rows = baseline
        norms = np.linalg.norm(np.asarray(b_rows)[np.asarray(res.used)], axis=1)
        out['baseline'] = {
            'rms_mm': _f(float(np.sqrt(np.mean(norms ** 2))) if len(norms) else 0.0, 5),
            'parameters': {n: _f(b_model.get(n)) for n in res.nominal.free
                           if n in b_model.layout and b_model.layout.param(n).group in
                           ('pivot', 'bar', 'length0', 'frame')}}
    if poses is not None:
        out['poses']['skipped'] = [{'index': int(i), 'reason': str(why)}
                                   for i, why in poses.skipped_poses]
        if poses.damaged:
            out['poses']['damaged_chunks'] = [{'file': f, 'offset': int(off), 'reason': why}
                                              for f, off, why in poses.damaged]
        # offline sessions: files without a footer, gaps in an extracted stream, and
        # stretches left out because they crept
        for key in ('unfinished', 'gaps'):
            if getattr(poses, key, None):
                out['poses'][key] = [dict(e) for e in getattr(poses, key)]
        for key in ('moving', 'shortened'):
            if getattr(poses, key, 0):
                out['poses'][key] = int(getattr(poses, key))
    if q is not None:
        out['coverage'] = coverage(res.nominal, q).to_dict()   # min_deg (_mm), max_deg, fraction
        # the calibrated poses, by digest: rvcal verify refuses a session holding them
        out['poses']['digests'] = pose_digests(q)
    if res.nominal.n_setups > 1 and res.setup is not None:
        S = np.asarray(res.setup)
        used = np.zeros(len(S), dtype=bool)
        used[np.asarray(res.used)] = True
        out['setups'] = {name: {'poses': int(np.sum(S == k)),
                                'used': int(np.sum((S == k) & used))}
                         for k, name in enumerate(res.nominal.setup_names)}
    if sessions:
        out['sessions'] = [dict(p) for p in sessions]
    if accuracy is None:
        from ..estimation.accuracy import predict_accuracy
        accuracy = predict_accuracy(res)
    if accuracy is not False:
        acc = accuracy.to_dict()
        if len(accuracy.per_pose_mm):
            acc['per_pose_mm'] = [_f(x, 5) for x in accuracy.per_pose_mm]
        out['accuracy'] = acc
        if verdict is None and target_accuracy is not None:
            from ..estimation.accuracy import blind_spots, verdict as judge
            verdict = judge(accuracy, target_accuracy, blind=blind_spots(res))
    if verdict is not None:
        out['verdict'] = verdict.to_dict()
    return out


GEOMETRY_ABOUT = ('the geometry fitted without the compliance block, which a URDF and '
                  'ur_description\'s file cannot carry: what rvcal export writes; the rest '
                  '(the compliance under gravity) is the compensator\'s: rvcal compensate '
                  '--against geometry-only with the full model above')


def geometry_section(res, why: str = '', accuracy=None, verified: dict | None = None) -> dict:
    """
    Return the result file's ``geometry_only`` section: a result of its own, or why not.

    ``res`` the geometry-only calibration (:func:`rvcal_ros.estimation.calibrate.
    geometry_fit`; None: refused, ``why`` says why); ``accuracy`` its predicted accuracy
    (None: over its captured poses); ``verified`` its figures on the verify captures.
    """
    if res is None:
        return {'about': GEOMETRY_ABOUT, 'refused': str(why)}
    out = {'about': GEOMETRY_ABOUT, **result_to_dict(res, accuracy=accuracy)}
    if verified is not None:
        out['verify'] = verified
    return out


def accuracy_figure(acc: dict | None) -> float | None:
    """Return a result's predicted RMS (of the point, or of the distance), or None."""
    if not isinstance(acc, dict):
        return None
    for key in ('position_rms_mm', 'distance_rms_mm'):
        if isinstance(acc.get(key), (int, float)):
            return float(acc[key])
    return None


def geometry_line(full: dict, geo: dict, target: str = 'a URDF') -> str:
    """
    Return one line with the geometry-only calibration's figures beside the full model's.

    ``full`` a result file's dict (a model with compliance), ``geo`` its ``geometry_only``.
    """
    if 'refused' in geo:
        return f'geometry only (for rvcal export): refused: {geo["refused"]}'

    def figs(d):
        parts = []
        acc = accuracy_figure(d.get('accuracy'))
        if acc is not None:
            parts.append(f'predicted {acc:.3g} mm')
        loo = (d.get('residuals_mm') or {}).get('leave_one_out_rms')
        if loo is not None:
            parts.append(f'leave-one-out {loo:.3g} mm')
        ver = d.get('verify') or {}
        if ver.get('poses') and ver.get('rms_mm') is not None:
            parts.append(f'verify captures {ver["rms_mm"]:.3g} mm')
        return ', '.join(parts) or 'no figures'
    joints = ((full.get('model') or {}).get('compliance') or {}).get('joints')
    bent = ', '.join(j for j, c in joints.items() if c) if isinstance(joints, dict) else ''
    return (f'geometry only (what rvcal export writes: {target} carries no compliance): '
            f'{figs(geo)}; the full model with the compliance of {bent or "its joints"}: '
            f'{figs(full)}; the rest: rvcal compensate RESULT --against geometry-only, for '
            'targets planned with the exported file')


def result_yaml(res: CalibrationResult, q: np.ndarray | None = None, poses=None,
                **kw) -> str:
    """Return the result file's YAML (keywords as :func:`result_to_dict`)."""
    return dump_yaml(result_to_dict(res, q, poses, **kw), sort_keys=False,
                     default_flow_style=None, width=100)


HELD_ROWS = 5          # the summary's table lists held parameters when there are this few
ACT_ON_LINES = 5       # null directions named one by one in the summary, at most


def format_table(res: CalibrationResult, truth: Model | None = None, poses=None,
                 accuracy=None, verdict=None, verbose: bool = False) -> str:
    """
    Format the summary of a calibration (see :func:`format_result`).

    ``poses`` as in :func:`result_to_dict`. A truth is compared in the fit's gauge
    (:func:`rvcal_ros.estimation.calibrate.truth_in_gauge`), and the table says so.
    """
    note = None
    if truth is not None:
        from ..estimation.calibrate import truth_in_gauge
        truth, n = truth_in_gauge(res, truth)
        if n:
            note = (f'(true: the truth in the fit\'s gauge: its {n} held parameter'
                    f'{"s" if n > 1 else ""} set to the fit\'s, the rest refitted to its own '
                    'noiseless measurements on a sound pose set; a difference the '
                    'instrument cannot see is no error)')
    return format_result(result_to_dict(res, poses=poses, accuracy=accuracy,
                                        verdict=verdict), truth, verbose=verbose,
                         truth_note=note)


def _fit_sections(res: CalibrationResult, idx=None) -> dict:
    """Return the goodness of fit, the estimator and the outlier test for the result."""
    out = {}
    if res.fit is not None:
        out['fit'] = res.fit.to_dict()
    est = res.estimator
    if est is not None and (est.has_priors or res.selection is not None):
        out['estimation'] = {'method': 'MAP' if est.has_priors else 'maximum likelihood',
                             'prior_scale': _f(est.prior_scale, 4),
                             'priors': len(est.priors())}
    if res.selection is not None:
        out['selection'] = res.selection
    if res.outliers:
        o = dict(res.outliers)
        if o.get('misfit') and idx is not None:         # pose-list indices, as rejected
            o['misfit'] = [dict(g, poses=[idx[i] for i in g['poses']]) for g in o['misfit']]
        if o.get('misfit_together') and idx is not None:
            o['misfit_together'] = dict(o['misfit_together'], poses=[
                idx[i] for i in o['misfit_together']['poses']])
        if isinstance(o.get('cross_validation'), dict) and idx is not None and \
                'isolated' in o['cross_validation']:
            o['cross_validation'] = dict(o['cross_validation'], isolated=[
                idx[i] for i in o['cross_validation']['isolated']])
        out['outlier_test'] = {k: (o[k] if not isinstance(o[k], float) else _f(o[k], 4))
                               for k in o}
    return out


def _instrument_noise(res: CalibrationResult) -> dict:
    """Return the instrument's own noise for the result's ``noise`` (none for a plain bar)."""
    spec = res.nominal.measurement
    if not INSTRUMENT_KEYS[spec.type].needs_sigma and not spec.sigma_mm:
        return {}
    return {'sigma_mm': _f(spec.sigma_mm, 6)}


def _fit_line(result: dict) -> str | None:
    """Return the summary's line on a fit the noise model does not explain, or None."""
    fit = result.get('fit')
    if not isinstance(fit, dict) or fit.get('noise_model') in (None, 'consistent'):
        return None
    from ..estimation.estimator import NoiseFit
    c = fit.get('chi2_dof') or 0.0
    dof = fit.get('dof') or 0.0
    nf = NoiseFit(c * dof, dof, 0, fit['noise_model'], fit.get('scale') or 1.0,
                  fit.get('unexplained_rms_mm') or 0.0, fit.get('chi2_dof_0_1') or 0.0,
                  fit.get('chi2_dof_99') or 0.0)
    acc = result.get('accuracy') or {}
    k = len((result.get('residuals_mm') or {}).get('after_rms_axis_mm') or [0])
    return nf.summary_line('position' if 'position_rms_mm' in acc else 'distance', k)


def accuracy_line(acc: dict) -> str:
    """Return the summary's line for a result file's ``accuracy`` section."""
    how = {'linear': 'first order', 'bootstrap': 'parametric bootstrap'}.get(
        acc.get('method'), str(acc.get('method')))
    if acc.get('method') == 'bootstrap' and 'linear_rms_mm' in acc:
        how += f'; first order says {acc["linear_rms_mm"]:.3g} mm'
    bound = 'at least ' if acc.get('reliable') is False else ''
    if acc.get('widening') == 'student_t':
        how += (f'; widened x{acc.get("widen_factor", 1):.3g} by Student t, the scale '
                f'estimated from {acc.get("scale_dof") or 0:.0f} residual degrees of freedom')
    elif acc.get('widening') == 'withheld':
        how += (f'; unbounded: {acc.get("scale_dof") or 0:.1f} residual degrees of freedom '
                f'are too few to estimate the scale')
    if acc.get('floor_mm'):
        how += f'; {acc["floor_mm"]:.3g} mm unexplained part included'
    if acc.get('upper_mm') is not None and acc.get('widening') != 'withheld':
        how += (f'; {100 * acc.get("confidence", 0.95):.0f} % upper bound '
                f'{acc["upper_mm"]:.3g} mm')
    if 'position_rms_mm' in acc:
        return (f'predicted position error (1 sigma, of the measured point): {bound}'
                f'{acc["position_rms_mm"]:.3g} mm RMS, {acc["position_p95_mm"]:.3g} mm p95 '
                f'over {acc["poses"]} {acc.get("source", "captured")} poses ({how})')
    return (f'predicted distance error (1 sigma, ball centre to ball centre): {bound}'
            f'{acc["distance_rms_mm"]:.3g} mm RMS, {acc["distance_p95_mm"]:.3g} mm p95 over '
            f'{acc.get("pairs", "?")} pairs of {acc["poses"]} {acc.get("source", "captured")} '
            f'poses ({how})')


def _name_pattern(names) -> re.Pattern | None:
    """Match any of ``names`` as a whole name (not inside a longer one), longest first."""
    names = sorted({n for n in names if n}, key=len, reverse=True)
    if not names:
        return None
    return re.compile(r'(?<![\w.-])(' + '|'.join(map(re.escape, names)) + r')(?![\w-])')


def null_direction_kinds(labels: list[str], joints, parameters) -> list[tuple[str, int]]:
    """
    Group null-direction labels by kind: [(kind, count)], the largest group first.

    The kind of a label is its text with the joint and parameter names in it replaced by
    ``<joint>`` and ``<parameter>``, so labels that differ only by the names they mention
    group together whatever the identifiability module calls them; a group whose labels
    are all the same text keeps that text.
    """
    params = _name_pattern(parameters)
    joint = _name_pattern(joints)
    groups: dict[str, list[str]] = {}
    for label in labels:
        kind = params.sub('<parameter>', label) if params is not None else label
        kind = joint.sub('<joint>', kind) if joint is not None else kind
        groups.setdefault(kind, []).append(label)
    out = [(members[0] if len(set(members)) == 1 else kind, len(members))
           for kind, members in groups.items()]
    order = {k: i for i, (k, _) in enumerate(out)}
    return sorted(out, key=lambda kc: (-kc[1], order[kc[0]]))


def _combo(d: dict) -> str:
    return ' '.join(f'{v:+.4g}*{k}' for k, v in d.items())


def _identifiability_lines(result: dict, verbose: bool) -> list[str]:
    """Rank, then the null directions by kind with a count, and the ones to act on."""
    ident = result['identifiability']
    cond = ident.get('condition_number')
    lines = [f'identifiability: rank {ident["rank"]} of {ident["free"]}'
             + (f', condition number {cond:.1f}' if cond is not None else '')]
    directions = list(ident.get('unidentifiable') or [])
    labels = list(ident.get('unidentifiable_labels') or [])
    labels += ['parameters not separable'] * (len(directions) - len(labels))
    held = list(ident.get('held') or [])
    if not directions:
        return lines
    model = result.get('model') if isinstance(result.get('model'), dict) else {}
    joints = [j.get('name') for j in model.get('joints', []) if isinstance(j, dict)]
    auto = model.get('free') == 'auto'
    n = len(directions)
    lines.append(f'  {n} combination{"s" if n > 1 else ""} the measurements cannot see '
                 '(one parameter of each held at nominal):')
    for kind, count in null_direction_kinds(labels, joints, result['parameters']):
        lines.append(f'    {kind}: {count}')
    if auto:
        lines.append('  act on: nothing (free: auto chose what to hold; the calibrated model '
                     'reproduces the estimated kinematics whatever was held)')
    else:
        lines.append('  act on: your free list asks for these; drop the held parameter from '
                     'free, or give the one you know best an uncertainty (it is then held):')
        for k, (label, d) in enumerate(zip(labels, directions)):
            if k == ACT_ON_LINES and not verbose:
                lines.append(f'    ... and {n - k} more')
                break
            what = ', '.join(d)
            lines.append(f'    {label} ({what})'
                         + (f': held {held[k]}' if k < len(held) else ''))
    if verbose:
        for label, d in zip(labels, directions):
            lines.append(f'  not separable: {label}: {_combo(d)}')
        lines.append(f'  held at nominal: {", ".join(held)}')
    else:
        lines.append('  (every combination and what was held: the result file\'s '
                     'identifiability section, or --verbose)')
    return lines


def format_result(result: dict, truth: Model | None = None, verbose: bool = False,
                  truth_note: str | None = None) -> str:
    """
    Format a result file's dict as the summary a technician reads.

    First the figures that decide (residual RMS, predicted distance error, verdict, poses
    used); then the paper's Table 3 layout (nominal, calibrated, change, std, and the
    truth when known) of the estimated parameters, with the held ones when there are at
    most :data:`HELD_ROWS` (every one with ``verbose``); then identifiability: the rank,
    the null directions grouped by kind with a count, and the ones the user can act on.
    ``verbose`` adds each null direction as a combination and the held list.
    """
    poses, res = result['poses'], result['residuals_mm']
    loo = res.get('leave_one_out_rms')
    lines = [f'residual RMS: {res["before_rms"]:.3f} mm before, {res["after_rms"]:.4f} '
             f'mm after (max {res["after_max"]:.4f}'
             + (f', leave-one-out {loo:.4f})' if loo is not None else ')')]
    if isinstance(result.get('accuracy'), dict):
        lines.append(accuracy_line(result['accuracy']))
    if isinstance(result.get('verdict'), dict) and result['verdict'].get('line'):
        lines.append(f'verdict: {result["verdict"]["line"]}')    # line 3: in words
    fit_line = _fit_line(result)
    if fit_line:
        lines.append(fit_line)
    sel = result.get('selection')
    if isinstance(sel, dict) and sel.get('method') == 'cross-validation':
        ch = sel.get('chosen', {})
        best = next((c for c in sel.get('candidates', []) if c.get('prior_scale') ==
                     ch.get('prior_scale') and c.get('compliance') == ch.get('compliance')), {})
        lines.append(f'model selection ({sel.get("folds")}-fold cross-validation): prior scale '
                     f'{ch.get("prior_scale"):g}'
                     + (', compliance estimated' if ch.get('compliance') else '')
                     + (f' (held-out RMS {best["cv_rms_mm"]:.3g} mm)'
                        if best.get('cv_rms_mm') is not None else ''))
    test = result.get('outlier_test')
    if isinstance(test, dict) and not test.get('active') and test.get('why'):
        lines.append(f'outlier test off: {test["why"]}')
    if isinstance(test, dict):
        from ..estimation.misfit import decision_line, misfit_line, together_line
        lines += [misfit_line(g) for g in test.get('misfit') or []]
        if together_line(test):
            lines.append(together_line(test))
        if decision_line(test):
            lines.append(decision_line(test))
    rejections = result.get('rejections') or [{'index': i} for i in poses['rejected']]
    rej = ', '.join(f'{r["index"]}' + (f' ({r["residual_mm"]:+.2f} mm)'
                                       if 'residual_mm' in r else '') for r in rejections)
    skipped = ', '.join(f'{s["index"]} ({s["reason"]})' for s in poses.get('skipped') or [])
    lines.append(f'poses: {poses["used"]} of {poses["total"]} used'
                 + (f', rejected {rej}' if rej else '')
                 + (f', skipped {skipped}' if skipped else ''))
    if isinstance(result.get('setups'), dict):
        lines.append('setups: ' + ', '.join(f'{k} {v.get("used", "?")}/{v.get("poses", "?")}'
                                            for k, v in result['setups'].items()))

    held = [name for name, e in result['parameters'].items() if e.get('status') != 'estimated']
    show_held = verbose or len(held) <= HELD_ROWS
    rows = [(name, e) for name, e in result['parameters'].items()
            if show_held or e.get('status') == 'estimated']

    def label(name):
        field = name.rsplit(".", 1)[-1]
        unit = ('deg/Nm' if field == 'compliance' else 'deg/m2' if field == 'bending' else
                'deg' if field in ANGLE_FIELDS else 'mm')
        return f'{name} [{unit}]'
    w = max([28] + [len(label(n)) + 2 for n, _ in rows])
    head = f'{"parameter":<{w}}{"nominal":>11}{"calibrated":>12}{"change":>10}{"std":>9}'
    if truth is not None:
        head += f'{"true":>11}{"error":>9}'
    lines += ['', head, '-' * len(head)]
    for name, e in rows:
        nom, cal = e['nominal'], e['calibrated']
        row = f'{label(name):<{w}}{nom:>11.3f}{cal:>12.3f}{cal - nom:>+10.3f}'
        row += f'{e["std"]:>9.4f}' if e.get('status') == 'estimated' else f'{"held":>9}'
        if truth is not None and name in truth.layout:
            t = truth.get(name)
            row += f'{t:>11.3f}{cal - t:>+9.4f}'
        elif truth is not None:
            row += f'{"-":>11}{"-":>9}'
        lines.append(row)
    if not show_held:
        lines.append(f'({len(held)} more free parameters held at nominal: not listed; '
                     '--verbose or the result file)')
    if truth_note:
        lines.append(truth_note)
    lines += [''] + _identifiability_lines(result, verbose)
    return '\n'.join(lines)


def plot_residuals(res: CalibrationResult, path: str, indices=None) -> None:
    """
    Plot the residuals before/after per pose to a PNG, rejected poses marked.

    ``indices``: the pose-list index of each pose calibrated (default 0..N-1).
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    idx = np.arange(res.n_poses) if indices is None else np.asarray(indices)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    a1.bar(idx, res.residual_before, color='0.6')
    a1.set_ylabel('before [mm]')
    a1.set_title(f'{res.nominal.name}: loop residual per pose')
    a2.bar(idx, res.residual_after * 1000.0, color='tab:blue', label='used')
    rej = [r.index for r in res.rejected]
    if rej:
        a2.bar(idx[rej], res.residual_after[rej] * 1000.0, color='tab:red', label='rejected')
        lim = 5 * max(float(np.max(np.abs(res.residual_after[res.used]))) * 1000, 1e-3)
        a2.set_ylim(-lim, lim)
    a2.set_ylabel('after [µm]')
    a2.set_xlabel('pose index')
    a2.legend(loc='upper right')
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def result_models(data, source: str = '<result>') -> tuple[Model, Model]:
    """
    Return (calibrated, nominal) models of a result file's dict (or of a model file's).

    The calibrated model is the result's ``model``; the nominal one is it with every
    free parameter set back to its ``parameters.<name>.nominal`` (held and fixed
    parameters are the same in both). A model file is its own nominal.
    """
    if not isinstance(data, dict):
        raise ModelError(f'{source}: not a result or model file (a YAML mapping expected)')
    if 'rvcal_result' not in data:
        model = model_from_dict(data, source)
        return model, model
    if not isinstance(data.get('model'), dict):
        raise ModelError(f'{source}: a result file without its model')
    calibrated = model_from_dict(data['model'], source)
    params = data.get('parameters') or {}
    if not isinstance(params, dict):
        raise ModelError(f'{source}: parameters must be a mapping name: {{nominal, ...}}')
    nominal = {}
    for name, entry in params.items():
        if name not in calibrated.layout:
            raise ModelError(f'{source}: parameters.{name} is not a parameter of model '
                             f'{calibrated.name!r}')
        value = entry.get('nominal') if isinstance(entry, dict) else None
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                not math.isfinite(value):
            raise ModelError(f'{source}: parameters.{name}.nominal must be a number, got '
                             f'{value!r}')
        nominal[name] = float(value)
    return calibrated, calibrated.with_values(nominal, name=calibrated.name)


def exported_models(data, source: str = '<result>') -> tuple[Model, Model, dict | None]:
    """
    Return (calibrated, nominal, geometry_only section or None): what an export writes.

    A result whose model bends (calibrated compliances not zero) exports its
    ``geometry_only`` calibration, the geometry fitted without the compliance block:
    the full model's geometry was fitted together with the compliance and does not stand
    alone. Refused (ModelError, one line) when the file has no such fit, or it was
    refused. A model file, and a result that does not bend, export as they are.
    """
    calibrated, nominal = result_models(data, source)
    bent = calibrated.bends
    if not bent or 'rvcal_result' not in data:
        return calibrated, nominal, None
    geo = data.get('geometry_only')
    what = (f'the calibrated model has a compliance block ({", ".join(bent)}) that the '
            'exported file cannot carry')
    if not isinstance(geo, dict):
        raise ModelError(f'{source}: {what}, and the result file holds no geometry-only '
                         'calibration (written by an older rvcal): run rvcal calibrate '
                         'again to export it')
    if 'refused' in geo:
        raise ModelError(f'{source}: {what}, and the geometry-only calibration was '
                         f'refused: {geo["refused"]}')
    gc, gn = result_models(geo, f'{source} (geometry_only)')
    return gc, gn, geo


def calibrated_urdf(result, template=None, ball_frame: str | None = DEFAULT_BALL_FRAME,
                    template_source: str = '<template>') -> str:
    """
    Return the calibrated URDF of a calibration.

    ``result`` is a CalibrationResult, a result file's dict (what /rvcal/calibration
    carries, parsed: of a model that bends, its ``geometry_only`` calibration) or a
    Model. ``template``: the URDF text (for a node: what
    /robot_description carried); None for a urdf model reads its ``urdf.source`` file,
    and gives a kinematic URDF for a dh/mdh one.
    """
    if isinstance(result, Model):
        model = result
    elif isinstance(result, dict) and 'rvcal_result' in result:
        # a model that bends: its geometry-only calibration (rvcal export's choice)
        model = exported_models(result, 'calibration result')[0]
    elif isinstance(result, dict):
        model = model_from_dict(result, 'calibration result')
    else:
        model = result.calibrated
        if model.bends:
            raise UrdfError(f'model {model.name!r} bends (compliance {", ".join(model.bends)})'
                            ': a URDF carries its geometry-only calibration (geometry_fit)')
    if template is None and model.convention == 'urdf':
        src = template_path(model)
        if src is None or not src.is_file():
            raise UrdfError(f'model {model.name!r}: its URDF ({src}) is not a file: give '
                            f'the template')
        template, template_source = src.read_bytes(), str(src)
    return export_urdf(model, template, ball_frame, template_source)
