"""Rewriting a session whose writer was killed into a complete one."""
from __future__ import annotations

import os
import shutil
import time
from pathlib import Path


from .scan import McapScan
from .sessions import _scans
from .writer import SessionWriter, _bag_info, _write_metadata_yaml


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
