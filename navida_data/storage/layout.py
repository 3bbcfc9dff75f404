"""Names of everything in a dataset directory, defined once."""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path

MANIFEST = "manifest.json"
CARD = "README.md"
REJECTS = "rejects.jsonl"
PROGRESS_DIR = "_progress"
SHARD_FILE_PATTERN = "shard-{shard:05d}-{part:03d}.parquet"
SHARD_FILE_RE = re.compile(r"shard-(\d{5})-(\d{3})\.parquet$")
PROGRESS_FILE_PATTERN = "shard-{shard:05d}.json"
DEFAULT_SHARD_EPISODES = 1_000
"""Episodes per ingest shard at most by default: enough shards for every worker on inputs of a few
thousand episodes, and bounded memory per job."""

TABLES = ("trajectories", "frames", "chunks", "ids", "vln")
STAGES = ("ingest", "chunk", "ids", "vln")
STAGE_TABLES = {"ingest": ("trajectories", "frames"), "chunk": ("chunks",), "ids": ("ids",), "vln": ("vln",)}
DOWNSTREAM = {"ingest": ("chunk", "ids", "vln"), "chunk": ("ids", "vln"), "ids": (), "vln": ()}
STAGE_FILES = {"ingest": (REJECTS, CARD)}
"""Top-level files that go with a stage's outputs when the stage is cleared: ingest's rejects, and
the card, which describes the ingest's dataset (every stage writes it anew when it ends)."""


NAME_RE = re.compile(r"^[a-z0-9][a-z0-9_]*$")
"""A chunking or samples-config name part (``n1``, ``mcq``, ``r2r``)."""
NAMED_TABLE_RE = re.compile(r"^(chunks|ids|vln)_[a-z0-9][a-z0-9_]*$")
"""Named tables beside the default ones: chunkings (``chunks_n1``, stage ``chunk_n1``) and samples
configs (``ids_mcq``, ``vln_n1``, ``ids_n1_noised``: stage and table share the name)."""


def chunk_stage(chunking: str = "") -> str:
    """The stage of a chunking: ``chunk`` (the default one) or ``chunk_<name>``."""
    return f"chunk_{chunking}" if chunking else "chunk"


def stage_tables(stage: str) -> tuple[str, ...]:
    """The tables a stage writes, named stages included."""
    if stage in STAGE_TABLES:
        return STAGE_TABLES[stage]
    if stage.startswith("chunk_"):
        return (f"chunks_{stage[len('chunk_'):]}",)
    return (stage,)


def is_stage(name: str) -> bool:
    """Whether ``name`` is a stage navida-data writes (a fixed one or a named one)."""
    return name in STAGES or NAMED_TABLE_RE.match(stage_tables(name)[0]) is not None


def table_stage(table: str) -> str:
    """The stage that writes ``table`` (the inverse of :func:`stage_tables`)."""
    for stage, tables in STAGE_TABLES.items():
        if table in tables:
            return stage
    return f"chunk_{table[len('chunks_'):]}" if table.startswith("chunks_") else table


def downstream(stage: str, stages: Mapping[str, Mapping[str, object]]) -> tuple[str, ...]:
    """The stages that depend on ``stage``: the fixed ones and every stage of the manifest's
    ``stages`` whose recorded upstream includes it, transitively."""
    out = list(DOWNSTREAM.get(stage, ()))
    todo = [stage, *out]
    while todo:
        s = todo.pop()
        for name, entry in stages.items():
            up = entry.get("upstream")
            if isinstance(up, dict) and s in up and name != stage and name not in out:
                out.append(name)
                todo.append(name)
    return tuple(out)


def shard_path(root: Path, table: str, shard: int, part: int = 0) -> Path:
    return root / table / SHARD_FILE_PATTERN.format(shard=shard, part=part)


def progress_path(root: Path, stage: str, shard: int) -> Path:
    return root / PROGRESS_DIR / stage / PROGRESS_FILE_PATTERN.format(shard=shard)


def shard_of(path: Path) -> int:
    m = SHARD_FILE_RE.search(path.name)
    if m is None:
        raise ValueError(f"not a shard file name: {path.name}")
    return int(m.group(1))

LOCK = ".navida-data.lock"
TMP_RE = re.compile(r"\.tmp-\d+$")
OWNED = frozenset({MANIFEST, CARD, REJECTS, PROGRESS_DIR, LOCK, *TABLES})
"""What a dataset directory owns at its top level: ``--overwrite`` removes these (and their
temporary files) and refuses when anything else is there. A new file or table a stage writes
must be added here."""


def is_owned(name: str) -> bool:
    """Whether a top-level entry ``name`` belongs to the dataset (an owned name or its temporary file)."""
    base = TMP_RE.sub("", name)
    return base in OWNED or NAMED_TABLE_RE.match(base) is not None
