"""
Verification on poses not used to calibrate: the calibrated model against fresh sessions.

More in docs/modules.md, ``rvcal_ros/output/verify.py``.
"""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from ..errors import RvcalError, VerifyError
from ..estimation.estimator import NoiseFit
from ..estimation.verify import figures
from ..measurement import TYPES, measurement_of
from ..model import Model
from .result import result_models

INSTRUMENT_GROUPS = ('pivot', 'bar', 'length0', 'frame')
# a recorded placement differing from the result's by more than this is another one
PLACEMENT_TOL = {'length': 1e-3, 'angle': 1e-4}       # mm, deg
PLACEMENT_GROUPS = ('pivot', 'bar', 'length0')
REREGISTER = ('give --register N (or COLUMN=VALUE) to re-fit the instrument on those poses '
              'and judge the others')


class Verifier:
    """The calibrated, nominal-baseline and prediction models of one result file."""

    def __init__(self, data: dict, source: str = '<result>'):
        if not isinstance(data, dict) or 'rvcal_result' not in data:
            raise VerifyError(f'{source}: not a result file (no rvcal_result key)')
        self.source = source
        self.calibrated, self.nominal = result_models(data, source)
        self.kind = measurement_of(self.calibrated)
        self.baseline = self._baseline(data.get('baseline'))
        self.prediction = self._prediction(data)
        # a model that bends: the geometry-only calibration rvcal export writes
        geo = data.get('geometry_only')
        self.geometry = (Verifier(geo, f'{source} (geometry_only)') if isinstance(geo, dict)
                         and 'rvcal_result' in geo and self.calibrated.bends else None)
        poses = data.get('poses') if isinstance(data.get('poses'), dict) else {}
        digests = poses.get('digests')
        # None: a result written before poses were digested (nothing can be told)
        self.fitted = ({str(d) for d in digests} if isinstance(digests, list) else None)
        # the forecast and the target the verdict judges the evidence against
        self.accuracy = data.get('accuracy') if isinstance(data.get('accuracy'), dict) \
            else None
        said = data.get('verdict') if isinstance(data.get('verdict'), dict) else {}
        self.target_mm = said.get('target_mm')
        self.blind = said.get('blind')
        fit = data.get('fit') if isinstance(data.get('fit'), dict) else {}
        self.noise_fit = ((fit.get('chi2_dof'), fit.get('dof')) if fit.get('noise_model')
                          == 'consistent' else None)
        recs = [data.get('session')] + [p.get('recorder_session') for p in
                                        (data.get('sessions') or []) if isinstance(p, dict)]
        self.recordings = {str(r) for r in recs if isinstance(r, str) and r}

    def _baseline(self, section) -> Model | None:
        """Return the nominal robot with the instrument fitted, or None (not in the file)."""
        if not isinstance(section, dict):
            return None
        params = section.get('parameters') or {}
        if not isinstance(params, dict):
            raise VerifyError(f'{self.source}: baseline.parameters must be a mapping')
        values = {}
        for name, v in params.items():
            if name not in self.nominal.layout or \
                    self.nominal.layout.param(name).group not in INSTRUMENT_GROUPS:
                raise VerifyError(f'{self.source}: baseline.parameters.{name} is not an '
                                  'instrument parameter of the model')
            if isinstance(v, bool) or not isinstance(v, (int, float)) or \
                    not math.isfinite(v):
                raise VerifyError(f'{self.source}: baseline.parameters.{name} must be a '
                                  f'number, got {v!r}')
            values[name] = float(v)
        return self.nominal.with_values(values, name=f'{self.nominal.name}_baseline')

    def _prediction(self, data: dict):
        """
        Return what predicted_residuals needs of a calibration, read from its result file.

        The estimated parameters' covariance (their std and correlation matrix), the
        estimator's scale and unexplained floor, the goodness of fit's regime and dof.
        None when the file lacks them.
        """
        corr = data.get('correlation') or {}
        names = list(corr.get('names') or [])
        params = data.get('parameters') or {}
        fit = data.get('fit') or {}
        try:
            matrix = np.array(corr.get('matrix') or [], dtype=float).reshape(len(names),
                                                                             len(names))
            std = {n: float(params[n]['std']) for n in names}
        except (KeyError, TypeError, ValueError):
            return None
        if not np.all(np.isfinite(matrix)) or not all(map(math.isfinite, std.values())):
            return None
        scale = float(fit.get('scale') or 1.0)
        floor = float(fit.get('unexplained_rms_mm') or 0.0)
        dof = float(fit.get('dof') or 0.0)
        regime = str(fit.get('noise_model') or 'consistent')
        sigma_scale = float((data.get('noise') or {}).get('sigma_scale') or 1.0)
        est = SimpleNamespace(weights=lambda model, dr_dq: _weights(model, dr_dq, scale,
                                                                    floor))
        nf = NoiseFit(0.0, dof, 0, regime, scale, floor) if fit else None
        return SimpleNamespace(calibrated=self.calibrated, ident=SimpleNamespace(
            estimated=names), std=std, correlation=matrix, estimator=est,
            sigma_scale=sigma_scale, fit=nf)

    def check(self, name: str, poses) -> None:
        """Refuse a session of another instrument than the result's."""
        ignored = set(getattr(poses, 'ignored', []) or [])
        own = self.kind.name
        # another type's value columns in the table, which ours does not read
        theirs = [(len(cols), t.name) for t in TYPES.values()
                  for cols in [set(t.value_names) - set(self.kind.value_names)]
                  if t is not self.kind and cols and cols <= ignored]
        if theirs:
            raise VerifyError(f'session {name} holds {max(theirs)[1]} measurements, the '
                              f'result is of a {own} instrument ({self.source})')
        if self.kind.value_names and getattr(poses, 'values', None) is None:
            raise VerifyError(f'session {name} has no measured values of the result\'s '
                              f'{own} instrument ({self.source})')

    def check_recorded(self, name: str, recorded: Model | None,
                       register: bool = False) -> None:
        """
        Refuse a session whose recorded model (its log's metadata) is another robot's.

        And one recorded at another placement or with another sensor frame, unless the
        instrument is re-registered (``register``).
        """
        if recorded is None:
            return
        own = self.calibrated
        if list(recorded.joint_names) != list(own.joint_names):
            raise VerifyError(f'session {name} was recorded for robot {recorded.name!r} '
                              f'(joints {", ".join(recorded.joint_names)}), the result is of '
                              f'{own.name!r} (joints {", ".join(own.joint_names)})')
        theirs, ours = recorded.measurement.type, self.kind.name
        if theirs != ours:
            raise VerifyError(f'session {name} was recorded with a {theirs} instrument, the '
                              f'result is of a {ours} instrument ({self.source})')
        moved = self.placement_difference(recorded)
        if moved and not register:
            raise VerifyError(f'session {name} was recorded at another placement than the '
                              f'calibration ({moved}): the calibrated pivot and bar are not '
                              f'this session\'s; {REREGISTER}')
        frame = self.frame_difference(recorded)
        if frame and not register:
            raise VerifyError(f'session {name} was recorded with another sensor frame than '
                              f'the calibration ({frame}): the calibrated frame is not this '
                              f'session\'s; {REREGISTER}')

    def frame_difference(self, recorded: Model) -> str:
        """
        Say how a recorded model's sensor frame differs from the result's ('' when it does not).

        Only when both state one (a ``frame: auto`` says nothing about where it is).
        """
        own = self.nominal
        if not len(own.layout.frame) or not len(recorded.layout.frame) or \
                getattr(own.measurement, 'frame_auto', False) or \
                getattr(recorded.measurement, 'frame_auto', False):
            return ''
        out = []
        for n in (own.layout.names[i] for i in own.layout.frame):
            a, b = float(recorded.get(n)), float(own.get(n))
            tol = PLACEMENT_TOL['angle' if own.is_angle(n) else 'length']
            if abs(a - b) > tol:
                out.append(f'{n} {a:g} against {b:g} {own.unit(n)}')
        return ('its recorded model has ' + ', '.join(out[:3]) +
                (f' and {len(out) - 3} more' if len(out) > 3 else '')) if out else ''

    def placement_difference(self, recorded: Model) -> str:
        """
        Say how a recorded model's placement differs from the result's ('' when it does not).

        The nominal pivot, bar length, station and length0 of every placement both models
        name (the result's nominal: a calibration moves its own pivot, not the session's).
        """
        own = self.nominal
        names = [n for n in own.layout.names
                 if own.layout.param(n).group in PLACEMENT_GROUPS]
        theirs = [n for n in recorded.layout.names
                  if recorded.layout.param(n).group in PLACEMENT_GROUPS]
        common = [n for n in names if n in theirs]
        if names and theirs and not common:
            return (f'its placements {", ".join(recorded.setup_names)} are not the result\'s '
                    f'{", ".join(own.setup_names)}')
        out = []
        for n in common:
            a, b = float(recorded.get(n)), float(own.get(n))
            tol = PLACEMENT_TOL['angle' if own.is_angle(n) else 'length']
            if abs(a - b) > tol:
                out.append(f'{n} {a:g} against {b:g} {own.unit(n)}')
        if not out:
            return ''
        more = f' and {len(out) - 3} more' if len(out) > 3 else ''
        return 'its recorded model has ' + ', '.join(out[:3]) + more

    def fitted_poses(self, name: str, q: np.ndarray, recording: str | None,
                     only_verify: bool, allow: bool) -> int:
        """
        Return how many of poses ``q`` the calibration was fitted to; refuse any unless allowed.

        A pose is fitted when its digest is in the result's ``poses.digests``; every pose
        of a recording (``recording``: its recorder session id) the result names is, but
        for its ``role: verify`` captures (``only_verify``: kept out of the fit).
        """
        from .result import pose_digests
        fitted = self.fitted or set()
        n = sum(d in fitted for d in pose_digests(q)) if len(q) else 0
        same = bool(recording) and recording in self.recordings and not only_verify
        if same and not n:          # extracted otherwise: every pose counts as fitted
            n = len(q)
        if n and not allow:
            why = (f'recorder session {recording} is the one the calibration was fitted to'
                   if same else f'{n} of its {len(q)} poses are poses the calibration was '
                   'fitted to')
            raise VerifyError(f'session {name}: {why} ({self.source}): a verification on '
                              'them is no verification; give poses kept out of the fit '
                              '(another session, or --verify-captures for its role verify '
                              'captures), or --allow-fitted to evaluate them anyway')
        return n

    def figures(self, name: str, q: np.ndarray, setup=None, values=None,
                fitted: int = 0) -> dict:
        """Return the figures of one session (see docs/modules.md)."""
        q = np.asarray(q, dtype=float)
        if not len(q):
            raise VerifyError(f'session {name} has no pose to verify')
        try:
            out = figures(self.calibrated, q, setup, values, self.baseline, self.prediction)
        except ValueError:
            raise VerifyError('a verification figure is not finite (the session\'s values '
                              'are out of range)') from None
        if self.geometry is not None:
            g = self.geometry.figures(name, q, setup, values)
            out['geometry_only'] = {k: g[k] for k in ('rms_mm', 'max_mm', 'predicted_rms_mm')}
        if fitted:                  # docs/measurements.md: marked fitted, counted
            out['fitted'] = True
            out['fitted_poses'] = int(fitted)
        return {'name': str(name), **out}


