"""``manifest.json`` of a dataset directory (the dataset card is :mod:`navida_data.storage.card`).

The manifest records the format version, the package version, each stage's resolved config and
input fingerprints, every shard file (rows, bytes, sha256) and the reject counts. It holds no
clock times, so the same input, config and seed give the same manifest. It is written after the
shards it lists, with its keys sorted (:func:`canonical`) but for a mixture's inputs
(``source.inputs`` and ``counts.by_input`` of the ingest), which stay in the pipeline's order.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from navida_data import FORMAT_VERSION, __version__
from navida_data.errors import DatasetError
from navida_data.storage import layout
from navida_data.storage.model import FileEntry, Manifest, StageEntry
from navida_data.storage.safefs import refuse_link
from navida_data.storage.schemas import SCHEMA_VERSION
from navida_data.storage.shards import write_bytes_atomic


def load_manifest(root: Path, required: bool = True) -> Manifest:
    """The dataset's manifest, validated against its typed model and its files on every read (see
    :mod:`navida_data.storage.state`); ``required=False`` gives a new one where there is none."""
    from navida_data.storage.state import check_manifest

    path = root / layout.MANIFEST
    refuse_link(path)
    if not path.exists():
        if required:
            raise DatasetError(f"{root}: no {layout.MANIFEST}; is this a navida-data dataset? "
                               f"Create one with `navida-data ingest ... --out {root}`")
        return new_manifest()
    try:
        data = path.read_bytes()
        doc = json.loads(data)
    except OSError as e:
        raise DatasetError(f"{path}: cannot read: {e.strerror or e}") from None
    except (ValueError, RecursionError) as e:
        why = f"invalid JSON: {e}" if isinstance(e, ValueError) else "invalid JSON: nested too deeply"
        raise DatasetError(f"{path}: {why}; restore it, or rebuild the dataset with --overwrite (it removes "
                           f"only what the dataset owns)") from None
    if isinstance(doc, dict) and doc.get("format_version") != FORMAT_VERSION:
        raise DatasetError(f"{path}: format version {doc.get('format_version')!r} is not supported by "
                           f"navida-data {__version__} (format {FORMAT_VERSION}); rebuild it with "
                           f"`navida-data build PIPELINE.toml --out {root}`")
    version = doc.get("schema_version") if isinstance(doc, dict) else None
    if isinstance(version, int) and not isinstance(version, bool) and version != SCHEMA_VERSION:
        raise DatasetError(f"{path}: schema v{doc.get('schema_version')} is not read by navida-data {__version__} "
                           f"(schema v{SCHEMA_VERSION}: {SCHEMA_CHANGES}); rebuild the dataset with "
                           f"`navida-data build PIPELINE.toml --out {root} --overwrite`")
    return check_manifest(doc, path, root, data)


SCHEMA_CHANGES = "frames.image is a datasets Image struct {bytes, path} where v2 stored plain binary"
"""What the current schema version changed, for the refusal of an older dataset."""


def new_manifest() -> Manifest:
    return {"format_version": FORMAT_VERSION, "schema_version": SCHEMA_VERSION,
            "package": "navida-data", "package_version": __version__, "stages": {}}


def require_stage(m: Manifest, root: Path, stage: str, hint: str) -> StageEntry:
    st = m.get("stages", {}).get(stage)
    if not st:
        raise DatasetError(f"{root}: stage {stage!r} has not been run; run `{hint}` first")
    if not st.get("complete"):
        why = st.get("incomplete_reason")
        more = " with a higher --max-reject-fraction to accept the rejects" if stage == "ingest" and why else ""
        raise DatasetError(f"{root}: stage {stage!r} is incomplete ({why or 'it was interrupted'}); run `{hint}` "
                           f"again{more}")
    return st


def stage_files(m: Manifest, stage: str, table: str) -> list[FileEntry]:
    """The files of ``table`` that ``stage`` wrote (none when the stage has not run)."""
    st = m["stages"].get(stage)
    return list(st["files"].get(table, [])) if st else []


def source_kind(m: Manifest) -> str:
    """The ingested source's kind (``navida/r2r`` gives ``navida``); ``synthetic`` before any ingest."""
    st = m["stages"].get("ingest")
    return str((st.get("source", {}) if st else {}).get("source", "synthetic")).split("/")[0]


IN_GIVEN_ORDER = (("stages", "ingest", "source", "inputs"), ("stages", "ingest", "counts", "by_input"))
"""The objects of a manifest whose keys keep their order (a mixture's inputs, in pipeline order)."""


def canonical(doc: Any, at: tuple[str, ...] = ()) -> Any:
    """``doc`` with the keys of every object sorted, but those of :data:`IN_GIVEN_ORDER` (their
    values' keys are sorted)."""
    if isinstance(doc, dict):
        keys = list(doc) if at in IN_GIVEN_ORDER else sorted(doc)
        return {k: canonical(doc[k], (*at, k)) for k in keys}
    if isinstance(doc, list):
        return [canonical(v, at) for v in doc]
    return doc


def save_manifest(root: Path, m: Manifest) -> None:
    write_bytes_atomic(root / layout.MANIFEST, (json.dumps(canonical(m), indent=2) + "\n").encode())


def shard_ids(m: Manifest) -> list[int]:
    """The dataset's shard indices (fixed by ingest)."""
    return list(range(int(m["stages"]["ingest"]["num_shards"])))
