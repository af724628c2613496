"""
Several sessions, several placements: which setup each captured pose belongs to.

More in docs/modules.md, ``rvcal_ros/poses/setups.py``.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from ..errors import SetupError
from ..model import Model


def recorded_setups(session, poses) -> list[str] | None:
    """
    Return the setup name recorded with each of a session's poses, or None.

    None when it recorded none (an old log, or poses extracted from /joint_states without
    a session_start that names a setup). ``session``: an OpenedSession; ``poses``: its
    :class:`~rvcal_ros.poses.session.SessionPoses` (captured ones carry their setups).
    """
    from ..bag.captured import session_events
    n_poses = len(poses.q)
    if poses.source == 'captured':
        names = list(poses.setups or [])
        return names if len(names) == n_poses and any(names) else None
    starts = [str(event.get('setup') or '') for event in session_events(session)
              if event.get('event') == 'session_start']
    if starts and len(set(starts)) == 1 and starts[0]:
        return [starts[0]] * n_poses
    return None


@dataclass
class SessionPart:
    name: str                         # how the session is named in messages (its path)
    q: np.ndarray                     # (N, J) rad
    recorded: list[str] | None        # per pose, or None
    describe: str = ''
    session_id: str | None = None     # the recorder session its events name
    files: list = field(default_factory=list)   # (st_dev, st_ino) of each of its files


@dataclass
class Combined:
    model: Model                      # the model calibrated (without setups lacking poses)
    q: np.ndarray                     # (N, J), in setup order
    setup: np.ndarray                 # (N,) setup index of each pose
    order: np.ndarray                 # (N,) index into the sessions' concatenation
    parts: list[dict] = field(default_factory=list)   # per session: name, setup, poses
    missing: list[str] = field(default_factory=list)  # setups without poses (held)
    left_out: list = field(default_factory=list)      # (row of the concatenation, reason)
    #                                                   of poses of setups left out

    def counts(self) -> dict[str, int]:
        names = self.model.setup_names
        return {names[k]: int(np.sum(self.setup == k)) for k in range(len(names))}


def _known(model: Model) -> str:
    return ', '.join(repr(n) if n else "'' (one placement)" for n in model.setup_names)


def setup_indices(model: Model, names: list[str], where: str = '') -> np.ndarray:
    """Return the setup index of each name; an unknown one is refused, naming it."""
    out = []
    for i, n in enumerate(names):
        if n not in model.setup_names:
            raise SetupError(f'setup {n!r} used by a capture{where} (pose {i}) is not in '
                             f'model {model.name!r} (setups: {_known(model)})')
        out.append(model.setup_names.index(n))
    return np.array(out, dtype=int)


def combine(model: Model, parts: list[SessionPart], setups: list[str] | None = None,
            allow_missing: bool = False) -> Combined:
    """
    Combine the poses of several sessions, each assigned its setup, in the model's setup order.

    ``setups``: one name per session (the command line's ``--setups``), or None for what
    each session recorded.
    """
    single = model.n_setups == 1 and model.setup_names[0] == ''
    if setups is not None:
        if single:
            raise SetupError(f'model {model.name!r} has one placement (pivot, bar_length): '
                             f'--setups is for models with setups')
        if len(setups) != len(parts):
            raise SetupError(f'--setups gives {len(setups)} name'
                             f'{"s" if len(setups) != 1 else ""} for {len(parts)} session'
                             f'{"s" if len(parts) != 1 else ""} (one setup per session, '
                             f'in order)')
        for s in setups:
            if s not in model.setup_names:
                raise SetupError(f'--setups: setup {s!r} is not in model {model.name!r} '
                                 f'(setups: {_known(model)})')
    distinct_sessions(parts)
    qs, S, info = [], [], []
    for k, part in enumerate(parts):
        n = len(part.q)
        rec = part.recorded
        if setups is not None:
            given = setups[k]
            if rec is not None:
                bad = [i for i, r in enumerate(rec) if r and r != given]
                if bad:
                    raise SetupError(f'session {part.name} recorded setup {rec[bad[0]]!r} '
                                     f'for pose {bad[0]} but --setups gives {given!r} for '
                                     f'it')
            idx = np.full(n, model.setup_names.index(given), dtype=int)
        elif rec is None:
            if not single:
                raise SetupError(f'session {part.name} records no setup: give --setups '
                                 f'(one of {_known(model)} per session)')
            idx = np.zeros(n, dtype=int)
        else:
            names = ['' if single and not r else r for r in rec]
            if not single and any(not r for r in names):
                i = next(i for i, r in enumerate(names) if not r)
                raise SetupError(f'session {part.name} pose {i} records no setup: give '
                                 f'--setups')
            idx = setup_indices(model, names, f' in session {part.name}')
        qs.append(part.q)
        S.append(idx)
        info.append({'session': part.name, 'poses': int(n),
                     'setups': sorted({model.setup_names[i] for i in idx}) or
                     ([setups[k]] if setups is not None else [])})
    q = np.concatenate(qs) if qs else np.zeros((0, model.n_joints))
    S = np.concatenate(S) if S else np.zeros(0, dtype=int)
    few = [] if single else too_few_poses(model, S)
    left_out = []
    if few and allow_missing:
        for k, why in few:
            left_out += [(int(i), why) for i in np.flatnonzero(S == k)]
    elif few:
        k, why = few[0]
        raise SetupError(f'{why}; capture at least {_needed(model, k)} there, or leave it '
                         'out (--allow-missing-setups calibrates the rest without it)')
    rows = np.setdiff1d(np.arange(len(S)), [i for i, _ in left_out])
    order = rows[np.argsort(S[rows], kind='stable')]
    present = set(S[rows].tolist())
    missing = [model.setup_names[k] for k in range(model.n_setups) if k not in present]
    used_model = model
    S = S[order]
    if missing and not single:
        if not allow_missing:
            have = ', '.join(model.setup_names[k] for k in sorted(present)) or 'none'
            raise SetupError(f'setup{"s" if len(missing) > 1 else ""} {", ".join(missing)} '
                             f'{"have" if len(missing) > 1 else "has"} no poses (the sessions '
                             f'give {have}): capture {"them" if len(missing) > 1 else "it"}, '
                             f'or --allow-missing-setups calibrates the rest without '
                             f'{"them" if len(missing) > 1 else "it"}')
        used_model = without_setups(model, missing)
        remap = {model.setup_names.index(n): used_model.setup_names.index(n)
                 for n in used_model.setup_names}
        S = np.array([remap[k] for k in S], dtype=int)
    return Combined(used_model, q[order], S, order, info, missing, left_out)


def distinct_sessions(parts: list[SessionPart]) -> None:
    """
    Refuse the same session given twice; its poses would count twice.

    The same file reached by two paths, two sessions whose events name one recorder
    session (a copy), or two sessions with the same poses.
    """
    twice = 'would count twice; give each session once'
    for k, part in enumerate(parts):
        for j in range(k):
            other = parts[j]
            args = f'(arguments {j + 1} and {k + 1})'
            rec = f', recorder session {part.session_id}' if part.session_id else ''
            if set(part.files) & set(other.files):
                if other.name == part.name:
                    raise SetupError(f'session {part.name} is given twice {args}{rec}: its '
                                     f'poses {twice}')
                raise SetupError(f'sessions {other.name} and {part.name} {args} are the same '
                                 f'file{rec}: its poses {twice}')
            both = f'sessions {other.name} and {part.name} {args}'
            if part.session_id and part.session_id == other.session_id:
                raise SetupError(f'{both} are one recording (both name recorder session '
                                 f'{part.session_id}): its poses {twice}')
            if len(part.q) and part.q.shape == other.q.shape and \
                    np.array_equal(part.q, other.q):
                raise SetupError(f'{both} hold the same {len(part.q)} poses: they {twice}')
            # some poses in both (a table of part of a session, one that lost its verify
            # rows' role): those would count twice
            mine = {row.tobytes() for row in np.ascontiguousarray(part.q, dtype=float)}
            shared = sum(row.tobytes() in mine
                         for row in np.ascontiguousarray(other.q, dtype=float))
            if shared:
                raise SetupError(f'{both} share {shared} of their poses: they {twice}')


def _own_parameters(model: Model, k: int) -> list[str]:
    """Return the free parameters only setup k has: its pivot, and a bar no other uses."""
    name = model.setup_names[k]
    bars = [s.bar for i, s in enumerate(model.setups) if i != k]
    out = []
    for n in model.free:
        prm = model.layout.param(n)
        if (prm.group == 'pivot' and prm.owner == name) or \
                (prm.group == 'bar' and prm.owner == model.setups[k].bar and
                 prm.owner not in bars):
            out.append(n)
    return out


def _added_rank(model: Model, k: int) -> int:
    """Return how many parameter combinations setup k adds to what the others identify."""
    from ..estimation.identifiability import generic_rank
    others = without_setups(model, [model.setup_names[k]])
    return max(generic_rank(model) - generic_rank(others), 0)


def _needed(model: Model, k: int) -> int:
    return _added_rank(model, k) + 1


def too_few_poses(model: Model, setup: np.ndarray) -> list[tuple[int, str]]:
    """
    Return (setup index, why) of each setup whose poses tell nothing about the robot.

    A setup adds its own parameters (its pivot, a bar only it uses): as many poses as the
    combinations they add are taken up by them, fewer leave the calibration degenerate.
    It needs at least one more to contribute. Setups without any pose are not listed
    (they are left out, or refused, as missing).
    """
    setup = np.asarray(setup, dtype=int)
    if model.n_setups < 2:
        return []
    out = []
    for k in range(model.n_setups):
        n = int(np.sum(setup == k))
        if not n:
            continue
        added = _added_rank(model, k)
        if n <= added:
            own = _own_parameters(model, k)
            what = (f'{added} parameter combination{"s" if added != 1 else ""}'
                    + (f' ({", ".join(own)})' if own else ''))
            poses = f'{n} pose{"s" if n != 1 else ""}'
            fit = (f'which {poses} cannot determine' if n < added else
                   f'which {poses} fit{"s" if n == 1 else ""} exactly, telling nothing about '
                   'the robot')
            out.append((k, f'setup {model.setup_names[k]!r} has {n} pose'
                        f'{"s" if n != 1 else ""}: its placement adds {what}, {fit}'))
    return out


def without_setups(model: Model, names: list[str]) -> Model:
    """
    Return `model` without these setups (and bars only they use).

    What the poses of the other setups can calibrate. Free and uncertainty entries of
    what is gone are dropped.
    """
    from ..model import model_from_dict
    gone = set(names)
    d = model.to_dict()
    d['setups'] = [s for s in d['setups'] if s['name'] not in gone]
    if not d['setups']:
        raise SetupError('no setup of the model has poses')
    bars = {s['bar'] for s in d['setups'] if 'bar' in s}      # a station has none
    if 'bars' in d:
        d['bars'] = {b: v for b, v in d['bars'].items() if b in bars}

    def keep(name: str) -> bool:
        p = model.layout.param(name)
        return not ((p.group in ('pivot', 'length0') and p.owner in gone) or
                    (p.group == 'bar' and p.owner not in bars))
    if isinstance(d.get('free'), list):
        d['free'] = [n for n in d['free'] if keep(n)]
    if d.get('uncertainty'):
        d['uncertainty'] = {k: v for k, v in d['uncertainty'].items() if keep(k)}
    return model_from_dict(d, f'{model.name} without {", ".join(names)}')


# ============================================================================ live
# the recorder's ``setup`` parameter: one of the model's placements
SETUP_NAME = re.compile(r'[A-Za-z0-9_-]*')


def model_setup_names(model) -> list[str]:
    """
    Return the names of the placements a model has ('' alone for one unnamed placement).

    ``model.setups``: a list of names, of mappings or of objects with a ``name``; a model
    without any has one unnamed placement (``pivot`` and ``bar_length``).
    """
    names = []
    for s in getattr(model, 'setups', None) or ():
        if isinstance(s, str):
            name = s
        elif isinstance(s, dict):
            name = s.get('name')
        else:
            name = getattr(s, 'name', None)
        names.append(str(name or ''))
    return names or ['']


def setup_problem(model, name) -> str:
    """
    Say why ``name`` is not a valid setup for ``model`` ('' when it is).

    The setup a capture is recorded with must be one of the model's, as the session
    reader requires (a model with one placement takes '' only).
    """
    if not isinstance(name, str) or not SETUP_NAME.fullmatch(name):
        return ("a setup name has letters, digits, '_' and '-' only (no dots, spaces or "
                "slashes), or is '' for a single placement")
    names = model_setup_names(model)
    if name in names:
        return ''
    which = repr(getattr(model, 'name', None) or 'the model')
    if names == ['']:
        return f'setup {name!r} is not in model {which} (it has one unnamed placement)'
    return (f'setup {name!r} is not in model {which} (setups: '
            f'{", ".join(n for n in names if n)})')


def setup_constraints(model) -> str:
    """Return what the ``setup`` parameter takes, for its descriptor."""
    names = model_setup_names(model)
    if names == ['']:
        return "'' only: the model has one unnamed placement"
    return f'one of the model\'s setups: {", ".join(n for n in names if n)}'


# ----- a new station: the instrument moved after calibration, registered live ------------
DEFAULT_REGISTER_CAPTURES = 4       # a tracker re-stationed on four points
# a ball-bar's new pivot: 3 bars meet at two points (mirror images across the plane of
# their ball centres), a fourth tells which
MIN_PIVOT_CAPTURES = 4
# and by default 6: 4 random captures left one registration in 10 simulated sessions
# 4.3 mm off (4.8 sigma: ball centres near one line), 6 none beyond 0.2 mm
DEFAULT_PIVOT_CAPTURES = 6
HELD_ROLES = ('verify', 'register')  # captures kept out of the fit


def _measures(model) -> bool:
    from ..measurement import measurement_of
    return bool(measurement_of(model).value_names)


def _unlisted(model, name) -> bool:
    return (isinstance(name, str) and bool(name) and SETUP_NAME.fullmatch(name) is not None
            and name not in model_setup_names(model))


def is_new_station(model, name, role: str | None = 'calibrate') -> bool:
    """
    Tell whether setup ``name`` is a new station of the model's instrument.

    A name the model does not list, for an instrument that measures (a ``point``
    tracker, a ``distance`` station: its readings register it there), or for a fixed
    ball-bar a new pivot whose captures verify (``role`` verify or register: a
    calibrating capture at a setup the model lacks is refused, never a new pivot).
    """
    if not _unlisted(model, name):
        return False
    return _measures(model) or role in HELD_ROLES


def station_problem(model, name, role: str = 'calibrate') -> str:
    """Say why ``name`` is neither a setup of the model nor a new station ('' when it is)."""
    if is_new_station(model, name, role):
        return ''
    why = setup_problem(model, name)
    if why and _unlisted(model, name):
        why += ('; with role verify it names a new pivot (verify captures at another '
                'placement, the pivot registered on the first): set role verify first')
    return why


def default_register(model) -> int:
    """Return the register captures a new station of the model takes by default."""
    return DEFAULT_REGISTER_CAPTURES if _measures(model) else DEFAULT_PIVOT_CAPTURES


def min_register(model) -> int:
    """Return the fewest register captures that determine a new station of the model."""
    return 3 if _measures(model) else MIN_PIVOT_CAPTURES


def register_problem(model, n) -> str:
    """Say why ``n`` register captures cannot register a new station ('' when they can)."""
    low = min_register(model)
    if n >= low:
        return ''
    if not _measures(model):
        return (f'a new pivot needs at least {low} register captures ({n} given): 3 bars '
                'of one length meet at two points, mirror images across the plane of '
                'their ball centres; a fourth tells which')
    return f'at least {low} register captures ({n} given)'


def station_role(model, taken: list[str], setup: str, role: str, n_register: int) -> str:
    """
    Return the role of the next capture at ``setup`` (``taken``: the setup of each kept).

    At a new station its first ``n_register`` captures register the instrument there
    (role ``register``), the next are judged (``verify``); elsewhere ``role``. A ball-bar
    capture at a setup the model lacks with role calibrate is refused (CaptureRefusal).
    """
    if not is_new_station(model, setup, role):
        if _unlisted(model, setup):
            from ..errors import CaptureRefusal
            raise CaptureRefusal(station_problem(model, setup, role) + ': nothing captured')
        return role
    return 'register' if taken.count(setup) < n_register else 'verify'


def station_text(model, taken: list[str], setup: str, n_register: int,
                 role: str = 'verify') -> str:
    """Say where the registration of a new station stands ('' at a setup of the model)."""
    if not is_new_station(model, setup, role):
        return ''
    k = min(taken.count(setup), n_register)
    from ..measurement import placement_word
    word = placement_word(model)
    what = ('the instrument is re-fitted on them' if word == 'station' else
            'the pivot alone is re-fitted on them, the bar and the robot kept')
    if k < n_register:
        return f'new {word} {setup}: registering, {k} of {n_register} captures ({what})'
    return (f'new {word} {setup}: registered on its first {n_register} captures; the next '
            'are judged (role verify)')
