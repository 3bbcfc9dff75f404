"""Names of everything in a dataset directory, defined once."""

from __future__ import annotations

import re
from pathlib import Path

MANIFEST = "manifest.json"
CARD = "README.md"
REJECTS = "rejects.jsonl"
PROGRESS_DIR = "_progress"
SHARD_FILE_PATTERN = "shard-{shard:05d}-{part:03d}.parquet"
SHARD_FILE_RE = re.compile(r"shard-(\d{5})-(\d{3})\.parquet$")
PROGRESS_FILE_PATTERN = "shard-{shard:05d}.json"

TABLES = ("trajectories", "frames", "chunks", "ids", "vln")
STAGES = ("ingest", "chunk", "ids", "vln")
STAGE_TABLES = {"ingest": ("trajectories", "frames"), "chunk": ("chunks",), "ids": ("ids",), "vln": ("vln",)}
DOWNSTREAM = {"ingest": ("chunk", "ids", "vln"), "chunk": ("ids", "vln"), "ids": (), "vln": ()}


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
    return TMP_RE.sub("", name) in OWNED
