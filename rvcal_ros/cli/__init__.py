"""
`rvcal`: the command line. Every subcommand calls the same core as the nodes.

Bad input (a missing or malformed file, a session without joint states, too few poses:
an :class:`~rvcal_ros.errors.RvcalError`) gives one line on stderr and exit 2, never a
traceback (``--debug`` shows it). Anything else is a bug: Python's traceback, exit 1.

More in docs/modules.md, ``rvcal_ros/cli/__init__.py``.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path

if 'numpy' not in sys.modules:          # only before numpy loads its BLAS
    for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
        os.environ.setdefault(_var, '1')

import numpy as np  # noqa: E402

from ..errors import CalibrationError, RvcalError, UsageError
from ..model import load_model

EXIT_BAD_INPUT = 2
EXIT_NOT_IDENTIFIABLE = 3
# modules adding their own subcommands with register(subparsers)
COMMAND_MODULES = ('rvcal_ros.cli.plan', 'rvcal_ros.cli.demo', 'rvcal_ros.nodes.replay',
                   'rvcal_ros.cli.urdf', 'rvcal_ros.cli.compensate', 'rvcal_ros.cli.live')


class QuietPipe:
    """
    A text stream (stdout, stderr) that a closed reader silences instead of failing.

    The first BrokenPipeError (EPIPE: ``| head`` read what it wanted and left) marks it
    broken: that write and every later one are dropped, and the descriptor is pointed at
    /dev/null so that the interpreter's own flush at exit says nothing either.
    """

    def __init__(self, stream):
        self._stream = stream
        self.broken = False

    def write(self, text):
        if not self.broken:
            try:
                return self._stream.write(text)
            except BrokenPipeError:
                self._broke()
        return len(text)

    def flush(self):
        if not self.broken:
            try:
                self._stream.flush()
            except BrokenPipeError:
                self._broke()

    @property
    def buffer(self):
        """Return the binary stream under it (``export --out -``), silenced the same way."""
        return _QuietBuffer(self)

    def _broke(self) -> None:
        self.broken = True
        try:
            fd = self._stream.fileno()
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, fd)
            os.close(null)
        except (OSError, ValueError, AttributeError):
            pass                    # not a file (a test's capture): nothing at exit

    def __getattr__(self, name):
        return getattr(self._stream, name)


class _QuietBuffer:
    """The binary buffer of a :class:`QuietPipe`: its writes end quietly on EPIPE too."""

    def __init__(self, pipe: QuietPipe):
        self._pipe = pipe

    def write(self, data):
        if not self._pipe.broken:
            try:
                return self._pipe._stream.buffer.write(data)
            except BrokenPipeError:
                self._pipe._broke()
        return len(data)

    def flush(self):
        self._pipe.flush()

    def __getattr__(self, name):
        return getattr(self._pipe._stream.buffer, name)


class DefaultsHelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Show each option's default in --help, unless it has none (None, a flag's False)."""

    def _get_help_string(self, action):
        if action.default is None or action.default is False:
            return action.help
        return super()._get_help_string(action)


class ArgumentParser(argparse.ArgumentParser):
    """
    An argparse parser whose argument errors are one line on stderr, exit 2.

    argparse prints the whole usage before the error; here the error names the problem
    and points at ``--help``. Sub-parsers are of the same class (argparse makes them with
    the parent's class).
    """

    def error(self, message: str):
        self.exit(EXIT_BAD_INPUT, f'{self.prog}: error: {message} (see {self.prog} '
                                  '--help)\n')


def _still_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group('pose extraction from /joint_states (when the session has '
                             'no /rvcal/poses)')
    g.add_argument('--topic', help='JointState topic (default /joint_states, or the only one)')
    g.add_argument('--still-window', type=float, default=0.5, metavar='S',
                   help='stillness window in seconds (default 0.5)')
    g.add_argument('--still-tolerance', type=float, default=0.1, metavar='DEG',
                   help='peak-to-peak motion allowed in the window (default 0.1 deg)')
    g.add_argument('--still-tolerance-mm', type=float, default=0.1, metavar='MM',
                   help='the same for a prismatic joint (default 0.1 mm)')
    g.add_argument('--min-hold', type=float, default=1.0, metavar='S',
                   help='shortest hold that counts as a pose (default 1.0 s)')
    g.add_argument('--trim', type=float, default=0.2, metavar='S',
                   help='time cut from each end of a hold before averaging (default 0.2 s)')
    g.add_argument('--topic-measure', metavar='NAME',
                   help='a distance / point instrument\'s stream (default: the model\'s '
                        'measurement.topic, or the one topic of its type)')
    g.add_argument('--measurement-still', type=float, default=None, metavar='MM',
                   help='the instrument is still over a window when the means of its two '
                        'halves are this close (default 0.5 mm)')
    g.add_argument('--max-gap', type=float, default=None, metavar='S',
                   help='a longer time without a sample is a gap in the stream, which ends '
                        'a still stretch (default: half the still window)')


def _table_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group('pose tables (a SESSION ending in .csv: a header row, one row '
                             'per pose; joints in rad / m, x,y,z or distance in m, setup)')
    g.add_argument('--columns', metavar='NAME=COLUMN,...',
                   help='read the model\'s NAME (a joint, x, y, z, distance, setup) from the '
                        'table\'s COLUMN, e.g. x=x1,y=y1,z=z1')


FIGURE_SUFFIXES = ('.png', '.pdf', '.svg')


