"""Session log: rosbag2-compatible MCAP (Jazzy layout), written and read without ROS.

Writing goes through ``mcap.writer.Writer``; reading parses the MCAP record stream
itself (struct over the file and the decompressed chunks), which is fast and reads an
unfinished file (writer killed: no summary, no footer) up to its last complete record.
"""
from __future__ import annotations

import json
import os
import shutil
import struct
import time
from pathlib import Path
from typing import Iterator, NamedTuple

import numpy as np
import yaml

from . import __version__
from .cdr import CdrError, decode_joint_state, decode_joint_state_names, decode_string
from .msgdefs import schema_text, type_hash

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


class SessionError(ValueError):
    """A session path that cannot be read; the message is one line for the user."""


# ============================================================================ writing
def qos_profiles_yaml(qos: str = 'reliable_volatile', depth: int = 10) -> str:
    """``offered_qos_profiles`` as Jazzy (metadata v9) writes it: YAML list, string enums."""
    try:
        reliability, durability = _QOS[qos]
    except KeyError:
        raise ValueError(f'unknown qos {qos!r}; use one of {", ".join(_QOS)}') from None
    profile = {'history': 'keep_last', 'depth': int(depth), 'reliability': reliability,
               'durability': durability, 'deadline': dict(_INF_TIME),
               'lifespan': dict(_INF_TIME), 'liveliness': 'automatic',
               'liveliness_lease_duration': dict(_INF_TIME),
               'avoid_ros_namespace_conventions': False}
    return yaml.safe_dump([profile], sort_keys=False, default_flow_style=False).strip()


class _Topic:
    def __init__(self, name, type_name, channel_id, qos_yaml, hash_):
        self.name, self.type_name, self.channel_id = name, type_name, channel_id
        self.qos_yaml, self.hash = qos_yaml, hash_
        self.count = 0


def _bag_info(file_stats: list, topics: list) -> dict:
    """The rosbag2_bagfile_information body (version 9). file_stats: (name, t0, t1, n)."""
    counted = [f for f in file_stats if f[3]]
    start = min((f[1] for f in counted), default=0)
    end = max((f[2] for f in counted), default=0)
    return {
        'version': 9,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': end - start},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': sum(f[3] for f in file_stats),
        'topics_with_message_count': [
            {'topic_metadata': {'name': t.name, 'type': t.type_name,
                                'serialization_format': 'cdr',
                                'offered_qos_profiles': t.qos_yaml,
                                'type_description_hash': t.hash},
             'message_count': t.count} for t in topics],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [f[0] for f in file_stats],
        'files': [{'path': f[0], 'starting_time': {'nanoseconds_since_epoch': f[1]},
                   'duration': {'nanoseconds': f[2] - f[1]}, 'message_count': f[3]}
                  for f in file_stats],
        'custom_data': None,
        'ros_distro': 'jazzy',
    }


def _dump_yaml(data) -> str:
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False, width=1 << 16)


def _write_metadata_yaml(folder: Path, info: dict) -> None:
    tmp = folder / 'metadata.yaml.tmp'
    tmp.write_text(_dump_yaml({'rosbag2_bagfile_information': info}), encoding='utf-8')
    os.replace(tmp, folder / 'metadata.yaml')