def _weights(model, dr_dq, scale, floor):
    from ..estimation.residual import Weights
    return Weights(model, dr_dq, scale=scale, floor_mm=floor)


def verify_document(verifier: Verifier, sessions: list[tuple[str, np.ndarray, object,
                                                             object]]) -> dict:
    """
    Return VERIFY.yaml's content for sessions (name, q, setup, values[, fitted poses]).

    ``all``: the same figures over the poses of every session together.
    """
    per = [verifier.figures(*s) for s in sessions]
    fitted = sum(s[4] for s in sessions if len(s) > 4)
    q = np.concatenate([s[1] for s in sessions])
    setups = [s[2] for s in sessions]
    setup = None if all(s is None for s in setups) else np.concatenate(
        [np.zeros(len(s[1]), dtype=int) if s[2] is None else np.asarray(s[2])
         for s in sessions])
    vals = [s[3] for s in sessions]
    values = None if all(v is None for v in vals) else np.concatenate(vals)
    total = verifier.figures('all', q, setup, values, fitted)
    total.pop('name')
    out = {'rvcal_verify': 1, 'result': verifier.source,
           'model': verifier.calibrated.name, 'measurement': verifier.kind.name,
           'sessions': per, 'all': total}
    names = verifier.calibrated.setup_names
    judged = verify_verdict(verifier, total, [] if setup is None else sorted(
        {names[int(k)] for k in np.unique(setup) if names[int(k)]}),
        registered=bool(total.get('registered')))
    if judged is not None:
        out['verdict'] = judged.to_dict()
    return out


