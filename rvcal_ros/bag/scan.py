"""
Reading MCAP records ourselves, streaming, chunk by chunk.

:class:`McapScan` walks a file's top-level records once when it is opened (schemas,
channels, metadata, statistics, and where each chunk lies; chunk payloads are skipped
by seeking), then every read streams the chunks from disk one at a time: memory is one
decompressed chunk, whatever the file's size. It reads an unfinished file (writer
killed: no summary, no footer) up to its last complete record.

A chunk whose CRC does not match (the writer's CRC of the uncompressed records; 0 means
none), that does not decompress to its stated size, or whose records do not tile it, is
damaged: it is skipped, and named (byte offset, reason) in :attr:`McapScan.bad`; the
rest of the file is read. Chunks may be zstd (one or several frames) or lz4; message
payloads may be compressed one by one (rosbag2 ``compression_mode: message``); a whole
file may be one zstd stream (rosbag2 ``compression_mode: file``, ``.mcap.zstd``), read
streaming as well.

Why not ``mcap.reader``: it reads an unfinished file only without its index, checks no
chunk it cannot decompress whole, and walks records one by one in Python; here runs of
equal record headers are walked with numpy (:func:`walk`), which is most of the speed of
:func:`~rvcal_ros.bag.read_joint_states` (bench/bench_decode.py).
"""
from __future__ import annotations

import io
import os
import struct
import zlib
from pathlib import Path
from typing import Iterator, NamedTuple

import numpy as np

from .common import MAGIC, SessionError


# ============================================================================ records
_U16 = struct.Struct('<H').unpack_from
_U32 = struct.Struct('<I').unpack_from
_U64 = struct.Struct('<Q').unpack_from
_MSG_HEAD = struct.Struct('<HIQQ').unpack_from  # channel, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct('<QQQI').unpack_from  # start, end, uncompressed size, crc
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_MESSAGE_INDEX, _OP_METADATA, _OP_STATISTICS, _OP_DATA_END = 7, 0x0C, 0x0B, 0x0F
_LOOSE_MAX = 4 << 20      # top-level message records are read back in blocks of this size
_READ = 1 << 20


def _str(buf, pos: int) -> tuple[str, int]:
    (n,) = _U32(buf, pos)
    if pos + 4 + n > len(buf):
        raise IndexError('string runs past its record')
    return bytes(buf[pos + 4:pos + 4 + n]).decode('utf-8'), pos + 4 + n


def _str_map(buf, pos: int) -> tuple[dict, int]:
    (n,) = _U32(buf, pos)
    end, pos, out = pos + 4 + n, pos + 4, {}
    while pos < end:
        key, pos = _str(buf, pos)
        out[key], pos = _str(buf, pos)
    return out, end


class BadBlock(Exception):
    """A chunk that cannot be used; the message says why."""


def _zstd(data, size: int) -> bytes:
    import zstandard
    dctx = zstandard.ZstdDecompressor()
    try:
        out = dctx.decompress(data, max_output_size=size)
    except zstandard.ZstdError:
        out = b''
    if len(out) != size:     # several frames, or a frame without its content size
        out = dctx.stream_reader(data, read_across_frames=True).read(size + 1)
    return out


def _lz4(data, size: int) -> bytes:
    import lz4.frame
    out, rest = [], bytes(data)
    total = 0
    while rest and total <= size:      # lz4.frame.decompress stops after one frame
        d = lz4.frame.LZ4FrameDecompressor()
        out.append(d.decompress(rest, max_length=size + 1 - total))
        total += len(out[-1])
        if not d.eof:
            break
        rest = d.unused_data
    return b''.join(out)


def decompress(kind: str, data, size: int) -> bytes:
    """
    Decompress a compressed chunk (or message) to its ``size`` bytes.

    Raise BadBlock when they are not.
    """
    if kind == '':
        out = bytes(data)
    elif kind in ('zstd', 'lz4'):
        try:
            out = (_zstd if kind == 'zstd' else _lz4)(data, size)
        except Exception as exc:  # noqa: BLE001 - every codec error means a damaged chunk
            raise BadBlock(f'{kind} data does not decompress ({exc})') from None
    else:
        raise SessionError(f'unsupported chunk compression {kind!r}')
    if len(out) != size:
        raise BadBlock(f'{kind} data decompresses to {len(out)} bytes, not {size}'
                       if len(out) <= size else f'{kind} data decompresses past {size} bytes')
    return out


