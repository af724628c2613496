"""
The calibrator's live picture as values and text (ROS-free; the node wraps it).

:func:`status_values` computes what the poses captured so far give (joint ranges,
predicted std, readiness, the planner's next target and uncovered ranges: joint values
in file units, deg or mm for a prismatic joint); :func:`status_text` says it in the
status line and key/value pairs the calibrator publishes on ``status`` and
``/diagnostics``.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..estimation.accuracy import design_accuracy
from ..estimation.calibrate import cramer_rao_std
from ..estimation.identifiability import analyse
from ..estimation.verify import verify_line
from ..model import Model
from ..bag.book import PoseList
from ..planning.verify import guidance_text
from ..poses.setups import default_register

LISTED_SKIPPED = 10                # skipped poses named in the status


class StatusText(NamedTuple):
    """The status as the calibrator says it: ready or not, one line, key/value pairs."""

    ready: bool
    message: str
    values: list                   # [(key, value text)]


def status_values(model: Model, q: np.ndarray, estimated: list[str],
                  targets: dict[str, float], min_poses: int,
                  reachable: np.ndarray | None = None, plan=None,
                  candidates=None, setup: np.ndarray | None = None,
                  target_accuracy: float | None = None) -> dict:
    """
    Return the live picture as a dict (the status message is built from it).

    ``setup``: (N,) setup of each pose (None: one placement); ``target_accuracy`` (mm):
    ready also needs the predicted distance error (first order, at the model's noise)
    within it.
    """
    n = len(q)
    S = np.zeros(n, dtype=int) if setup is None else np.asarray(setup, dtype=int)
    out = {'poses': n, 'min_poses': min_poses, 'ranges': {}, 'std': {}, 'ready': False,
           'next_target': None, 'uncovered': None, 'accuracy_mm': None,
           'setup_poses': {name: int(np.sum(S == k))
                           for k, name in enumerate(model.setup_names)}}
    values = model.q_file(q) if n else None          # deg; mm for a prismatic joint
    for j, name in enumerate(model.joint_names):
        out['ranges'][name] = ((float(values[:, j].min()),
                                float(values[:, j].max())) if n else None)
    std = {}
    if n >= min_poses and estimated:
        ident = analyse(model, q, setup=S)
        if ident.estimated == estimated:
            std = cramer_rao_std(model, q, estimated, setup=S)
            out['accuracy_mm'] = design_accuracy(model, q, estimated, S)
    out['std'] = {k: std.get(k) for k in model.free}
    out['ready'] = bool(std) and all(std[k] < targets[k] for k in estimated) and (
        target_accuracy is None or (out['accuracy_mm'] is not None
                                    and out['accuracy_mm'] <= target_accuracy))
    if plan is not None and model.n_setups == 1:   # the planner's candidates: one setup
        out['next_target'], out['uncovered'] = _plan_values(model, q, reachable, plan,
                                                            candidates)
    return out


def _plan_values(model, q, reachable, plan, candidates):
    """Best next target and per-joint uncovered ranges (deg; mm: prismatic), from the planner."""
    t = plan.next_targets(model, q, 1, np.random.default_rng(len(q)),
                          candidates=candidates if candidates is not None else reachable)
    t = np.asarray(t, dtype=float).reshape(-1, model.n_joints)
    target = [float(x) for x in model.q_file(t[0])] if len(t) else None
    uncovered = plan.uncovered_ranges(model, q, reachable) if reachable is not None else None
    return target, uncovered


def status_text(model: Model, values: dict, held: list[str],
                targets: dict[str, float], poses: PoseList | None = None,
                target_accuracy: float | None = None, last: dict | None = None
                ) -> StatusText:
    """
    Say the live picture: ready or not, one line, and the key/value pairs.

    ``values``: :func:`status_values`. ``last``: the last calibration of this very pose
    list ({'accuracy_mm', 'method', 'met', 'status', 'claims', 'verified', 'line'}; the
    verdict's line says what would help; optionally 'cross_validation', the result's
    section of that name): its verdict then decides ``ready`` (met, or predicted to meet:
    the message then asks for verify captures; ``verified`` says which), and the
    cross-validated held-out error is said beside the predicted accuracy, with whether it
    widened the prediction.
    """
    n, ready = values['poses'], values['ready']
    claims = None if last is None else bool(last.get('claims', last['met']))
    plan = None if last is None else last.get('verify_plan')
    if last is not None:
        ready = ready and claims
    of = f' of session {poses.session}' if poses is not None and poses.session else ''
    acc = values.get('accuracy_mm')
    if ready and last is not None and last.get('status', 'met') == 'met':
        message = f'ready, verified: {n} poses{of}; {last["line"]}'
    elif ready and last is not None and plan is not None:
        message = f'ready, not verified: {n} poses{of}; {last["line"]}'
    elif ready and last is not None:
        message = (f'ready, not verified: {n} poses{of}; {last["line"]}; capture verify '
                   'poses: rvcal param set /rvcal/recorder role verify')
    elif ready:
        message = f'ready: {n} poses{of}, every predicted std below its target' + (
            f', predicted distance error within {target_accuracy:g} mm'
            if target_accuracy is not None else '')
    elif n < values['min_poses']:
        message = f'collecting: {n} poses{of}, at least {values["min_poses"]} needed'
    elif last is not None and not claims:
        message = f'calibrated, not ready: {n} poses{of}; {last["line"]}'
    elif target_accuracy is not None and acc is not None and acc > target_accuracy:
        message = (f'collecting: {n} poses{of}, predicted distance error {acc:.3g} mm '
                   f'above the target {target_accuracy:g} mm')
    else:
        message = f'collecting: {n} poses{of}, predicted std not yet below target'
    cv = None if last is None else last.get('cross_validation')
    if cv is not None:
        message += '; ' + cross_validation_phrase(cv)
    if plan is not None:            # a single ball-bar placement ends at a new pivot
        message += '; ' + guidance_text(plan, default_register(model))
    kv = [('poses', str(n)), ('min_poses', str(values['min_poses'])),
          ('ready', 'true' if ready else 'false')]
    if model.n_setups > 1:
        kv += [(f'setup_poses.{k}', str(v)) for k, v in values['setup_poses'].items()]
    if target_accuracy is not None:
        kv.append(('target_accuracy_mm', f'{target_accuracy:g}'))
    kv.append(('predicted_distance_mm', 'n/a' if acc is None else f'{acc:.4g} (first '
               'order, nominal model)'))
    if last is not None:
        widened = ', widened by the cross-validation' if cv and cv.get('widened') else ''
        kv += [('calibrated_distance_mm',
                f'{last["accuracy_mm"]:.4g} ({last["method"]}{widened})')]
        if cv is not None:
            kv += cross_validation_entries(cv)
        kv += [('verdict', last['line']), ('verdict_status', last.get('status', '')),
               ('verified', 'true' if last.get('verified') else 'false')]
        if plan is not None:
            kv += verify_plan_entries(model, plan)
    if poses is not None:
        if poses.skipped:
            message += f'; {len(poses.skipped)} skipped'
        if poses.finished is not None:
            message += (f'; session {poses.session} was finished by a reset with '
                        f'{poses.finished} pose{"" if poses.finished == 1 else "s"} (in its '
                        'session log)')
        if poses.dropped:
            message += (f'; {poses.dropped} poses of {poses.older_sessions} older '
                        f'session{"s" if poses.older_sessions > 1 else ""} not used')
        kv += [('session', poses.session or ''), ('session_size', str(poses.size)),
               ('skipped_poses', str(len(poses.skipped))),
               ('skipped', '; '.join(f'{i}: {why}' for i, why in
                                     poses.skipped[:LISTED_SKIPPED])
                + ('; ...' if len(poses.skipped) > LISTED_SKIPPED else '')),
               ('older_sessions', str(poses.older_sessions)),
               ('dropped_poses', str(poses.dropped)),
               ('unmatched_pose_messages', str(poses.unmatched)),
               ('ignored_events', str(poses.ignored_events))]
    joint_unit = dict(zip(model.joint_names, model.joint_units))   # deg; mm: prismatic
    for j, r in values['ranges'].items():
        kv.append((f'range_{joint_unit[j]}.{j}',
                   'n/a' if r is None else f'{r[0]:.2f} .. {r[1]:.2f}'))
    for name, s in values['std'].items():
        unit = 'deg' if model.is_angle(name) else 'mm'
        if name in held:
            text = 'held'
        elif s is None:
            text = 'n/a'
        else:
            text = f'{s:.4g} {unit} (target {targets[name]:g})'
        kv.append((f'std.{name}', text))
    if values['next_target'] is not None:
        kv.append(next_target_entry(model, values['next_target']))
    if values['uncovered'] is not None:
        for j, ranges in _as_dict(model, values['uncovered']).items():
            kv.append((f'uncovered_{joint_unit.get(j, "deg")}.{j}', _ranges_text(ranges)))
    return StatusText(bool(ready), message, kv)


def verify_plan_entries(model: Model, plan: dict) -> list[tuple[str, str]]:
    """Return the status key/value pairs of the verify placement the guidance proposes."""
    p = plan['pivot']
    out = [('verify_setup', plan['setup']),
           ('verify_pivot_mm', f'{p[0]:.1f} {p[1]:.1f} {p[2]:.1f}'),
           ('verify_bar_mm', f'{plan["bar"]:g}'),
           ('verify_seen', f'{100 * plan["seen"]:.0f} % of what this placement cannot see')]
    for i, target in enumerate(plan['poses'], 1):
        key, text = next_target_entry(model, target)
        out.append((key.replace('next_target', 'verify_target') + f'.{i}', text))
    return out


def _mm(x) -> str:
    return 'n/a' if x is None else f'{float(x):.4g}'


def cross_validation_phrase(cv: dict) -> str:
    """
    Say the cross-validation in the status line (``cv``: the result's section).

    The held-out figure beside the first-order one, and whether it widened the prediction.
    """
    out = (f'cross-validated {cv.get("quantity", "")} residual {_mm(cv.get("rms_mm"))} mm '
           f'held out (first order {_mm(cv.get("predicted_mm"))} mm)')
    return out + (', prediction widened' if cv.get('widened') else '')


def cross_validation_entries(cv: dict) -> list[tuple[str, str]]:
    """Return the status key/value pairs of the cross-validation (the result's section)."""
    return [('cross_validated_mm',
             f'{_mm(cv.get("rms_mm"))} ({cv.get("quantity", "")} residual held out, '
             f'{cv.get("folds")} folds over {cv.get("poses")} poses)'),
            ('cross_validated_predicted_mm',
             f'{_mm(cv.get("predicted_mm"))} (first order; 99 % point '
             f'{_mm(cv.get("bound_mm"))}, ratio {_mm(cv.get("ratio"))})'),
            ('prediction_widened',
             f'yes: {cv.get("why", "")}' if cv.get('widened') else 'no')]


def next_target_entry(model: Model, target) -> tuple[str, str]:
    """
    Return the status key and text of the next target (file units).

    ``next_target_deg`` when every joint is revolute, ``next_target_mm`` when every joint
    is prismatic; otherwise ``next_target``, each value followed by its unit.
    """
    units = model.joint_units
    if len(set(units)) == 1:
        return f'next_target_{units[0]}', ' '.join(
            f'{j}={a:.1f}' for j, a in zip(model.joint_names, target))
    return 'next_target', ' '.join(
        f'{j}={a:.1f}{u}' for j, a, u in zip(model.joint_names, target, units))


def _as_dict(model: Model, uncovered) -> dict:
    if isinstance(uncovered, dict):
        return uncovered
    return dict(zip(model.joint_names, uncovered))


def _ranges_text(ranges) -> str:
    try:
        parts = [f'{float(a):.1f} .. {float(b):.1f}' for a, b in ranges]
    except (TypeError, ValueError):
        return str(ranges)
    return ', '.join(parts) or 'none'


# ============================================================================ recorder
OK, WARN, ERROR = 0, 1, 2          # diagnostic_msgs/DiagnosticStatus levels


def recorder_status(*, poses: int, rate_hz: float, arm_rate_hz: float, received: int,
                    arm: int, age_s: float, last_refusal: str, log_path, session: str,
                    setup: str, log_up: bool, log_error: str, unlogged: int, rivals: str,
                    stamps: str, role: str, instrument: dict | None, wrong_type: str,
                    malformed: dict, repeats: str, station: str = ''
                    ) -> tuple[int, str, dict]:
    """
    Return the recorder's status: (level, message, key/value texts).

    ``age_s`` of the last arm sample (unused without one); ``stamps`` '' or what the
    stamps did lately; ``instrument`` its status entries (None: a fixed bar);
    ``wrong_type`` '' or the instrument topic's publisher of another type; ``station``
    '' or where the registration of a new station stands.
    """
    problems = []
    level = OK
    if not log_up:
        problems.append(log_error or 'no session log')
        level = ERROR
    if rivals:
        problems.append(rivals)
        level = ERROR
    if stamps:
        problems.append(stamps)
    if wrong_type:
        problems.append(wrong_type)
    n_bad = sum(malformed.values())
    if level == OK and (arm_rate_hz <= 0 or n_bad or stamps or wrong_type):
        level = WARN
    values = {'sample_rate_hz': f'{rate_hz:.1f}',
              'arm_rate_hz': f'{arm_rate_hz:.1f}', 'poses': str(poses),
              'messages_received': str(received), 'arm_messages': str(arm),
              'arm_data_age_s': f'{age_s:.2f}' if arm else 'none',
              'last_refusal': last_refusal,
              'log_path': str(log_path), 'session': session,
              'setup': setup, 'log': log_error or 'ok',
              'unlogged_messages': str(unlogged), 'other_recorders': rivals,
              'stamps': stamps or 'ok', 'role': role, 'station': station,
              **(instrument or {}),
              **{f'malformed.{k}': str(v) for k, v in malformed.items()}}
    values['repeated_poses'] = repeats
    message = (f'{poses} poses, {rate_hz:.0f} Hz'
               + (f', {n_bad} malformed' if n_bad else '')
               + (f', setup {setup}' if setup else '')
               + (f'; {station}' if station else '')
               + (f'; warning: {repeats}' if repeats else '')
               + ''.join(f'; {p}' for p in problems))
    return level, message, values


def calibrator_status(model: Model, values: dict, held: list[str], targets: dict[str, float],
                      poses: PoseList | None, target_accuracy: float | None,
                      last: dict | None, refusal: str, counts: list,
                      measurements: int | None = None) -> StatusText:
    """
    Say the live calibrator's status: :func:`status_text` and what the node adds.

    ``refusal``: why a calibration would refuse the poses' setups (''), ``counts`` the
    (key, number) of messages received, ``measurements`` the measurement messages (None:
    the instrument measures nothing); ``last``'s verify figures, if any, are said too.
    """
    said = status_text(model, values, held, targets, poses, target_accuracy, last)
    message, pairs = said.message, list(said.values)
    if refusal:
        message += f'; calibrate refuses: {refusal}'
        pairs.append(('setup_problem', refusal))
    pairs += [(k, str(v)) for k, v in counts]
    if last is not None and last.get('verify') is not None:
        figures = last['verify']
        message += f'; {verify_line(figures)}'
        pairs += [(f'verify.{k}', str(v)) for k, v in figures.items() if k != 'stations']
        pairs += [(f'verify.station.{name}.{k}', str(v))
                  for name, f in (figures.get('stations') or {}).items()
                  for k, v in f.items()]
    if measurements is not None:
        pairs.append(('measurement_messages', str(measurements)))
    return StatusText(said.ready, message, pairs)
