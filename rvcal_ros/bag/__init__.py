"""
Session log: rosbag2-compatible MCAP (Jazzy layout), written and read without ROS.

More in docs/modules.md, ``rvcal_ros/bag/__init__.py``.
"""
from .captured import CapturedPoses, read_captured_poses
from .common import EVENTS_TOPIC, JOINT_STATE, POSES_TOPIC, STRING
from ..errors import SessionError
from .joint_states import JointStream, read_joint_states
from .repair import needs_repair, repair
from .scan import Channel, McapScan
from .session_log import SessionLog, SessionLogDown
from .sessions import (OpenedSession, iter_messages, open_session, session_files,
                       session_info, session_metadata, session_qos, session_topics)
from .writer import SessionWriter, qos_profiles_yaml

__all__ = ['CapturedPoses', 'Channel', 'EVENTS_TOPIC', 'JOINT_STATE', 'JointStream',
           'McapScan', 'OpenedSession', 'POSES_TOPIC', 'STRING', 'SessionError', 'SessionLog',
           'SessionLogDown', 'SessionWriter', 'iter_messages', 'needs_repair', 'open_session',
           'qos_profiles_yaml', 'read_captured_poses', 'read_joint_states', 'repair',
           'session_files', 'session_info', 'session_metadata', 'session_qos',
           'session_topics']
