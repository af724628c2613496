"""Rewriting a session whose writer was killed into a complete one."""
from __future__ import annotations

import os
import shutil
import sys
import time
from pathlib import Path

from ..errors import SessionError
from .joint_states import damaged_note
from .scan import NOTHING_LOST, McapScan
from .sessions import session_scans, iter_messages
from .writer import SessionWriter, bag_info, write_metadata_yaml


# ============================================================================ repair
def _copy_into(writer: SessionWriter, scans: list[McapScan]) -> None:
    """Every readable message, in log-time order, streamed (memory: a chunk or two)."""
    for scan in scans:
        for name, data in scan.metadata:
            if name != 'rosbag2' and name not in writer.metadata_names:
                writer.add_metadata(name, data)
    for scan in scans:
        for ch in scan.channels.values():
            writer.add_channel(ch.topic, ch.type_name,
                               ch.metadata.get('offered_qos_profiles', ''),
                               ch.metadata.get('topic_type_hash', ''), ch.schema_data,
                               ch.schema_encoding)
    for topic, _, log, pub, data in iter_messages(scans):
        writer.write(topic, data, log, pub)
    damaged = [d for scan in scans for d in scan.bad_list()]
    lost = [d for d in damaged if not d[2].endswith(NOTHING_LOST)]
    if damaged:                # the original is kept (.bak, or the source of --out)
        print(f'repair: {damaged_note(damaged)}'
              + ('; the messages of the damaged chunks are not in the repaired session'
                 if lost else ''), file=sys.stderr)


def _rewrite(scans, out: Path) -> None:
    writer = SessionWriter(out)
    try:
        _copy_into(writer, scans)
    finally:
        writer.close()


def needs_repair(path, scans=None) -> str:
    """
    Return why a session needs repair, or '' when it is complete.

    Complete: every file finished (summary and footer) with no damaged chunk, and a bag
    folder has its metadata.yaml.
    """
    path = Path(path)
    scans = session_scans(path) if scans is None else scans
    why = [f'{s.path.name}: unfinished (no footer)' for s in scans if not s.complete]
    damaged = [d for s in scans for d in s.bad_list()]
    if damaged:
        why.append(damaged_note(damaged))
    if path.is_dir() and not (path / 'metadata.yaml').is_file():
        why.append('no metadata.yaml')
    return '; '.join(why)


def repair(path, out=None) -> Path | None:
    """
    Rewrite a session whose writer was killed into a complete one; returns its path.

    Every complete message is kept. Without ``out`` the session is rewritten in place
    after keeping a backup (``<file>.bak``, and ``metadata.yaml.bak`` for a folder). A
    complete session (:func:`needs_repair`) is left alone: nothing is written, no backup
    made, and None returned.
    """
    path = Path(path)
    scans = session_scans(path)
    if not needs_repair(path, scans):
        return None
    if out is not None:
        out = Path(out)
        _rewrite(scans, out)
        return out
    if any(scan.file_compression for scan in scans):
        raise SessionError(f'{path}: a file-compressed bag is repaired only into a new '
                           'file (--out)')
    if path.is_file():
        backup = _backup(path)
        try:
            _rewrite([_rescan(backup, scans[0])], path)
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
        _copy_into(writer, [_rescan(backup, scan)])
        writer.close()
        stats.append(writer.file_stats())
        for name, topic in writer.topics.items():
            merged = topics.setdefault(name, topic)
            if merged is not topic:
                merged.count += topic.count
    write_metadata_yaml(path, bag_info(stats, list(topics.values())))
    return path


def _rescan(backup: Path, scan: McapScan) -> McapScan:
    return McapScan(backup, message_compression=scan.message_compression)


def _backup(file: Path) -> Path:
    backup = file.with_name(file.name + '.bak')
    if backup.exists():
        backup = file.with_name(f'{file.name}.{time.strftime("%Y%m%d-%H%M%S")}.bak')
    if backup.exists():
        raise FileExistsError(f'{backup} already exists')
    shutil.move(str(file), str(backup))
    return backup
