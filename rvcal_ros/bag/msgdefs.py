r"""
Embedded ros2msg definitions and RIHS01 type hashes (ROS 2 Jazzy, common_interfaces 5.3).

More in docs/modules.md, ``rvcal_ros/bag/msgdefs.py``.
"""
from __future__ import annotations

import re

MSG_TEXTS = {
    'sensor_msgs/msg/JointState': (
        '# This is a message that holds data to describe the state of a set of torque controlled '
        'joints.\n'
        '#\n'
        '# The state of each joint (revolute or prismatic) is defined by:\n'
        '#  * the position of the joint (rad or m),\n'
        '#  * the velocity of the joint (rad/s or m/s) and\n'
        '#  * the effort that is applied in the joint (Nm or N).\n'
        '#\n'
        '# Each joint is uniquely identified by its name\n'
        '# The header specifies the time at which the joint states were recorded. '
        'All the joint states\n'
        '# in one message have to be recorded at the same time.\n'
        '#\n'
        '# This message consists of a multiple arrays, one for each part of the joint state.\n'
        '# The goal is to make each of the fields optional. When e.g. your joints have no\n'
        '# effort associated with them, you can leave the effort array empty.\n'
        '#\n'
        '# All arrays in this message should have the same size, or be empty.\n'
        '# This is the only way to uniquely associate the joint name with the correct\n'
        '# states.\n'
        '\n'
        'std_msgs/Header header\n'
        '\n'
        'string[] name\n'
        'float64[] position\n'
        'float64[] velocity\n'
        'float64[] effort\n'
    ),
    'std_msgs/msg/Header': (
        '# Standard metadata for higher-level stamped data types.\n'
        '# This is generally used to communicate timestamped data\n'
        '# in a particular coordinate frame.\n'
        '\n'
        '# Two-integer timestamp that is expressed as seconds and nanoseconds.\n'
        'builtin_interfaces/Time stamp\n'
        '\n'
        '# Transform frame with which this data is associated.\n'
        'string frame_id\n'
    ),
    'builtin_interfaces/msg/Time': (
        '# This message communicates ROS Time defined here:\n'
        '# https://design.ros2.org/articles/clock_and_time.html\n'
        '\n'
        '# The seconds component, valid over all int32 values.\n'
        'int32 sec\n'
        '\n'
        '# The nanoseconds component, valid in the range [0, 1e9), '
        'to be added to the seconds component. \n'
        '# e.g.\n'
        '# The time -1.7 seconds is represented as {sec: -2, nanosec: 3e8}\n'
        '# The time 1.7 seconds is represented as {sec: 1, nanosec: 7e8}\n'
        'uint32 nanosec\n'
    ),
    'std_msgs/msg/String': (
        '# This was originally provided as an example message.\n'
        '# It is deprecated as of Foxy\n'
        '# It is recommended to create your own semantically meaningful message.\n'
        '# However if you would like to continue using this please use the equivalent in '
        'example_msgs.\n'
        '\n'
        'string data\n'
    ),
    'diagnostic_msgs/msg/DiagnosticArray': (
        '# This message is used to send diagnostic information about the state of the robot.\n'
        'std_msgs/Header header # for timestamp\n'
        'DiagnosticStatus[] status # an array of components being reported on\n'
    ),
    'diagnostic_msgs/msg/DiagnosticStatus': (
        '# This message holds the status of an individual component of the robot.\n'
        '\n'
        '# Possible levels of operations.\n'
        'byte OK=0\n'
        'byte WARN=1\n'
        'byte ERROR=2\n'
        'byte STALE=3\n'
        '\n'
        '# Level of operation enumerated above.\n'
        'byte level\n'
        '# A description of the test/component reporting.\n'
        'string name\n'
        '# A description of the status.\n'
        'string message\n'
        '# A hardware unique string.\n'
        'string hardware_id\n'
        '# An array of values associated with the status.\n'
        'KeyValue[] values\n'
        '\n'
    ),
    'diagnostic_msgs/msg/KeyValue': (
        '# What to label this value when viewing.\n'
        'string key\n'
        '# A value to track over time.\n'
        'string value\n'
    ),
}

