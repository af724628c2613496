"""
One calibration for ``rvcal calibrate``, the live calibrator and ``rvcal demo`` alike.

Above estimation and output, below the CLI and the nodes: they map their arguments or
parameters to :class:`CalibrationOptions`, their poses to :class:`CalibrationPoses`
(:func:`load_sessions`, :func:`live_poses`), call :func:`calibrate_session` and render
its :class:`CalibrationReport`. Live and offline results agree by construction.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .bag.book import NOT_RECEIVED
from .errors import CalibrationError, RvcalError, SetupError
from .estimation.accuracy import DEFAULT_TARGET_MM, Accuracy, Verdict, needs_advice, \
    predict_accuracy, verdict
from .estimation.calibrate import DEFAULT_OUTLIER_Z, CalibrationResult, Options, calibrate, \
    geometry_fit, instrument_baseline
from .estimation.crossval import CrossValidation, cross_validate, widen
from .estimation.verify import verify_line
from .model import Model
from .yamlfile import dump_yaml


# ===================================================================== what goes in
@dataclass
class CalibrationOptions:
    """How to calibrate and judge (``rvcal calibrate``'s options, the node's parameters)."""

    method: str = 'lm'                  # lm | gn
    robust: bool = True
    outlier_z: float = DEFAULT_OUTLIER_Z
    prior_scale: float | str | None = None
    target_accuracy: float = DEFAULT_TARGET_MM      # mm
    accuracy_method: str = 'auto'       # auto | linear | bootstrap
    workspace: str | Path | None = None  # the task poses' file (None: the captured poses)
    advice: bool = True                 # what would help when the target is missed
    baseline: bool = True               # the nominal robot's fit in the result

    def fit(self) -> Options:
        """Return the estimator's options."""
        return Options(method=self.method, robust=self.robust, outlier_z=self.outlier_z,
                       prior_scale=self.prior_scale)


@dataclass
class PoseListing:
    """What a result's pose indices refer to: the pose list(s) the poses came from."""

    indices: list[int]                  # pose-list position of each row calibrated
    total: int
    skipped_poses: list = field(default_factory=list)   # (position, why)
    damaged: list = field(default_factory=list)
    unfinished: list = field(default_factory=list)
    gaps: list = field(default_factory=list)
    moving: int = 0
    shortened: int = 0


@dataclass
class VerifyPoses:
    """The ``role: verify`` captures: judged on the fit, never fitted."""

    q: np.ndarray
    recorded: list                      # the setup each recorded (None: not recorded)
    values: np.ndarray | None
    indices: list[int]                  # their pose-list positions
    roles: list | None = None           # each one's role: verify, or register (the first
    #                                     captures of a new station: registering it)


@dataclass
class CalibrationPoses:
    """The poses to calibrate from, grouped by setup, and where they came from."""

    q: np.ndarray                       # (N, J), in setup order
    setup: np.ndarray | None            # (N,) setup index (None: one placement)
    values: np.ndarray | None           # (N, k) mm measured (None: a ball-bar)
    listing: PoseListing
    verify: VerifyPoses | None = None
    sessions: list[dict] | None = None  # session logs: what each gave (None: live)
    session: str | None = None          # the live session's id
    missing: list[str] = field(default_factory=list)    # setups without poses
    left_out: list = field(default_factory=list)        # (row, why) of setups left out
    described: str = ''                 # one line: where the poses came from