def verify_verdict(verifier: Verifier, total: dict, setups: list, registered: bool = False):
    """
    Return the verdict on the result with these sessions' evidence (None: no forecast).

    The one verdict function (:func:`rvcal_ros.estimation.accuracy.verdict`): the
    held-out poses decide against the result's target; ball-bar poses at one placement
    (not ``registered`` at one of their own) can refute, not prove.
    Fitted poses are no evidence.
    """
    from ..estimation.accuracy import DEFAULT_TARGET_MM, Accuracy, verdict
    from ..estimation.verify import evidence, proves
    if verifier.accuracy is None or total.get('fitted'):
        return None
    try:
        acc = Accuracy.from_dict(verifier.accuracy)
    except (KeyError, TypeError, ValueError):
        return None
    target = float(verifier.target_mm or DEFAULT_TARGET_MM)
    ev = evidence(total, acc.quantity, setups, proves(verifier.calibrated, setups, registered),
                  verifier.noise_fit)
    return verdict(acc, target, None, ev, verifier.blind)


def format_verify(doc: dict) -> str:
    """Return the human summary of a verification: one line per session and for all."""
    head = ('session', 'poses', 'rms mm', 'max mm', 'nominal', 'predicted')
    width = max([len(head[0])] + [len(s['name']) for s in doc['sessions']])
    reg = doc['all'].get('registered')
    lines = [f'verification of {doc["result"]} ({doc["measurement"]}; calibrated model, '
             + ('nothing re-estimated):' if not reg else
                'only the instrument re-registered, on other poses of each session):'),
             f'  {head[0]:<{width}} {head[1]:>5} {head[2]:>9} {head[3]:>9} {head[4]:>9} '
             f'{head[5]:>9}']

    def num(x):
        return f'{x:9.4f}' if x is not None else f'{"-":>9}'
    for s in doc['sessions'] + [dict(doc['all'], name='all')]:
        line = (f'  {s["name"]:<{width}} {s["poses"]:>5} {num(s["rms_mm"])} '
                f'{num(s["max_mm"])} {num(s["nominal_rms_mm"])} '
                f'{num(s["predicted_rms_mm"])}')
        if s.get('rms_axis_mm'):
            line += '  (x, y, z: ' + ', '.join(f'{v:.4f}' for v in s['rms_axis_mm']) + ')'
        if s.get('fitted_poses'):
            line += f'  ({s["fitted_poses"]} of them fitted: not a verification)'
        if s.get('registered'):
            line += _registered_note(s['registered'])
        lines.append(line)
    if any('geometry_only' in s for s in doc['sessions']):
        lines.append('  the exported file (geometry only, fitted without the compliance block; '
                     'the rest is the compensator\'s):')
        for s in doc['sessions'] + [dict(doc['all'], name='all')]:
            g = s.get('geometry_only') or {}
            lines.append(f'  {s["name"]:<{width}} {s["poses"]:>5} {num(g.get("rms_mm"))} '
                         f'{num(g.get("max_mm"))} {num(s["nominal_rms_mm"])} '
                         f'{num(g.get("predicted_rms_mm"))}')
    position = TYPES[doc['measurement']].quantity == 'position'
    what = ('distance between the predicted and the measured point' if position else
            'residual of the instrument (distance)')
    if reg:
        lines.append('  poses: the judged ones; the instrument re-registered on the others '
                     '(nominal: the robot as drawn, registered on the same poses; predicted: '
                     'with the registration\'s own uncertainty)')
    lines.append(f'  rms: RMS over poses of the {what}; nominal: the robot as drawn with '
                 'the instrument fitted on the calibration\'s poses; predicted: what the '
                 'calibration predicts for these poses')
    if isinstance(doc.get('verdict'), dict):
        lines.append(f'verdict: {doc["verdict"]["line"]}')
    return '\n'.join(lines)


