"""
Session log: rosbag2-compatible MCAP (Jazzy layout), written and read without ROS.

Writing goes through ``mcap.writer.Writer`` (:mod:`.writer`); reading parses the MCAP
record stream itself (:mod:`.scan`: struct over the file and the decompressed chunks),
which is fast and reads an unfinished file (writer killed: no summary, no footer) up to
its last complete record. :mod:`.sessions` knows bag folders and single files,
:mod:`.joint_states` and :mod:`.captured` turn messages into arrays (and
:mod:`.measurements` an instrument's Range / PointStamped messages), :mod:`.book` is
the pose list from pose messages and capture/discard/reset events (the live
calibrator's rule too), :mod:`.repair` completes a killed session. :mod:`.session_log` is the
recorder's log from a session's start to its close, a full disk included.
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