class SessionWriter:
    """Write one session as rosbag2 does: a bag folder, or a single ``.mcap`` file.

    ``path`` ending in ``.mcap`` is a single file; anything else is a bag folder holding
    ``<name>_0.mcap`` and (on close) ``metadata.yaml``. Existing paths are never touched.
    """

    def __init__(self, path, *, metadata: dict | None = None, compression: str | None = 'zstd',
                 chunk_size: int = 1 << 20):
        from mcap.writer import CompressionType, Writer

        path = Path(path)
        if path.exists():
            raise FileExistsError(f'{path} already exists; a session is never overwritten')
        kinds = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                 None: CompressionType.NONE, 'none': CompressionType.NONE, '': CompressionType.NONE}
        if compression not in kinds:
            raise ValueError(f'compression must be zstd, lz4 or None, not {compression!r}')
        if path.suffix == '.mcap':
            self.folder, self.file = None, path
            path.parent.mkdir(parents=True, exist_ok=True)
        else:
            self.folder, self.file = path, path / f'{path.name}_0.mcap'
            path.mkdir(parents=True)
        self._stream = open(self.file, 'xb')
        self._mcap = Writer(self._stream, chunk_size=chunk_size, compression=kinds[compression])
        self._mcap.start(profile='ros2', library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, _Topic] = {}
        self._t0 = self._t1 = None
        self._count = 0
        self._meta_names: set[str] = set()
        self.closed = False
        for name, data in (metadata or {}).items():
            self.add_metadata(name, data)

    # -- set-up
    def add_metadata(self, name: str, data: dict) -> None:
        """A user metadata record (e.g. 'rvcal_model': {'yaml': text}); on disk at once."""
        if name == 'rosbag2':
            raise ValueError("metadata name 'rosbag2' is reserved")
        self._mcap.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        self._meta_names.add(name)
        self._stream.flush()

    def add_topic(self, name: str, type_name: str, qos: str = 'reliable_volatile',
                  depth: int = 10) -> int:
        """Register a topic (idempotent for the same type); returns its channel id."""
        return self._add_channel(name, type_name, qos_profiles_yaml(qos, depth),
                                 type_hash(type_name), schema_text(type_name).encode())

    def _add_channel(self, name, type_name, qos_yaml, hash_, schema: bytes,
                     schema_encoding: str = 'ros2msg') -> int:
        if name in self._topics:
            topic = self._topics[name]
            if topic.type_name != type_name:
                raise ValueError(f'topic {name} already has type {topic.type_name}')
            return topic.channel_id
        if type_name not in self._schemas:
            self._schemas[type_name] = self._mcap.register_schema(type_name, schema_encoding,
                                                                  schema)
        channel_id = self._mcap.register_channel(
            name, 'cdr', self._schemas[type_name],
            {'offered_qos_profiles': qos_yaml, 'topic_type_hash': hash_})
        self._topics[name] = _Topic(name, type_name, channel_id, qos_yaml, hash_)
        return channel_id

    # -- data
    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        info = self._topics.get(topic)
        if info is None:
            raise KeyError(f'topic {topic} was not added (add_topic first)')
        log_time_ns = int(log_time_ns)
        self._mcap.add_message(info.channel_id, log_time_ns, bytes(data),
                               log_time_ns if publish_time_ns is None else int(publish_time_ns),
                               sequence=info.count)
        info.count += 1
        self._count += 1
        self._t0 = log_time_ns if self._t0 is None else min(self._t0, log_time_ns)
        self._t1 = log_time_ns if self._t1 is None else max(self._t1, log_time_ns)

    def flush(self, durable: bool = False) -> None:
        """Close the open chunk; afterwards every written message survives a SIGKILL
        (and, with ``durable``, a power loss: fsync)."""
        self._mcap.flush()
        if durable:
            os.fsync(self._stream.fileno())

    def close(self) -> None:
        """Finish the file (rosbag2 metadata record, summary, footer) and metadata.yaml."""
        if self.closed:
            return
        self.closed = True
        stats = [(self.file.name, self._t0 or 0, self._t1 or 0, self._count)]
        info = _bag_info(stats, list(self._topics.values()))
        self._mcap.add_metadata('rosbag2', {'serialized_metadata': _dump_yaml(info)})
        self._mcap.finish()
        self._stream.flush()
        os.fsync(self._stream.fileno())
        self._stream.close()
        if self.folder is not None:
            _write_metadata_yaml(self.folder, info)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ============================================================================ scanning
_U16 = struct.Struct('<H').unpack_from
_U32 = struct.Struct('<I').unpack_from
_U64 = struct.Struct('<Q').unpack_from
_MSG_HEAD = struct.Struct('<HIQQ').unpack_from  # channel, sequence, log time, publish time
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_METADATA, _OP_DATA_END = 0x0C, 0x0F


def _str(buf, pos: int) -> tuple[str, int]:
    (n,) = _U32(buf, pos)
    return bytes(buf[pos + 4:pos + 4 + n]).decode('utf-8'), pos + 4 + n


def _str_map(buf, pos: int) -> tuple[dict, int]:
    (n,) = _U32(buf, pos)
    end, pos, out = pos + 4 + n, pos + 4, {}
    while pos < end:
        key, pos = _str(buf, pos)
        out[key], pos = _str(buf, pos)
    return out, end


def _decompress(kind: str, data, size: int) -> bytes:
    if kind == '':
        return bytes(data)
    if kind == 'zstd':
        import zstandard
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if kind == 'lz4':
        import lz4.frame
        return lz4.frame.decompress(data)
    raise SessionError(f'unsupported chunk compression {kind!r}')