# ===================================================================== what comes out
@dataclass
class CalibrationReport:
    """A calibration with its figures; :meth:`result_yaml` is the result file."""

    poses: CalibrationPoses
    fit: CalibrationResult
    accuracy: Accuracy
    verdict: Verdict
    baseline: tuple | None              # instrument_baseline's (model, rows)
    verify: dict | None                 # the verify captures' figures (None: none)
    geometry_fit: CalibrationResult | None      # a model that bends: its geometry alone
    geometry_refused: str = ''          # why the geometry-only fit was refused
    geometry: dict | None = None        # the result's geometry_only section
    options: CalibrationOptions = field(default_factory=CalibrationOptions)
    crossval: CrossValidation | None = None     # the k-fold held-out error (None: too few)

    def result(self) -> dict:
        """Return the result file's content, keys in file order."""
        from .output.result import result_to_dict
        p = self.poses
        out = result_to_dict(self.fit, p.q, poses=p.listing, accuracy=self.accuracy,
                             verdict=self.verdict, sessions=p.sessions,
                             baseline=self.baseline if self.options.baseline else None)
        if self.crossval is not None:
            out['cross_validation'] = self.crossval.to_dict()
        if self.verify is not None:
            out['verify'] = self.verify
        if p.session is not None:
            out['session'] = p.session
        if p.missing and p.sessions is None:
            out['setups_without_poses'] = list(p.missing)
        if self.geometry is not None:
            out['geometry_only'] = self.geometry
        return out

    def summary(self, truth: Model | None = None, verbose: bool = False) -> list[str]:
        """Return what ``rvcal calibrate`` prints: its table, the verify, geometry-only lines."""
        from .estimation.verify import verify_line
        from .output.result import format_table, geometry_line, result_to_dict
        lines = [format_table(self.fit, truth, self.poses.listing, accuracy=self.accuracy,
                              verdict=self.verdict, verbose=verbose)]
        if self.crossval is not None:
            lines.append(self.crossval.line())
        if self.verify is not None:
            lines.append(verify_line(self.verify))
        if self.geometry is not None:
            lines.append(geometry_line(result_to_dict(self.fit, accuracy=self.accuracy)
                                       | {'verify': self.verify or {}}, self.geometry))
        return lines

    def result_yaml(self) -> str:
        """Return the result file: the live one document; offline, its sections' own."""
        data = self.result()
        kw = {'sort_keys': False, 'default_flow_style': None, 'width': 100}
        if self.poses.sessions is None:
            return dump_yaml(data, **kw)
        tail = [(k, data.pop(k)) for k in ('verify', 'geometry_only') if k in data]
        return dump_yaml(data, **kw) + ''.join(
            dump_yaml({k: v}, **kw) if k == 'geometry_only' else dump_yaml({k: v})
            for k, v in tail)


# ===================================================================== the use case
def calibrate_session(poses: CalibrationPoses, model: Model, options: CalibrationOptions,
                      on_advice_error: Callable[[], None] | None = None
                      ) -> CalibrationReport:
    """
    Calibrate, judge and report as :func:`_calibrate_session`, with one BLAS thread.

    Its products are small: split among threads on busy cores they wait for each other
    (:mod:`rvcal_ros.estimation.blas`); the figures are the same.
    """
    from .estimation.blas import one_thread
    with one_thread():
        return _calibrate_session(poses, model, options, on_advice_error)


def _calibrate_session(poses: CalibrationPoses, model: Model, options: CalibrationOptions,
                       on_advice_error: Callable[[], None] | None = None
                       ) -> CalibrationReport:
    """
    Calibrate ``model`` (the setups with poses) from ``poses``, judge it, and report.

    The fit, its predicted accuracy and verdict (with the planner's advice when it
    misses), the nominal robot's fit (the baseline ``rvcal verify`` compares with), the
    ``role: verify`` captures' figures and, for a model that bends, the geometry alone.
    CalibrationError: the poses do not determine the fit. ``on_advice_error``: told of
    a planner that fails (a server keeps serving, without advice); None: it raises.
    """
    setup = poses.setup if model.n_setups > 1 else None
    opts = options.fit()
    res = calibrate(model, poses.q, opts, setup=setup, values=poses.values)
    workspace = _workspace(options, model)
    acc, cv = forecast(res, workspace, options.accuracy_method)
    advice = None
    if options.advice and needs_advice(acc, options.target_accuracy):
        from .planning.placements import advice_for
        try:
            advice = advice_for(res, workspace)
        except Exception:  # noqa: BLE001 - a bug in the planner: the caller logs it
            if on_advice_error is None:
                raise
            on_advice_error()
    base = None
    if options.baseline or poses.verify is not None:
        base = instrument_baseline(model, poses.q, setup=setup, values=poses.values)
    verified = _verify(res, poses.verify, base)
    judged = judge(res, acc, options.target_accuracy, advice, verified,
                   None if poses.verify is None else poses.verify.recorded)
    geo, why = geometry_fit(model, res, poses.q, opts, setup=setup, values=poses.values)
    geometry = None
    if geo is not None or why:
        from .output.result import geometry_section
        geometry = geometry_section(None, why) if geo is None else geometry_section(
            geo, accuracy=_accuracy(geo, workspace, options),
            verified=_verify(geo, poses.verify, base))
    return CalibrationReport(poses, res, acc, judged, base, verified, geo, why, geometry,
                             options, crossval=cv)


