"""
Reading MCAP records ourselves, streaming, chunk by chunk.

:class:`McapScan` walks a file's top-level records once when it is opened (schemas,
channels, metadata, statistics, and where each chunk lies; chunk payloads are skipped
by seeking), then every read streams the chunks from disk one at a time: memory is one
decompressed chunk, whatever the file's size. It reads an unfinished file (writer
killed: no summary, no footer) up to its last complete record.

More in docs/modules.md, ``rvcal_ros/bag/scan.py``.
"""
from __future__ import annotations

import io
import struct
import zlib
from pathlib import Path
from typing import Iterator, NamedTuple

import numpy as np

from .common import MAGIC
from ..errors import SessionError


# ============================================================================ records
_U16 = struct.Struct('<H').unpack_from
_U32 = struct.Struct('<I').unpack_from
_U64 = struct.Struct('<Q').unpack_from
_MSG_HEAD = struct.Struct('<HIQQ').unpack_from  # channel, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct('<QQQI').unpack_from  # start, end, uncompressed size, crc
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_MESSAGE_INDEX, _OP_METADATA, _OP_STATISTICS, _OP_DATA_END = 7, 0x0C, 0x0B, 0x0F
_OP_CHUNK_INDEX, _OP_METADATA_INDEX, _OP_ATTACHMENT = 0x08, 0x0D, 0x09
_SUMMARY_ONLY = (0x08, 0x0A, 0x0B, 0x0D, 0x0E)      # indexes, statistics, summary offsets
_KNOWN_OP = [0 < op < 0x10 for op in range(256)]      # private (0x80+) and reserved: not
_NAMES = {_OP_HEADER: 'header', _OP_METADATA: 'metadata', _OP_SCHEMA: 'schema',
          _OP_CHANNEL: 'channel'}
NOTHING_LOST = 'nothing lost'      # ends the reason of damage that lost no message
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


def _definition(buf, op: int, body: int, defs: tuple) -> tuple | None:
    """
    Parse a schema or channel record into ``defs`` (schemas, channels), raw, unresolved.

    Return (kind, id, end of the record's fields): kind 'schema' or 'channel'.
    """
    schemas, chans = defs
    if op == _OP_SCHEMA:
        (sid,) = _U16(buf, body)
        name, p = _str(buf, body + 2)
        enc, p = _str(buf, p)
        (n,) = _U32(buf, p)
        if p + 4 + n > len(buf):
            raise IndexError('schema data runs past its record')
        schemas.setdefault(sid, (name, enc, bytes(buf[p + 4:p + 4 + n])))
        return 'schema', sid, p + 4 + n
    if op == _OP_CHANNEL:
        cid, sid = struct.unpack_from('<HH', buf, body)
        topic, p = _str(buf, body + 4)
        enc, p = _str(buf, p)
        meta, end = _str_map(buf, p)
        chans.setdefault(cid, (sid, topic, enc, meta))
        return 'channel', cid, end
    return None


class BadBlock(Exception):
    """A chunk that cannot be used; the message says why."""