class Channel(NamedTuple):
    id: int
    topic: str
    type_name: str
    message_encoding: str
    metadata: dict
    schema_encoding: str
    schema_data: bytes


class McapScan:
    """One MCAP file read once, streaming: schemas, channels, metadata records and the
    regions (top level or a decompressed chunk) holding the message records.

    ``complete`` is False for a file whose writer did not finish (no footer); such a
    file is read up to its last complete record.
    """

    def __init__(self, path):
        self.path = Path(path)
        with open(self.path, 'rb') as f:
            data = f.read()
        if not data:
            raise SessionError(f'{self.path}: empty file (writer killed before its first flush?)')
        if not data.startswith(MAGIC[:len(data)]) or len(data) < len(MAGIC):
            raise SessionError(f'{self.path}: not an MCAP file')
        self._schemas: dict[int, tuple] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: list[tuple[str, dict]] = []
        self.regions: list[tuple] = []  # (buffer, start, end)
        self.truncated = False
        self.complete = (len(data) >= 45 and data.endswith(MAGIC)
                         and data[-37] == _OP_FOOTER)
        self.header: tuple | None = None
        try:
            self._walk_top(data)
        except (struct.error, UnicodeDecodeError, IndexError) as exc:
            raise SessionError(f'{self.path}: corrupt MCAP file ({exc})') from None

    def _walk_top(self, data: bytes) -> None:
        pos, end = len(MAGIC), len(data)
        region_start = pos
        while True:
            if pos + 9 > end:
                self.truncated = pos != end or not self.complete
                break
            op = data[pos]
            (length,) = _U64(data, pos + 1)
            body, nxt = pos + 9, pos + 9 + length
            if nxt > end:
                self.truncated = True
                break
            if op == _OP_CHUNK:
                self._close_region(data, region_start, pos)
                region_start = nxt
                self._read_chunk(data, body, nxt)
            elif op == _OP_HEADER:
                profile, p = _str(data, body)
                self.header = (profile, _str(data, p)[0])
            elif op == _OP_METADATA:
                name, p = _str(data, body)
                self.metadata.append((name, _str_map(data, p)[0]))
            elif op in (_OP_DATA_END, _OP_FOOTER):
                break
            else:
                self._definition(data, op, body)
            pos = nxt
        self._close_region(data, region_start, min(pos, end))

    def _close_region(self, data, start: int, end: int) -> None:
        if end > start:
            self.regions.append((data, start, end))

    def _read_chunk(self, data: bytes, body: int, end: int) -> None:
        (size,) = _U64(data, body + 16)
        kind, p = _str(data, body + 28)
        (clen,) = _U64(data, p)
        try:
            raw = _decompress(kind, memoryview(data)[p + 8:p + 8 + clen], size)
        except SessionError:
            raise
        except Exception as exc:
            raise SessionError(f'{self.path}: corrupt {kind} chunk at byte {body - 9} '
                               f'({exc})') from None
        pos, rend = 0, len(raw)
        while pos + 9 <= rend:
            op = raw[pos]
            (length,) = _U64(raw, pos + 1)
            if pos + 9 + length > rend:
                raise SessionError(f'{self.path}: corrupt chunk at byte {body - 9}')
            if op != _OP_MESSAGE:
                self._definition(raw, op, pos + 9)
            pos += 9 + length
        self.regions.append((raw, 0, pos))

    def _definition(self, buf, op: int, body: int) -> None:
        if op == _OP_SCHEMA:
            (sid,) = _U16(buf, body)
            name, p = _str(buf, body + 2)
            enc, p = _str(buf, p)
            (n,) = _U32(buf, p)
            self._schemas[sid] = (name, enc, bytes(buf[p + 4:p + 4 + n]))
        elif op == _OP_CHANNEL:
            cid, sid = struct.unpack_from('<HH', buf, body)
            topic, p = _str(buf, body + 4)
            enc, p = _str(buf, p)
            meta, _ = _str_map(buf, p)
            sname, senc, sdata = self._schemas.get(sid, ('', '', b''))
            self.channels[cid] = Channel(cid, topic, sname, enc, meta, senc, sdata)

    def iter_records(self, channel_ids=None) -> Iterator[tuple]:
        """(channel id, log time, publish time, buffer, data start, data end), file order."""
        for buf, pos, end in self.regions:
            while pos < end:
                op = buf[pos]
                (length,) = _U64(buf, pos + 1)
                body, pos = pos + 9, pos + 9 + length
                if op == _OP_MESSAGE:
                    cid, _, log, pub = _MSG_HEAD(buf, body)
                    if channel_ids is None or cid in channel_ids:
                        yield cid, log, pub, buf, body + 22, pos

    def counts(self) -> dict[int, int]:
        out = dict.fromkeys(self.channels, 0)
        for buf, pos, end in self.regions:
            while pos < end:
                op = buf[pos]
                (length,) = _U64(buf, pos + 1)
                if op == _OP_MESSAGE:
                    (cid,) = _U16(buf, pos + 9)
                    out[cid] = out.get(cid, 0) + 1
                pos += 9 + length
        return out


