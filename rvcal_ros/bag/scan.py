"""Reading MCAP records ourselves: complete or unfinished files, any chunk compression."""
from __future__ import annotations

import struct
from pathlib import Path
from typing import Iterator, NamedTuple


from .common import MAGIC, SessionError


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
