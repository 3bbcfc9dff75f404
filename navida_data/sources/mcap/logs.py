"""Reading MCAP files linearly, robust to damage, and re-reading single messages by location.

The scanner walks the records in file order and never needs the summary section (it stops at
the data-end record), so a file without a summary, with a truncated tail or with a corrupt chunk
is read as far as it can be without sorting anything in memory:

- a truncated file (the last record cut short, no footer) is read up to the last whole record
  and reported;
- a chunk that does not decompress, fails its CRC or holds malformed records is skipped and
  reported, and the records after it are kept;
- a damaged record (unknown opcode, a length that runs past the end of the file or that does not
  match the chunk it holds) is reported at its own offset, and the scan resynchronises at the next
  valid chunk (its CRC checks) or, in an unchunked file, message record; with none, the file is
  read up to it (a length past the end with nothing valid after it is a truncation).

Each problem records what was lost: bytes, and for a skipped chunk the log times it spans (its
header) and its messages by topic (the message index records that follow it).

Every message carries a :data:`Loc` (file index, byte offset of its top-level record, ordinal
in a chunk) so that :func:`read_messages` can fetch exactly the messages it needs later (on a
worker) by seeking to their chunks. A rosbag2 directory (``metadata.yaml`` + ``*.mcap``) is one
log made of its files in order.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any, BinaryIO

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.records import Channel, Schema

from navida_data.errors import ConfigError, InputError

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX = 0x07
OP_DATA_END = 0x0F
KNOWN_OPS = frozenset(range(0x01, 0x11))
_MSG = struct.Struct("<HIQQ")
_OPLEN = struct.Struct("<BQ")
_CHUNK = struct.Struct("<QQQII")

Loc = tuple[int, int, int]
"""(file index in the log, byte offset of the top-level record, ordinal of the message in it)."""


def log_files(path: Path) -> list[Path]:
    """The MCAP files of a log: the file itself, or a rosbag2 directory's files in order."""
    if path.is_dir():
        meta = path / "metadata.yaml"
        files: list[Path] = []
        if meta.is_file():
            files = _rosbag2_files(path, meta)
        if not files:
            files = sorted(path.glob("*.mcap"))
        if not files:
            raise ConfigError(f"{path}: a directory without .mcap files (expected a rosbag2 directory with "
                              f"metadata.yaml and *.mcap)")
        return files
    if not path.is_file():
        raise ConfigError(f"{path}: no such file or directory")
    return [path]