# ============================================================================ sessions
def session_files(path) -> list[Path]:
    """The .mcap files of a session: a bag folder (metadata.yaml order, else sorted *.mcap)
    or a single .mcap file."""
    path = Path(path)
    if not path.exists():
        raise SessionError(f'{path}: no such file or folder')
    if path.is_file():
        return [path]
    meta = path / 'metadata.yaml'
    if meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text(encoding='utf-8'))['rosbag2_bagfile_information']
            names = info.get('relative_file_paths') or [f['path'] for f in info['files']]
        except Exception as exc:
            raise SessionError(f'{meta}: not a rosbag2 metadata file ({exc})') from None
        files = [path / n for n in names]
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise SessionError(f'{path}: bag files listed in metadata.yaml are missing: '
                               f'{", ".join(missing)}')
        if any(f.suffix != '.mcap' for f in files):
            raise SessionError(f'{path}: only uncompressed-file MCAP bags are supported '
                               f'(found {", ".join(n for n in names)})')
        return files
    files = sorted(path.glob('*.mcap'))
    if not files:
        raise SessionError(f'{path}: not a bag (no .mcap file in the folder)')
    return files


def _scans(path) -> list[McapScan]:
    return [McapScan(f) for f in session_files(path)]


def _topic_types(scans) -> dict[str, str]:
    out = {}
    for scan in scans:
        for ch in scan.channels.values():
            out.setdefault(ch.topic, ch.type_name)
    return out


def iter_messages(path, topics=None) -> Iterator[tuple[str, str, int, int, bytes]]:
    """(topic, type name, log time ns, publish time ns, CDR bytes) in log-time order."""
    wanted = None if topics is None else set([topics] if isinstance(topics, str) else topics)
    rows = []
    for scan in _scans(path):
        chans = {cid: ch for cid, ch in scan.channels.items()
                 if wanted is None or ch.topic in wanted}
        for cid, log, pub, buf, start, end in scan.iter_records(chans):
            rows.append((log, chans[cid].topic, chans[cid].type_name, pub, bytes(buf[start:end])))
    rows.sort(key=lambda r: r[0])  # stable: file order among equal times
    for log, topic, type_name, pub, data in rows:
        yield topic, type_name, log, pub, data


def session_topics(path) -> dict[str, tuple[str, int]]:
    """topic -> (type name, message count)."""
    out: dict[str, list] = {}
    for scan in _scans(path):
        for cid, n in scan.counts().items():
            ch = scan.channels.get(cid)
            if ch is None:
                continue
            entry = out.setdefault(ch.topic, [ch.type_name, 0])
            entry[1] += n
    return {topic: (t, n) for topic, (t, n) in out.items()}


def session_metadata(path) -> dict[str, dict]:
    """User metadata records by name (e.g. 'rvcal_model': {'yaml': ...}), not 'rosbag2'."""
    out = {}
    for scan in _scans(path):
        for name, data in scan.metadata:
            if name != 'rosbag2':
                out.setdefault(name, data)
    return out


def session_info(path) -> dict:
    """Summary for ``rvcal info``: files, times, topics, completeness, metadata names."""
    path = Path(path)
    scans = _scans(path)
    topics: dict[str, dict] = {}
    t0 = t1 = None
    for scan in scans:
        counts = scan.counts()
        for cid, log, _, _, _, _ in scan.iter_records():
            t0 = log if t0 is None else min(t0, log)
            t1 = log if t1 is None else max(t1, log)
        for cid, ch in scan.channels.items():
            entry = topics.setdefault(ch.topic, {'type': ch.type_name, 'count': 0})
            entry['count'] += counts.get(cid, 0)
    names = []
    for scan in scans:
        names += [n for n, _ in scan.metadata if n != 'rosbag2' and n not in names]
    is_folder = path.is_dir()
    return {
        'path': str(path),
        'files': [str(s.path) for s in scans],
        'complete': all(s.complete for s in scans)
        and (not is_folder or (path / 'metadata.yaml').is_file()),
        'start_ns': t0, 'end_ns': t1,
        'duration_s': 0.0 if t0 is None else (t1 - t0) / 1e9,
        'message_count': sum(t['count'] for t in topics.values()),
        'topics': topics,
        'metadata': names,
        'library': scans[0].header[1] if scans and scans[0].header else '',
    }