def check_outputs(outputs, inputs=(), figures=()) -> None:
    """
    Refuse output paths that would lose data or the result, before anything is computed.

    ``outputs``: (flag, path) of the files a command will write (path None: not asked);
    ``inputs``: the files and session folders it reads, which no output may overwrite (a
    session's file, its metadata.yaml, the model); ``figures``: the flags whose file is
    a figure (its suffix names the format). One line, exit 2, nothing written.
    """
    reads = []
    for path in inputs:
        if path is not None and str(path) != '-' and Path(path).exists():
            reads.append(Path(path).resolve())
    for flag, path in outputs:
        if path is None or str(path) == '-':
            continue
        out = Path(path)
        if out.is_dir():
            raise UsageError(f'{flag} {out} is a folder: give a file name')
        if not out.parent.is_dir():
            raise UsageError(f'{flag} {out}: no folder {out.parent} to write it in (nothing '
                             'computed)')
        if flag in figures and out.suffix.lower() not in FIGURE_SUFFIXES:
            raise UsageError(f'{flag} {out}: a figure is written as '
                             f'{", ".join(FIGURE_SUFFIXES)} (named by its suffix)')
        res = out.resolve()
        for r in reads:
            if res == r or r.is_dir() and r in res.parents:
                what = 'a file of session' if r.is_dir() else 'the input'
                raise UsageError(f'{flag} {out} is {what} {r}: it would be overwritten '
                                 '(nothing computed, nothing written)')
    named = [(f, Path(p).resolve()) for f, p in outputs if p is not None and str(p) != '-']
    for i, (f, a) in enumerate(named):
        for g, b in named[i + 1:]:
            if a == b:
                raise UsageError(f'{f} and {g} name the same file {a}: give two files')


def _still(args):
    from ..poses.extract import StillParams
    return StillParams(args.still_window, args.still_tolerance, args.min_hold, args.trim,
                       args.max_gap, args.still_tolerance_mm)


def _reading(args):
    """Return the session reading of ``args`` (:class:`rvcal_ros.pipeline.SessionReading`)."""
    from ..pipeline import SessionReading
    return SessionReading(_still(args) if hasattr(args, 'still_window') else None,
                          getattr(args, 'topic', None), getattr(args, 'topic_measure', None),
                          getattr(args, 'measurement_still', None),
                          getattr(args, 'columns', None))


def load_one(path, model, args, split_verify: bool = True):
    """Return (SessionPoses, setups recorded, files): :func:`rvcal_ros.pipeline.load_session`."""
    from ..pipeline import load_session
    s = load_session(path, model, _reading(args), split_verify, say=_say)
    return s.poses, s.recorded, s.files


def _say(line: str) -> None:
    print(line, file=sys.stderr)


def cmd_calibrate(args) -> int:
    from ..pipeline import load_sessions
    if not args.session:
        from .live import run_client
        _offline_args(args, live=True)
        return run_client('calibrate', args.service, args.timeout, args.ros_args)
    model = _offline_args(args)
    setups = None if args.setups is None else [t.strip() for t in args.setups.split(',')]
    poses, model = load_sessions(args.session, model, _reading(args), setups,
                                 args.allow_missing_setups, say=_say)
    try:
        report = _calibrate_report(poses, model, args)
    except CalibrationError as exc:        # one line: the problem and where the poses came from
        raise CalibrationError(f'{exc} ({poses.described})') from None
    _say_poses(poses)
    lines = report.summary(load_model(args.true_model) if args.true_model else None,
                           args.verbose)
    if _strict_refusal(args, model, report.fit, lines):
        return EXIT_NOT_IDENTIFIABLE
    # the files first, then the summary: a reader that stops early loses no file
    if args.out:
        write_atomic(args.out, report.result_yaml())    # the whole file or the old one
    if args.plot:
        from ..output.result import plot_residuals
        plot_residuals(report.fit, args.plot, poses.listing.indices)
    print('\n'.join(lines))
    for flag, path in (('result', args.out), ('plot', args.plot)):
        if path:
            print(f'{flag} written to {path}', file=sys.stderr)
    return 0


def _calibrate_report(poses, model, args):
    """Calibrate the sessions' poses (``--gravity-from-frame``: the model levelled first)."""
    from ..pipeline import calibrate_session
    options = _calibration_options(args)
    if getattr(args, 'gravity_from_frame', False):
        model = _levelled(model, poses, options)
    return calibrate_session(poses, model, options)


def _levelled(model, poses, options):
    """Return ``model`` under the gravity its fitted levelled frame says (stderr: the tilt)."""
    from ..estimation.register import levelled, model_gravity, tilt_deg
    from ..measurement import measurement_of
    if measurement_of(model).keys.slots != 'frame':
        raise UsageError('--gravity-from-frame needs a point instrument (its levelled frame '
                         f'says where gravity is); this model\'s is {model.measurement.type}')
    g0 = model_gravity(model)
    if g0 is None:
        print('--gravity-from-frame: the model has no compliance or column bending, the '
              'gravity changes nothing', file=sys.stderr)
        return model
    setup = poses.setup if model.n_setups > 1 else None
    try:
        out, g = levelled(model, poses.q, options.fit(), setup=setup, values=poses.values)
    except ValueError as exc:
        raise CalibrationError(f'--gravity-from-frame: {exc}') from None
    tilt = tilt_deg(g, g0)
    print(f'gravity from the fitted frame: ({g[0]:.4f}, {g[1]:.4f}, {g[2]:.4f}) m/s^2 in the '
          f'base frame, {tilt:.3f} deg from the model\'s', file=sys.stderr)
    return out


def _offline_args(args, live: bool = False):
    """Refuse what ``rvcal calibrate``'s arguments cannot mean; offline: the model."""
    if live:
        if getattr(args, 'gravity_from_frame', False):
            raise UsageError('--gravity-from-frame is for the offline calibrate (give the '
                             'SESSION files)')
        if args.model:
            raise UsageError('no SESSION given: give the sessions to calibrate offline, or '
                             'leave out --model to ask the running calibrator')
        return None
    if args.ros_args:
        raise UsageError('--ros-args is for the live calibrate (no SESSION)')
    if not args.model:
        raise UsageError('--model MODEL.yaml is required to calibrate sessions (without '
                         'SESSION: ask the running calibrator)')
    check_outputs([('--out', args.out), ('--plot', args.plot)],
                  [*args.session, args.model, args.true_model, args.workspace],
                  figures=('--plot',))
    model = load_model(args.model)
    if not args.target_accuracy > 0:
        raise UsageError('--target-accuracy must be positive (mm)')
    return model


def _calibration_options(args):
    """Return ``rvcal calibrate``'s options as the pipeline takes them."""
    from ..pipeline import CalibrationOptions
    return CalibrationOptions(
        args.method, not args.no_robust, args.outlier_z, _prior_scale(args.prior_scale),
        args.target_accuracy, args.accuracy_method, args.workspace, not args.no_advice)