def _rosbag2_files(root: Path, meta: Path) -> list[Path]:
    import yaml

    try:
        doc = yaml.safe_load(meta.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        raise InputError(str(meta), f"invalid rosbag2 metadata: {e}".splitlines()[0], kind="invalid_log") from e
    info = (doc or {}).get("rosbag2_bagfile_information") or {}
    storage = info.get("storage_identifier")
    if storage not in (None, "mcap"):
        raise InputError(str(meta), f"rosbag2 storage is {storage!r}; only mcap bags are read", kind="invalid_log")
    rel = info.get("relative_file_paths") or []
    return [root / r for r in rel if (root / r).is_file() and str(r).endswith(".mcap")]


@dataclass
class Problem:
    """Damage found while scanning: where, what, and what was done about it."""

    file: str
    offset: int
    kind: str
    """truncated, corrupt_chunk or corrupt_record"""
    message: str
    lost_bytes: int = 0
    """bytes of the file not read because of it"""
    messages: int | None = None
    """messages lost, where the file tells (a chunk's message indexes); None when it cannot"""
    lost_ns: tuple[int, int] | None = None
    """log times of the first and last message lost, where the file tells (a chunk's header)"""
    by_topic: dict[str, int] = field(default_factory=dict)

    def record(self) -> dict[str, Any]:
        """The damaged region as the manifest and the report keep it."""
        return {"file": self.file, "offset": self.offset, "kind": self.kind, "message": self.message,
                "lost_bytes": self.lost_bytes, "messages": self.messages,
                "lost_ns": list(self.lost_ns) if self.lost_ns else None,
                "by_topic": dict(sorted(self.by_topic.items()))}


@dataclass
class Scan:
    """State of a linear scan: schemas and channels seen so far, problems, bytes read."""

    files: list[Path]
    schemas: dict[tuple[int, int], Schema] = field(default_factory=dict)
    channels: dict[tuple[int, int], Channel] = field(default_factory=dict)
    problems: list[Problem] = field(default_factory=list)
    bytes_read: int = 0
    has_footer: list[bool] = field(default_factory=list)

    def messages(self) -> Iterator[tuple[Loc, int, int, memoryview]]:
        """(loc, channel key index, log_time, data) of every readable message, in file order.

        The channel of a message is ``self.channels[(file index, channel id)]``; data is a view
        valid until the next message is requested.
        """
        for fi, path in enumerate(self.files):
            self.has_footer.append(False)
            with open(path, "rb") as f:
                yield from self._file(fi, path, f)

    def _file(self, fi: int, path: Path, f: BinaryIO) -> Iterator[tuple[Loc, int, int, memoryview]]:
        size = path.stat().st_size
        if f.read(8) != MAGIC:
            raise InputError(str(path), "not an MCAP file (bad magic bytes)", kind="invalid_log")
        pos = 8
        lost: Problem | None = None  # a skipped chunk, whose message indexes follow it
        chunked = False  # a chunked file resynchronises at chunks only
        while True:
            head = f.read(9)
            if len(head) < 9:
                self.problems.append(Problem(str(path), pos, "truncated", f"file ends at byte {size} without a "
                                             f"footer (truncated); read up to byte {pos}", lost_bytes=size - pos))
                return
            op, length = _OPLEN.unpack(head)
            damaged = _damaged(f, op, length, pos, size)
            if damaged:
                nxt = _resync(f, pos + 1, size, set() if chunked else {cid for (i, cid) in self.channels if i == fi})
                if nxt is None and pos + 9 + length > size:
                    self.problems.append(Problem(str(path), pos, "truncated", f"record (opcode 0x{op:02x}) at byte "
                                                 f"{pos} runs past the end of the file ({size} bytes); read up to "
                                                 f"byte {pos}", lost_bytes=size - pos))
                    return
                end = nxt if nxt is not None else size
                self.problems.append(Problem(str(path), pos, "corrupt_record", f"record (opcode 0x{op:02x}) at byte "
                                             f"{pos} is damaged ({damaged}); " + (
                                                 f"resynchronised at the next valid record, byte {nxt}" if nxt
                                                 is not None else "no valid record after it: read up to it"),
                                             lost_bytes=end - pos))
                if nxt is None:
                    return
                pos = nxt
                f.seek(pos)
                continue
            body = f.read(length)
            self.bytes_read += 9 + length
            if op == OP_MESSAGE_INDEX and lost is not None:
                _count_index(lost, body, self.channels, fi)
            else:
                lost = None
            if op == OP_CHUNK:
                chunked = True
                recs = self._chunk(fi, path, pos, body)
                if isinstance(recs, Problem):
                    lost = recs
                else:
                    yield from recs
            elif op == OP_MESSAGE:
                cid, _seq, log_time, _pub = _MSG.unpack_from(body, 0)
                yield (fi, pos, 0), cid, log_time, memoryview(body)[_MSG.size:]
            elif op in (OP_SCHEMA, OP_CHANNEL):
                self._meta(fi, op, body)
            elif op in (OP_DATA_END, OP_FOOTER):
                self.has_footer[fi] = True
                return
            pos += 9 + length

    def _chunk(self, fi: int, path: Path, pos: int, body: bytes
               ) -> list[tuple[Loc, int, int, memoryview]] | Problem:
        """The messages of a chunk (its schemas and channels registered), or the problem that skips it."""
        try:
            data = _chunk_data(body)
            recs = list(_records(data))
        except (_Corrupt, struct.error, ValueError, UnicodeDecodeError) as e:
            what = "is corrupt" if isinstance(e, _Corrupt) else "holds malformed records"
            p = Problem(str(path), pos, "corrupt_chunk", f"chunk at byte {pos} {what} ({e}); skipped",
                        lost_bytes=9 + len(body))
            try:
                start, end = struct.unpack_from("<QQ", body, 0)
                p.lost_ns = (start, end) if start <= end else None
            except struct.error:
                pass
            self.problems.append(p)
            return p
        view = memoryview(data)
        out = []
        ordinal = 0
        for rop, a, b in recs:
            if rop == OP_MESSAGE:
                cid, _seq, log_time, _pub = _MSG.unpack_from(data, a)
                out.append(((fi, pos, ordinal), cid, log_time, view[a + _MSG.size:b]))
                ordinal += 1
            else:
                self._meta(fi, rop, data[a:b])
        return out

    def _meta(self, fi: int, op: int, body: bytes) -> None:
        stream = ReadDataStream(BytesIO(body))
        if op == OP_SCHEMA:
            s = Schema.read(stream)
            if s.id != 0:
                self.schemas[(fi, s.id)] = s
        elif op == OP_CHANNEL:
            c = Channel.read(stream)
            self.channels[(fi, c.id)] = c

    def schema_of(self, fi: int, channel: Channel) -> Schema | None:
        return self.schemas.get((fi, channel.schema_id))


class _Corrupt(Exception):
    pass


def _damaged(f: BinaryIO, op: int, length: int, pos: int, size: int) -> str:
    """Why the record at ``pos`` (whose opcode and length were just read) cannot be right, or ""."""
    if op not in KNOWN_OPS:
        return f"unknown opcode 0x{op:02x}"
    if pos + 9 + length > size:
        return f"its length {length} runs past the end of the file"
    if op == OP_CHUNK:
        here = f.tell()
        head = f.read(_CHUNK.size)
        f.seek(here)
        if len(head) < _CHUNK.size:
            return "chunk header cut short"
        clen = _CHUNK.unpack(head)[4]
        if _CHUNK.size + clen + 8 > length:
            return f"its length {length} does not hold the chunk's header"
        f.seek(here + _CHUNK.size + clen)
        (dlen,) = struct.unpack("<Q", f.read(8))
        f.seek(here)
        if _CHUNK.size + clen + 8 + dlen != length:
            return f"record length {length}, but its chunk holds {_CHUNK.size + clen + 8 + dlen} bytes"
    if op == OP_MESSAGE and length < _MSG.size:
        return f"message record of {length} bytes"
    return ""


def _valid_chunk_at(mm: Any, c: int, size: int) -> bool:
    if c + 9 + _CHUNK.size + 8 > size:
        return False
    length = _OPLEN.unpack_from(mm, c)[1]
    if c + 9 + length > size:
        return False
    _s, _e, usize, _crc, clen = _CHUNK.unpack_from(mm, c + 9)
    if clen > 8 or c + 9 + _CHUNK.size + clen + 8 > size:
        return False
    (dlen,) = struct.unpack_from("<Q", mm, c + 9 + _CHUNK.size + clen)
    if _CHUNK.size + clen + 8 + dlen != length or usize > (1 << 34):
        return False
    try:
        _chunk_data(bytes(mm[c + 9:c + 9 + length]))
    except (_Corrupt, struct.error):
        return False
    return True


def _valid_message_at(mm: Any, c: int, size: int, channels: set[int]) -> bool:
    if c + 9 + _MSG.size > size:
        return False
    length = _OPLEN.unpack_from(mm, c)[1]
    if length < _MSG.size or c + 9 + length + 9 > size:
        return False
    cid = struct.unpack_from("<H", mm, c + 9)[0]
    return cid in channels and mm[c + 9 + length] in KNOWN_OPS


def _resync(f: BinaryIO, start: int, size: int, channels: set[int]) -> int | None:
    """The offset of the next valid chunk (its CRC checks) or message record after ``start``."""
    import mmap

    if start >= size:
        return None
    with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        c = start
        while c < size:
            i6, i5 = mm.find(b"\x06", c), mm.find(b"\x05", c) if channels else -1
            cands = [i for i in (i6, i5) if i >= 0]
            if not cands:
                return None
            c = min(cands)
            if (mm[c] == OP_CHUNK and _valid_chunk_at(mm, c, size)) or (
                    mm[c] == OP_MESSAGE and _valid_message_at(mm, c, size, channels)):
                return c
            c += 1
    return None


def _count_index(p: Problem, body: bytes, channels: dict[tuple[int, int], Channel], fi: int) -> None:
    """Add the messages a MessageIndex record lists to the problem of the chunk it indexes."""
    try:
        (cid,) = struct.unpack_from("<H", body, 0)
        (n,) = struct.unpack_from("<I", body, 2)
    except struct.error:
        return
    count = n // 16
    ch = channels.get((fi, cid))
    topic = ch.topic if ch is not None else f"channel {cid}"
    p.by_topic[topic] = p.by_topic.get(topic, 0) + count
    p.messages = (p.messages or 0) + count


def _chunk_data(body: bytes, check_crc: bool = True) -> bytes:
    try:
        _start, _end, usize, crc, clen = _CHUNK.unpack_from(body, 0)
        comp = body[_CHUNK.size:_CHUNK.size + clen].decode()
        p = _CHUNK.size + clen
        (dlen,) = struct.unpack_from("<Q", body, p)
        raw = memoryview(body)[p + 8:p + 8 + dlen]
    except (struct.error, UnicodeDecodeError) as e:
        raise _Corrupt(f"malformed chunk header: {e}") from e
    if len(raw) != dlen:
        raise _Corrupt("chunk data shorter than declared")
    try:
        if comp == "zstd":
            data = zstandard.ZstdDecompressor().decompress(raw, max_output_size=usize)
        elif comp == "lz4":
            data = lz4.frame.decompress(raw)
        elif comp == "":
            data = bytes(raw)
        else:
            raise _Corrupt(f"unknown compression {comp!r}")
    except (zstandard.ZstdError, RuntimeError, ValueError) as e:
        raise _Corrupt(f"{comp} data does not decompress: {e}") from e
    if len(data) != usize:
        raise _Corrupt(f"decompressed to {len(data)} bytes, header says {usize}")
    if check_crc and crc and zlib.crc32(data) != crc:
        raise _Corrupt("CRC mismatch")
    return data


def _records(data: bytes) -> Iterator[tuple[int, int, int]]:
    """(opcode, start, end) of the records in a chunk's data."""
    pos, n = 0, len(data)
    while pos < n:
        op, length = _OPLEN.unpack_from(data, pos)
        a = pos + 9
        b = a + length
        if b > n or (op == OP_MESSAGE and length < _MSG.size):
            raise ValueError(f"record at chunk byte {pos} runs past the chunk")
        yield op, a, b
        pos = b


def read_messages(files: list[Path], locs: list[Loc]) -> dict[Loc, bytes]:
    """The data of the messages at ``locs`` (chunks are decompressed once each)."""
    want: dict[tuple[int, int], set[int]] = {}
    for fi, off, k in locs:
        want.setdefault((fi, off), set()).add(k)
    out: dict[Loc, bytes] = {}
    handles: dict[int, BinaryIO] = {}
    try:
        for (fi, off), ords in sorted(want.items()):
            f = handles.get(fi)
            if f is None:
                f = handles[fi] = open(files[fi], "rb")
            f.seek(off)
            op, length = _OPLEN.unpack(f.read(9))
            body = f.read(length)
            if op == OP_MESSAGE:
                out[(fi, off, 0)] = body[_MSG.size:]
                continue
            data = _chunk_data(body, check_crc=False)  # checked when the log was planned
            ordinal = 0
            for rop, a, b in _records(data):
                if rop == OP_MESSAGE:
                    if ordinal in ords:
                        out[(fi, off, ordinal)] = data[a + _MSG.size:b]
                    ordinal += 1
    except _Corrupt as e:  # the file changed since it was planned
        raise InputError(str(files[fi]), f"chunk at byte {off} cannot be read again: {e}", kind="invalid_log") from e
    finally:
        for f in handles.values():
            f.close()
    return out


def describe_topics(scan: Scan, counts: dict[tuple[int, int], int]) -> str:
    """'topic (schema, N messages), ...' for an error message."""
    seen: dict[tuple[str, str], int] = {}
    for key, ch in scan.channels.items():
        s = scan.schema_of(key[0], ch)
        name = (s.name if s is not None else "") or f"no schema, {ch.message_encoding}"
        k = (ch.topic, name)
        seen[k] = seen.get(k, 0) + counts.get(key, 0)
    if not seen:
        return "no topics at all"
    return ", ".join(f"{t} ({s}, {n} messages)" for (t, s), n in sorted(seen.items()))
