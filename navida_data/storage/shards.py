"""Atomic Parquet shard writing and validated reading.

A shard file is written under a temporary name, fsynced and renamed; a writer rolls over to a
new part file by rows and by bytes. Encoded image bytes are stored uncompressed with PLAIN
encoding (JPEG does not compress); every other column is zstd with dictionaries.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from navida_data.core.options import option
from navida_data.errors import ConfigError, DatasetError, SchemaError
from navida_data.storage import layout, safefs
from navida_data.storage.model import FileEntry
from navida_data.storage.schemas import check_schema, get_schema

IMAGE_COLUMNS = {"image", "images"}


@dataclass(frozen=True)
class WriterConfig:
    """Shard sizes. max_rows / max_bytes roll a shard part over (and close an ingest shard where
    the source knows its frames' count and sizes before loading them); row_group_bytes sizes row
    groups. Options of ingest (``[ingest.shards]``, ``ingest --shard-rows`` ...)."""

    max_rows: int = option(1_000_000, ge=1, table="shards", flags=("--shard-rows",),
                           help="Frames per shard at most, where the source knows them before loading.")
    max_bytes: int = option(500 * 2**20, ge=1, table="shards", flags=("--shard-bytes",),
                            help="Bytes of frame files per shard at most, where the source knows their sizes "
                                 "before loading.")
    row_group_bytes: int = option(100 * 2**20, ge=1, table="shards", flags=("--shard-row-group-bytes",),
                                  help="Bytes per Parquet row group of the frames files at most.")

    def __post_init__(self) -> None:
        for name in ("max_rows", "max_bytes", "row_group_bytes"):
            if getattr(self, name) < 1:
                raise ConfigError(f"shard sizes must be positive: {name} is {getattr(self, name)!r}")


@dataclass(frozen=True)
class FileRecord:
    """One written file: its path relative to the dataset root, rows, bytes and sha256."""

    path: str
    rows: int
    bytes: int
    sha256: str

    def to_dict(self) -> FileEntry:
        return {"path": self.path, "rows": self.rows, "bytes": self.bytes, "sha256": self.sha256}


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def file_matches(root: Path, rec: FileEntry) -> bool:
    """Whether the file a progress record lists (path, bytes, sha256) is on disk unchanged: what a
    resume checks before keeping a shard (hashing is cheap next to rebuilding it)."""
    p = root / rec["path"]
    try:
        if not p.is_file() or p.stat().st_size != rec["bytes"]:
            return False
        return sha256_file(p) == rec["sha256"]
    except OSError:
        return False


def _tmp_name(path: Path) -> Path:
    return path.with_name(f"{path.name}.tmp-{os.getpid()}")


def _commit(tmp: Path, path: Path) -> None:
    with open(tmp, "rb+") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)
    try:
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:  # pragma: no cover - directories cannot be fsynced on some filesystems
        pass


def write_error(path: Path, e: OSError) -> DatasetError:
    """An OS error while writing ``path`` as one line naming the file (a full disk says so: pyarrow's
    own message names neither the file nor the cause)."""
    full = e.errno == errno.ENOSPC or "errno 28" in str(e).lower()
    reason = "No space left on device" if full else (e.strerror or str(e))
    return DatasetError(f"cannot write {path}: {reason}; {'free space' if full else 'fix that'} and rerun the same "
                        f"command: it resumes from what is already written")


@contextmanager
def naming(path: Path) -> Iterator[None]:
    """Turn an OS error raised inside into :func:`write_error` of ``path``."""
    try:
        yield
    except OSError as e:
        raise write_error(path, e) from e


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to a new temporary file beside ``path`` (created without following a link),
    fsync it and rename it over ``path``; on an error the temporary file is removed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_name(path)
    try:
        with naming(path):
            fd = safefs.create_new(tmp)
            try:
                view = memoryview(data)
                while view:
                    view = view[os.write(fd, view):]
            finally:
                os.close(fd)
            _commit(tmp, path)
    except BaseException:
        safefs.unlink(tmp)
        raise


def write_json_atomic(path: Path, obj: Any) -> None:
    write_bytes_atomic(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def _parquet_options(schema: pa.Schema) -> dict[str, Any]:
    image_paths = [f.name for f in schema if f.name in IMAGE_COLUMNS]
    other = [f.name for f in schema if f.name not in IMAGE_COLUMNS]
    opts: dict[str, Any] = {"compression": {c: "zstd" for c in other}, "use_dictionary": other,
                            "write_statistics": other}
    for c in image_paths:
        opts["compression"][c] = "none"
    if "image" in image_paths:
        opts["column_encoding"] = {"image": "PLAIN"}
    return opts


class ShardWriter:
    """Writes one shard of ``table`` as part files, each committed atomically on roll-over/close.

    Use as a context manager; :attr:`records` lists the committed files. On an exception the
    temporary file is removed and nothing is committed for the open part.
    """

    def __init__(self, root: Path, table: str, shard: int, cfg: WriterConfig = WriterConfig(),
                 schema_name: str | None = None) -> None:
        self.root, self.table, self.shard, self.cfg = root, table, shard, cfg
        self.schema_name = schema_name or table
        self.schema = get_schema(self.schema_name)
        self.records: list[FileRecord] = []
        self._part = 0
        self._writer: pq.ParquetWriter | None = None
        self._tmp: Path | None = None
        self._buf: list[pa.Table] = []
        self._buf_bytes = 0
        self._part_rows = 0
        self._part_bytes = 0
        self._wrote_any = False

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            try:
                self.close()
            except BaseException:
                self.abort()
                raise
        else:
            self.abort()

    def write(self, table: pa.Table, nbytes: int | None = None) -> None:
        """Append rows (already cast to the schema). Roll-over happens between writes. ``nbytes``:
        ``table.nbytes`` when the caller has it already (it sizes parts and row groups)."""
        if not table.schema.equals(self.schema, check_metadata=False):
            check_schema(table.schema, self.schema_name, f"writer for {self.table}")
        if table.num_rows == 0:
            return
        size = table.nbytes if nbytes is None else nbytes
        with naming(self._path()):
            if self._part_rows and (self._part_rows + table.num_rows > self.cfg.max_rows
                                    or self._part_bytes + size > self.cfg.max_bytes):
                self._finish_part()
            self._buf.append(table)
            self._buf_bytes += size
            self._part_rows += table.num_rows
            self._part_bytes += size
            if self._buf_bytes >= self.cfg.row_group_bytes:
                self._flush()

    def _path(self) -> Path:
        return layout.shard_path(self.root, self.table, self.shard, self._part)

    def _open(self) -> pq.ParquetWriter:
        if self._writer is None:
            path = self._path()
            safefs.ensure_dir(path.parent)
            self._tmp = _tmp_name(path)
            os.close(safefs.create_new(self._tmp))  # a new file of ours: a link under the name is never opened
            self._writer = pq.ParquetWriter(self._tmp, self.schema, **_parquet_options(self.schema))
        return self._writer

    def _flush(self) -> None:
        if not self._buf:
            return
        t = pa.concat_tables(self._buf).combine_chunks()
        self._open().write_table(t, row_group_size=max(t.num_rows, 1))
        self._buf, self._buf_bytes = [], 0

    def _finish_part(self) -> None:
        self._flush()
        w = self._open()  # an empty shard still gets a (zero-row) file
        w.close()
        path = layout.shard_path(self.root, self.table, self.shard, self._part)
        assert self._tmp is not None
        _commit(self._tmp, path)
        self.records.append(FileRecord(str(path.relative_to(self.root)), self._part_rows,
                                       path.stat().st_size, sha256_file(path)))
        self._writer, self._tmp = None, None
        self._part += 1
        self._part_rows = self._part_bytes = 0

    def close(self) -> list[FileRecord]:
        if self._part_rows or not self.records:
            with naming(self._path()):
                self._finish_part()
        return self.records

    def abort(self) -> None:
        """Drop the open part: its temporary file is removed even when closing the writer fails
        (a full disk fails the footer's write)."""
        try:
            if self._writer is not None:
                self._writer.close()
        except (OSError, pa.ArrowException):
            pass
        finally:
            if self._tmp is not None:
                safefs.unlink(self._tmp)
            self._writer, self._tmp, self._buf = None, None, []


def remove_shard_files(root: Path, table: str, shard: int) -> None:
    """Delete every part of one shard of ``table`` (before a rewrite)."""
    d = root / table
    safefs.refuse_link(d)
    if d.exists():
        for p in d.glob(f"shard-{shard:05d}-*.parquet*"):
            safefs.unlink(p)


def remove_stale_tmp(root: Path, tables: tuple[str, ...]) -> int:
    """Delete temporary files an interrupted run left behind in ``tables``; returns how many."""
    n = 0
    for t in tables:
        safefs.refuse_link(root / t)
        for p in (root / t).glob("*.tmp-*") if (root / t).exists() else ():
            safefs.unlink(p)
            n += 1
    return n


def shard_files(root: Path, table: str, shard: int) -> list[Path]:
    return sorted((root / table).glob(f"shard-{shard:05d}-[0-9][0-9][0-9].parquet"))


def read_table(path: Path, name: str, columns: list[str] | None = None) -> pa.Table:
    """Read one Parquet file and validate it against schema ``name``."""
    try:
        pf = pq.ParquetFile(path)
    except (OSError, pa.ArrowInvalid) as e:
        raise DatasetError(f"{path}: cannot read Parquet file: {e}") from e
    check_schema(pf.schema_arrow, name, str(path))
    return pf.read(columns=columns)


def read_shard(root: Path, table: str, shard: int, columns: list[str] | None = None,
               schema_name: str | None = None) -> pa.Table:
    """All parts of one shard of ``table``, validated, as one table."""
    files = shard_files(root, table, shard)
    if not files:
        raise DatasetError(f"{root}: shard {shard} of table {table!r} is missing")
    tables = [read_table(p, schema_name or table_schema_name(p), columns) for p in files]
    return pa.concat_tables(tables) if len(tables) > 1 else tables[0]


def table_schema_name(path: Path) -> str:
    """The schema a written file declares (``ids`` or ``ids_embedded``, ...)."""
    try:
        md = pq.read_schema(path).metadata or {}
    except (OSError, pa.ArrowInvalid) as e:
        raise DatasetError(f"{path}: cannot read Parquet file: {e}") from e
    if b"navida_data" not in md:
        raise SchemaError(str(path), "not written by navida-data (no navida_data schema metadata)")
    return str(json.loads(md[b"navida_data"])["table"])


def iter_batches(path: Path, name: str, batch_rows: int = 4096,
                 columns: list[str] | None = None) -> Iterator[pa.RecordBatch]:
    """Stream one file in record batches after validating its schema."""
    pf = pq.ParquetFile(path)
    check_schema(pf.schema_arrow, name, str(path))
    yield from pf.iter_batches(batch_size=batch_rows, columns=columns)