def _say_poses(poses) -> None:
    """Say on stderr where the poses came from and which setups were left out."""
    print(poses.described, file=sys.stderr)
    if poses.missing:
        print(f'setups without poses, left out: {", ".join(poses.missing)}', file=sys.stderr)
    for why in dict.fromkeys(why for _, why in poses.left_out):
        print(f'{why}: left out', file=sys.stderr)


def _strict_refusal(args, model, res, lines: list[str]) -> bool:
    """With --strict, refuse a free set the model asks for that is not identifiable."""
    from ..estimation.identifiability import asked_not_identified
    asked = asked_not_identified(model, res.ident) if args.strict else []
    if asked:           # a refusal: the summary says why, and nothing is written
        print(lines[0])
        print(f'rvcal calibrate: free set not identifiable (rank {res.ident.rank} of '
              f'{len(res.ident.free)}; held {", ".join(asked)}, which the model\'s free '
              'list asks to estimate); --strict: nothing written', file=sys.stderr)
    return bool(asked)


def write_atomic(path, content) -> None:
    """Write the whole file or leave the old one (:func:`rvcal_ros.cli.urdf.write_atomic`)."""
    from .urdf import write_atomic as atomic
    try:
        atomic(path, content)
    except OSError as exc:
        raise UsageError(f'{path} not written ({exc.strerror or exc}): '
                         + ('the old file is kept' if Path(path).exists() else
                            'nothing written')) from None


def _prior_scale(text):
    """Read --prior-scale: a positive number, auto, or None (the model's)."""
    if text is None or text == 'auto':
        return text
    try:
        x = float(text)
    except ValueError:
        x = float('nan')
    if not (np.isfinite(x) and x > 0):
        raise UsageError(f'--prior-scale must be a positive number or auto, got {text!r}')
    return x


def cmd_simulate(args) -> int:
    from ..poses.table import is_table, write_table
    from ..simulate import perturb, simulate_session, write_session
    from ..errors import SimulationError
    model = load_model(args.model)
    if args.poses < 1:
        raise UsageError('--poses must be at least 1')
    out = Path(args.out)
    if out.exists() or out.is_symlink():
        if not args.force:
            raise UsageError(f'{out} exists; rvcal never overwrites a session (--force '
                             'replaces it)')
        _replaceable(out)
    setups = None
    if args.setup is not None:
        if args.setup not in model.setup_names or not args.setup:
            raise UsageError(f'--setup {args.setup!r} is not a setup of model {model.name!r}'
                             f' (setups: {", ".join(model.setup_names) or "none"})')
        setups = [model.setup_names.index(args.setup)]
    rng = np.random.default_rng(args.seed)
    truth = load_model(args.true_model) if args.true_model else perturb(model, rng)

    def geometry(m):           # a truth may have a compliance the model does not
        return [n for n in m.layout.names if m.layout.param(n).group != 'compliance']
    if geometry(truth) != geometry(model):
        raise UsageError(f'--true-model {args.true_model} does not have the parameters of '
                         f'{args.model} (other joints, setups or bars)')
    print(f'simulating {args.poses} holds of {truth.name} ...', file=sys.stderr)
    if args.truth_deprecated:
        print('rvcal simulate: --truth is now --truth-out (it writes the truth; '
              '--true-model reads one)', file=sys.stderr)
        args.truth_out = args.truth_out or args.truth_deprecated
    un = _unmodelled(args, model)
    try:
        sim = simulate_session(model, args.poses, seed=args.seed, truth=truth,
                               rate_hz=args.rate, hold_s=args.hold, n_gross=args.gross,
                               setups=setups, unmodelled=un)
    except SimulationError as exc:
        raise UsageError(str(exc)) from None
    captures = args.captures or model.n_setups > 1
    if args.force and (out.exists() or out.is_symlink()):
        _remove_session(out)    # --force: simulated, then the old one replaced
    if is_table(out):           # the captures (and measured values) as a pose table
        from ..simulate import hold_captures
        write_table(out, model, hold_captures(sim), sim.values,
                    [model.setup_names[k] for k in sim.hold_setup])
        captures = True
    else:
        write_session(sim, model, out, captures=captures)
    if args.truth_out:
        sim.truth.save(args.truth_out)
    what = (f'{len(sim.holds)} poses (the captures of {len(sim.t)} JointState samples)'
            if is_table(out) else f'{len(sim.t)} JointState messages, {len(sim.holds)} holds')
    print(f'{out}: {what}'
          + (' of setup' + ('s ' if len(set(sim.hold_setup)) > 1 else ' ')
             + ', '.join(dict.fromkeys(model.setup_names[k] for k in sim.hold_setup))
             if model.n_setups > 1 else '')
          + (', captured as the recorder does' if captures and not is_table(out) else '')
          + (f', gross errors at holds {list(map(int, sim.gross))}' if len(sim.gross) else '')
          + (f'; errors the model does not have: {un.describe()}' if un.any else '')
          + (f'; truth in {args.truth_out}' if args.truth_out else '')
          + (' (backlash is not in the truth file: it depends on the path)'
             if args.truth_out and un.backlash_deg else ''))
    return 0


SESSION_FILES = ('.mcap', '.mcap.zstd', '.csv', '.yaml', '.bak')


def _replaceable(out: Path) -> None:
    """Refuse ``--force`` on what is not a session (a folder of other files, a symlink)."""
    if out.is_symlink():
        raise UsageError(f'{out} is a symbolic link: --force replaces sessions only')
    if out.is_dir():
        other = [f.name for f in out.iterdir()
                 if not f.is_file() or not f.name.endswith(SESSION_FILES)]
        if other:
            raise UsageError(f'{out} holds {", ".join(sorted(other)[:3])}, not only a '
                             'session\'s files: --force replaces sessions only (nothing '
                             'removed)')
    elif not out.name.endswith(SESSION_FILES):
        raise UsageError(f'{out} is not a session file (.mcap, .csv): --force replaces '
                         'sessions only (nothing removed)')


