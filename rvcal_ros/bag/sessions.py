"""A session on disk: a bag folder or one .mcap file; its messages and what it holds."""
from __future__ import annotations

from pathlib import Path
from typing import Iterator

import yaml

from .common import SessionError
from .scan import McapScan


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


class OpenedSession(list):
    """A session read into memory once (its McapScan per file). Every reader here takes
    one in place of a path, so several reads of one session cost one pass over its files."""

    def __init__(self, path):
        self.path = Path(path)
        super().__init__(McapScan(f) for f in session_files(self.path))

    def __str__(self) -> str:
        return str(self.path)

    def __fspath__(self) -> str:
        return str(self.path)


def open_session(path) -> OpenedSession:
    return path if isinstance(path, OpenedSession) else OpenedSession(path)


def _scans(path) -> list[McapScan]:
    return open_session(path)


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
    scans = open_session(path)
    path = scans.path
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
