"""Writing a session: rosbag2-compatible MCAP, as Jazzy lays it out."""
from __future__ import annotations

import os
from pathlib import Path

from .msgdefs import schema_text, type_hash
from ..yamlfile import dump_yaml
from .common import LIBRARY, INF_TIME, QOS_PROFILES


# ============================================================================ writing
def qos_profiles_yaml(qos: str = 'reliable_volatile', depth: int = 10) -> str:
    """``offered_qos_profiles`` as Jazzy (metadata v9) writes it: YAML list, string enums."""
    try:
        reliability, durability = QOS_PROFILES[qos]
    except KeyError:
        raise ValueError(f'unknown qos {qos!r}; use one of {", ".join(QOS_PROFILES)}') from None
    profile = {'history': 'keep_last', 'depth': int(depth), 'reliability': reliability,
               'durability': durability, 'deadline': dict(INF_TIME),
               'lifespan': dict(INF_TIME), 'liveliness': 'automatic',
               'liveliness_lease_duration': dict(INF_TIME),
               'avoid_ros_namespace_conventions': False}
    return dump_yaml([profile], sort_keys=False, default_flow_style=False).strip()


class _Topic:
    def __init__(self, name, type_name, channel_id, qos_yaml, hash_):
        self.name, self.type_name, self.channel_id = name, type_name, channel_id
        self.qos_yaml, self.hash = qos_yaml, hash_
        self.count = 0


def bag_info(file_stats: list, topics: list) -> dict:
    """
    Return the rosbag2_bagfile_information body (version 9).

    file_stats: (name, t0, t1, n).
    """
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
    return dump_yaml(data, sort_keys=False, default_flow_style=False, width=1 << 16)


def write_metadata_yaml(folder: Path, info: dict) -> None:
    tmp = folder / 'metadata.yaml.tmp'
    tmp.write_text(_dump_yaml({'rosbag2_bagfile_information': info}), encoding='utf-8')
    os.replace(tmp, folder / 'metadata.yaml')


class SessionWriter:
    """
    Write one session as rosbag2 does: a bag folder, or a single ``.mcap`` file.

    ``path`` ending in ``.mcap`` is a single file; anything else is a bag folder holding
    ``<name>_0.mcap`` and (on close) ``metadata.yaml``. Existing paths are never touched.
    """

    def __init__(self, path, *, metadata: dict | None = None, compression: str | None = 'zstd',
                 chunk_size: int = 1 << 20, indexed: bool = True):
        """
        Start writing a session at ``path``.

        ``indexed`` False: no message indexes, statistics or summary offsets (as some
        writers do; the readers must not need them).
        """
        from mcap.writer import CompressionType, IndexType, Writer

        path = Path(path)
        if path.exists():
            raise FileExistsError(f'{path} already exists; a session is never overwritten')
        kinds = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                 None: CompressionType.NONE, 'none': CompressionType.NONE,
                 '': CompressionType.NONE}
        if compression not in kinds:
            raise ValueError(f'compression must be zstd, lz4 or None, not {compression!r}')
        if path.suffix == '.mcap':
            self.folder, self.file = None, path
            path.parent.mkdir(parents=True, exist_ok=True)
        else:
            self.folder, self.file = path, path / f'{path.name}_0.mcap'
            path.mkdir(parents=True)
        self._stream = open(self.file, 'xb')
        options = {} if indexed else {'index_types': IndexType.NONE, 'use_statistics': False,
                                      'use_summary_offsets': False}
        self._mcap = Writer(self._stream, chunk_size=chunk_size, compression=kinds[compression],
                            **options)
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
        """Write a user metadata record (e.g. 'rvcal_model': {'yaml': text}); on disk at once."""
        if name == 'rosbag2':
            raise ValueError("metadata name 'rosbag2' is reserved")
        self._mcap.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        self._meta_names.add(name)
        self._stream.flush()

    def add_attachment(self, log_time: int, create_time: int, name: str, media_type: str,
                       data: bytes) -> None:
        """Write an MCAP attachment record (a file kept with the session, e.g. a photo)."""
        self._mcap.add_attachment(log_time, create_time, name, media_type, data)

    def add_topic(self, name: str, type_name: str, qos: str = 'reliable_volatile',
                  depth: int = 10) -> int:
        """Register a topic (idempotent for the same type); returns its channel id."""
        return self.add_channel(name, type_name, qos_profiles_yaml(qos, depth),
                                type_hash(type_name), schema_text(type_name).encode())

    def add_channel(self, name, type_name, qos_yaml, hash_, schema: bytes,
                    schema_encoding: str = 'ros2msg') -> int:
        """Register a topic as another file has it: its QoS text, type hash and schema."""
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

    @property
    def metadata_names(self) -> set[str]:
        """Names of the metadata records written so far."""
        return set(self._meta_names)

    @property
    def topics(self) -> dict:
        """Return the topics registered (name -> their record, with the message ``count``)."""
        return dict(self._topics)

    def file_stats(self) -> tuple[str, int, int, int]:
        """Return (file name, first and last log time ns, messages) for metadata.yaml."""
        return (self.file.name, self._t0 or 0, self._t1 or 0, self._count)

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
        """
        Close the open chunk.

        Afterwards every written message survives a SIGKILL (and, with ``durable``, a
        power loss: fsync).
        """
        self._mcap.flush()
        if durable:
            os.fsync(self._stream.fileno())

    def close(self) -> None:
        """Finish the file (rosbag2 metadata record, summary, footer) and metadata.yaml."""
        if self.closed:
            return
        self.closed = True
        info = bag_info([self.file_stats()], list(self._topics.values()))
        self._mcap.add_metadata('rosbag2', {'serialized_metadata': _dump_yaml(info)})
        self._mcap.finish()
        self._stream.flush()
        os.fsync(self._stream.fileno())
        self._stream.close()
        if self.folder is not None:
            write_metadata_yaml(self.folder, info)

    def abandon(self, keep_bytes: int | None = None) -> None:
        """
        Give the file up after a failed write (a full disk): nothing more reaches it.

        ``keep_bytes`` (the size after the last successful ``flush``) truncates what a
        failed write left half-written, so that the file ends on a complete record; it
        stays unfinished, readable as a killed session is (``rvcal repair`` completes it).
        Buffered bytes are dropped: the descriptor is pointed at /dev/null before the
        stream is closed, so that no late flush can write them anywhere.
        """
        self.closed = True
        if self._stream.closed:             # finished (or given up) already
            return
        fd = self._stream.fileno()
        try:
            if keep_bytes is not None:
                os.ftruncate(fd, keep_bytes)
        finally:
            null = os.open(os.devnull, os.O_WRONLY)
            try:
                os.dup2(null, fd)
            finally:
                os.close(null)
            try:
                self._stream.close()
            except OSError:
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