TYPE_HASHES = {
    'sensor_msgs/msg/JointState':
        'RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e',
    'std_msgs/msg/Header':
        'RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01',
    'builtin_interfaces/msg/Time':
        'RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197',
    'std_msgs/msg/String':
        'RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18',
    'diagnostic_msgs/msg/DiagnosticArray':
        'RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e',
    'diagnostic_msgs/msg/DiagnosticStatus':
        'RIHS01_b0e3e692ea2d54a8af2f4ef1930e81556a2db55216b771f8a7d2724ed47bf0e4',
    'diagnostic_msgs/msg/KeyValue':
        'RIHS01_d68081eaa540288c5440753baecef0c4e16e81a5f78ad68902ded5100413bb42',
}


# rosbag2's MSG_FIELD_TYPE_REGEX and PRIMITIVE_TYPES (rosbag2_cpp local_message_definition_source)
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
               'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string'}


def _full_name(name: str) -> str:
    """'std_msgs/Header' or 'std_msgs/msg/Header' -> 'std_msgs/msg/Header'."""
    parts = name.split('/')
    return f'{parts[0]}/msg/{parts[1]}' if len(parts) == 2 else name


def _installed(type_name: str) -> tuple[str, str] | None:
    """(.msg text, RIHS01 hash) from an installed package's share folder, or None."""
    import json
    import os
    import sys
    from pathlib import Path
    pkg, _, name = type_name.split('/')
    prefixes = os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) + [sys.prefix]
    for prefix in prefixes:
        base = Path(prefix) / 'share' / pkg / 'msg' / name if prefix else None
        if base is None or not base.with_suffix('.msg').is_file():
            continue
        text = base.with_suffix('.msg').read_text(encoding='utf-8')
        try:
            hashes = json.loads(base.with_suffix('.json').read_text(encoding='utf-8'))
            digest = next(h['hash_string'] for h in hashes['type_hashes']
                          if h['type_name'] == type_name)
        except (OSError, ValueError, KeyError, StopIteration):
            digest = ''
        return text, digest
    return None


def msg_text(type_name: str) -> str:
    """Return the .msg text of a type ('pkg/msg/Type' or 'pkg/Type'): embedded, else installed."""
    full = _full_name(type_name)
    if full not in MSG_TEXTS:
        found = _installed(full)
        if found is None:
            raise KeyError(f'no message definition for {type_name!r}: not embedded '
                           f'({", ".join(sorted(MSG_TEXTS))}) and not installed under '
                           f'AMENT_PREFIX_PATH')
        MSG_TEXTS[full], TYPE_HASHES[full] = found
    return MSG_TEXTS[full]


def type_hash(type_name: str) -> str:
    """Return the RIHS01 type hash of a type (embedded, else from the installed .json)."""
    msg_text(type_name)
    return TYPE_HASHES[_full_name(type_name)]


def dependencies(type_name: str) -> list[str]:
    """Direct dependencies as rosbag2 names them (sorted, e.g. 'std_msgs/Header')."""
    package = type_name.split('/')[0]
    deps = set()
    for match in _FIELD_TYPE.finditer(msg_text(type_name)):
        field_type = match.group(1)
        if field_type in _PRIMITIVES:
            continue
        deps.add(field_type if '/' in field_type else f'{package}/{field_type}')
    return sorted(deps)


def schema_text(type_name: str) -> str:
    """Return the ros2msg schema data rosbag2 (Jazzy) stores for ``type_name``."""
    seen: set[str] = set()

    def append(name: str) -> str:
        text = msg_text(name)
        for dep in dependencies(name):
            if dep not in seen:
                seen.add(dep)
                text += '\n' + '=' * 80 + '\n' + f'MSG: {dep}\n' + append(dep)
        return text

    return append(_full_name(type_name))