def forecast(res, q_eval=None, method: str = 'auto', cv: CrossValidation | None = None,
             rng: np.random.Generator | None = None
             ) -> tuple[Accuracy, CrossValidation | None]:
    """
    Return the predicted accuracy of a calibration with its cross-validation, and that.

    The first-order (or bootstrap) prediction over ``q_eval`` (None: the captured
    poses), then the held-out evidence of the folds (:func:`cross_validate`, or ``cv``
    when already made) laid on it (:func:`widen`). What the verdict judges without
    verify poses: the same for ``rvcal calibrate``, the live calibrator and the benches.
    """
    acc = predict_accuracy(res, q_eval=q_eval, method=method,
                           rng=np.random.default_rng(0) if rng is None else rng)
    if cv is None:
        cv = cross_validate(res)
    return widen(acc, cv, res.calibrated), cv


def judge(res, acc: Accuracy, target_mm: float, advice=None, figures: dict | None = None,
          recorded: list | None = None, sees_all: bool | None = None) -> Verdict:
    """
    Return the verdict on a calibration: its held-out evidence first, else its forecast.

    The one verdict of ``rvcal calibrate``, the live calibrator and ``rvcal verify``
    (:func:`rvcal_ros.estimation.accuracy.verdict`): ``figures`` the verify figures of
    poses kept out of the fit (None: none), ``recorded`` the setup each was captured at.
    A single ball-bar placement says what it cannot see; ball-bar verify poses at one
    placement can refute a forecast but not prove it, those at a new pivot registered
    on its first captures can (``sees_all``: None, so decided:
    :func:`rvcal_ros.estimation.verify.proves`); the judged poses of new stations count
    with the others (:func:`rvcal_ros.estimation.verify.pooled`).
    """
    from .estimation.accuracy import blind_spots
    from .estimation.verify import evidence, pooled, proves
    blind = blind_spots(res)
    setups = sorted({r for r in (recorded or []) if r}) or (
        [res.nominal.setup_names[0]] if res.nominal.setup_names[0] else [])
    registered = False
    if figures is not None:         # new stations' judged poses, each registered there
        figures, _, registered = pooled(figures)
    if sees_all is None:
        sees_all = proves(res.calibrated, setups, registered)
    fitq = getattr(res, 'fit', None)
    ev = None if figures is None else evidence(
        figures, acc.quantity, setups, sees_all,
        None if fitq is None or fitq.regime != 'consistent' else (fitq.chi2_dof, fitq.dof))
    return verdict(acc, target_mm, advice, ev, blind)


def _workspace(options: CalibrationOptions, model: Model):
    if not options.workspace:
        return None
    from .planning.posefiles import read_workspace
    return read_workspace(options.workspace, model)


def _accuracy(res, workspace, options: CalibrationOptions) -> Accuracy:
    return predict_accuracy(res, q_eval=workspace, method=options.accuracy_method,
                            rng=np.random.default_rng(0))


def _verify(res, verify: VerifyPoses | None, baseline) -> dict | None:
    """Return the verify captures' figures on a fit (nothing re-estimated), None: none."""
    if verify is None:
        return None
    from .estimation.verify import verify_captures
    return verify_captures(res, verify.q, verify.recorded, verify.values, baseline[0],
                           verify.indices, verify.roles)


# ===================================================================== the live pose list
def live_setups(model: Model, session: str | None, q: np.ndarray, frames: list[str]):
    """
    Assign each usable pose its setup as ``rvcal calibrate`` does for the session's log.

    :func:`rvcal_ros.poses.setups.combine` on one session whose recorded setups are the
    poses' ``header.frame_id`` (none recorded when all are ''), setups without poses
    left out (``--allow-missing-setups``): the same poses in the same order, the same
    refusals (SetupError), e.g. a setup the model lacks.
    """
    from .poses.setups import SessionPart, combine
    recorded = list(frames) if any(frames) else None
    return combine(model, [SessionPart(session or 'the live session', q, recorded)], None,
                   allow_missing=True)


def live_poses(model: Model, session: str | None, q: np.ndarray, frames: list[str],
               positions: list[int], total: int, skipped: list, values=None,
               verify: VerifyPoses | None = None) -> tuple[CalibrationPoses, Model]:
    """
    Return the live calibrator's poses to fit (and the model to fit) from its pose list.

    ``q`` the usable poses to fit, ``frames`` their ``header.frame_id``, ``positions``
    their positions in the session's pose list of ``total``, ``skipped`` its (position,
    why); grouped by setup as :func:`live_setups`.
    """
    combined = live_setups(model, session, q, frames)
    return CalibrationPoses(
        combined.q, combined.setup, None if values is None else values[combined.order],
        PoseListing([positions[k] for k in combined.order], total, skipped), verify,
        session=session, missing=list(combined.missing)), combined.model


