"""Constants and the error every session reader raises."""
from __future__ import annotations

from .. import __version__
from ..errors import RvcalError


JOINT_STATE = 'sensor_msgs/msg/JointState'
STRING = 'std_msgs/msg/String'
POSES_TOPIC = '/rvcal/poses'
EVENTS_TOPIC = '/rvcal/events'
MAGIC = b'\x89MCAP0\r\n'
LIBRARY = f'rvcal_ros {__version__}'
_INF_TIME = {'sec': 9223372036, 'nsec': 854775807}
_QOS = {  # name -> (reliability, durability)
    'reliable_volatile': ('reliable', 'volatile'),
    'reliable_transient_local': ('reliable', 'transient_local'),
    'best_effort': ('best_effort', 'volatile'),
}


class SessionError(RvcalError):
    """A session path that cannot be read; the message is one line for the user."""