# ============================================================================ joint states
class JointStream(NamedTuple):
    t: np.ndarray            # (N,) seconds: header stamp, or log time when the stamp is 0
    positions: np.ndarray    # (N, J) radians, columns in the order of joint_names
    joint_names: list
    topic: str
    skipped: dict            # reason -> count


class _Layout(NamedTuple):
    key_end: int         # offset just after the last name, relative to the payload start
    names_end: int       # offset of the position count (key_end aligned to 4)
    n: int               # number of names
    cols: tuple | None   # column of each requested joint, None if one is missing
    names: tuple


def _choose_topic(types: dict, topic) -> str:
    js = sorted(t for t, ty in types.items() if ty == JOINT_STATE and t != POSES_TOPIC)
    if topic is not None:
        if topic not in types:
            raise SessionError(f'session has no topic {topic}; JointState topics: '
                               f'{", ".join(js) or "none"}')
        if types[topic] != JOINT_STATE:
            raise SessionError(f'topic {topic} is {types[topic]}, not {JOINT_STATE}')
        return topic
    if '/joint_states' in js:
        return '/joint_states'
    if len(js) == 1:
        return js[0]
    if not js:
        raise SessionError(f'session has no {JOINT_STATE} topic')
    raise SessionError(f'session has several {JOINT_STATE} topics, choose one: {", ".join(js)}')


class _JointScanner:
    """Walks message records of one topic; keeps (payload start, layout id) of the valid
    ones per buffer. Names are decoded only when the bytes of the name block change."""

    def __init__(self, joints):
        self.joints = joints
        self.layouts: dict[bytes, int] = {}
        self.table: list[_Layout] = []
        self.key_ends: list[int] = []
        self.skipped = dict.fromkeys(
            ('nan_or_inf', 'length_mismatch', 'missing_joint', 'undecodable'), 0)
        self.parts: list[tuple] = []
        self.names_seen: set = set()

    def _new_layout(self, buf, p0: int, end: int) -> int:
        _, _, names, key_end = decode_joint_state_names(memoryview(buf)[p0:end])
        if self.joints is None:
            self.joints = list(names)
        self.names_seen.update(names)
        cols = None
        if all(j in names for j in self.joints):
            cols = tuple(names.index(j) for j in self.joints)
        lay = _Layout(key_end, key_end + (-(key_end - 4) % 4), len(names), cols, names)
        key = bytes(buf[p0 + 12:p0 + key_end])
        if key not in self.layouts:
            self.layouts[key] = len(self.table)
            self.table.append(lay)
            self.key_ends = sorted({t.key_end for t in self.table})
        return self.layouts[key]

    def scan(self, scan: McapScan, cids: set) -> None:
        skipped, table, layouts = self.skipped, self.table, self.layouts
        for buf, pos, end in scan.regions:
            starts, lays = [], []
            while pos < end:
                op = buf[pos]
                (length,) = _U64(buf, pos + 1)
                body, pos = pos + 9, pos + 9 + length
                if op != _OP_MESSAGE or _U16(buf, body)[0] not in cids:
                    continue
                p0 = body + 22
                lay_id = -1
                for key_end in self.key_ends:
                    lay_id = layouts.get(buf[p0 + 12:p0 + key_end], -1)
                    if lay_id >= 0:
                        break
                if lay_id < 0:
                    try:
                        lay_id = self._new_layout(buf, p0, pos)
                    except CdrError:
                        skipped['undecodable'] += 1
                        continue
                lay = table[lay_id]
                if lay.cols is None:
                    skipped['missing_joint'] += 1
                    continue
                o = p0 + lay.names_end
                if o + 4 > pos:
                    skipped['undecodable'] += 1
                    continue
                if _U32(buf, o)[0] != lay.n:
                    skipped['length_mismatch'] += 1
                    continue
                if _tail_ok(buf, p0, o, lay.n, pos, skipped):
                    starts.append(p0)
                    lays.append(lay_id)
            if starts:
                self.parts.append((buf, starts, lays))