def setup_of(frame_id: str, setup_names: list[str]) -> tuple[int | None, str]:
    """
    Return the setup index of a pose, or None and why.

    A pose's header.frame_id names the setup it was captured in. A single-placement model
    takes any frame_id.
    """
    if len(setup_names) == 1:
        return 0, ''
    if frame_id in setup_names:
        return setup_names.index(frame_id), ''
    return None, (f'unknown_setup {frame_id!r}' if frame_id else 'no_setup')


def live_setups_of(model: Model, session: str | None, q: np.ndarray, frames: list[str],
                   held: list[bool] | None = None) -> tuple[np.ndarray, np.ndarray, str]:
    """
    Return (poses, their setup indices, '') as a calibration groups them.

    In list order; or, when the calibration would refuse them (a setup the model
    lacks, a pose without one), the poses of known setups and why it refuses. A new
    station's captures (the recorder's register and verify ones there) are not the
    fit's: they are left out, and their setup is no refusal; for a ball-bar's new pivot
    only those ``held`` out of the fit (per pose: role verify or register; None: none).
    """
    from .poses.setups import is_new_station
    held = [False] * len(frames) if held is None else list(held)
    keep = [not is_new_station(model, f, 'verify' if h else 'calibrate')
            for f, h in zip(frames, held)]
    if not all(keep):
        q = q[np.array(keep, dtype=bool)]
        frames = [f for f, k in zip(frames, keep) if k]
    if not len(q):
        return q, np.zeros(0, dtype=int), ''
    try:
        combined = live_setups(model, session, q, frames)
    except SetupError as e:
        known = [setup_of(f, model.setup_names)[0] for f in frames]
        keep = np.array([k is not None for k in known], dtype=bool)
        S = np.array([k for k in known if k is not None], dtype=int)
        return q[keep] if len(q) else q, S, str(e)
    # the model's setup indices, back in list order
    S = np.empty(len(q), dtype=int)
    names = combined.model.setup_names
    S[combined.order] = [model.setup_names.index(names[k]) for k in combined.setup]
    return q, S, ''


HELD_OUT = ('verify', 'register')     # roles kept out of the fit


def live_parts(q: np.ndarray, frames: list[str], positions: list[int], skipped: list,
               stamps: list[int], roles: dict, values=None, twice=()) -> dict:
    """
    Split the usable poses of a pose list into the poses to fit and the verify ones.

    Each pose's role is its capture event's (``roles``: stamp_ns -> role, default
    calibrate); ``values`` the measured values of each (None: the instrument measures
    nothing), ``twice`` the poses with two measurements: skipped, as the session reader
    skips them.
    """
    skipped = list(skipped)
    keep = np.ones(len(q), dtype=bool)
    for i in twice:
        keep[i] = False
        skipped.append((positions[i], f'two_measurements (for stamp {stamps[i]})'))
    skipped.sort()
    verify = np.array([roles.get(int(s), 'calibrate') in HELD_OUT for s in stamps],
                      dtype=bool).reshape(len(q))
    fit, ver = keep & ~verify, keep & verify
    pick = (lambda a, m: [x for x, k in zip(a, m) if k])
    return {'order': q[keep],            # every usable capture, in order (their flanks)
            'q': q[fit], 'frames': pick(frames, fit), 'positions': pick(positions, fit),
            'values': None if values is None else values[fit], 'skipped': skipped,
            'verify': None if not ver.any() else VerifyPoses(
                q[ver], pick(frames, ver), None if values is None else values[ver],
                pick(positions, ver),
                pick([roles.get(int(s), 'calibrate') for s in stamps], ver))}


