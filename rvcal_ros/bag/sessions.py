"""A session on disk: a bag folder or one .mcap file; its messages and what it holds."""
from __future__ import annotations

import heapq
from pathlib import Path
from typing import Iterator

import numpy as np

from ..yamlfile import load_yaml
from ..errors import SessionError
from .qos import offered_profiles
from .scan import McapScan, OP_MESSAGE, gather_u16, gather_u64


# ============================================================================ sessions


def _bag_compression(path: Path) -> tuple[str, str]:
    """(mode, format) of a bag folder's metadata.yaml: mode '', 'file' or 'message'."""
    meta = path / 'metadata.yaml'
    if not path.is_dir() or not meta.is_file():
        return '', ''
    try:
        info = load_yaml(meta.read_text(encoding='utf-8'))['rosbag2_bagfile_information']
    except Exception:  # noqa: BLE001 - session_files says what is wrong with it
        return '', ''
    mode = str(info.get('compression_mode') or '').strip().lower()
    fmt = str(info.get('compression_format') or '').strip().lower()
    if mode in ('', 'none') or not fmt:
        return '', ''
    if mode not in ('file', 'message'):
        raise SessionError(f'{meta}: unknown compression_mode {mode!r} (file or message)')
    if fmt not in ('zstd', 'lz4') or (mode == 'file' and fmt != 'zstd'):
        raise SessionError(f'{meta}: {mode} compression {fmt!r} is not read '
                           f'(zstd{" or lz4" if mode == "message" else ""} is)')
    return mode, fmt


_ZSTD_MAGIC = b'\x28\xb5\x2f\xfd'


def _file_compression(f: Path) -> str:
    """
    Return 'zstd' for a file that is one zstd stream, by its first bytes; else ''.

    One zstd stream is rosbag2 file compression (.mcap.zstd); for '' the MCAP reader then
    checks its magic.
    """
    try:
        with open(f, 'rb') as fh:
            head = fh.read(4)
    except OSError as exc:
        raise SessionError(f'{f}: cannot be read ({exc.strerror})') from None
    return 'zstd' if head == _ZSTD_MAGIC else ''


def session_files(path) -> list[Path]:
    """
    Return the .mcap files of a session.

    A session is a bag folder (metadata.yaml order, else sorted *.mcap) or a single .mcap
    file (``.mcap.zstd``: a rosbag2 file-compressed one).
    """
    path = Path(path)
    if not path.exists():
        raise SessionError(f'{path}: no such file or folder')
    if path.is_file():
        return [path]
    meta = path / 'metadata.yaml'
    if meta.is_file():
        try:
            info = load_yaml(meta.read_text(encoding='utf-8'))['rosbag2_bagfile_information']
            names = info.get('relative_file_paths') or [f['path'] for f in info['files']]
        except Exception as exc:
            raise SessionError(f'{meta}: not a rosbag2 metadata file ({exc})') from None
        files = [path / n for n in names]
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise SessionError(f'{path}: bag files listed in metadata.yaml are missing: '
                               f'{", ".join(missing)}')
        listed = {f.resolve() for f in files}
        stray = [f.name for f in sorted(path.glob('*.mcap')) + sorted(path.glob('*.mcap.zstd'))
                 if f.resolve() not in listed]
        if stray:                 # a stale metadata.yaml, or a file copied in: which is it?
            raise SessionError(f'{path}: {", ".join(stray)} {"is" if len(stray) == 1 else "are"}'
                               ' in the bag folder but not in its metadata.yaml (which lists '
                               f'{", ".join(names)}); refusing to guess which files are the '
                               'session: move it out, or fix metadata.yaml')
        return files
    files = sorted(path.glob('*.mcap')) or sorted(path.glob('*.mcap.zstd'))
    if not files:
        raise SessionError(f'{path}: not a bag (no .mcap file in the folder)')
    return files