def _registered_note(reg: dict) -> str:
    """Return a summary line's note on its registration."""
    per = f', per {reg["per"]}' if reg.get('per') else ''
    return (f'  (registered on {reg["poses"]} poses{per}: {reg["rms_mm"]:.4f} mm rms '
            'left there)')


# ----- re-registration: the instrument re-fitted on some poses, the rest judged -----------
def parse_register(text: str) -> tuple[int | None, str | None, str | None]:
    """
    Read ``--register N|COLUMN=VALUE``: (N, None, None) or (None, COLUMN, VALUE).

    Refused (VerifyError): not a positive count nor COLUMN=VALUE.
    """
    text = str(text).strip()
    if '=' in text:
        col, _, val = text.partition('=')
        if not col.strip() or not val.strip():
            raise VerifyError(f'--register {text!r}: give N (the first N poses) or '
                              'COLUMN=VALUE (the rows whose COLUMN has VALUE)')
        return None, col.strip(), val.strip()
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n <= 0:
        raise VerifyError(f'--register {text!r}: give N (the first N poses, N > 0) or '
                          'COLUMN=VALUE (the rows whose COLUMN has VALUE)')
    return n, None, None


def register_groups(name: str, n: int, spec: tuple, cells, per: str | None = None
                    ) -> list[tuple[str | None, np.ndarray, np.ndarray]]:
    """
    Return, per registration, (the --register-per value or None, registering, judged) indices.

    ``spec`` from :func:`parse_register`; ``cells(column)`` the session's text cells of a
    column, one per pose (None: the session has no such column). Refused: a column
    missing, a value no row has, a group without registering poses, none left to judge.
    """
    count, column, value = spec

    def column_of(col, option):
        got = cells(col)
        if got is None:
            raise VerifyError(f'session {name}: {option} names column {col!r}, which the '
                              'session does not have')
        return [str(c).strip() for c in got]
    keys = column_of(per, '--register-per') if per else [None] * n
    order = list(dict.fromkeys(keys))
    chosen = None
    if column is not None:
        chosen = np.array([c == value for c in column_of(column, '--register')], dtype=bool)
        if not chosen.any():
            raise VerifyError(f'session {name}: no row has {column} {value!r} (--register '
                              f'{column}={value})')
    out = []
    for key in order:
        mine = np.flatnonzero(np.array([k == key for k in keys], dtype=bool))
        reg = mine[chosen[mine]] if chosen is not None else mine[:count]
        judged = np.setdiff1d(mine, reg)
        where = f' of {per} {key!r}' if per else ''
        if not len(reg):
            raise VerifyError(f'session {name}: no registering pose{where} (--register '
                              f'{column}={value})')
        out.append((key, reg, judged))
    if not sum(len(g[2]) for g in out):
        raise VerifyError(f'session {name}: every pose registers the instrument, none is '
                          'left to judge (--register names fewer poses)')
    return out