def check_live_poses(poses, n_usable: int, wait_s: float, seen: Callable[[], str]) -> None:
    """
    Refuse (CalibrationError) a live pose list there is nothing to calibrate from.

    A capture whose pose message has not arrived in ``wait_s``, a session a reset
    finished, no usable pose (``seen()``: who publishes the poses, or '').
    """
    late = [i for i, why in poses.skipped if why == NOT_RECEIVED]
    if late:                    # the session log has them: not a pose list to skip from
        more = f' (and {len(late) - 1} more)' if len(late) > 1 else ''
        raise CalibrationError(
            f'the message of pose {late[0]}{more} has not arrived in {wait_s:g} s, '
            'though its capture event has: '
            'nothing calibrated (call again; rvcal calibrate on the session log has '
            'every pose)')
    if not n_usable and poses.finished is not None:     # a reset finished the session
        raise CalibrationError(
            f'no poses to calibrate from: session {poses.session} was finished by a reset '
            f'with {poses.finished} pose{"" if poses.finished == 1 else "s"} (`rvcal '
            'calibrate` of its session log calibrates them) and no new session has '
            'started yet')
    if not n_usable:            # the engine's words, as rvcal calibrate says it
        where = f' in session {poses.session}' if poses.session else ''
        why = (f'; {len(poses.skipped)} skipped, e.g. pose {poses.skipped[0][0]}: '
               f'{poses.skipped[0][1]}' if poses.skipped else '')
        note = seen()
        note = f'; {note}' if note else ''
        raise CalibrationError(f'no poses to calibrate from (none captured{where}{why}'
                               f'{note})')


def live_verdict(report: CalibrationReport, verify_plan: dict | None = None) -> dict:
    """
    Return the last calibration as the live status says it (status_text's ``last``).

    ``verify_plan``: where its verify captures go (:func:`verify_guidance`; None: none).
    """
    acc, judged, figures, cv = report.accuracy, report.verdict, report.verify, \
        report.crossval
    return {'accuracy_mm': acc.distance_rms_mm, 'method': acc.method,
            'met': judged.ok, 'status': judged.status, 'claims': judged.claims,
            'verified': judged.evidence is not None, 'line': judged.line,
            'verify': None if figures is None else {
                k: v for k, v in figures.items() if k not in ('indices', 'skipped')},
            'cross_validation': None if cv is None else {
                k: v for k, v in cv.to_dict().items()
                if k in ('folds', 'poses', 'quantity', 'rms_mm', 'predicted_mm',
                         'bound_mm', 'ratio', 'widened', 'why')},
            'verify_plan': verify_plan}


def verify_guidance(report: CalibrationReport) -> dict | None:
    """
    Return where a single ball-bar placement's verify captures go (None: nowhere needed).

    Proposed while no held-out evidence decides its verdict (none, or verify captures at
    its own placement: blind across the bar):
    :func:`rvcal_ros.planning.verify.verify_guidance` on the calibrated model.
    """
    judged = report.verdict
    if not judged.blind or judged.evidence is not None:
        return None
    from .planning.verify import verify_guidance as guide
    return guide(report.fit.calibrated, judged.blind, report.poses.q)


def live_answer(report: CalibrationReport, skipped: list, session: str | None,
                where: str, urdf_note: str) -> str:
    """Return the live calibrator's one-line answer to a calibration that succeeded."""
    res, acc, figures = report.fit, report.accuracy, report.verify
    missing = report.poses.missing
    verified = f'; {verify_line(figures)}' if figures is not None else ''
    skipped = f', {len(skipped)} skipped' if skipped else ''
    session = f'; session {session}' if session else ''
    gone = (f'; setups without poses left out: {", ".join(missing)}' if missing else '')
    return (res.summary_line() + skipped + session + gone + f'; {acc.summary()}; '
            + report.verdict.line + verified + where + urdf_note)


@dataclass
class LiveCalibration:
    """A live calibration and what the calibrator publishes of it."""

    report: CalibrationReport
    text: str                           # the result file
    urdf: str | None                    # the calibrated URDF (None: not published)
    urdf_note: str                      # '' or '; calibrated URDF not published: why'
    calibrated: Model                   # the whole model with what was calibrated
    skipped: list                       # the pose list's (position, why)
    verify_plan: dict | None = None     # where its verify captures go (verify_guidance)