def _tail_ok(buf, p0: int, o: int, n: int, end: int, skipped) -> bool:
    """Position array of n, then velocity and effort each of n or 0, inside the record."""
    o += 4
    if n:
        o += -(o - p0 - 4) % 8 + 8 * n
    for _ in range(2):
        o += -(o - p0 - 4) % 4
        if o + 4 > end:
            skipped['undecodable'] += 1
            return False
        (m,) = _U32(buf, o)
        o += 4
        if m:
            if m != n:
                skipped['length_mismatch'] += 1
                return False
            o += -(o - p0 - 4) % 8 + 8 * m
    if o > end:
        skipped['undecodable'] += 1
        return False
    return True


def _gather(buf, starts, lays, table, n_joints):
    """Vectorised read of times (ns) and requested positions from one buffer."""
    u8 = np.frombuffer(buf, dtype=np.uint8)
    p0 = np.asarray(starts, dtype=np.int64)
    lay = np.asarray(lays, dtype=np.int64)
    names_end = np.array([t.names_end for t in table], dtype=np.int64)[lay]
    cols = np.array([t.cols or (0,) * n_joints for t in table],
                    dtype=np.int64).reshape(len(table), n_joints)[lay]
    data0 = p0 + names_end + 4
    data0 += (-(data0 - p0 - 4)) % 8
    byte_idx = (data0[:, None] + 8 * cols)[..., None] + np.arange(8)
    positions = u8[byte_idx].view('<f8').reshape(len(p0), n_joints)

    def field(offset, dtype, size):
        idx = (p0 + offset)[:, None] + np.arange(size)
        return u8[idx].view(dtype).reshape(-1).astype(np.int64)

    log = field(-16, '<u8', 8)
    stamp = field(4, '<i4', 4) * 1_000_000_000 + field(8, '<u4', 4)
    return np.where(stamp != 0, stamp, log), positions


def read_joint_states(path, topic: str | None = None, joints=None) -> JointStream:
    """All JointState messages of one topic as arrays, in time order.

    ``joints`` None: the names of the first message. Messages that lack a requested
    joint, whose arrays disagree in length, that do not decode, or whose requested
    positions are NaN/inf are skipped and counted in ``skipped``.
    """
    scans = _scans(path)
    topic = _choose_topic(_topic_types(scans), topic)
    scanner = _JointScanner(None if joints is None else list(joints))
    for scan in scans:
        scanner.scan(scan, {cid for cid, ch in scan.channels.items() if ch.topic == topic})
    joints = scanner.joints or []
    missing = [j for j in joints if j not in scanner.names_seen]
    if missing and scanner.names_seen:
        raise SessionError(f'joint {", ".join(missing)} is in no message on {topic} '
                           f'(names seen: {", ".join(sorted(scanner.names_seen))})')
    t_all, q_all = [np.empty(0, np.int64)], [np.empty((0, len(joints)))]
    for buf, starts, lays in scanner.parts:
        t_ns, q = _gather(buf, starts, lays, scanner.table, len(joints))
        t_all.append(t_ns)
        q_all.append(q)
    t_ns = np.concatenate(t_all)
    q = np.concatenate(q_all).astype(np.float64, copy=False)
    good = np.isfinite(q).all(axis=1)
    skipped = scanner.skipped
    skipped['nan_or_inf'] += int((~good).sum())
    t_ns, q = t_ns[good], q[good]
    if t_ns.size > 1 and np.any(np.diff(t_ns) < 0):
        order = np.argsort(t_ns, kind='stable')
        t_ns, q = t_ns[order], q[order]
    return JointStream(t_ns / 1e9, np.ascontiguousarray(q), joints, topic, skipped)


# ============================================================================ captured poses
class CapturedPoses(NamedTuple):
    positions: np.ndarray  # (N, J) radians, columns in the order of joint_names
    indices: list          # 0-based position of each kept pose among /rvcal/poses messages
    joint_names: list
    t: np.ndarray          # (N,) log time of each kept pose, seconds