class OpenedSession(list):
    """
    A session opened once: its McapScan per file.

    Each McapScan holds the definitions and where the chunks lie; messages are streamed
    from disk by each read. Every reader here takes one in place of a path, so several
    reads of one session open and index its files once.
    """

    def __init__(self, path):
        self.path = Path(path)
        mode, fmt = _bag_compression(self.path)
        scans = []
        for f in session_files(self.path):
            fc = _file_compression(f)
            scans.append(McapScan(f, file_compression=fc,
                                  message_compression=fmt if mode == 'message' else ''))
        super().__init__(scans)
        self._check_bag_metadata()

    def _check_bag_metadata(self) -> None:
        """
        Refuse a bag folder whose metadata.yaml and files disagree.

        Each file's message count and first message time, as its (verified) statistics
        state them, must be what metadata.yaml says of it: otherwise a file was replaced
        (a copy of another one, an older version) and the bag is not what was recorded.
        """
        meta = self.path / 'metadata.yaml'
        if not self.path.is_dir() or not meta.is_file():
            return
        try:
            info = load_yaml(meta.read_text(encoding='utf-8'))['rosbag2_bagfile_information']
            entries = {str(e['path']): e for e in info.get('files') or []}
        except Exception:  # noqa: BLE001 - session_files read it already; no per-file data
            return
        for scan in self:
            e = entries.get(scan.path.name)
            if e is None or scan.totals is None or not scan.summary_ok:
                continue
            count, start = scan.totals[0], scan.totals[1]
            try:
                said = int(e.get('message_count'))
                said_start = int((e.get('starting_time') or {}).get('nanoseconds_since_epoch'))
            except (TypeError, ValueError, AttributeError):
                continue
            if said != count or (said and count and said_start != start):
                raise SessionError(
                    f'{self.path}: metadata.yaml says {scan.path.name} holds {said} messages '
                    f'from {said_start} ns, the file holds {count} from {start} ns: the bag\'s '
                    'files and its metadata disagree (a file replaced or copied?); refusing')

    def __str__(self) -> str:
        return str(self.path)

    def __fspath__(self) -> str:
        return str(self.path)

    def damaged(self) -> list[tuple[str, int, str]]:
        """(file, byte offset, reason) of every damaged block found so far."""
        return [d for scan in self for d in scan.bad_list()]


def open_session(path) -> OpenedSession:
    return path if isinstance(path, OpenedSession) else OpenedSession(path)


def session_scans(path) -> list[McapScan]:
    """Return the scans of a session (a path, or scans already made)."""
    if isinstance(path, list) and all(isinstance(s, McapScan) for s in path):
        return path
    return open_session(path)


def topic_types(scans) -> dict[str, str]:
    """Return {topic: message type} over the scans' channels."""
    out = {}
    for scan in scans:
        for ch in scan.channels.values():
            out.setdefault(ch.topic, ch.type_name)
    return out


def block_rows(scan: McapScan, region, chans: dict, fi: int) -> list[tuple]:
    buf, offs = region.buf, region.offs
    u8 = np.frombuffer(buf, dtype=np.uint8)
    offs = offs[u8[offs] == OP_MESSAGE]
    if not len(offs):
        return []
    cids = gather_u16(u8, offs + 9)
    sel = np.isin(cids, np.fromiter(chans, dtype=np.int64))
    offs, cids = offs[sel], cids[sel]
    ends = (offs + 9 + gather_u64(u8, offs + 1)).tolist()
    logs = gather_u64(u8, offs + 15).tolist()
    pubs = gather_u64(u8, offs + 23).tolist()
    order = region.block.order
    return [(log, fi, order, k, chans[c], pub, buf[o + 31:e])
            for k, (log, c, pub, o, e) in enumerate(zip(logs, cids.tolist(), pubs,
                                                        offs.tolist(), ends))]