def calibrate_live(model: Model, session: str | None, size: int, part: dict, target: float,
                   urdf_template: str | None = None,
                   on_advice_error: Callable[[], None] | None = None) -> LiveCalibration:
    """
    Calibrate the live calibrator's poses (:func:`live_parts`) as ``rvcal calibrate`` does.

    Grouped by setup and refused exactly as ``rvcal calibrate --allow-missing-setups``
    does for the session's log (:func:`live_poses`), of the pose list of ``size``.
    """
    from .output.result import calibrated_urdf
    q, frames, V, positions, skipped = part['q'], part['frames'], part['values'], \
        part['positions'], part['skipped']
    if not len(q):
        raise CalibrationError(f'no poses to calibrate from: all {len(part["verify"].q)} '
                               'usable captures are verify captures (role verify)')
    way = None if part.get('order') is None else _approach(model, part['order'])
    if way is not None:
        # a backlash of sign approach: each pose's flank from the capture order, verify
        # captures included, as rvcal calibrate reads the session's log (_approach)
        from .model.robot import with_approach
        model = with_approach(model, *way)
    # result indices: positions in the session's pose list, as the session reader gives
    live, fitted = live_poses(model, session, q, frames, positions, size, skipped, V,
                              part['verify'])
    # calibrate refuses a non-finite estimate and a non-finite or absurd std itself
    # (CalibrationError: 'the poses do not determine ...'), as rvcal calibrate does;
    # the advice in the verdict as rvcal calibrate gives it: 1-3 s of planning
    report = calibrate_session(live, fitted, CalibrationOptions(
        target_accuracy=target, baseline=False), on_advice_error=on_advice_error)
    res, geo, why = report.fit, report.geometry_fit, report.geometry_refused
    text = report.result_yaml()
    try:        # the calibrated URDF: the template's chain origins, the ball frame
        if why:
            raise RvcalError(f'the model bends and its geometry-only fit was refused: '
                             f'{why}')
        urdf, urdf_note = calibrated_urdf(geo or res, urdf_template), ''
    except RvcalError as e:
        urdf, urdf_note = None, f'; calibrated URDF not published: {e}'
    # the whole model with what was calibrated (a setup without poses keeps its nominal)
    full = model.with_values({n: res.calibrated.get(n) for n in fitted.layout.names})
    return LiveCalibration(report, text, urdf, urdf_note, full, skipped,
                           verify_guidance(report))


def result_path(log_dir: Path, robot: str, now_s: float | None = None) -> Path:
    """
    Return ``log_dir/<YYYYmmdd-HHMMSS>_<robot>_result.yaml`` (local time of ``now_s``).

    ``_1``, ``_2`` ... appended when taken.
    """
    stamp = time.strftime('%Y%m%d-%H%M%S', time.localtime(now_s))
    path = log_dir / f'{stamp}_{robot}_result.yaml'
    k = 1
    while path.exists():
        path = log_dir / f'{stamp}_{robot}_result_{k}.yaml'
        k += 1
    return path


def write_result(log_dir: Path, robot: str, text: str, now_s: float) -> Path:
    """Write a result file into ``log_dir`` (made if need be), never over one; its path."""
    log_dir.mkdir(parents=True, exist_ok=True)
    path = result_path(log_dir, robot, now_s)
    with open(path, 'x') as f:
        f.write(text)
    return path


class CallQueue:
    """
    The calibrate calls waiting for the calibration thread (futures), and who shares.

    Calls are queued, never refused as busy. A call that came while a calibration ran
    gets that calibration's answer if the pose list (its key) is still the one it used
    (the reply says so); every other waiting call is answered by one new calibration.
    """

    SHARED = ('; (the answer of the calibration that was running when this call came: '
              'the same poses)')

    def __init__(self):
        self.cond = threading.Condition()
        self.requests: list = []            # (seq, future)
        self.seq = 0
        self.closed = False
        self.last = None        # (pose-list key, answer, calls before it, calls until done)

    def put(self, future) -> None:
        """Queue a call."""
        with self.cond:
            self.seq += 1
            self.requests.append((self.seq, future))
            self.cond.notify()

    def close(self) -> None:
        """Wake the thread waiting in :meth:`take`: it is told to stop."""
        with self.cond:
            self.closed = True
            self.cond.notify_all()

    def take(self) -> tuple[list, bool]:
        """Wait for calls; return them all and whether the queue is closed."""
        with self.cond:
            while not self.requests and not self.closed:
                self.cond.wait()
            batch, self.requests = self.requests, []
            return batch, self.closed

    def shared(self, batch: list, key) -> tuple[list, tuple | None, list]:
        """Split a batch: the calls the last answer answers, that answer, the others."""
        last = self.last
        if last is None or last[0] != key:
            return [], None, batch
        during = [(n, f) for n, f in batch if last[2] < n <= last[3]]
        ok, text = last[1]
        return during, (ok, text + self.SHARED), [
            (n, f) for n, f in batch if not last[2] < n <= last[3]]

    def run(self, key, calibrate: Callable[[], tuple]) -> tuple:
        """Run ``calibrate()`` for a pose list's key; remember its answer."""
        with self.cond:
            before = self.seq
        answer = calibrate()
        with self.cond:
            self.last = (key, answer, before, self.seq)
        return answer