class Registered:
    """
    A session judged after re-registering the instrument: per-pose rows and figures.

    ``gravity``: None (the calibration's), 'frame' (following each registered levelled
    frame) or {group: (3,) m/s^2 in the base frame} (an accelerometer's), as
    :func:`rvcal_ros.estimation.register.register` takes it.
    """

    def __init__(self, verifier: Verifier, name: str, q, setup, values, groups,
                 per: str | None = None, start: Model | None = None, gravity=None):
        from ..estimation.register import PARTS, register, registered_parts
        from ..estimation.residual import rows
        q = np.atleast_2d(np.asarray(q, dtype=float))
        S = np.zeros(len(q), dtype=int) if setup is None else np.asarray(setup, dtype=int)
        one = setup is None
        pred = verifier.prediction
        weights = pred.estimator.weights if pred is not None else None
        from ..estimation.verify import registered_noise
        r, rb, p, reg_rows, judged, n_reg, noise = [], [], [], [], [], 0, []
        split = {k: [] for k in PARTS}
        self.groups = {}
        for key, ri, ji in groups:
            where = f' (session {name}' + (f', {per} {key}' if per else '') + ')'
            sr, sj = (None, None) if one else (S[ri], S[ji])
            vr = None if values is None else values[ri]
            vj = None if values is None else values[ji]
            gk = gravity.get(key) if isinstance(gravity, dict) else gravity
            try:
                reg = register(verifier.calibrated, q[ri], sr, vr, weights, start,
                               gravity=gk)
                if not one and not set(S[ji].tolist()) <= set(S[ri].tolist()):
                    raise ValueError('a judged pose is of a setup no registering pose is of')
                base = (register(verifier.baseline, q[ri], sr, vr, weights, start,
                                 gravity=gk)
                        if verifier.baseline is not None else None)
            except (ValueError, np.linalg.LinAlgError) as exc:
                raise VerifyError(f'cannot register {len(ri)} poses{where}: {exc}') from None
            except RvcalError as exc:
                raise VerifyError(f'cannot register {len(ri)} poses{where}: {exc}') from None
            n_reg += len(ri)
            reg_rows.append(rows(reg.model, q[ri], jacobians=False, setup=sr, values=vr).r)
            self.groups[key] = {'poses': int(len(ri)), 'judged': int(len(ji)),
                                'rms_mm': _round(reg.rms_mm),
                                'parameters': {n: _round(reg.model.get(n))
                                               for n in reg.names}}
            if reg.gravity is not None:       # --gravity-from-frame: what the frame said
                self.groups[key]['gravity'] = [_round(x) for x in reg.gravity]
                self.groups[key]['tilt_deg'] = _round(_tilt_deg(verifier.calibrated,
                                                                reg.gravity))
            if not len(ji):
                continue
            judged.append(ji)
            r.append(rows(reg.model, q[ji], jacobians=False, setup=sj, values=vj).r)
            if base is not None:
                rb.append(rows(base.model, q[ji], jacobians=False, setup=sj, values=vj).r)
            if pred is not None:
                got = registered_parts(pred, reg, q[ri], sr, q[ji], sj)
                p.append(np.sqrt(np.maximum(sum(got.values()), 0.0)))
                for k in PARTS:
                    split[k].append(got[k])
                noise.append(np.square(registered_noise(pred, reg, q[ri], sr, q[ji], sj,
                                                        vj)) * len(ji))
        self.r = np.concatenate(r)
        self.rb = np.concatenate(rb) if rb else None
        self.pred = np.concatenate(p) if p else None
        # the prediction's parts (estimation/register.py registered_parts), mm^2 per pose
        self.parts = {k: np.concatenate(v) for k, v in split.items()} if p else None
        self.reg_r = np.concatenate(reg_rows)
        self.judged = np.concatenate(judged)
        # what is no arm error in the judged rows (sums over poses of their mean squares):
        # the noise model on the re-fitted instrument and the registration's own noise
        # (registered_noise), which the verdict's evidence takes out
        self.noise_ss = (float(sum(x[0] for x in noise)), float(sum(x[1] for x in noise))) \
            if noise else None
        self.n_reg, self.per, self.name = n_reg, per, str(name)
        # a model that bends: the exported geometry-only calibration, registered alike
        self.geometry = (Registered(verifier.geometry, name, q, setup, values, groups, per,
                                    start, gravity) if verifier.geometry is not None
                         else None)

    def registered(self) -> dict:
        """Return VERIFY.yaml's ``registered`` of this session."""
        out = {'poses': int(self.n_reg), 'per': self.per,
               'rms_mm': _round(_rms_norm(self.reg_r))}
        if self.per:
            out['groups'] = {str(k): v for k, v in self.groups.items()}
        else:
            only = next(iter(self.groups.values()))
            out['parameters'] = only['parameters']
            for k in ('gravity', 'tilt_deg'):
                if k in only:
                    out[k] = only[k]
        return out