def iter_messages(path, topics=None) -> Iterator[tuple[str, str, int, int, bytes]]:
    """
    (topic, type name, log time ns, publish time ns, CDR bytes) in log-time order.

    Streaming: blocks are read in the order of their first log time and merged, so
    memory is the blocks whose time ranges overlap (one, for a file written in order).
    Among equal log times, file order.
    """
    wanted = None if topics is None else set([topics] if isinstance(topics, str) else topics)
    scans = session_scans(path)
    chans, items = [], []
    for fi, scan in enumerate(scans):
        ch = {cid: c for cid, c in scan.channels.items() if wanted is None or c.topic in wanted}
        chans.append(ch)
        if not ch:
            continue
        for b in scan.blocks_for(ch):  # its message index may say: none of these topics
            items.append((b.start_ns, fi, b.order, b))
    items.sort(key=lambda it: it[:3])
    files = [None] * len(scans)
    heap: list[tuple] = []
    try:
        i = 0
        while True:
            while i < len(items) and (not heap or items[i][0] <= heap[0][0]):
                _, fi, order, b = items[i]
                i += 1
                scan = scans[fi]
                if files[fi] is None:
                    files[fi] = scan.opened()
                region = scan.read_block(files[fi], b)
                if region is None:
                    continue
                rows = block_rows(scan, region, chans[fi], fi)
                if not rows:
                    continue
                last = max(r[0] for r in rows)
                in_order = all(rows[k][0] <= rows[k + 1][0] for k in range(len(rows) - 1))
                nxt = items[i] if i < len(items) else None
                if not heap and in_order and (nxt is None or nxt[0] > last or (
                        nxt[0] == last and nxt[1:3] > (fi, order))):
                    for log, _, _, _, c, pub, data in rows:
                        yield c.topic, c.type_name, log, pub, data
                    continue
                for r in rows:
                    heapq.heappush(heap, r)
            if not heap:
                break
            log, _, _, _, c, pub, data = heapq.heappop(heap)
            yield c.topic, c.type_name, log, pub, data
    finally:
        for f in files:
            if f is not None:
                f.close()


def session_topics(path) -> dict[str, tuple[str, int]]:
    """
    Map each topic to (type name, message count).

    From a finished file's statistics record when it has one, else counted.
    """
    out: dict[str, list] = {}
    for scan in session_scans(path):
        counts = scan.statistics if scan.complete and scan.statistics is not None \
            else scan.counts()
        for cid, ch in scan.channels.items():
            entry = out.setdefault(ch.topic, [ch.type_name, 0])
            entry[1] += counts.get(cid, 0)
    return {topic: (t, n) for topic, (t, n) in out.items()}


def session_qos(path) -> dict[str, list[dict]]:
    """
    Map each topic to the QoS profiles its recorded publishers offered.

    From the channels' ``offered_qos_profiles`` (:func:`.qos.offered_profiles`); a topic
    recorded without them maps to an empty list.
    """
    out: dict[str, list[dict]] = {}
    for scan in session_scans(path):
        for ch in scan.channels.values():
            got = offered_profiles(ch.metadata.get('offered_qos_profiles', ''))
            out.setdefault(ch.topic, [])
            out[ch.topic] += [q for q in got if q not in out[ch.topic]]
    return out


def session_metadata(path) -> dict[str, dict]:
    """User metadata records by name (e.g. 'rvcal_model': {'yaml': ...}), not 'rosbag2'."""
    out = {}
    for scan in session_scans(path):
        for name, data in scan.metadata:
            if name != 'rosbag2':
                out.setdefault(name, data)
    return out


def session_info(path) -> dict:
    """
    Summarise a session for ``rvcal info``.

    Files, times, topics, completeness, metadata names, damaged chunks (one streaming
    pass over the messages).
    """
    scans = open_session(path)
    path = scans.path
    topics: dict[str, dict] = {}
    t0 = t1 = None
    for scan in scans:
        counts = dict.fromkeys(scan.channels, 0)
        for region in scan.regions():
            u8 = np.frombuffer(region.buf, dtype=np.uint8)
            offs = region.offs[u8[region.offs] == OP_MESSAGE]
            if not len(offs):
                continue
            logs = gather_u64(u8, offs + 15)
            lo, hi = int(logs.min()), int(logs.max())
            t0 = lo if t0 is None else min(t0, lo)
            t1 = hi if t1 is None else max(t1, hi)
            cids, n = np.unique(gather_u16(u8, offs + 9), return_counts=True)
            for c, k in zip(cids.tolist(), n.tolist()):
                counts[c] = counts.get(c, 0) + k
        for cid, ch in scan.channels.items():
            entry = topics.setdefault(ch.topic, {'type': ch.type_name, 'count': 0})
            entry['count'] += counts.get(cid, 0)
    names = []
    for scan in scans:
        names += [n for n, _ in scan.metadata if n != 'rosbag2' and n not in names]
    is_folder = path.is_dir()
    damaged = scans.damaged()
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
        'unfinished': [f'{s.path}: no footer, ' + (
            'cut after its data section: every record read' if s.data_end is not None else
            f'read up to byte {s.size}' + (f' of {s.file_size}' if s.file_size else '')
            + ' (the writer was killed, or the file cut)') for s in scans if not s.complete],
        'damaged_chunks': [f'{f} at byte {off}: {why}' for f, off, why in damaged],
    }
