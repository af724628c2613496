"""
The recorder's session log: one session folder at a time, from its start to its close.

ROS-free (stdlib, the package's bag modules): the recorder node
(:mod:`rvcal_ros.nodes.recorder`) keeps the subscriptions, services and publishing, and
asks a :class:`SessionLog` for everything that touches the disk.

More in docs/modules.md, ``rvcal_ros/bag/session_log.py``.
"""
from __future__ import annotations

import errno
import json
import os
import sys
import threading
import time
from pathlib import Path
from typing import Callable, Iterable

from .cdr import encode_string
from .writer import SessionWriter

# a topic of the log: (name, type, QoS name as qos_profiles_yaml takes it, depth)
TopicSpec = tuple[str, str, str, int]


def session_folder(log_dir: str | Path, robot: str, now: float | None = None) -> Path:
    """Return ``log_dir/<YYYYmmdd-HHMMSS>_<robot>``, with ``_2``, ``_3``... if it exists."""
    stamp = time.strftime('%Y%m%d-%H%M%S', time.localtime(now))
    safe = ''.join(c if c.isalnum() or c in '-_.' else '_' for c in robot) or 'robot'
    base = Path(log_dir) / f'{stamp}_{safe}'
    path, n = base, 1
    while path.exists():
        n += 1
        path = base.with_name(f'{base.name}_{n}')
    return path


def remove_unstarted(path: Path) -> None:
    """Remove what a session that could not start left (it holds no message)."""
    try:
        if path.is_dir():
            for f in path.iterdir():
                f.unlink()
            path.rmdir()
        elif path.exists():
            path.unlink()
    except OSError:
        pass


def log_error_text(exc: OSError, doing: str = '') -> str:
    """Return one line for a failed log write: 'log disk full: ...' for ENOSPC/EDQUOT."""
    full = exc.errno in (errno.ENOSPC, errno.EDQUOT)
    what = exc.strerror or str(exc)
    where = f' ({doing})' if doing else ''
    return (f'log disk full: {what}{where}' if full
            else f'log write failed: [Errno {exc.errno}] {what}{where}')


class SessionLogDown(Exception):
    """
    The log cannot take a record.

    ``error``: the one line of the failure that brought it down ('' when it was closed
    or ended without one).
    """

    def __init__(self, error: str):
        super().__init__(error or 'the session log is closed')
        self.error = error