def _remove_session(out: Path) -> None:
    if out.is_dir():
        for f in out.iterdir():
            f.unlink()
        out.rmdir()
    else:
        out.unlink()


def _unmodelled(args, model):
    """Return the unmodelled errors the simulate flags ask for (refused in one line)."""
    from ..simulate import Unmodelled, parse_bent_link
    from ..errors import SimulationError
    for flag, v in (('--backlash-deg', args.backlash_deg), ('--compliance', args.compliance)):
        if not (v >= 0 and np.isfinite(v)):
            raise UsageError(f'{flag} must be a finite number >= 0, got {v:g}')
    try:
        deg, named = parse_bent_link(args.bent_link or '')
    except SimulationError as exc:
        raise UsageError(str(exc)) from None
    if not np.isfinite(deg):
        raise UsageError('--bent-link must be finite')
    return Unmodelled(args.backlash_deg, args.compliance, deg, named)


def _info_table(args) -> int:
    import csv
    if not Path(args.session).is_file():
        raise UsageError(f'session not found: {args.session}')
    with open(args.session, newline='', encoding='utf-8-sig') as f:
        rows = [r for r in csv.reader(f) if any(c.strip() for c in r)]
    print(f'path: {args.session}')
    print('format: pose table (CSV)')
    print(f'columns: {", ".join(rows[0]) if rows else "none"}')
    print(f'rows: {max(len(rows) - 1, 0)}')
    if args.model:
        model = load_model(args.model)
        print(load_one(args.session, model, args)[0].describe())
    return 0


def _measurement_lines(model, info: dict) -> list[str]:
    """Return what a session holds of the model's instrument: its topics and counts."""
    from ..bag.measurements import MEASUREMENTS_TOPIC
    from ..measurement import measurement_of
    from ..poses.measured import measures
    if not measures(model):
        return []
    kind = model.measurement.type
    want = measurement_of(model).message_type
    topics = info.get('topics') or {}
    found = {t: v for t, v in topics.items() if v.get('type') == want}
    named = model.measurement.topic
    lines = [f'measurement: {kind} instrument ({want}); model topic '
             f'{named or "(none: the one topic of that type)"}']
    for t, v in found.items():
        role = 'captured measurements' if t == MEASUREMENTS_TOPIC else 'stream'
        lines.append(f'  {t}: {v.get("count", 0)} messages ({role})')
    if named and named not in topics:
        lines.append(f'  {named}: not in the session')
    elif named and named in topics and topics[named].get('type') != want:
        lines.append(f'  {named}: {topics[named].get("type")}, not {want}')
    if not found:
        lines.append(f'  no {want} topic in the session')
    return lines


def _utc(ns: int | None) -> str:
    """Return a log time (ns since 1970) as ISO 8601 UTC to the millisecond."""
    import datetime
    if ns is None:
        return 'none'
    try:
        t = datetime.datetime.fromtimestamp(ns / 1e9, datetime.timezone.utc)
    except (OverflowError, OSError, ValueError):
        return f'{ns / 1e9:.3f} s'
    return t.strftime('%Y-%m-%dT%H:%M:%S.') + f'{t.microsecond // 1000:03d}Z'


def info_lines(info: dict) -> list[str]:
    """Return what :func:`~rvcal_ros.bag.session_info` found as lines for a person."""
    lines = [f'path: {info["path"]}', 'files:'] + [f'  {f}' for f in info['files']]
    lines += [f'complete: {"yes" if info["complete"] else "no"}',
              f'start: {_utc(info["start_ns"])} (log time)',
              f'end: {_utc(info["end_ns"])}',
              f'duration: {info["duration_s"]:.3f} s',
              f'messages: {info["message_count"]}', 'topics:']
    lines += [f'  {t}: {v["count"]} message{"" if v["count"] == 1 else "s"} ({v["type"]})'
              for t, v in info['topics'].items()] or ['  none']
    lines.append(f'metadata: {", ".join(info["metadata"]) or "none"}')
    if info.get('library'):
        lines.append(f'written by: {info["library"]}')
    for key in ('unfinished', 'damaged_chunks'):       # skipped by every reader
        lines.append(f'{key}: {len(info[key])}')
        lines += [f'  {v}' for v in info[key]]
    return lines


def _recorder_lines(session) -> list[str]:
    """Return the recorder session a log holds and how it ended (reset, or not said)."""
    from ..bag.captured import session_events
    from ..bag.sessions import topic_types
    from ..bag.common import EVENTS_TOPIC
    from ..errors import SessionError
    try:
        if EVENTS_TOPIC not in topic_types(session):
            return []
        events = list(session_events(session))
    except SessionError:
        return []                   # the lines above and the pose reader say what is wrong
    names = list(dict.fromkeys(e['session'] for e in events
                               if isinstance(e.get('session'), str)))
    if not names:
        return []
    last = events[-1] if events else {}
    n = last.get('poses')
    kept = f' with {n} pose{"" if n == 1 else "s"}' if isinstance(n, int) else ''
    ended = f'; finished by a reset{kept}' if last.get('event') == 'reset' else ''
    return [f'recorder session: {", ".join(names)}{ended}']


def cmd_info(args) -> int:
    from ..bag import open_session, session_info
    from ..poses.table import is_table
    if is_table(args.session):
        return _info_table(args)
    session = open_session(args.session)
    info = session_info(session)
    for line in info_lines(info) + _recorder_lines(session):
        print(line)
    if args.model:
        model = load_model(args.model)
        for line in _measurement_lines(model, info):
            print(line)
        print(load_one(args.session, model, args)[0].describe())
    return 0


def _session_setups(model, name, n, rec, given=None):
    """Return the setup index of each of a session's n poses (None: a single placement)."""
    from ..poses.setups import setup_indices
    if model.n_setups == 1 and model.setup_names[0] == '':
        if given:
            raise UsageError(f'model {model.name!r} has one placement: --setups is for '
                             'models with setups')
        return None
    if given:
        if given not in model.setup_names:
            raise UsageError(f'--setups: setup {given!r} is not in model {model.name!r} '
                             f'(setups: {", ".join(model.setup_names)})')
        return np.full(n, model.setup_names.index(given), dtype=int)
    if rec is None or not all(rec):
        raise UsageError(f'session {name} records no setup for every pose: give --setups '
                         f'(one of {", ".join(model.setup_names)} per session)')
    return setup_indices(model, rec, f' in session {name}')


