"""
One JointState validator: why a message cannot give the model joints' values.

The session readers (``/rvcal/poses`` in :mod:`rvcal_ros.bag.captured`, the joint-state
stream in :mod:`rvcal_ros.bag.joint_states`), the recorder and the calibrator all judge
a JointState here, so that a message is refused for the same reason, in the same words,
live and offline. ROS-free: names and positions in, a :class:`JointCheck` out.

More in docs/modules.md, ``rvcal_ros/joint_check.py``.
"""
from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np

REASONS = ('undecodable', 'length_mismatch', 'duplicate_joint', 'unknown_names_only',
           'missing_joint', 'nan_or_inf')


class JointCheck(NamedTuple):
    """The verdict on one JointState: usable (``kind`` None) or why not."""

    kind: str | None                 # one of REASONS; None: usable
    joints: tuple = ()               # the joints the fault concerns
    why: str = ''                    # a phrase: 'lacks model joint J5'
    columns: tuple | None = None     # message position of each model joint (usable names)

    @property
    def reason(self) -> str:
        """Return the reason as lists and result files give it: ``missing_joint J5``."""
        if self.kind is None:
            return ''
        return ' '.join((self.kind, *self.joints))


def check_names(names: Sequence[str], joints: Sequence[str],
                n_positions: int | None = None) -> JointCheck:
    """
    Judge a JointState's names (and its position count, when given) against the model's.

    ``columns`` of a usable verdict: where each model joint's value is in the message.
    """
    names = list(names)
    if n_positions is not None and n_positions != len(names):
        return JointCheck('length_mismatch', (),
                          f'{len(names)} names but {n_positions} positions')
    twice = sorted({n for k, n in enumerate(names) if n in names[:k]})
    if twice:
        return JointCheck('duplicate_joint', tuple(twice),
                          f'names {", ".join(twice)} more than once')
    where = {n: i for i, n in enumerate(names)}
    missing = tuple(j for j in joints if j not in where)
    if missing and len(missing) == len(joints):
        return JointCheck('unknown_names_only', missing,
                          f'no model joint among {names}' if names else 'no joint names at all')
    if missing:
        return JointCheck('missing_joint', missing,
                          f'lacks model joint {", ".join(missing)}')
    return JointCheck(None, columns=tuple(where[j] for j in joints))


def usable_rows(q: np.ndarray) -> np.ndarray:
    """
    Return which rows of (N, J) model joint values are usable: every value finite.

    The rule of :func:`check_values`, for a reader that judges many messages at once.
    """
    return np.isfinite(q).all(axis=-1)


def check_values(q: np.ndarray, joints: Sequence[str]) -> JointCheck:
    """Judge the model joints' values (J,) of a message whose names are usable."""
    q = np.asarray(q, dtype=float)
    if usable_rows(q[None, :])[0]:
        return JointCheck(None)
    finite = np.isfinite(q)
    bad = tuple(j for j, ok in zip(joints, finite) if not ok)
    return JointCheck('nan_or_inf', bad, f'non-finite position of {", ".join(bad)}')


def joint_values(names: Sequence[str], positions, joints: Sequence[str]
                 ) -> tuple[np.ndarray | None, JointCheck]:
    """Return the model joints' values of one message (model order), or None and why not."""
    positions = np.asarray(positions, dtype=float).ravel()
    names_ok = check_names(names, joints, len(positions))
    if names_ok.kind is not None:
        return None, names_ok
    q = positions[list(names_ok.columns)]
    values_ok = check_values(q, joints)
    if values_ok.kind is not None:
        return None, values_ok
    return q, names_ok