class _Cut(Exception):
    """The file ends inside a record (an unfinished file)."""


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
                 'start_ns', 'end_ns', 'channels', 'chunk', 'order', 'index')

    def __init__(self, offset, data_pos, data_len, compression, size, crc, start_ns,
                 end_ns, chunk):
        self.offset, self.data_pos, self.data_len = offset, data_pos, data_len
        self.compression, self.size, self.crc = compression, size, crc
        self.start_ns, self.end_ns, self.chunk = start_ns, end_ns, chunk
        self.channels: set | None = set() if chunk else None  # from its message indexes
        self.index: list = []       # (offset, channel id) of the message indexes after it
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
    file is read up to its last complete record (``size`` bytes). ``bad`` maps the byte
    offset of every damaged chunk (or record) met so far to the reason; ``stopped`` is set
    when the top-level record structure itself broke at that offset.

    The summary section repeats what the data section holds (schemas, channels), and adds
    statistics and the chunk index. It is used only when it can be trusted: its CRC (the
    footer's ``summary_crc``) matches, and its channels and schemas are those the data
    section defines (read from the first chunks until each channel with messages is met).
    A summary that fails either is damage, named by its byte offset like a damaged chunk;
    the file is then read from its data section alone (channels from every chunk; no
    statistics, no chunk index), which loses nothing. A trusted chunk index checks each
    chunk's header and message indexes (which chunk holds which topic), and when the record
    structure breaks in the data section, the chunks after the break are still read from
    it. Damage that lost no message (a summary, a message index, a chunk header that the
    index corrects) is listed in ``lossless`` as well; :attr:`lost` gives, for damage that is
    not a chunk of :attr:`blocks`, which channels (None: any) it may have held.
    """

    def __init__(self, path, *, message_compression: str = '', file_compression: str = ''):
        self.path = Path(path)
        self.message_compression = message_compression or ''
        self.file_compression = file_compression or ''
        if self.message_compression not in ('', 'zstd', 'lz4'):
            raise SessionError(f'{self.path}: unsupported message compression '
                               f'{self.message_compression!r} (zstd and lz4 are read)')
        self.channels: dict[int, Channel] = {}
        self.metadata: list[tuple[str, dict]] = []
        self.blocks: list[Block] = []
        self.bad: dict[int, str] = {}
        self.lossless: set[int] = set()
        self.lost: dict[int, tuple] = {}     # offset -> (channel ids or None, last log ns)
        self.stopped: tuple[int, str] | None = None
        self.statistics: dict[int, int] | None = None   # channel -> message count
        self.totals: tuple | None = None       # statistics: (messages, first, last log ns)
        self.truncated = False
        self.complete = False
        self.header: tuple | None = None
        self.size = 0             # bytes read: the end of the last complete record
        self.file_size = None if self.file_compression else self.path.stat().st_size
        self.data_end: int | None = None       # offset of the DataEnd record
        self.summary_start: int | None = None  # offset of the summary's first record
        self.footer: tuple | None = None       # (summary_start, summary_offset_start, crc)
        self.summary_ok: bool | None = None    # None: no summary
        self._defs = {'data': ({}, {}), 'summary': ({}, {})}   # schemas, channels (raw)
        self._sum_crc = 0
        self._chunk_index: dict[int, tuple] = {}
        self._metadata_index: list[tuple[int, str]] = []
        self._tail: tuple | None = None        # (footer offset, fields) read from the end
        self._loose: dict = {}                 # (kind, id) -> offset of a loose definition
        self._pending_lost: int | None = None  # a break whose end the next chunk tells
        self._chunked = False                  # a chunk was met
        self._verified = False                 # the summary's CRC is there and matches
        try:
            self._read_tail()
            if self._tail:
                self._summary_from_footer()     # first: its chunk index guides the walk
            self._walk_top()
        except (struct.error, UnicodeDecodeError, IndexError) as exc:
            raise SessionError(f'{self.path}: corrupt MCAP file ({exc})') from None
        self._settle()
        for i, b in enumerate(self.blocks):
            b.order = i

    # -- the end of the file: is there a footer, whatever the walk meets
    def _read_tail(self) -> None:
        """Read the footer from the end of a plain file (37 bytes: footer record, magic)."""
        if self.file_compression or self.file_size is None or self.file_size < 8 + 37 + 8:
            return
        with open(self.path, 'rb') as f:
            f.seek(self.file_size - 37)
            tail = f.read(37)
        if tail[0] == _OP_FOOTER and _U64(tail, 1)[0] == 20 and tail[29:] == MAGIC:
            self._tail = (self.file_size - 37, struct.unpack_from('<QQI', tail, 9), tail[:25])

    # -- the top-level walk: definitions and where the chunks are
    def _walk_top(self) -> None:
        f = _open_source(self.path, self.file_compression)
        try:
            self._walk_top_of(f)
        finally:
            f.close()

    def _walk_top_of(self, f) -> None:
        plain = not self.file_compression
        size = self.file_size
        end = self._tail[0] if self._tail else size       # a footer there: records end there
        magic = f.read(len(MAGIC))
        if not magic:
            raise SessionError(f'{self.path}: empty file (writer killed before its first '
                               'flush?)')
        if magic != MAGIC:
            raise SessionError(f'{self.path}: not an MCAP file')
        pos = len(MAGIC)
        loose: Block | None = None
        last_chunk: Block | None = None
        summary = False
        if self._tail and self.summary_start and self._verified:
            end = self.summary_start            # the summary was read: stop before it
        chunks = sorted(self._chunk_index) if self._verified else []
        known = set(chunks)
        ci = 0
        while True:
            if self._tail and pos == end:
                break                           # the summary (read already) or the footer
            head = f.read(9)
            if len(head) < 9:
                self.truncated = True
                break
            op = head[0]
            (length,) = _U64(head, 1)
            nxt = pos + 9 + length
            broken = ''
            if not summary and op != _OP_CHUNK and (
                    pos in known or not _KNOWN_OP[op] or op in _SUMMARY_ONLY or
                    (op == _OP_HEADER and pos != len(MAGIC)) or
                    (op == OP_MESSAGE and self._chunked) or
                    (op == _OP_MESSAGE_INDEX and last_chunk is None)) and \
                    self._chunk_at_any(pos, end):
                op = _OP_CHUNK                  # its opcode is damaged, not the chunk
                self._lossless(pos, 'chunk record opcode damaged; read as a chunk')
            if end is not None and nxt > end and not (op == _OP_FOOTER and pos == end):
                if self._tail:          # the file has its footer: this is damage
                    broken = f'record length {length} runs past the end of the data'
                elif summary and op == _OP_FOOTER and size == pos + 9 + 20 + len(MAGIC):
                    self._after_data(pos, f'footer record length {length} damaged')
                    break
                elif summary or self._find_chunk(pos + 1) is None:
                    self.truncated = True       # nothing readable after it: cut here
                    break
                else:
                    broken = f'record length {length} runs past the end of the file'
            elif op == 0 or 0x10 <= op < 0x80:
                if summary:             # after the data end: the summary or footer is hit
                    self._after_data(pos, f'no MCAP record at byte {pos} (opcode {op:#x})')
                    break
                broken = f'no MCAP record (opcode {op:#x})'
            else:
                while ci < len(chunks) and chunks[ci] < pos:
                    ci += 1
                if chunks and (pos in known) != (op == _OP_CHUNK):
                    broken = ('a record where the chunk index puts a chunk' if pos in known
                              else 'a chunk the chunk index does not know')
                elif ci < len(chunks) and pos < chunks[ci] < nxt:
                    broken = f'record runs over the chunk at byte {chunks[ci]}'
            if not broken:
                if op != OP_MESSAGE:
                    loose = None      # a block of loose messages is one contiguous range
                if summary and op != _OP_FOOTER:
                    data = f.read(length)
                    if len(data) < length:
                        self.truncated = True
                        break
                    self._sum_crc = zlib.crc32(data, zlib.crc32(head, self._sum_crc))
                    self._summary_record(pos, op, data)
                    pos = nxt
                    continue
                try:
                    step = self._data_step(f, pos, op, length, plain, loose, last_chunk)
                except _Cut:
                    self.truncated = True
                    break
                if isinstance(step, str):
                    broken = step
                else:
                    kind, block = step
                    if kind == 'loose':
                        loose, last_chunk = block, None
                    elif kind == 'chunk':
                        last_chunk = block
                    elif kind == 'index':
                        pass
                    elif kind == 'footer' and (length != 20 or (
                            size is not None and nxt + len(MAGIC) != size)):
                        broken = 'a footer record before the end of the file'
                    elif kind == 'footer':
                        self._footer(pos, head, block, f)
                        break
                    elif kind == 'data end':
                        self.data_end = pos
                        last_chunk = None
                        if self._tail:          # the summary was read from the footer
                            if self.summary_start and self.summary_start != nxt:
                                self._summary_bad = self._summary_bad or (
                                    f'the footer puts the summary at byte '
                                    f'{self.summary_start}, not after the data end ({nxt})')
                            pos = nxt
                            break
                        summary = True
                        self.summary_start = nxt
                    else:
                        last_chunk = None
            if broken and op != _OP_CHUNK and not summary and self._chunk_at_any(pos, end):
                self._lossless(pos, 'chunk record opcode damaged; read as a chunk')
                f.seek(pos + 9)                 # a chunk whose opcode broke: read it as one
                step = self._data_step(f, pos, _OP_CHUNK, length, plain, None, None)
                if not isinstance(step, str):
                    last_chunk, loose = step[1], None
                    pos = nxt
                    continue
            if broken:
                self._stop(pos, broken)
                q = None if chunks or not plain else self._read_on(pos)
                if q is None:
                    break
                pos, loose, last_chunk = q, None, None
                f.seek(pos)
                continue
            pos = nxt
        self.size = pos

    def _data_step(self, f, pos: int, op: int, length: int, plain: bool, loose, last_chunk):
        """
        Take one record of the data section (the file is just after its opcode and length).

        Return (kind, block or data) or, for a record whose fields contradict its length, why.
        Raise _Cut when the file ends inside it.
        """
        body, nxt = pos + 9, pos + 9 + length
        if op == OP_MESSAGE:
            if length < 22:
                return 'message record too short'
            rec = f.read(22)
            if len(rec) < 22 or (length > 22 and not _skip(f, length - 22, plain)):
                raise _Cut
            if self._chunked:       # the writer chunks its messages: this one is damage
                self._lossless(pos, 'a message record outside the chunks of a chunked file '
                               '(a damaged record?): not read')
                return 'record', None
            log = _MSG_HEAD(rec, 0)[2]
            if loose is None or loose.data_len + 9 + length > _LOOSE_MAX:
                loose = Block(pos, pos, 0, '', 0, 0, log, log, chunk=False)
                self.blocks.append(loose)
            loose.data_len += 9 + length
            loose.size = loose.data_len
            loose.start_ns, loose.end_ns = min(loose.start_ns, log), max(loose.end_ns, log)
            return 'loose', loose
        if op == _OP_CHUNK:
            fixed = f.read(min(length, 32))
            if len(fixed) < min(length, 32):
                raise _Cut
            if length < 40:
                return 'chunk record too short'
            start_ns, end_ns, usize, crc = _CHUNK_HEAD(fixed, 0)
            (n,) = _U32(fixed, 28)
            if 32 + n + 8 > length:
                return 'chunk header does not fit its record'
            rest = f.read(n + 8)
            if len(rest) < n + 8:
                raise _Cut
            try:
                kind = rest[:n].decode('utf-8')
            except UnicodeDecodeError:
                return 'chunk compression name is not text'
            (clen,) = _U64(rest, n)
            data_pos = body + 32 + n + 8
            if data_pos + clen != nxt:
                return f'chunk length {clen} does not fit its record'
            if not _skip(f, clen, plain):
                raise _Cut
            block = Block(pos, data_pos, clen, kind, usize, crc, start_ns, end_ns, chunk=True)
            self.blocks.append(block)
            self._chunked = True
            if self._pending_lost is not None:      # the first chunk after a break
                self.lost[self._pending_lost] = (None, start_ns)
                self._pending_lost = None
            return 'chunk', block
        if op == _OP_MESSAGE_INDEX:
            head = f.read(min(6, length))
            if length < 6:
                return 'message index record too short'
            if len(head) < 6:
                raise _Cut
            cid, n = struct.unpack_from('<HI', head, 0)
            if length != 6 + n or n % 16:
                return f'message index record length {length} does not fit its {n} bytes'
            if not _skip(f, length - 6, plain):
                raise _Cut
            if last_chunk is not None:
                last_chunk.index.append((pos, cid))
                last_chunk.channels.add(cid)
            return 'index', None
        if op == _OP_ATTACHMENT:
            return self._attachment(f, length, plain)
        if op in (_OP_HEADER, _OP_METADATA, _OP_SCHEMA, _OP_CHANNEL, _OP_FOOTER, _OP_DATA_END):
            data = f.read(length)
            if len(data) < length:
                raise _Cut
            if op == _OP_FOOTER:
                return 'footer', data
            if op == _OP_DATA_END:
                return ('data end', None) if length == 4 else \
                    f'data end record length {length}, not 4'
            if not self._data_record(pos, op, data):
                return f'{_NAMES.get(op, "a")} record length {length} does not fit its fields'
            return 'record', None
        if not _skip(f, length, plain):           # indexes, private records
            raise _Cut
        return 'record', None

    def _attachment(self, f, length: int, plain: bool):
        """Skip an attachment record whose fields fill its length exactly; else say why."""
        got = 0

        def read(n):
            nonlocal got
            data = f.read(n)
            if len(data) < n:
                raise _Cut
            got += n
            return data

        try:
            (n,) = _U32(read(20), 16)           # log and create time, then the name
            if got + n + 4 > length:
                return 'attachment record does not fit its fields'
            (m,) = _U32(read(n + 4), n)
            if got + m + 8 > length:
                return 'attachment record does not fit its fields'
            (k,) = _U64(read(m + 8), m)
            if got + k + 4 != length:
                return 'attachment record length does not fit its data'
        except struct.error:
            return 'attachment record does not fit its fields'
        if not _skip(f, length - got, plain):
            raise _Cut
        return 'record', None

    def _read_on(self, pos: int) -> int | None:
        """After a broken record at ``pos``: the next chunk that verifies, or None."""
        q = self._find_chunk(pos + 1)
        if q is None:
            return None
        self.stopped = None
        why = self.bad[pos].split('; the rest of the file is not read')[0]
        self.bad[pos] = f'{why}; read on from the chunk found at byte {q}'
        self.lost[pos] = (None, None)
        self._pending_lost = pos
        return q

    def _find_chunk(self, start: int) -> int | None:
        """
        Return the offset of the first chunk at or after ``start`` that verifies, or None.

        A candidate must be a whole chunk record inside the file whose data decompress to
        its stated size and match its CRC (or, without one, tile into records). Used only
        after a break in a file without a trusted chunk index (an unfinished one): a
        false find would need a CRC-32 match by chance.
        """
        if self.file_compression or self.file_size is None:
            return None
        limit = self._tail[0] if self._tail else self.file_size
        with open(self.path, 'rb') as fh:
            pos = start
            while pos < limit - 41:
                fh.seek(pos)
                window = fh.read(_READ)
                i = window.find(b'\x06')
                while i >= 0:
                    if self._chunk_at(fh, pos + i, limit):
                        return pos + i
                    i = window.find(b'\x06', i + 1)
                pos += len(window)
        return None

    def _chunk_at_any(self, at: int, limit) -> bool:
        """Whether the record at ``at`` is a chunk that verifies, whatever its opcode says."""
        if self.file_compression or limit is None:
            return False
        with open(self.path, 'rb') as fh:
            return self._chunk_at(fh, at, limit, any_opcode=True)

    @staticmethod
    def _chunk_at(fh, at: int, limit: int, any_opcode: bool = False) -> bool:
        fh.seek(at)
        head = fh.read(9 + 32)
        if len(head) < 41 or (head[0] != _OP_CHUNK and not any_opcode):
            return False
        (length,) = _U64(head, 1)
        start_ns, end_ns, usize, crc = _CHUNK_HEAD(head, 9)
        (n,) = _U32(head, 37)
        if length < 40 or at + 9 + length > limit or n > 16 or 32 + n + 8 > length or \
                usize > 1 << 34 or start_ns > end_ns:
            return False
        rest = fh.read(n + 8)
        try:
            kind = rest[:n].decode('utf-8')
        except UnicodeDecodeError:
            return False
        if kind not in ('', 'zstd', 'lz4') or len(rest) < n + 8:
            return False
        (clen,) = _U64(rest, n)
        if at + 9 + 32 + n + 8 + clen != at + 9 + length:
            return False
        try:
            buf = decompress(kind, fh.read(clen), usize)
            if crc:
                return zlib.crc32(buf) == crc
            walk(buf, 0, len(buf))
        except BadBlock:
            return False
        return True

    def _footer(self, pos: int, head: bytes, data: bytes, f) -> None:
        self.footer = struct.unpack_from('<QQI', data, 0) if len(data) >= 20 else None
        tail = f.read(len(MAGIC))
        self.complete = tail == MAGIC
        if not self.complete and self.footer is not None and len(tail) == len(MAGIC):
            self.complete = True            # a whole footer: only its magic is damaged
            self._lossless(pos + 9 + len(data), 'closing magic damaged')
        self.truncated = not self.complete
        if self.complete and self.footer is not None:
            self._sum_crc = zlib.crc32(head + data[:16], self._sum_crc)
        if self.summary_start == pos:
            self.summary_start = None       # no summary records

    def _after_data(self, pos: int, why: str) -> None:
        """Take damage met after the data end record: the data section is whole."""
        self.complete, self.truncated = True, False
        self._summary_bad = self._summary_bad or why
        if self.summary_start is None or self.summary_start > pos:
            self.summary_start = pos

    def _stop(self, pos: int, why: str) -> None:
        self.stopped = (pos, why)
        self.bad[pos] = f'{why}; the rest of the file is not read'
        self.lost[pos] = (None, None)

    def _lossless(self, pos: int, why: str) -> None:
        if pos not in self.bad:
            self.bad[pos] = f'{why}; {NOTHING_LOST}'
            self.lossless.add(pos)

    def _data_record(self, pos: int, op: int, data: bytes) -> bool:
        """
        Take a top-level record of the data section (header, metadata, schema, channel).

        Return False when its fields do not fill it exactly: its length is damaged.
        """
        try:
            if op == _OP_HEADER:
                profile, p = _str(data, 0)
                library, end = _str(data, p)
                self.header = (profile, library)
            elif op == _OP_METADATA:
                name, p = _str(data, 0)
                meta, end = _str_map(data, p)
                self.metadata.append((name, meta))
            else:
                kind, i, end = _definition(data, op, 0, self._defs['data'])
                self._loose.setdefault((kind, i), pos)
            return end == len(data)
        except (struct.error, UnicodeDecodeError, IndexError):
            what = {_OP_HEADER: 'header', _OP_METADATA: 'metadata'}.get(op)
            if self._chunk_at_any(pos, self.file_size):
                return False                # a chunk whose opcode broke: read it as one
            if what:                        # informative only: nothing of the data lost
                self._lossless(pos, f'{what} record does not parse')
            else:
                self.bad[pos] = 'a damaged schema or channel record'
                self.lost[pos] = (None, None)
            return True

    def _summary_record(self, pos: int, op: int, data: bytes) -> None:
        """Parse a record of the summary section now; it is trusted after :meth:`_settle`."""
        try:
            if op in (_OP_SCHEMA, _OP_CHANNEL):
                _definition(data, op, 0, self._defs['summary'])
            elif op == _OP_STATISTICS:
                (n,) = _U32(data, 42)       # after the fixed counts and the time range
                stats, p = {}, 46
                if 46 + n > len(data):
                    raise IndexError('statistics run past their record')
                while p + 10 <= 46 + n:
                    cid, count = struct.unpack_from('<HQ', data, p)
                    stats[cid] = count
                    p += 10
                self.statistics = stats
                count, = struct.unpack_from('<Q', data, 0)
                self.totals = (count, *struct.unpack_from('<QQ', data, 26))
            elif op == _OP_CHUNK_INDEX:
                start_ns, end_ns, offset, length = struct.unpack_from('<QQQQ', data, 0)
                (n,) = _U32(data, 32)
                if 36 + n > len(data):
                    raise IndexError('message index offsets run past their record')
                ids = {_U16(data, p)[0] for p in range(36, 36 + n - 9, 10)}
                p = 36 + n + 8
                kind, p = _str(data, p)
                csize, usize = struct.unpack_from('<QQ', data, p)
                self._chunk_index[offset] = (start_ns, end_ns, length, ids, kind, csize, usize)
            elif op == _OP_METADATA_INDEX:
                offset, _ = struct.unpack_from('<QQ', data, 0)
                self._metadata_index.append((offset, _str(data, 16)[0]))
        except (struct.error, UnicodeDecodeError, IndexError):
            self._summary_bad = self._summary_bad or f'a record at byte {pos} does not parse'

    _summary_bad = ''

    # -- after the walk: trust the summary or not; resume after a break
    def _settle(self) -> None:
        if self.complete and self.summary_start is not None:
            self._check_summary()
        if self.summary_ok:
            if self.stopped is not None and self._chunk_index:
                self._resume()
            self._check_chunks()
            schemas, chans = self._defs['summary']
            if not chans:                     # a summary without repeated channels
                self._definitions_from_chunks()
                schemas, chans = self._defs['data']
        else:
            self.statistics = self.totals = None
            self._chunk_index = {}
            self._definitions_from_chunks()
            schemas, chans = self._defs['data']
        for cid, (sid, topic, enc, meta) in chans.items():
            sname, senc, sdata = schemas.get(sid, ('', '', b''))
            self.channels[cid] = Channel(cid, topic, sname, enc, meta, senc, sdata)
        self._check_indexes()

    def _summary_from_footer(self) -> None:
        """Read the summary the footer points at, and check its CRC."""
        foot, (start, _, crc), head = self._tail
        self.complete, self.truncated = True, False
        self.footer = self._tail[1]
        if not start:
            return
        if not len(MAGIC) < start <= foot:
            self._summary_bad = f'the footer puts the summary at byte {start}, outside the file'
            self.summary_start = foot
            return
        with open(self.path, 'rb') as f:
            f.seek(start)
            data = f.read(foot - start)
        self.summary_start = start
        pos = 0
        while pos < len(data):
            if pos + 9 > len(data) or pos + 9 + _U64(data, pos + 1)[0] > len(data):
                self._summary_bad = f'the record at byte {start + pos} runs past it'
                break
            length = _U64(data, pos + 1)[0]
            self._summary_record(start + pos, data[pos], data[pos + 9:pos + 9 + length])
            pos += 9 + length
        self._sum_crc = zlib.crc32(head, zlib.crc32(data))
        self._verified = bool(crc) and crc == self._sum_crc and not self._summary_bad

    def _check_summary(self) -> None:
        """Decide whether the summary is what the data section holds; name it when not."""
        why = self._summary_bad
        start = self.summary_start
        stated_start, _, crc = self.footer or (None, None, 0)
        if not why and stated_start not in (start, None):
            why = f'the footer puts the summary at byte {stated_start}, not {start}'
        if not why and crc and crc != self._sum_crc:
            why = 'summary CRC mismatch'
        self._verified = not why and bool(crc)
        if not why:
            why = self._summary_disagrees()
        self.summary_ok = not why
        if why:
            self._verified = False
            self._lossless(start, f'damaged summary ({why}); read from the data section')

    def _summary_disagrees(self) -> str:
        """
        Return how the summary's channels and schemas differ from the data section, or ''.

        The data section's definitions are read from its first chunks until every channel
        the summary counts messages for is met. A verified summary (its CRC matches) wins
        over a loose data-section record that differs from it (that record is named); an
        unverifiable one (no CRC) must agree, and must not lack a channel the data section
        defines or hold one that the data section lacks (unless a damaged chunk may hold
        it).
        """
        s_schemas, s_chans = self._defs['summary']
        if not s_chans:
            return ''
        stats = self.statistics
        if stats is not None:
            extra = sorted(c for c, n in stats.items() if n and c not in s_chans)
            if extra:
                return f'its statistics count messages on channel {extra[0]}, which it lacks'
        need = {c for c in s_chans if stats is None or stats.get(c, 0)}
        d_schemas, d_chans = self._defs['data']
        if need - d_chans.keys():
            self._definitions_from_chunks(until=need)
        pairs = (('channel', s_chans, d_chans), ('schema', s_schemas, d_schemas))
        for kind, theirs, ours in pairs:
            for i, rec in sorted(ours.items()):
                name = rec[1] if kind == 'channel' else rec[0]
                if i not in theirs:
                    if kind == 'channel' and not self._verified:
                        return f'channel {i} ({name}) of the data section is not in it'
                elif theirs[i] != rec:
                    if not self._verified:
                        return f'its {kind} {i} differs from the data section\'s ({name})'
                    ours[i] = theirs[i]
                    self._lossless(self._loose.get((kind, i), self.data_end or 0),
                                   f'damaged {kind} record ({name}); the verified summary\'s '
                                   'is used')
        missing = sorted(need - d_chans.keys())
        if missing and not self._verified and not any(
                b.offset in self.bad for b in self.blocks if b.chunk):
            return (f'its channel {missing[0]} ({s_chans[missing[0]][1]}) is not in the data '
                    'section')
        return ''

    def _check_chunks(self) -> None:
        """
        With the chunk index: each chunk's header and message indexes checked against it.

        A verified index corrects what differs (a damaged chunk header: time range,
        compression, sizes; a damaged message index); an unverifiable one only makes the
        chunk's channel set unknown where the two disagree (the chunk is read whole).
        """
        index = self._chunk_index
        if not index:
            return
        for b in self.blocks:
            if not b.chunk:
                continue
            entry = index.get(b.offset)
            if entry is None:
                continue
            start_ns, end_ns, _, ids, kind, csize, usize = entry
            fixed = []
            if (b.start_ns, b.end_ns) != (start_ns, end_ns):
                if self._verified:
                    b.start_ns, b.end_ns = start_ns, end_ns
                fixed.append('time range')
            if (b.compression, b.size, b.data_len) != (kind, usize, csize):
                if self._verified:
                    b.compression, b.size = kind, usize
                fixed.append('sizes')
            if b.channels != ids or len(b.index) != len(ids):
                b.channels = set(ids) if self._verified else set()
                fixed.append('message indexes')
            if fixed:
                how = 'taken from the chunk index' if self._verified else \
                    'the chunk index disagrees; the chunk is read whole'
                self._lossless(b.offset, f'chunk header or message indexes damaged '
                               f'({", ".join(fixed)}); {how}')

    def _check_indexes(self) -> None:
        """
        Without a trusted chunk index: distrust a message index that names no channel.

        Two indexes of one channel after one chunk, or a channel the file does not
        define, mean a damaged message index: that chunk is then read whatever topic is
        asked for (its channel set unknown).
        """
        if self._chunk_index:
            return
        for b in self.blocks:
            if not b.chunk or not b.index:
                continue
            ids = [cid for _, cid in b.index]
            wrong = [pos for pos, cid in b.index if cid not in self.channels]
            if wrong or len(set(ids)) != len(ids):
                b.channels = set()
                pos = wrong[0] if wrong else b.index[-1][0]
                self._lossless(pos, 'damaged message index; its chunk is read whole')

    def _resume(self) -> None:
        """After a break in the data section: the chunks after it, from the chunk index."""
        stop, why = self.stopped
        known = {b.offset for b in self.blocks}
        later = sorted(o for o in self._chunk_index if o >= stop and o not in known)
        with self.opened() as f:
            for off in later:
                start_ns, end_ns, length, ids, kind, csize, usize = self._chunk_index[off]
                f.seek(off)
                head = f.read(9 + 32)
                if len(head) < 41 or head[0] != _OP_CHUNK:
                    b = Block(off, off, 0, kind, usize, 0, start_ns, end_ns, chunk=True)
                    b.channels = set(ids)
                    self.blocks.append(b)
                    self.bad[off] = 'chunk record damaged'
                    continue
                _, _, _, crc = _CHUNK_HEAD(head, 9)
                data_pos = off + length - csize
                b = Block(off, data_pos, csize, kind, usize, crc, start_ns, end_ns, chunk=True)
                b.channels = set(ids)
                b.index = [(-1, cid) for cid in sorted(ids)]     # as the chunk index says
                self.blocks.append(b)
        # what lay between the break and the next chunk (or the summary): no chunk, but
        # loose records
        how = f'read on from the chunk index at byte {later[0]}' if later else \
            'no chunk after it (the chunk index)'
        self.stopped = None
        del self.bad[stop]
        if stop in self._chunk_index:           # the broken record is a chunk: lost
            start_ns, end_ns, length, ids, *_ = self._chunk_index[stop]
            self.bad[stop] = f'{why}; {how}'
            self.lost[stop] = (set(ids), end_ns)
        elif all(b.chunk for b in self.blocks):  # between chunks, every one indexed:
            del self.lost[stop]                  # message indexes, metadata, no message
            self._lossless(stop, f'{why}; {how}')
        else:                                   # a file with loose messages: any
            self.bad[stop] = f'{why}; {how}'
            self.lost[stop] = (None, None)
        for off, name in self._metadata_index:
            if off > stop and name not in {n for n, _ in self.metadata}:
                self._read_metadata_at(off)

    def _read_metadata_at(self, off: int) -> None:
        with self.opened() as f:
            f.seek(off)
            head = f.read(9)
            if len(head) < 9 or head[0] != _OP_METADATA:
                return
            data = f.read(_U64(head, 1)[0])
        try:
            name, p = _str(data, 0)
            self.metadata.append((name, _str_map(data, p)[0]))
        except (struct.error, UnicodeDecodeError, IndexError):
            self._lossless(off, 'metadata record does not parse')

    def _definitions_from_chunks(self, until=None) -> None:
        """
        Schemas and channels that chunks hold: one pass over them, in file order.

        ``until``: stop once these channel ids are all defined.
        """
        defs = self._defs['data']
        for region in self.regions([b for b in self.blocks if b.chunk], messages=False):
            buf = region.buf
            u8 = np.frombuffer(buf, dtype=np.uint8)
            offs = region.offs
            for o in offs[u8[offs] != OP_MESSAGE].tolist():
                try:
                    _definition(buf, buf[o], o + 9, defs)
                except (struct.error, UnicodeDecodeError, IndexError):
                    self.bad.setdefault(region.block.offset, 'a damaged schema or channel record')
            if until is not None and until <= defs[1].keys():
                return

    @property
    def index_trusted(self) -> bool:
        """Whether the chunks' channel sets come from a verified chunk index."""
        return self._verified and bool(self._chunk_index)

    def blocks_for(self, cids) -> list:
        """
        Return the blocks that may hold messages of channels ``cids``.

        Chunks are left out by their message indexes only when a verified chunk index
        stands behind them: a message index has no CRC, and one damaged would hide an
        intact chunk. Otherwise every block is read.
        """
        if not self.index_trusted:
            return list(self.blocks)
        return [b for b in self.blocks if not b.channels or b.channels & set(cids)]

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
        if b.offset in self.bad and b.offset not in self.lossless:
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
            self.lossless.discard(b.offset)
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
            if buf[o] != OP_MESSAGE:
                out += buf[o:o + 9 + length]
                continue
            payload = _decompress_message(kind, memoryview(buf)[o + 31:o + 9 + length])
            out += bytes([OP_MESSAGE]) + struct.pack('<Q', 22 + len(payload))
            out += buf[o + 9:o + 31]
            out += payload
        return bytes(out), np.array(new, dtype=np.int64)

    def _message_offsets(self, channel_ids=None, blocks=None):
        for region in self.regions(blocks):
            buf, offs = region.buf, region.offs
            u8 = np.frombuffer(buf, dtype=np.uint8)
            offs = offs[u8[offs] == OP_MESSAGE]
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