def read_captured_poses(path, joints=None) -> CapturedPoses | None:
    """Poses of ``/rvcal/poses`` minus those undone on ``/rvcal/events``; None without poses.

    Events (JSON): capture, ``{"event": "discard", "index": i}`` (i: position in the
    current pose list), ``{"event": "reset"}`` (drops every pose before it).
    """
    types = _topic_types(_scans(path))
    if POSES_TOPIC not in types:
        return None
    current: list[tuple[int, np.ndarray, int]] = []
    ordinal = 0
    for topic, _, log, _, data in iter_messages(path, [POSES_TOPIC, EVENTS_TOPIC]):
        if topic == POSES_TOPIC:
            try:
                msg = decode_joint_state(data)
            except CdrError as exc:
                raise SessionError(f'{POSES_TOPIC} message {ordinal}: {exc}') from None
            names = list(msg.names)
            if joints is None:
                joints = names
            missing = [j for j in joints if j not in names]
            if missing or len(msg.position) != len(names):
                raise SessionError(f'{POSES_TOPIC} message {ordinal}: '
                                   + (f'no joint {", ".join(missing)}' if missing
                                      else 'names and positions differ in length'))
            q = msg.position[[names.index(j) for j in joints]]
            current.append((ordinal, q, log))
            ordinal += 1
            continue
        try:
            event = json.loads(decode_string(data))
        except (CdrError, ValueError):
            continue
        kind = event.get('event') if isinstance(event, dict) else None
        if kind == 'reset':
            current.clear()
        elif kind == 'discard':
            index = event.get('index')
            if isinstance(index, int) and 0 <= index < len(current):
                del current[index]
            elif index is None and current:
                current.pop()
    joints = list(joints or [])
    positions = np.array([q for _, q, _ in current], dtype=np.float64).reshape(-1, len(joints))
    return CapturedPoses(positions, [i for i, _, _ in current], joints,
                         np.array([t for _, _, t in current], dtype=np.float64) / 1e9)


# ============================================================================ repair
def _copy_into(writer: SessionWriter, scans: list[McapScan]) -> None:
    for scan in scans:
        for name, data in scan.metadata:
            if name != 'rosbag2' and name not in writer._meta_names:
                writer.add_metadata(name, data)
    rows = []
    for scan in scans:
        for ch in scan.channels.values():
            writer._add_channel(ch.topic, ch.type_name,
                                ch.metadata.get('offered_qos_profiles', ''),
                                ch.metadata.get('topic_type_hash', ''), ch.schema_data,
                                ch.schema_encoding)
        for cid, log, pub, buf, start, end in scan.iter_records():
            rows.append((log, scan.channels[cid].topic, pub, bytes(buf[start:end])))
    rows.sort(key=lambda r: r[0])
    for log, topic, pub, data in rows:
        writer.write(topic, data, log, pub)


def _rewrite(scans, out: Path) -> None:
    writer = SessionWriter(out)
    try:
        _copy_into(writer, scans)
    finally:
        writer.close()


def repair(path, out=None) -> Path:
    """Rewrite a session whose writer was killed into a complete one; returns its path.

    Every complete message is kept. Without ``out`` the session is rewritten in place
    after keeping a backup (``<file>.bak``, and ``metadata.yaml.bak`` for a folder).
    """
    path = Path(path)
    scans = _scans(path)
    if out is not None:
        out = Path(out)
        _rewrite(scans, out)
        return out
    if path.is_file():
        backup = _backup(path)
        try:
            _rewrite([McapScan(backup)], path)
        except BaseException:
            os.replace(backup, path)
            raise
        return path
    # a bag folder, in place: one rewritten file per original, then metadata.yaml
    meta = path / 'metadata.yaml'
    if meta.exists():
        _backup(meta)
    stats, topics = [], {}
    for scan in scans:
        backup = _backup(scan.path)
        writer = SessionWriter(scan.path)
        _copy_into(writer, [McapScan(backup)])
        writer.close()
        stats.append((scan.path.name, writer._t0 or 0, writer._t1 or 0, writer._count))
        for name, topic in writer._topics.items():
            merged = topics.setdefault(name, topic)
            if merged is not topic:
                merged.count += topic.count
    _write_metadata_yaml(path, _bag_info(stats, list(topics.values())))
    return path


def _backup(file: Path) -> Path:
    backup = file.with_name(file.name + '.bak')
    if backup.exists():
        backup = file.with_name(f'{file.name}.{time.strftime("%Y%m%d-%H%M%S")}.bak')
    if backup.exists():
        raise FileExistsError(f'{backup} already exists')
    shutil.move(str(file), str(backup))
    return backup