_AR9 = np.arange(9)


def walk(buf, start: int, end: int) -> np.ndarray:
    """
    Offsets of the records tiling ``buf[start:end]`` (BadBlock if they do not).

    Records are walked one by one until the same 9-byte record header (opcode and
    length) repeats; from there runs of equal records are found with numpy, probing
    ahead in doubling steps. Every record start found is the end of the one before it,
    so the result is exactly what a record-by-record walk gives.
    """
    u8 = np.frombuffer(buf, dtype=np.uint8)
    parts: list[np.ndarray] = []
    single: list[int] = []
    pos, prev, same = start, b'', 0
    while pos < end:
        if pos + 9 > end:
            raise BadBlock(f'record header cut at byte {pos} of {end}')
        head = bytes(buf[pos:pos + 9])
        rec = 9 + _U64(head, 1)[0]
        if pos + rec > end:
            raise BadBlock(f'record at byte {pos} runs past the end ({pos + rec} > {end})')
        single.append(pos)
        pos += rec
        same = same + 1 if head == prev else 0
        prev = head
        if same < 3:
            continue
        hv = np.frombuffer(head, dtype=np.uint8)
        probe = 64
        while True:
            m = min(probe, (end - pos) // rec)
            if m <= 0:
                break
            cand = pos + rec * np.arange(m, dtype=np.int64)
            ok = (u8[cand[:, None] + _AR9] == hv).all(axis=1)
            good = m if ok.all() else int(np.argmin(ok))
            if good:
                if single:
                    parts.append(np.array(single, dtype=np.int64))
                    single = []
                parts.append(cand[:good])
                pos += good * rec
            if good < m:
                break
            probe = min(probe * 2, 1 << 16)
        same, prev = 0, b''
    if single:
        parts.append(np.array(single, dtype=np.int64))
    if not parts:
        return np.zeros(0, dtype=np.int64)
    return np.concatenate(parts) if len(parts) > 1 else parts[0]


def gather_u64(u8: np.ndarray, offs: np.ndarray) -> np.ndarray:
    """Little-endian u64 at each offset, as int64 (record lengths and ROS times fit)."""
    return u8[offs[:, None] + np.arange(8)].view('<i8').reshape(-1)


def gather_u16(u8: np.ndarray, offs: np.ndarray) -> np.ndarray:
    return u8[offs[:, None] + np.arange(2)].view('<u2').reshape(-1)


class Channel(NamedTuple):
    id: int
    topic: str
    type_name: str
    message_encoding: str
    metadata: dict
    schema_encoding: str
    schema_data: bytes


class Block:
    """Where a chunk (or a run of top-level message records) lies in the file."""

    __slots__ = ('offset', 'data_pos', 'data_len', 'compression', 'size', 'crc',
                 'start_ns', 'end_ns', 'channels', 'chunk', 'order')

    def __init__(self, offset, data_pos, data_len, compression, size, crc, start_ns,
                 end_ns, chunk):
        self.offset, self.data_pos, self.data_len = offset, data_pos, data_len
        self.compression, self.size, self.crc = compression, size, crc
        self.start_ns, self.end_ns, self.chunk = start_ns, end_ns, chunk
        self.channels: set | None = set() if chunk else None  # from its message indexes
        self.order = 0


class Region(NamedTuple):
    """One readable block: its decompressed bytes and the offsets of its records."""

    block: Block
    buf: bytes
    offs: np.ndarray


# ============================================================================ sources
class _ZstdFile(io.RawIOBase):
    """
    Read a ``.mcap.zstd`` file (rosbag2 file compression) forward as a stream.

    A backward seek starts decompressing again from the beginning.
    """

    def __init__(self, path: Path):
        import zstandard
        self._path, self._zstd = path, zstandard
        self._open()

    def _open(self):
        self._fh = open(self._path, 'rb')
        self._r = self._zstd.ZstdDecompressor().stream_reader(self._fh, read_across_frames=True)
        self._pos = 0

    def readable(self):
        return True

    def read(self, n=-1):
        try:
            out = self._r.read(n) if n >= 0 else self._r.readall()
            while 0 <= n and len(out) < n:       # stream_reader may return short reads
                more = self._r.read(n - len(out))
                if not more:
                    break
                out += more
        except self._zstd.ZstdError as exc:
            raise SessionError(f'{self._path}: zstd stream does not decompress ({exc})') \
                from None
        self._pos += len(out)
        return out

    def seek(self, pos, whence=0):
        if whence == 1:
            pos += self._pos
        if pos < self._pos:
            self.close_inner()
            self._open()
        while self._pos < pos:
            if not self.read(min(_READ, pos - self._pos)):
                break
        return self._pos

    def tell(self):
        return self._pos

    def close_inner(self):
        self._fh.close()

    def close(self):
        self.close_inner()
        super().close()


def _open_source(path: Path, file_compression: str):
    if file_compression == 'zstd':
        return _ZstdFile(path)
    if file_compression:
        raise SessionError(f'{path}: unsupported file compression {file_compression!r} '
                           '(zstd is read)')
    return open(path, 'rb')


# ============================================================================ scanning
class McapScan:
    """
    One MCAP file: its definitions read at once, its messages streamed on demand.

    ``complete`` is False for a file whose writer did not finish (no footer); such a
    file is read up to its last complete record. ``bad`` maps the byte offset of every
    damaged chunk (or record) met so far to the reason; ``stopped`` is set when the
    top-level record structure itself broke (the rest of the file cannot be read).
    """

    def __init__(self, path, *, message_compression: str = '', file_compression: str = ''):
        self.path = Path(path)
        self.message_compression = message_compression or ''
        self.file_compression = file_compression or ''
        if self.message_compression not in ('', 'zstd', 'lz4'):
            raise SessionError(f'{self.path}: unsupported message compression '
                               f'{self.message_compression!r} (zstd and lz4 are read)')
        self._schemas: dict[int, tuple] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: list[tuple[str, dict]] = []
        self.blocks: list[Block] = []
        self.bad: dict[int, str] = {}
        self.stopped: tuple[int, str] | None = None
        self.statistics: dict[int, int] | None = None   # channel -> message count
        self.truncated = False
        self.complete = False
        self.header: tuple | None = None
        self.size = 0
        try:
            self._walk_top()
        except (struct.error, UnicodeDecodeError, IndexError) as exc:
            raise SessionError(f'{self.path}: corrupt MCAP file ({exc})') from None
        if self.blocks and (not self.complete or not self.channels):
            self._definitions_from_chunks()
        for i, b in enumerate(self.blocks):
            b.order = i

    # -- the top-level walk: definitions and where the chunks are
    def _walk_top(self) -> None:
        f = _open_source(self.path, self.file_compression)
        try:
            self._walk_top_of(f)
        finally:
            f.close()

    def _walk_top_of(self, f) -> None:
        plain = not self.file_compression
        size = os.fstat(f.fileno()).st_size if plain else None
        magic = f.read(len(MAGIC))
        if not magic:
            raise SessionError(f'{self.path}: empty file (writer killed before its first '
                               'flush?)')
        if magic != MAGIC:
            raise SessionError(f'{self.path}: not an MCAP file')
        pos = len(MAGIC)
        loose: Block | None = None
        last_chunk: Block | None = None
        while True:
            head = f.read(9)
            if len(head) < 9:
                self.truncated = True
                break
            op = head[0]
            (length,) = _U64(head, 1)
            body, nxt = pos + 9, pos + 9 + length
            if size is not None and nxt > size:
                self.truncated = True
                break
            if op == 0 or 0x10 <= op < 0x80:
                self._stop(pos, f'no MCAP record (opcode {op:#x})')
                break
            if op != _OP_MESSAGE:
                loose = None          # a block of loose messages is one contiguous range
            if op == _OP_MESSAGE:
                last_chunk = None
                if length < 22:
                    self._stop(pos, 'message record too short')
                    break
                rec = f.read(22)
                if len(rec) < 22 or (length > 22 and not _skip(f, length - 22, plain)):
                    self.truncated = True
                    break
                log = _MSG_HEAD(rec, 0)[2]
                if loose is None or loose.data_len + 9 + length > _LOOSE_MAX:
                    loose = Block(pos, pos, 0, '', 0, 0, log, log, chunk=False)
                    self.blocks.append(loose)
                loose.data_len += 9 + length
                loose.size = loose.data_len
                loose.start_ns, loose.end_ns = min(loose.start_ns, log), max(loose.end_ns, log)
            elif op == _OP_CHUNK:
                fixed = f.read(min(length, 32))
                if len(fixed) < min(length, 32):
                    self.truncated = True
                    break
                if length < 40:
                    self._stop(pos, 'chunk record too short')
                    break
                start_ns, end_ns, usize, crc = _CHUNK_HEAD(fixed, 0)
                (n,) = _U32(fixed, 28)
                if 32 + n + 8 > length:
                    self._stop(pos, 'chunk header does not fit its record')
                    break
                rest = f.read(n + 8)
                if len(rest) < n + 8:
                    self.truncated = True
                    break
                try:
                    kind = rest[:n].decode('utf-8')
                except UnicodeDecodeError:
                    self._stop(pos, 'chunk compression name is not text')
                    break
                (clen,) = _U64(rest, n)
                data_pos = body + 32 + n + 8
                if data_pos + clen != nxt:
                    self._stop(pos, f'chunk length {clen} does not fit its record')
                    break
                if not _skip(f, clen, plain):
                    self.truncated = True
                    break
                last_chunk = Block(pos, data_pos, clen, kind, usize, crc, start_ns, end_ns,
                                   chunk=True)
                self.blocks.append(last_chunk)
            elif op == _OP_MESSAGE_INDEX:
                cid = f.read(min(2, length))
                if length < 2 or not _skip(f, length - 2, plain):
                    self.truncated = length >= 2
                    if length < 2:
                        self._stop(pos, 'message index record too short')
                    break
                if last_chunk is not None:
                    last_chunk.channels.add(_U16(cid, 0)[0])
            elif op in (_OP_HEADER, _OP_METADATA, _OP_SCHEMA, _OP_CHANNEL, _OP_STATISTICS,
                        _OP_FOOTER):
                last_chunk = None
                data = f.read(length)
                if len(data) < length:
                    self.truncated = True
                    break
                if op == _OP_FOOTER:
                    self.complete = f.read(len(MAGIC)) == MAGIC
                    self.truncated = not self.complete
                    break
                self._top_record(op, data)
            else:                      # data end, indexes, attachments, private records
                last_chunk = None
                if not _skip(f, length, plain):
                    self.truncated = op != _OP_DATA_END
                    break
            pos = nxt
        self.size = pos

    def _stop(self, pos: int, why: str) -> None:
        self.stopped = (pos, why)
        self.bad[pos] = f'{why}; the rest of the file is not read'

    def _top_record(self, op: int, data: bytes) -> None:
        if op == _OP_HEADER:
            profile, p = _str(data, 0)
            self.header = (profile, _str(data, p)[0])
        elif op == _OP_METADATA:
            name, p = _str(data, 0)
            self.metadata.append((name, _str_map(data, p)[0]))
        elif op == _OP_STATISTICS:
            (n,) = _U32(data, 42)       # after the fixed counts and the time range
            stats, p = {}, 46
            while p + 10 <= 46 + n:
                cid, count = struct.unpack_from('<HQ', data, p)
                stats[cid] = count
                p += 10
            self.statistics = stats
        else:
            self._definition(data, op, 0)

    def _definitions_from_chunks(self) -> None:
        """Schemas and channels that only chunks hold (an unfinished file): one pass."""
        for region in self.regions(messages=False):
            buf = region.buf
            u8 = np.frombuffer(buf, dtype=np.uint8)
            offs = region.offs
            for o in offs[u8[offs] != _OP_MESSAGE].tolist():
                try:
                    self._definition(buf, buf[o], o + 9)
                except (struct.error, UnicodeDecodeError, IndexError):
                    self.bad.setdefault(region.block.offset, 'a damaged schema or channel record')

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
            self.channels.setdefault(cid, Channel(cid, topic, sname, enc, meta, senc, sdata))

    # -- streaming the blocks
    def regions(self, blocks=None, messages: bool = True,
                include_bad: bool = False) -> Iterator[Region]:
        """
        Yield each usable block, decompressed and walked, in file order (or ``blocks``'s).

        A damaged block is recorded in :attr:`bad` and skipped (``include_bad``: yielded
        as a Region whose buf and offs are None).
        """
        blocks = self.blocks if blocks is None else blocks
        if not blocks:
            return
        with self.opened() as f:
            for b in blocks:
                region = self.read_block(f, b, messages)
                if region is None:
                    if self.truncated and b.offset not in self.bad:
                        break
                    if include_bad:
                        yield Region(b, None, None)
                    continue
                yield region

    def opened(self):
        """Open the file for :meth:`read_block` (a context manager)."""
        return _open_source(self.path, self.file_compression)

    def read_block(self, f, b: Block, messages: bool = True) -> Region | None:
        """One block decompressed, checked and walked; None if damaged (see ``bad``)."""
        if b.offset in self.bad:
            return None
        f.seek(b.data_pos)
        data = f.read(b.data_len)
        if len(data) < b.data_len:          # the file shrank, or a short stream
            self.truncated = True
            return None
        try:
            buf = decompress(b.compression, data, b.size)
            del data
            if b.crc and zlib.crc32(buf) != b.crc:
                raise BadBlock('CRC mismatch')
            offs = walk(buf, 0, len(buf))
            if messages and self.message_compression:
                buf, offs = self._inflate_messages(buf, offs)
        except BadBlock as exc:
            self.bad[b.offset] = str(exc)
            return None
        return Region(b, buf, offs)

    def _inflate_messages(self, buf: bytes, offs: np.ndarray):
        """Return the block, each message payload decompressed (rosbag2 message compression)."""
        out = bytearray()
        new = []
        kind = self.message_compression
        for o in offs.tolist():
            (length,) = _U64(buf, o + 1)
            new.append(len(out))
            if buf[o] != _OP_MESSAGE:
                out += buf[o:o + 9 + length]
                continue
            payload = _decompress_message(kind, memoryview(buf)[o + 31:o + 9 + length])
            out += bytes([_OP_MESSAGE]) + struct.pack('<Q', 22 + len(payload))
            out += buf[o + 9:o + 31]
            out += payload
        return bytes(out), np.array(new, dtype=np.int64)

    def _message_offsets(self, channel_ids=None, blocks=None):
        for region in self.regions(blocks):
            buf, offs = region.buf, region.offs
            u8 = np.frombuffer(buf, dtype=np.uint8)
            offs = offs[u8[offs] == _OP_MESSAGE]
            if channel_ids is not None and len(offs):
                cids = gather_u16(u8, offs + 9)
                offs = offs[np.isin(cids, np.fromiter(channel_ids, dtype=np.int64))]
            yield region.block, buf, offs, None

    def counts(self) -> dict[int, int]:
        out = dict.fromkeys(self.channels, 0)
        for _, buf, offs, _ in self._message_offsets():
            u8 = np.frombuffer(buf, dtype=np.uint8)
            cids, n = np.unique(gather_u16(u8, offs + 9), return_counts=True)
            for c, k in zip(cids.tolist(), n.tolist()):
                out[c] = out.get(c, 0) + k
        return out

    def bad_list(self) -> list[tuple[str, int, str]]:
        """(file, byte offset, reason) of every damaged block met so far."""
        return [(str(self.path), off, why) for off, why in sorted(self.bad.items())]


def _decompress_message(kind: str, data) -> bytes:
    if kind == 'zstd':
        import zstandard
        try:
            return zstandard.ZstdDecompressor().stream_reader(
                bytes(data), read_across_frames=True).read()
        except zstandard.ZstdError as exc:
            raise BadBlock(f'a zstd message payload does not decompress ({exc})') from None
    import lz4.frame
    try:
        return lz4.frame.decompress(bytes(data))
    except RuntimeError as exc:
        raise BadBlock(f'an lz4 message payload does not decompress ({exc})') from None


def _skip(f, n: int, plain: bool) -> bool:
    """Move n bytes forward; False when the file ends first."""
    if plain:
        f.seek(n, 1)
        return True          # the caller checked the size
    while n > 0:
        got = len(f.read(min(n, _READ)))
        if not got:
            return False
        n -= got
    return True