# ===================================================================== session logs
@dataclass
class LoadedSession:
    """One session log or pose table, read for a model."""

    poses: object                       # rvcal_ros.poses.session.SessionPoses
    recorded: list[str] | None          # the setup each pose recorded
    files: list                         # (st_dev, st_ino) of each of its files
    approach: tuple | None = None       # (q, signs) of every pose in the session's order
    #                                     (a model whose backlash has sign: approach)


@dataclass
class SessionReading:
    """How a session is read (``rvcal calibrate``'s pose-extraction options)."""

    still: object = None                # rvcal_ros.poses.extract.StillParams (None: default)
    topic: str | None = None
    topic_measure: str | None = None
    measurement_still: float | None = None
    columns: str | None = None          # a pose table's column names
    any_role: bool = False              # a table's role words beyond calibrate and verify
    read_elsewhere: tuple = ()          # a table's columns the caller reads itself


def load_session(path, model: Model, reading: SessionReading | None = None,
                 split_verify: bool = True, say: Callable[[str], None] | None = None
                 ) -> LoadedSession:
    """
    Read one session: a bag folder or .mcap file (captured or extracted poses), or a pose table.

    A pose table (.csv: joints, measured values, setups): its ignored columns and the
    joint values outside the model's limits are each said once (``say``; None: not said).
    ``split_verify``: the captures made with the recorder's ``role: verify`` are moved
    to ``poses.verify`` (not fitted), as the live calibrator keeps them out.
    """
    from .poses.table import is_table, parse_columns, table_poses
    r = reading or SessionReading()
    say = say or (lambda line: None)
    if not Path(path).exists():
        raise RvcalError(f'session not found: {path}')
    if is_table(path):
        poses, table = table_poses(path, model, parse_columns(r.columns), r.any_role)
        ignored = [c for c in table.ignored if c not in r.read_elsewhere]
        if ignored:
            say(f'{path}: columns not read: {", ".join(ignored)}')
        for line in poses.notes:
            say(line)
        st = Path(path).stat()
        way = _approach(model, poses)
        rec = poses.split_verify(table.setups) if split_verify else table.setups
        return LoadedSession(poses, rec, [(st.st_dev, st.st_ino)], way)
    from .bag import open_session
    from .poses.measured import with_measurements
    from .poses.session import load_poses
    from .poses.setups import recorded_setups
    opened = open_session(path)
    poses = load_poses(opened, model, topic=r.topic, still=r.still)
    poses = with_measurements(opened, poses, model, r.measurement_still, r.topic_measure)
    rec = recorded_setups(opened, poses)
    way = _approach(model, poses)
    if split_verify:
        rec = poses.split_verify(rec)
    return LoadedSession(poses, rec,
                         [(st.st_dev, st.st_ino) for st in (s.path.stat() for s in opened)],
                         way)


def _approach(model: Model, poses) -> tuple | None:
    """
    Return (q, approach signs) of a session's poses (or of poses q), or None (none needed).

    For a backlash of sign approach: a table's ``approach.<joint>`` columns, else the
    direction from the poses' order (every capture, verify ones included, as recorded;
    the first 0: not known).
    """
    from .model.robot import approach_signs
    comp = model.compliance
    if comp is None or not comp.backlash or comp.sign != 'approach':
        return None
    q = np.array(getattr(poses, 'q', poses), dtype=float)
    given = getattr(poses, 'approach', None)
    s = given if given is not None else approach_signs(q)
    return q, np.asarray(s, dtype=float)


def with_approaches(model: Model, loaded: list) -> Model:
    """Return the model with every loaded session's approach directions (if it needs them)."""
    from .model.robot import with_approach
    ways = [s.approach for s in loaded if s.approach is not None]
    if not ways:
        return model
    return with_approach(model, np.concatenate([q for q, _ in ways]),
                         np.concatenate([s for _, s in ways]))