def _recorded_model(path):
    """Return the model a session log recorded in its metadata, or None (none, unreadable)."""
    from ..bag import session_metadata
    from ..model import model_from_yaml
    from ..errors import ModelError
    entry = session_metadata(path).get('rvcal_model') or {}
    try:
        return model_from_yaml(entry['yaml'], f'{path} (recorded model)')
    except (KeyError, TypeError, ModelError):
        return None


def cmd_verify(args) -> int:
    from ..output.verify import Verifier, format_verify, verify_document
    from ..errors import VerifyError
    from ..pipeline import load_session, with_approaches
    from ..poses.table import is_table
    from ..yamlfile import dump_yaml, read_yaml
    check_outputs([('--out', args.out)], [args.result, *args.session])
    verifier = Verifier(read_yaml(args.result, 'result file', VerifyError), args.result)
    model = verifier.calibrated
    given = [t.strip() for t in args.setups.split(',')] if args.setups else None
    if given is not None and len(given) != len(args.session):
        raise UsageError(f'--setups gives {len(given)} names for {len(args.session)} '
                         'sessions (one setup per session, in order)')
    register = _register_spec(args)
    sessions, ways = [], []
    for k, path in enumerate(args.session):
        recorded = None
        if Path(path).exists() and not is_table(path):
            recorded = _recorded_model(path)
            verifier.check_recorded(str(path), recorded, register is not None)
        only = getattr(args, 'verify_captures', False)
        if register is not None:
            sessions.append(_registered_session(verifier, path, args, register, recorded,
                                                given[k] if given else None))
            continue
        loaded = load_session(path, model, _reading(args), only, say=_say)
        ways.append(loaded)                 # a backlash by approach: the session's order
        poses, rec = loaded.poses, loaded.recorded
        verifier.check(str(path), poses)
        print(poses.describe(), file=sys.stderr)
        q, values = poses.q, poses.values
        if only:              # the session's role: verify captures alone
            if poses.verify is None:
                raise VerifyError(f'session {path} has no verify capture (role verify): '
                                  'leave out --verify-captures to verify on all its poses')
            q, values, rec = poses.verify['q'], poses.verify['values'], poses.verify['recorded']
            q, values, rec = _without_new_stations(path, q, values, rec,
                                                   poses.verify.get('roles'), model)
        n = len(q)
        S = _session_setups(model, path, n, rec, given[k] if given else None)
        if not n:
            raise VerifyError(f'session {path} has no pose to verify')
        fitted = verifier.fitted_poses(str(path), q, poses.session_id, only,
                                       args.allow_fitted)
        if fitted:
            print(f'{path}: {fitted} of {n} poses are the calibration\'s own (fitted), '
                  'evaluated as --allow-fitted asks: not a verification', file=sys.stderr)
        sessions.append((str(path), q, S, values, fitted))
    verifier.calibrated = with_approaches(verifier.calibrated, ways)
    if verifier.fitted is None:
        print(f'{args.result} records no pose digests (written before they were): whether '
              'these poses were fitted cannot be told', file=sys.stderr)
    if register is not None:
        from ..output.verify import registered_document
        doc = registered_document(verifier, [s[0] for s in sessions],
                                  [s[1] for s in sessions])
    else:
        doc = verify_document(verifier, sessions)
    if args.out:                  # the file first, then the figures
        write_atomic(args.out, dump_yaml(doc, sort_keys=False, default_flow_style=None,
                                         width=100))
    print(format_verify(doc))
    if args.out:
        print(f'verification written to {args.out}', file=sys.stderr)
    return 0


def _without_new_stations(path, q, values, rec, roles, model):
    """
    Return a session's verify captures but those of a new station or pivot (said on stderr).

    A station the recorder registered live (its role register captures) is judged on
    its own registration: ``rvcal calibrate`` of the session gives its figures.
    """
    if not roles or 'register' not in roles or rec is None:
        return q, values, rec
    from ..measurement import placement_word
    new = {r for r, role in zip(rec, roles) if role == 'register'}
    keep = np.array([r not in new for r in rec], dtype=bool)
    word = placement_word(model)
    print(f'{path}: the captures of new {word}{"s" if len(new) > 1 else ""} '
          f'{", ".join(sorted(new))} ({int((~keep).sum())}: registered live on their role '
          'register ones) are left out: rvcal calibrate of the session judges them as the '
          'calibrator did', file=sys.stderr)
    kept = [r for r, k in zip(rec, keep) if k]
    return q[keep], None if values is None else values[keep], kept


def _register_spec(args):
    """Return ``--register``'s (N, COLUMN, VALUE), or None; refuse what it does not take."""
    from ..output.verify import parse_register
    spec = getattr(args, 'register', None)
    per = getattr(args, 'register_per', None)
    if spec is None:
        if per:
            raise UsageError('--register-per COLUMN needs --register N|COLUMN=VALUE (the '
                             'poses each registration is made on)')
        if getattr(args, 'gravity_from_frame', False):
            raise UsageError('--gravity-from-frame needs --register N|COLUMN=VALUE (the '
                             'gravity follows the frame registered there)')
        if getattr(args, 'gravity_columns', None):
            raise UsageError('--gravity-columns needs --register N|COLUMN=VALUE (the '
                             'accelerometer is read on the registering poses)')
        return None
    if getattr(args, 'gravity_from_frame', False) and getattr(args, 'gravity_columns', None):
        raise UsageError('--gravity-from-frame and --gravity-columns are two sources of the '
                         'gravity: give one')
    if getattr(args, 'verify_captures', False):
        raise UsageError('--register judges the poses it does not name: --verify-captures '
                         'is not taken with it (name the registering poses instead)')
    return parse_register(spec)


