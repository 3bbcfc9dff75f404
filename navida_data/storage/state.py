"""Checking the JSON state of a dataset directory on every read: ``manifest.json``, the progress
records and the ingest plan.

Each document is validated against its TypedDict of :mod:`navida_data.storage.model` (strictly, by
:func:`type_error`, which walks the TypedDicts' annotations: ``1e9`` is not an int, ``"4"`` is not a
count; no pydantic, which would cost every stage command more than the check), then against the
files it lists: every file path is ``<table>/shard-NNNNN-NNN.parquet`` of the table it is listed
under (nothing outside the dataset is ever read or hashed), ingest's ``num_shards`` is the number
of its trajectories files and its row counts are their rows. So a tampered or damaged manifest is
one error naming the file, the field and how to recover, before any command sizes work by it.
A progress record or plan that fails the same checks is treated as absent: its shard is rebuilt.
"""

from __future__ import annotations

import hashlib
import json
import types
import typing
from functools import cache
from pathlib import Path
from typing import Any

from navida_data.errors import DatasetError
from navida_data.storage import layout
from navida_data.storage.model import FileEntry, IngestPlan, IngestShardRecord, Manifest, ProgressRecord

SHA256_LEN = 64


_KIND = {dict: "an object", list: "a list", str: "a string", bool: "a boolean", int: "an integer",
         float: "a number", type(None): "null"}
_EXPECTED = {str: "a string", bool: "a boolean", int: "an integer", float: "a number", type(None): "null"}


def _kind(value: Any) -> str:
    shown = repr(value)
    return f"{_KIND.get(type(value), type(value).__name__)} {shown if len(shown) <= 40 else shown[:40] + '...'}"


def _name(x: Any) -> str:
    """A key of a document as an error shows it: as is when it is a plain printable name, else its repr
    (a key the user wrote must not break the one-line error)."""
    t = str(x)
    return t if t and t.isprintable() and t.isascii() and "." not in t else repr(x)


def _at(where: str, key: Any) -> str:
    return f"{where}.{_name(key)}" if where else _name(key)


@cache
def _hints(td: Any) -> dict[str, Any]:
    return typing.get_type_hints(td)


def _scalar_ok(value: Any, t: Any) -> bool:
    if t is bool:
        return isinstance(value, bool)
    if t is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if t is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if t is type(None):
        return value is None
    return isinstance(value, t)


def type_error(value: Any, t: Any, where: str = "") -> str | None:
    """The first way the JSON ``value`` is not of the type ``t`` (a TypedDict of the model, ``dict``,
    ``list``, a union, ``str``/``int``/``float``/``bool``/``None`` or ``Any``), as ``field.path:
    expected ..., got ...``; None when it is. Strict, as JSON has it: ``1e9`` is not an int, ``true``
    is not a count, ``"4"`` is not a number. Keys a TypedDict does not name are ignored. No pydantic:
    every stage command reads the manifest, and importing pydantic costs more than checking it."""
    here = where or "the document"
    if t is Any:
        return None
    if typing.is_typeddict(t):
        if not isinstance(value, dict):
            return f"{here}: expected an object, got {_kind(value)}"
        hints = _hints(t)
        for k, v in value.items():  # a wrong value says more than a missing key
            if k in hints:
                err = type_error(v, hints[k], _at(where, k))
                if err:
                    return err
        missing = sorted(k for k in t.__required_keys__ if k not in value)
        return f"{_at(where, missing[0])}: missing" if missing else None
    origin = typing.get_origin(t)
    if origin in (typing.Union, types.UnionType):
        alts = typing.get_args(t)
        if any(type_error(value, a, where) is None for a in alts):
            return None
        plain = [a for a in alts if a in _EXPECTED]
        if len(plain) == len(alts):
            return f"{here}: expected {' or '.join(_EXPECTED[a] for a in alts)}, got {_kind(value)}"
        return next(err for a in alts if (err := type_error(value, a, where)))
    if origin is dict:
        if not isinstance(value, dict):
            return f"{here}: expected an object, got {_kind(value)}"
        vt = typing.get_args(t)[1]
        for k, v in value.items():
            err = type_error(v, vt, _at(where, k))
            if err:
                return err
        return None
    if origin is list:
        if not isinstance(value, list):
            return f"{here}: expected a list, got {_kind(value)}"
        (it,) = typing.get_args(t)
        for i, v in enumerate(value):
            err = type_error(v, it, _at(where, i))
            if err:
                return err
        return None
    if not _scalar_ok(value, t):
        return f"{here}: expected {_EXPECTED.get(t, getattr(t, '__name__', str(t)))}, got {_kind(value)}"
    return None