def _tilt_deg(model, gravity) -> float:
    """Return the angle (deg) between ``gravity`` and the calibration's own, base frame."""
    from ..estimation.register import model_gravity, tilt_deg
    g0 = model_gravity(model)
    return tilt_deg(gravity, np.array([0.0, 0.0, -1.0]) if g0 is None else g0)


def _rms_norm(r: np.ndarray) -> float:
    return float(math.sqrt(float(np.mean(np.sum(np.square(r), axis=1))))) if len(r) else 0.0


def _round(x: float) -> float:
    x = float(x)
    if not math.isfinite(x):
        raise VerifyError('a verification figure is not finite (the session\'s values are '
                          'out of range)')
    return round(x, 5)


def _registered_figures(parts: list[Registered]) -> dict:
    """Return the verification figures over the judged poses of registered sessions."""
    r = np.concatenate([p.r for p in parts])
    norms = np.linalg.norm(r, axis=1)
    rb = [p.rb for p in parts]
    pred = [p.pred for p in parts]
    return {'poses': int(len(r)), 'rms_mm': _round(_rms_norm(r)),
            'rms_axis_mm': ([_round(x) for x in np.sqrt(np.mean(r ** 2, axis=0))]
                            if r.shape[1] > 1 else None),
            'max_mm': _round(float(norms.max())),
            'nominal_rms_mm': (None if any(x is None for x in rb) else
                               _round(_rms_norm(np.concatenate(rb)))),
            'predicted_rms_mm': (None if any(x is None for x in pred) else
                                 _round(float(math.sqrt(float(np.mean(np.square(
                                     np.concatenate(pred)))))))),
            'noise_rms_mm': (None if any(p.noise_ss is None for p in parts) else
                             _round(math.sqrt(sum(p.noise_ss[0] for p in parts) / len(r)))),
            'registration_noise_rms_mm': (
                None if any(p.noise_ss is None for p in parts) else
                _round(math.sqrt(sum(p.noise_ss[1] for p in parts) / len(r)))),
            'predicted_parts_mm': _parts(parts),
            'registered': {'poses': int(sum(p.n_reg for p in parts)),
                           'per': parts[0].per,
                           'rms_mm': _round(_rms_norm(np.concatenate([p.reg_r
                                                                      for p in parts])))}}