def _registered_session(verifier, path, args, spec, recorded, given):
    """Return (Registered, fitted poses) of one session judged after a re-registration."""
    from ..output.verify import Registered, register_groups
    from ..pipeline import load_session
    from ..poses.table import column_cells, is_table
    reading = _reading(args)
    reading.any_role = True              # role=stationing names the registering rows
    reading.read_elsewhere = tuple(c for c in (
        spec[1], args.register_per,
        *(c.strip() for c in (getattr(args, 'gravity_columns', None) or '').split(',')))
        if c)                            # the registration's own columns, read below
    s = load_session(path, verifier.calibrated, reading, False, say=_say)
    poses, rec = s.poses, s.recorded
    verifier.check(str(path), poses)
    print(poses.describe(), file=sys.stderr)
    n = len(poses.q)
    if not n:
        raise UsageError(f'session {path} has no pose to verify')
    table = is_table(path)

    def cells(column):
        if table:
            return column_cells(path, column)
        if column == 'setup':
            return None if rec is None else [c or '' for c in rec]
        if column == 'role':
            return None if poses.roles is None else list(poses.roles)
        raise UsageError(f'session {path} is a recorded session: its poses are named by '
                         f'setup or role, not {column!r} (a pose table names any column)')
    groups = register_groups(str(path), n, spec, cells, args.register_per)
    model = verifier.calibrated
    if getattr(args, 'gravity_from_frame', False):
        from ..measurement import measurement_of
        if measurement_of(model).keys.slots != 'frame':
            raise UsageError('--gravity-from-frame needs a point instrument (its levelled '
                             f'frame says where gravity is); this calibration\'s is '
                             f'{model.measurement.type}')
        if model.compliance is None and model.bending is None:
            print(f'{path}: --gravity-from-frame: the calibration has no compliance or '
                  'column bending, the gravity changes no prediction (the tilt is '
                  'reported)', file=sys.stderr)
    S = _session_setups(verifier.calibrated, path, n, rec, given)
    judged = np.concatenate([g[2] for g in groups])
    fitted = verifier.fitted_poses(str(path), poses.q[np.sort(judged)], poses.session_id,
                                   False, args.allow_fitted)
    part = Registered(verifier, str(path), poses.q, S, poses.values, groups,
                      args.register_per, recorded, gravity=_registered_gravity(
                          args, path, groups, cells if table else None))
    print(f'{path}: the instrument registered on {part.n_reg} poses'
          + (f' ({len(groups)} {args.register_per} values)' if args.register_per else '')
          + f', {len(part.judged)} judged', file=sys.stderr)
    return part, fitted


def _registered_gravity(args, path, groups, cells):
    """
    Return ``Registered``'s gravity: None, 'frame', or {group: (3,) m/s^2} from columns.

    ``--gravity-columns AX,AY,AZ``: the mean reading over each group's registering poses,
    negated (an accelerometer at rest reads +g up). Refused: not a table, a column
    missing, a cell not a number, a mean not of a sensor at rest (8-11.5 m/s^2).
    """
    if getattr(args, 'gravity_from_frame', False):
        return 'frame'
    spec = getattr(args, 'gravity_columns', None)
    if not spec:
        return None
    names = [c.strip() for c in spec.split(',')]
    if len(names) != 3 or not all(names):
        raise UsageError(f'--gravity-columns {spec!r}: give three columns AX,AY,AZ')
    if cells is None:
        raise UsageError(f'--gravity-columns: session {path} is not a pose table (the '
                         'accelerometer is read from a table\'s columns)')
    cols = []
    for c in names:
        got = cells(c)
        if got is None:
            raise UsageError(f'--gravity-columns: session {path} has no column {c!r}')
        cols.append(got)
    out = {}
    for key, reg, _ in groups:
        try:
            a = np.array([[float(col[i]) for col in cols] for i in reg], dtype=float)
        except ValueError:
            raise UsageError(f'--gravity-columns: session {path}: a cell of '
                             f'{", ".join(names)} is not a number') from None
        g = -np.mean(a, axis=0)
        size = float(np.linalg.norm(g)) if np.all(np.isfinite(g)) else 0.0
        if not 8.0 <= size <= 11.5:
            where = f' ({args.register_per} {key})' if args.register_per else ''
            raise UsageError(f'--gravity-columns: session {path}{where}: the mean reading '
                             f'is {size:.3g} m/s^2, not an accelerometer at rest (m/s^2)')
        out[key] = g
    return out


def cmd_table(args) -> int:
    from ..poses.table import write_table
    model = load_model(args.model)
    out = Path(args.out)
    if out.exists() and Path(args.session).exists() and out.resolve() == \
            Path(args.session).resolve():
        raise UsageError(f'--out {out} is the session itself')
    check_outputs([('--out', out)], [args.session, args.model])
    poses, rec, _ = load_one(args.session, model, args, split_verify=False)
    print(poses.describe(), file=sys.stderr)
    if not len(poses.q):
        raise UsageError(f'session {args.session} has no pose: nothing written')
    write_table(out, model, poses.q, poses.values, rec, poses.roles)
    n_verify = sum(r == 'verify' for r in poses.roles or [])
    print(f'{out}: {len(poses.q)} poses'
          + (f' ({n_verify} verify captures, role column verify: every reader keeps them '
             'out of the fit)' if n_verify else ''), file=sys.stderr)
    return 0