def _type_error(doc: Any, model: Any) -> str | None:
    try:
        return type_error(doc, model)
    except RecursionError:  # pragma: no cover - the model is a few levels deep, Any stops the walk
        return "nested too deeply"


def _file_error(table: str, files: list[FileEntry], where: str) -> str | None:
    for i, f in enumerate(files):
        m = layout.SHARD_FILE_RE.fullmatch(f["path"].removeprefix(f"{table}/"))
        if not f["path"].startswith(f"{table}/") or m is None:
            return f"{where}.{table}.{i}.path: {f['path']!r} is not a shard file of table {table!r}"
        if f["rows"] < 0 or f["bytes"] < 0:
            return f"{where}.{table}.{i}: negative rows or bytes"
        if len(f["sha256"]) != SHA256_LEN or any(c not in "0123456789abcdef" for c in f["sha256"]):
            return f"{where}.{table}.{i}.sha256: not a sha256 hex digest"
    return None


def _counts_error(counts: dict[str, Any], where: str, depth: int = 0) -> str | None:
    """Every count is a non-negative int; a group of counts (``rejects_by_kind``, ``by_input``) is an
    object of counts, at most three levels deep."""
    for k, x in counts.items():
        name = f"{where}.{_name(k)}"
        if isinstance(x, dict) and depth < 3:
            err = _counts_error(x, name, depth + 1)
            if err:
                return err
        elif isinstance(x, bool) or not isinstance(x, int) or x < 0:
            shown = repr(x)
            return f"{name}: {shown if len(shown) <= 60 else shown[:60] + '...'} is not a count"
    return None


def _ingest_error(st: Any) -> str | None:
    """Ingest's shard count and row counts against its files."""
    if "num_shards" not in st:
        return "stages.ingest.num_shards: missing"
    traj = st["files"].get("trajectories", [])
    shards = [layout.shard_of(Path(f["path"])) for f in traj]
    n = st["num_shards"]
    if n < 1 or len(shards) != n or shards != list(range(len(shards))):
        return (f"stages.ingest.num_shards: {n!r} does not match the {len(traj)} trajectories files listed "
                "(one per shard, numbered from 0)")
    for f in st["files"].get("frames", []):
        if layout.shard_of(Path(f["path"])) >= n:
            return f"stages.ingest.files.frames: {f['path']!r} is of no shard below num_shards {n}"
    for table, count in (("trajectories", "trajectories"), ("frames", "frames")):
        want = sum(f["rows"] for f in st["files"].get(table, []))
        if count in st["counts"] and st["counts"][count] != want:
            return f"stages.ingest.counts.{count}: {st['counts'][count]!r} != {want} rows in its files"
    return None


def _roundtrip_error(where: str, recorded: dict[str, Any], cfg: Any) -> str | None:
    """A recorded config must be exactly what its frozen config dataclass writes (same keys, values
    and JSON types), so what a later command rebuilds from it is what was run."""
    from dataclasses import asdict

    want, default = asdict(cfg), asdict(type(cfg)())
    for k, v in recorded.items():
        w = default.get(k)
        same_type = type(v) is type(w) or (isinstance(w, str) and isinstance(v, str))
        if k not in want or v != want[k] or not same_type:
            return f"{where}.{_name(k)}: {_kind(v)} is not a value this config records"
    return None


def _config_error(name: str, config: dict[str, Any]) -> str | None:
    """The recorded configs later commands rebuild: a chunking's HPAC config, ingest's shard sizes."""
    from navida_data.errors import NavidaError

    where = f"stages.{_name(name)}.config"
    try:
        if name == "chunk" or name.startswith("chunk_"):
            from navida_data.core.hpac import HPACConfig

            return _roundtrip_error(where, config, HPACConfig.from_stage_config(config))
        if name == "ingest" and "writer" in config:
            from navida_data.storage.shards import WriterConfig

            writer = config["writer"]
            if not isinstance(writer, dict):
                return f"{where}.writer: expected an object, got {_kind(writer)}"
            return _roundtrip_error(f"{where}.writer", writer, WriterConfig(**writer))
    except (NavidaError, TypeError, ValueError) as e:
        return f"{where}: {str(e).splitlines()[0] if str(e) else type(e).__name__}"
    return None