def _parts(parts: list[Registered]) -> dict | None:
    """
    Return the registered prediction's parts over the judged poses, RMS mm (or None).

    ``calibration`` (the robot parameters' uncertainty), ``registration`` (the
    registration's own), ``rows`` (the noise model and the floor of the judged rows):
    their squares sum to ``predicted_rms_mm`` squared.
    """
    if any(p.parts is None for p in parts):
        return None
    from ..estimation.register import PARTS
    return {k: _round(math.sqrt(float(np.mean(np.concatenate([p.parts[k] for p in parts])))))
            for k in PARTS}


def registered_document(verifier: Verifier, parts: list[Registered],
                        fitted: list[int] | None = None) -> dict:
    """
    Return VERIFY.yaml's content for sessions judged after a re-registration.

    Per session (and ``all``) the figures of the judged poses (``poses`` counts them) and
    ``predicted_parts_mm`` what the prediction is made of (:func:`_parts`);
    ``registered: {poses, per, rms_mm}``: the registering poses, the ``--register-per``
    column (null: one registration per session) and the RMS their rows kept after it;
    ``parameters`` (or per group under ``groups``) the re-fitted instrument's values.
    """
    per = []
    keys = ('rms_mm', 'max_mm', 'predicted_rms_mm')
    geometry = all(p.geometry is not None for p in parts)
    for k, part in enumerate(parts):
        out = _registered_figures([part])
        out['registered'] = part.registered()
        if geometry:
            g = _registered_figures([part.geometry])
            out['geometry_only'] = {n: g[n] for n in keys}
        if fitted and fitted[k]:
            out['fitted'] = True
            out['fitted_poses'] = int(fitted[k])
        per.append({'name': part.name, **out})
    total = _registered_figures(parts)
    if geometry:
        g = _registered_figures([p.geometry for p in parts])
        total['geometry_only'] = {n: g[n] for n in keys}
    if fitted and sum(fitted):
        total['fitted'] = True
        total['fitted_poses'] = int(sum(fitted))
    out = {'rvcal_verify': 1, 'result': verifier.source,
           'model': verifier.calibrated.name, 'measurement': verifier.kind.name,
           'sessions': per, 'all': total}
    # re-registered at a placement of their own, even a ball-bar's poses can prove
    judged = verify_verdict(verifier, total, [], registered=True)
    if judged is not None:
        out['verdict'] = judged.to_dict()
    return out