def cmd_repair(args) -> int:
    from ..bag import repair
    if not Path(args.session).exists():
        raise UsageError(f'session not found: {args.session}')
    out = repair(args.session, args.out)
    if out is None:
        print(f'{args.session}: complete, nothing to repair (nothing written)')
    else:
        print(f'repaired session written to {out}')
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog='rvcal', description='Closed-loop ball-bar kinematic '
                       'calibration of robot arms. Each command has --help.')
    p.add_argument('--debug', action='store_true', help='show tracebacks')
    sub = p.add_subparsers(dest='command', metavar='COMMAND')

    c = sub.add_parser('calibrate', help='calibrate recorded sessions (or, without SESSION, '
                       'ask the running calibrator)',
                       description='Calibrate the free parameters of MODEL from SESSION (a '
                       'rosbag2 bag folder or a .mcap file); several sessions of a model '
                       'with setups (one placement each) calibrate one robot together. '
                       'Without SESSION and --model: call the running calibrator\'s '
                       '/rvcal/calibrate service (exit 0 done, 3 refused, 4 no answer).')
    c.add_argument('session', nargs='*', metavar='SESSION')
    c.add_argument('--model', help='model YAML (mm, deg); required with SESSION')
    c.add_argument('--out', help='write the result YAML here')
    c.add_argument('--strict', action='store_true',
                   help='exit 3, writing nothing, when a parameter the model\'s free list '
                        'names is not identifiable (free: auto holds only the gauge: '
                        'accepted)')
    c.add_argument('--plot', help='PNG of residuals before/after per pose')
    c.add_argument('--verbose', '-v', action='store_true',
                   help='list every parameter, every null direction as a combination and '
                        'the held ones (the summary groups them)')
    c.add_argument('--true-model', '--truth', dest='true_model', metavar='TRUTH.yaml',
                   help='a true model to print beside (a simulated session\'s, from '
                        'simulate --truth-out); --truth is the same option')
    c.add_argument('--method', choices=('lm', 'gn'), default='lm',
                   help='lm: Levenberg-Marquardt (default); gn: the paper\'s Gauss-Newton')
    c.add_argument('--no-robust', action='store_true',
                   help='no robust loss and no outlier rejection')
    c.add_argument('--outlier-z', type=float, default=4.5,
                   help='reject poses beyond this many residual sigmas (default 4.5)')
    c.add_argument('--prior-scale', metavar='S|auto',
                   help='multiply every MAP prior 1-sigma by S, or choose it (and whether '
                        'to estimate a compliance block) by 10-fold cross-validation: auto '
                        '(default: the model\'s prior_scale, 1)')
    c.add_argument('--setups', metavar='A,B,...',
                   help='the setup of each session, in order (default: what each session '
                        'recorded)')
    c.add_argument('--allow-missing-setups', action='store_true',
                   help='calibrate even if a setup of the model has no poses (it is left '
                        'out)')
    c.add_argument('--workspace', metavar='W.yaml',
                   help='predict the distance accuracy over these task poses (YAML list '
                        'of {joint: deg}) instead of the captured ones')
    c.add_argument('--target-accuracy', type=float, default=0.1, metavar='MM',
                   help='predicted distance error (1 sigma RMS, mm) the calibration should '
                        'meet; a verdict line says what would help when it does not '
                        '(default 0.1)')
    c.add_argument('--accuracy-method', choices=('auto', 'linear', 'bootstrap'),
                   default='auto', help='how to predict the distance accuracy: first order, '
                                        'a parametric bootstrap, or auto (first order '
                                        'checked by a short bootstrap; default)')
    c.add_argument('--no-advice', action='store_true',
                   help='do not search for a placement to suggest when the target is missed')
    c.add_argument('--gravity-from-frame', action='store_true',
                   help='a point instrument whose frame is levelled (z up: a total station, '
                        'a levelled tracker) and a robot that may stand tilted: the '
                        'compliance and column bending are put under the gravity the fitted '
                        'frame says (fitted again until it settles), the result keeps it')
    _still_args(c)
    _table_args(c)
    from .live import add_client_args
    add_client_args(c, 'calibrate', 'live (no SESSION): the running calibrator')
    c.set_defaults(func=cmd_calibrate, ros_client=True)

    s = sub.add_parser('simulate', help='simulate a hand-guided session',
                       formatter_class=DefaultsHelpFormatter,
                       description='Write a simulated hand-guided ball-bar session of a '
                       'robot whose true parameters differ from MODEL: a /joint_states '
                       'stream with still holds (and the captures, as the recorder logs '
                       'them, with --captures or a model with setups).')
    s.add_argument('--model', required=True, help='the nominal model YAML')
    s.add_argument('--out', required=True, help='bag folder (or a path ending in .mcap, or '
                                                'in .csv: a pose table of the captures and '
                                                'measured values); never overwritten '
                                                'without --force')
    s.add_argument('--force', action='store_true',
                   help='replace --out when it is a session already (a bag folder, .mcap '
                        'or .csv); without it an existing session is refused')
    s.add_argument('--poses', type=int, default=50, help='still holds (per setup)')
    s.add_argument('--seed', type=int, default=0, help='random seed (truth, path, noise)')
    s.add_argument('--truth-out', metavar='TRUTH.yaml',
                   help='write the true model here (for calibrate --true-model)')
    s.add_argument('--truth', dest='truth_deprecated', help=argparse.SUPPRESS)
    s.add_argument('--true-model', metavar='TRUTH.yaml',
                   help='use this model as the truth instead of a random perturbation')
    s.add_argument('--rate', type=float, default=100.0, help='JointState rate (Hz)')
    s.add_argument('--hold', type=float, default=2.0, help='hold duration (s)')
    s.add_argument('--gross', type=int, default=0,
                   help='holds with a 2-4 mm gross error (bar slipped)')
    u = s.add_argument_group('errors the model does not have (so that the goodness of fit '
                             'and the prediction meet a known truth)')
    u.add_argument('--backlash-deg', type=float, default=0.0, metavar='B',
                   help='gear backlash of every revolute joint: its link lags the encoder '
                        'by B/2 in the direction it last moved (default %(default)s)')
    u.add_argument('--compliance', type=float, default=0.0, metavar='C',
                   help='joint compliance under gravity of every revolute joint, deg/(N m): '
                        'the model\'s bodies, the URDF\'s inertials, or 2 kg point masses at '
                        'the joints (default %(default)s)')
    u.add_argument('--bent-link', metavar='DEG|NAME=VALUE',
                   help='a bent link the free set has no parameter for: a twist of DEG about '
                        'the middle joint\'s y axis (dh/mdh beta), or NAME=VALUE added to a '
                        'parameter that is not free')
    s.add_argument('--setup', metavar='NAME',
                   help='a model with setups: simulate this setup only (default: every '
                        'setup in turn, --poses holds each, in one session)')
    s.add_argument('--captures', action='store_true',
                   help='also write /rvcal/poses and /rvcal/events as the recorder does '
                        '(always on for a model with setups: they record each pose\'s '
                        'setup)')
    s.set_defaults(func=cmd_simulate)

    i = sub.add_parser('info', help='what a session holds',
                       description='Print what a session holds: files, topics and message '
                       'counts, time span, whether it is complete, metadata and damaged '
                       'chunks; with --model, also how many poses a calibration would use.')
    i.add_argument('session')
    i.add_argument('--model', help='also count the poses this model would use, and show '
                                   'its instrument\'s topics')
    _still_args(i)
    _table_args(i)
    i.set_defaults(func=cmd_info)

    v = sub.add_parser('verify', help='the calibrated model on poses not used to calibrate',
                       description='Evaluate the calibrated model of RESULT (nothing '
                       're-estimated) on each SESSION (bag, .mcap or pose table): poses, RMS '
                       'of the error norm (mm; per axis for a point instrument), max, the '
                       'nominal robot\'s RMS (the result\'s baseline: joints as drawn, the '
                       'instrument fitted on the calibration\'s poses) and the RMS the '
                       'calibration predicts for those poses; per session and for all.')
    v.add_argument('result', metavar='RESULT.yaml')
    v.add_argument('session', nargs='+', metavar='SESSION')
    v.add_argument('--out', metavar='VERIFY.yaml', help='write the figures here')
    v.add_argument('--setups', metavar='A,B,...',
                   help='the setup of each session, in order (default: what each recorded)')
    v.add_argument('--verify-captures', action='store_true',
                   help='only the captures made with the recorder\'s role verify (default: '
                   'every pose of each session)')
    v.add_argument('--register', metavar='N|COLUMN=VALUE',
                   help='re-fit only the instrument\'s own parameters (point: the sensor '
                        'frame; ball-bar: the pivot; distance: the stations) on the first N '
                        'poses of each session, or on the rows whose COLUMN has VALUE '
                        '(e.g. role=stationing), then judge the other poses: a moved '
                        'tracker, pivot or station')
    v.add_argument('--register-per', metavar='COLUMN',
                   help='with --register: one registration per value of COLUMN (e.g. '
                        'station), each judging its own poses')
    v.add_argument('--gravity-from-frame', action='store_true',
                   help='with --register of a point instrument whose frame is levelled '
                        '(z up: a total station, a levelled tracker): the robot may stand '
                        'tilted, the model\'s compliance and column bending are put under the '
                        'gravity each registered frame says (iterated with the fit)')
    v.add_argument('--gravity-columns', metavar='AX,AY,AZ',
                   help='with --register on a pose table: columns of an accelerometer on '
                        'the robot\'s base (m/s^2, base frame, its reading at rest: +9.8 up) '
                        'whose mean over each registration\'s poses gives the gravity the '
                        'compliance and column bending are put under (a tilted robot)')
    v.add_argument('--allow-fitted', action='store_true',
                   help='evaluate poses the calibration was fitted to (its own session) '
                        'instead of refusing: counted as fitted_poses, not a verification')
    _still_args(v)
    _table_args(v)
    v.set_defaults(func=cmd_verify)

    t = sub.add_parser('table', help='write a session\'s poses as a CSV pose table',
                       description='Write the poses of SESSION (captured, or extracted from '
                       'the still stretches) and their measured values as a pose table: a '
                       'header row, one row per pose, joints in rad (m prismatic), x,y,z or '
                       'distance in m, setup when recorded. rvcal calibrate, verify and plan '
                       '--next read it back.')
    t.add_argument('session', metavar='SESSION')
    t.add_argument('--model', required=True, help='model YAML (its joints and instrument)')
    t.add_argument('--out', required=True, metavar='POSES.csv', help='the table to write')
    _still_args(t)
    _table_args(t)
    t.set_defaults(func=cmd_table)

    r = sub.add_parser('repair', help='complete a session whose writer was killed',
                       description='Rewrite a session whose recorder was killed (no footer, '
                       'no metadata.yaml, damaged chunks) into a complete one that every '
                       'reader opens, keeping every complete message. In place after '
                       'keeping a .bak copy, or into --out. A complete session is left '
                       'alone: nothing is written.')
    r.add_argument('session')
    r.add_argument('--out', help='write here (default: in place, keeping a .bak)')
    r.set_defaults(func=cmd_repair)

    for name in COMMAND_MODULES:
        try:
            mod = importlib.import_module(name)
        except ImportError as exc:        # a ROS-less install still calibrates
            if 'rclpy' not in str(exc) and name.split('.')[-1] not in str(exc):
                raise
            continue
        mod.register(sub)
    return p