def manifest_error(doc: Any) -> str | None:
    """What is wrong with a manifest document (its types, then its counts against its files), or None."""
    if not isinstance(doc, dict):
        return f"expected a JSON object, got {type(doc).__name__}"
    err = _type_error(doc, Manifest)
    if err is not None:
        return err
    for name, st in doc["stages"].items():
        where = f"stages.{_name(name)}"
        if name not in layout.STAGES and not layout.NAMED_TABLE_RE.match(layout.stage_tables(name)[0]):
            return f"{where}: not a stage navida-data writes"
        for table, files in st["files"].items():
            if table not in layout.stage_tables(name):
                return f"{where}.files.{_name(table)}: not a table of stage {name!r}"
            err = _file_error(table, files, f"{where}.files")
            if err:
                return err
        err = _counts_error(st["counts"], f"{where}.counts")
        if err:
            return err
    for name, st in doc["stages"].items():
        err = _config_error(name, st["config"])
        if err:
            return err
    ingest = doc["stages"].get("ingest")
    if ingest is not None:
        err = _ingest_error(ingest)
        if err:
            return err
    n = ingest.get("num_shards", 0) if ingest else 0
    for name, st in doc["stages"].items():
        for table, files in st["files"].items():
            if any(layout.shard_of(Path(f["path"])) >= n for f in files) and name != "ingest":
                return f"stages.{_name(name)}.files.{table}: a file of a shard beyond num_shards {n}"
    return None


def check_manifest(doc: Any, path: Path, root: Path, data: bytes | None = None) -> Manifest:
    """``doc`` as a :class:`Manifest`, or a :class:`DatasetError` naming the field and how to recover;
    ``data``, the bytes ``doc`` was parsed from, skips the check of a manifest checked before unchanged
    (see :data:`_CHECKED`: a build reads its manifest a few times per stage)."""
    seen = (Manifest, hashlib.blake2b(data, digest_size=16).digest()) if data is not None else None
    if seen is not None and seen in _CHECKED:
        out: Manifest = doc
        return out
    err = manifest_error(doc)
    if err is not None:
        raise DatasetError(f"{path} is not a valid manifest ({err}); it was changed or damaged: restore it, or "
                           f"rebuild the dataset with --overwrite (e.g. `navida-data build PIPELINE.toml --out "
                           f"{root} --overwrite`), which removes only what the dataset owns")
    if seen is not None:
        _remember(seen)
    checked: Manifest = doc
    return checked


def _record_error(doc: Any, model: Any) -> str | None:
    if not isinstance(doc, dict):
        return "not a JSON object"
    err = _type_error(doc, model)
    if err is None and "files" in doc:
        for table, files in doc["files"].items():
            err = _file_error(table, files, "files")
            if err:
                break
    return err


def read_json(path: Path) -> Any:
    """The JSON document at ``path``, or None when it is missing, unreadable or not JSON."""
    try:
        return json.loads(path.read_bytes())
    except (OSError, ValueError, RecursionError):
        return None


_CHECKED: dict[tuple[Any, bytes], None] = {}
"""The records and manifests (their model, and a BLAKE2b digest of their bytes) that passed their check: a
record read again unchanged (every stage of a build reads each ingest shard's record, about 2 ms of
checking each at 1,000 episodes) is parsed but not checked again. By content, not by file times, which
the kernel keeps only to its clock tick: a record rewritten in place within one tick is checked anew."""

_CHECKED_MAX = 16_384


def _load_record(path: Path, model: Any) -> Any:
    """The record at ``path`` if it is one of ``model``, else None (see :data:`_CHECKED`)."""
    try:
        data = path.read_bytes()
        doc = json.loads(data)
    except (OSError, ValueError, RecursionError):
        return None
    seen = (model, hashlib.blake2b(data, digest_size=16).digest())
    if seen in _CHECKED:
        return doc
    if _record_error(doc, model):
        return None
    _remember(seen)
    return doc


def _remember(seen: tuple[Any, bytes]) -> None:
    if len(_CHECKED) >= _CHECKED_MAX:
        _CHECKED.clear()
    _CHECKED[seen] = None


def load_progress(path: Path) -> ProgressRecord | None:
    """A sample stage's progress record, or None when it is missing or not a valid record."""
    out: ProgressRecord | None = _load_record(path, ProgressRecord)
    return out


def load_ingest_record(path: Path) -> IngestShardRecord | None:
    """An ingest shard's progress record, or None when it is missing or not a valid record."""
    out: IngestShardRecord | None = _load_record(path, IngestShardRecord)
    return out


def load_plan(path: Path) -> IngestPlan | None:
    """The ingest plan, or None when it is missing or not a valid plan (then nothing can be resumed
    against it, and it is written anew)."""
    doc = read_json(path)
    if doc is None or _record_error(doc, IngestPlan):
        return None
    out: IngestPlan = doc
    return out