class SessionLog:
    """
    The session log of one recorder: the current session's folder and writer.

    ``topics``: the topics every session registers, in order (:data:`TopicSpec`);
    ``metadata``: the metadata records every session starts with (name -> mapping);
    ``report``: called with a line for the operator when the log fails (the node's
    logger; stderr by default). Nothing is opened before :meth:`open`.
    """

    def __init__(self, log_dir: str | Path, robot: str, topics: Iterable[TopicSpec],
                 metadata: dict | None = None, report: Callable[[str], None] | None = None):
        self.log_dir = log_dir
        self.robot = robot
        self.topics = list(topics)
        self.metadata = dict(metadata or {})
        self._report = report or (lambda line: print(line, file=sys.stderr, flush=True))
        self._lock = threading.Lock()
        self._writer: SessionWriter | None = None
        self._sync_fd: int | None = None
        self._good_size = 0               # the file's size after its last complete flush
        self.path: Path | None = None     # the current (or last) session folder
        self.session = ''                 # its name: the session id events carry
        self.error = ''                   # why the log is down ('' when it is not)
        self.closed = False

    @property
    def up(self) -> bool:
        """Whether the log takes records (a session open, no failure)."""
        return self._writer is not None

    def event(self, kind: str, time_ns: int, **fields) -> bytes:
        """
        Return an event of this session as std_msgs/String bytes (JSON).

        ``time_ns``: the caller's clock (the node clock, which follows /clock and may go
        back); ``wall_ns``, the wall clock, orders sessions (bag.book).
        """
        return encode_string(json.dumps({'event': kind, 'session': self.session, **fields,
                                         'time_ns': time_ns, 'wall_ns': time.time_ns()}))

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """
        Start a new session (the previous one ended: :meth:`end`).

        OSError when it cannot start: nothing is left on the disk, :attr:`error` says
        why and the log stays down.
        """
        if self._writer is not None:
            raise RuntimeError(f'session {self.session} is still open: end it first')
        try:
            self._open()
        except OSError as exc:
            self.error = log_error_text(exc, f'starting a new session in {self.log_dir}')
            raise
        self.closed = False

    def _open(self) -> None:
        path = session_folder(self.log_dir, self.robot)
        try:
            writer = SessionWriter(path, metadata=self.metadata)
        except OSError:
            remove_unstarted(path)
            raise
        try:
            for name, type_name, qos, depth in self.topics:
                writer.add_topic(name, type_name, qos, depth)
            writer.flush(durable=True)
            sync_fd = os.open(writer.file, os.O_RDONLY)
        except OSError:
            writer.abandon(None)
            remove_unstarted(path)
            raise
        with self._lock:
            self._writer = writer
            self.path = path
            self.session = path.name
            # fsync through a descriptor of its own, outside the lock the stream takes
            self._sync_fd = sync_fd
            self._good_size = os.fstat(sync_fd).st_size
            self.error = ''

    def end(self, last: tuple[str, bytes, int] | None = None,
            doing: str = 'finishing the session at reset') -> str:
        """
        Finish the session, ``last`` its last record (topic, bytes, log time ns).

        Return '' when it is finished, else the one line why it is left unfinished (it
        was down already, or this failed: then it is cut back to its last flush).
        """
        with self._lock:
            writer, self._writer = self._writer, None
            was_down = self.error
            if writer is not None:
                try:
                    if last is not None:
                        writer.write(*last)
                    writer.close()                  # finished, fsynced
                except OSError as exc:
                    self._writer = writer
                    was_down = self._fail(exc, doing)
            self._close_sync()
        return was_down

    def close(self) -> str:
        """
        Finish the session for good (on shutdown); return the line that says how it ended.

        '' when there was nothing to finish (never opened, or closed already).
        """
        with self._lock:
            if self.closed:
                return ''
            self.closed = True
            writer, self._writer = self._writer, None
            path = self.path
            line = ''
            if writer is not None:
                try:
                    writer.close()
                except OSError as exc:
                    self.error = log_error_text(exc, 'finishing the session file')
                    try:
                        writer.abandon(self._good_size)
                    except OSError:
                        pass
                    line = (f'session log NOT finished ({self.error}): {path} keeps '
                            'everything up to its last flush; run `rvcal repair '
                            f'{path}` once there is space')
                else:
                    line = f'session log finished: {path}'
            elif self.error and path is not None:
                line = (f'session log NOT finished ({self.error}): {path} keeps everything '
                        f'acknowledged; run `rvcal repair {path}` once there is space')
            self._close_sync()
            return line

    # ------------------------------------------------------------------ records
    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None, doing: str = '') -> bool:
        """
        Log one message; False when it is not logged (the log is down, or goes down now).

        ``doing`` names the write in the failure's line ('logging a JointState').
        """
        with self._lock:
            if self._writer is None:
                return False
            try:
                self._writer.write(topic, data, log_time_ns, publish_time_ns)
                return True
            except OSError as exc:
                self._fail(exc, doing)
                return False

    def write_all(self, records: list[tuple[str, bytes, int, int]], doing: str = '') -> int:
        """
        Log messages (topic, bytes, log time ns, publish time ns) in order, in one go.

        Return how many are not logged (the log is down, or goes down on one of them:
        that one and the rest).
        """
        with self._lock:
            if self._writer is None:
                return len(records)
            write, k = self._writer.write, 0
            try:
                for topic, data, log_ns, pub_ns in records:
                    write(topic, data, log_ns, pub_ns)
                    k += 1
            except OSError as exc:
                self._fail(exc, doing)
            return len(records) - k

    def flush(self, doing: str = 'flushing the session log') -> None:
        """Hand what is written to the OS (a SIGKILL keeps it); a failure brings the log down."""
        with self._lock:
            if self._writer is None:
                return
            try:
                self._writer.flush()
                self._flushed(doing)
            except OSError as exc:
                self._fail(exc, doing)

    def commit(self, records: Iterable[tuple[str, bytes]]) -> None:
        """
        Log records (topic, bytes) stamped now and return once they are on the disk.

        Written and flushed into the OS (survives a SIGKILL), then fsynced (survives a
        power loss). SessionLogDown, with the one line why, when the log cannot take
        them: then none of them counts as logged.
        """
        now = time.time_ns()
        with self._lock:
            writer = self._writer
            if writer is None:
                raise SessionLogDown(self.error)
            try:
                for topic, data in records:
                    writer.write(topic, data, now, now)
                writer.flush()
            except OSError as exc:
                raise SessionLogDown(self._fail(exc, 'writing a capture')) from None
            fd = self._sync_fd
        try:
            os.fsync(fd)
        except OSError as exc:
            with self._lock:
                if self._writer is writer:
                    raise SessionLogDown(self._fail(exc, 'syncing a capture')) from None
            # ended or failed meanwhile (its descriptor closed)
            raise SessionLogDown(self.error or log_error_text(exc)) from None
        with self._lock:
            if self._writer is writer:
                try:
                    self._flushed('syncing a capture')
                except OSError as exc:
                    raise SessionLogDown(self._fail(exc, 'syncing a capture')) from None

    # ------------------------------------------------------------------ failure
    def _flushed(self, doing: str) -> None:
        """
        Note the file's size after a complete flush (lock held).

        OSError when the file is no longer on the disk (its folder removed): what is
        written to it from then on would be lost with it.
        """
        st = os.fstat(self._sync_fd)
        if st.st_nlink == 0:
            raise OSError(errno.ENOENT, f'the session file {self._writer.file} was removed')
        self._good_size = st.st_size

    def _fail(self, exc: OSError, doing: str) -> str:
        """
        Give the file up at its last complete flush: the log cannot be written.

        Called with the lock held, the session open. Return the one-line reason.
        """
        why = log_error_text(exc, doing)
        writer, self._writer = self._writer, None
        self.error = why
        try:
            writer.abandon(self._good_size)
        except OSError as e2:
            self._report(f'cannot cut the session file back: {e2.strerror or e2}')
        self._close_sync()
        self._report(f'{why}; {self.path} keeps everything up to the last flush (unfinished: '
                     '`rvcal repair` completes it); captures are refused until a reset '
                     'starts a new session')
        return why

    def _close_sync(self) -> None:
        if self._sync_fd is not None:
            os.close(self._sync_fd)
            self._sync_fd = None
