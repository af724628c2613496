"""
Session log: rosbag2-compatible MCAP (Jazzy layout), written and read without ROS.

More in docs/modules.md, ``rvcal_ros/bag/__init__.py``.
"""
from .captured import read_captured_poses
from .common import EVENTS_TOPIC, JOINT_STATE, POSES_TOPIC, STRING
from ..errors import SessionError
from .joint_states import read_joint_states
from .repair import needs_repair, repair
from .sessions import (OpenedSession, iter_messages, open_session, session_files,
                       session_info, session_metadata, session_qos, session_topics)
from .writer import SessionWriter

__all__ = ['EVENTS_TOPIC', 'JOINT_STATE', 'OpenedSession', 'POSES_TOPIC', 'STRING',
           'SessionError', 'SessionWriter', 'iter_messages', 'needs_repair', 'open_session',
           'read_captured_poses', 'read_joint_states', 'repair', 'session_files',
           'session_info', 'session_metadata', 'session_qos', 'session_topics']
