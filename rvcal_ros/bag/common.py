"""Constants and the error every session reader raises."""
from __future__ import annotations

from .. import __version__


JOINT_STATE = 'sensor_msgs/msg/JointState'
STRING = 'std_msgs/msg/String'
POSES_TOPIC = '/rvcal/poses'
EVENTS_TOPIC = '/rvcal/events'
MAGIC = b'\x89MCAP0\r\n'
LIBRARY = f'rvcal_ros {__version__}'
INF_TIME = {'sec': 9223372036, 'nsec': 854775807}
QOS_PROFILES = {  # name -> (reliability, durability)
    'reliable_volatile': ('reliable', 'volatile'),
    'reliable_transient_local': ('reliable', 'transient_local'),
    'best_effort': ('best_effort', 'volatile'),
}


def near_miss(name: str, seen) -> str:
    """
    Return what among ``seen`` a missing joint ``name`` was probably meant to be, or ''.

    A name that differs only by white space or case is named with that difference
    ("'J1 ' (a trailing space)"), else the closest by difflib.
    """
    import difflib
    seen = sorted(set(seen))
    for s in seen:
        if s == name:
            continue
        if s.strip() == name.strip():
            where = [side for side, a, b in (('leading', s.lstrip(), name.lstrip()),
                                             ('trailing', s.rstrip(), name.rstrip()))
                     if len(s) - len(a) != len(name) - len(b)]
            has = len(s) > len(name)
            return f'{s!r} ({"" if has else "no "}{" and ".join(where)} white space)'
        if s.strip().casefold() == name.strip().casefold():
            return f'{s!r} (case differs)'
    close = difflib.get_close_matches(name, seen, n=1, cutoff=0.6)
    return repr(close[0]) if close else ''


def missing_joints_note(missing, seen) -> str:
    """Return ' (names seen: ...; did you mean ...?)' for joints absent from every message."""
    shown = ', '.join(repr(s) if s != s.strip() or not s else s for s in sorted(set(seen)))
    hints = [f'{m!r} -> {h}' for m in missing for h in [near_miss(m, seen)] if h]
    text = f'names seen: {shown}'
    if hints:
        text += '; nearest: ' + ', '.join(hints) + ': the model\'s joint names must match ' \
            'the message\'s exactly'
    return f' ({text})'