def split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """
    Return (rvcal's arguments, the ROS arguments: ``--ros-args ...`` up to a ``--``).

    The live clients take ROS arguments as a node does (``--ros-args -r __ns:=/cell2``).
    """
    if '--ros-args' not in argv:
        return list(argv), []
    i = argv.index('--ros-args')
    j = argv.index('--', i) if '--' in argv[i:] else len(argv)
    return argv[:i] + argv[j + 1:], argv[i:j]


def main(argv: list[str] | None = None) -> int:
    out, err = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = QuietPipe(out), QuietPipe(err)    # a closed pipe: no error
    try:
        code = _main(argv)
        sys.stdout.flush()
        sys.stderr.flush()
        return code
    finally:
        sys.stdout, sys.stderr = out, err


def _main(argv: list[str] | None) -> int:
    parser = build_parser()
    argv, ros_args = split_ros_args(list(sys.argv[1:] if argv is None else argv))
    args = parser.parse_args(argv)
    if not getattr(args, 'func', None):
        parser.print_help()
        return EXIT_BAD_INPUT
    args.ros_args = ros_args
    if ros_args and not getattr(args, 'ros_client', False):
        parser.exit(EXIT_BAD_INPUT, f'rvcal {args.command}: error: --ros-args is for the '
                                    'live commands (capture, discard, reset, calibrate, '
                                    'param, status)\n')
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except (RvcalError, OSError) as exc:      # bad input; anything else is a bug: exit 1
        if args.debug:
            raise
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if isinstance(exc, OSError) and exc.filename:
            msg = f'{exc.strerror}: {exc.filename}'
        print(f'rvcal {args.command}: error: {msg}', file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == '__main__':
    sys.exit(main())