def load_sessions(paths: list, model: Model, reading: SessionReading | None = None,
                  setups: list[str] | None = None, allow_missing: bool = False,
                  say: Callable[[str], None] | None = None) -> tuple[CalibrationPoses, Model]:
    """
    Read the sessions and combine them for the model: (their poses, the model to fit).

    Each session's poses with the setups it recorded; the model without setups lacking
    poses (``allow_missing``).

    Refused in one line: verify captures that another session also fits, and sessions
    of which some measured values and some did not.
    """
    from .poses.setups import SessionPart, combine
    loaded = [load_session(path, model, reading, say=say) for path in paths]
    combined = combine(model, [
        SessionPart(str(path), s.poses.q, s.recorded, s.poses.describe(),
                    session_id=s.poses.session_id, files=s.files)
        for path, s in zip(paths, loaded)], setups, allow_missing)
    for info, s in zip(combined.parts, loaded):     # the result knows its recordings
        if s.poses.session_id:
            info['recorder_session'] = s.poses.session_id
    described = [s.poses for s in loaded]
    verify = _verify_poses(described, combined.q)
    return CalibrationPoses(
        q=combined.q, setup=combined.setup, values=_values(described, combined, paths),
        listing=_listing(described, combined), verify=verify, sessions=combined.parts,
        missing=list(combined.missing), left_out=list(combined.left_out),
        described='; '.join(p.describe() for p in described)), with_approaches(
            combined.model, loaded)


def _values(loaded: list, combined, names: list):
    """Return the measured values (N, k) mm of the combined poses, or None (none measured)."""
    have = [p.values is not None for p in loaded]
    if not any(have):
        return None
    if not all(have):
        raise RvcalError(f'session {names[have.index(False)]} has no measured values, the '
                         'others have: give sessions of one instrument')
    return np.concatenate([p.values for p in loaded])[combined.order]


def _listing(loaded: list, combined) -> PoseListing:
    """
    Return the pose list a result's indices refer to.

    The sessions' pose lists one after the other, in the order given (one session: its
    own). Each row calibrated (in the combined setup order) gets its position there;
    skipped and damaged entries follow.
    """
    offsets = np.cumsum([0] + [p.total for p in loaded])
    rows = []                           # position of each usable pose, sessions in order
    for k, p in enumerate(loaded):
        rows += [int(offsets[k] + i) for i in p.indices]
    for part, off in zip(combined.parts, offsets):
        part['first_index'] = int(off)
    names = [part['session'] for part in combined.parts]
    return PoseListing(
        indices=[rows[c] for c in combined.order], total=int(offsets[-1]),
        skipped_poses=sorted([(int(offsets[k] + i), why) for k, p in enumerate(loaded)
                              for i, why in p.skipped_poses]
                             + [(rows[c], why) for c, why in combined.left_out]),
        damaged=[d for p in loaded for d in p.damaged],
        unfinished=[{'session': name, 'file': f, 'poses': int(p.total), 'bytes': int(done),
                     'data_complete': bool(whole)}
                    for name, p in zip(names, loaded) for f, done, _, whole in p.unfinished],
        gaps=[{'session': name, 'at_s': round(float(a), 3), 'length_s': round(float(b - a), 3)}
              for name, p in zip(names, loaded) for a, b in p.gaps],
        moving=sum(p.moving for p in loaded),
        shortened=sum(p.shortened for p in loaded))


def _verify_poses(loaded: list, fitted_q: np.ndarray) -> VerifyPoses | None:
    """Return the sessions' verify captures; refused when another session given fits them."""
    parts = [p.verify for p in loaded if p.verify is not None and len(p.verify['q'])]
    if not parts:
        return None
    q = np.concatenate([v['q'] for v in parts])
    fitted = {row.tobytes() for row in np.ascontiguousarray(fitted_q, dtype=float)}
    twice = sum(row.tobytes() in fitted for row in np.ascontiguousarray(q, dtype=float))
    if twice:          # another session (a table without its role column) fits them
        raise RvcalError(f'{twice} verify capture{"s" if twice != 1 else ""} (role verify) '
                         f'{"are" if twice != 1 else "is"} also among the poses to fit (the '
                         'same pose in another session given): they would be judged on a '
                         'fit that used them; give each session once')
    return VerifyPoses(
        q, [r for v in parts for r in (v['recorded'] or [None] * len(v['q']))],
        None if any(v['values'] is None for v in parts)
        else np.concatenate([v['values'] for v in parts]),
        [i for v in parts for i in v['indices']],
        [r for v in parts for r in (v.get('roles') or ['verify'] * len(v['q']))])
