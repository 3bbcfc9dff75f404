"""``manifest.json`` and the dataset card of a dataset directory.

The manifest records the format version, the package version, each stage's resolved config and
input fingerprints, every shard file (rows, bytes, sha256) and the reject counts. It holds no
clock times, so the same input, config and seed give the same manifest. It is written after the
shards it lists.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from navida_data import FORMAT_VERSION, __version__, layout
from navida_data.errors import DatasetError
from navida_data.schemas import SCHEMA_VERSION
from navida_data.shards import write_bytes_atomic, write_json_atomic


def load_manifest(root: Path, required: bool = True) -> dict[str, Any]:
    path = root / layout.MANIFEST
    if not path.exists():
        if required:
            raise DatasetError(f"{root}: no {layout.MANIFEST}; is this a navida-data dataset? "
                               f"Create one with `navida-data ingest ... --out {root}`")
        return new_manifest()
    try:
        m = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path}: invalid JSON: {e}") from e
    if m.get("format_version") != FORMAT_VERSION:
        raise DatasetError(f"{path}: format version {m.get('format_version')} is not supported by "
                           f"navida-data {__version__} (format {FORMAT_VERSION}); rebuild it with "
                           f"`navida-data build PIPELINE.toml --out {root}`")
    return m


def new_manifest() -> dict[str, Any]:
    return {"format_version": FORMAT_VERSION, "schema_version": SCHEMA_VERSION,
            "package": "navida-data", "package_version": __version__, "stages": {}}


def require_stage(m: dict[str, Any], root: Path, stage: str, hint: str) -> dict[str, Any]:
    st = m.get("stages", {}).get(stage)
    if not st or not st.get("complete"):
        raise DatasetError(f"{root}: stage {stage!r} has not been run; run `{hint}` first")
    return dict(st)


def save_manifest(root: Path, m: dict[str, Any]) -> None:
    write_json_atomic(root / layout.MANIFEST, m)
    write_card(root, m)


def shard_ids(m: dict[str, Any]) -> list[int]:
    """The dataset's shard indices (fixed by ingest)."""
    return list(range(int(m["stages"]["ingest"]["num_shards"])))


CARD_CONFIGS = (("ids", "ids"), ("vln", "vln"), ("trajectories", "ingest"), ("frames", "ingest"),
                ("chunks", "chunk"))


def _schema_name(m: dict[str, Any], table: str) -> str:
    embed = m["stages"].get(table, {}).get("config", {}).get("embed_images", False)
    if table.startswith("chunks"):
        return "chunks"
    base = table.split("_", 1)[0]
    return f"{base}_embedded" if base in ("ids", "vln") and embed else base


def _card_configs(m: dict[str, Any]) -> list[tuple[str, str]]:
    """(table, stage) of every config of the card: the fixed ones, then the named chunkings and
    samples configs (``chunks_n1``, ``ids_mcq``, ``vln_n1``) in name order."""
    named = sorted((layout.stage_tables(s)[0], s) for s in m.get("stages", {})
                   if layout.NAMED_TABLE_RE.match(layout.stage_tables(s)[0]) and s not in layout.STAGE_TABLES)
    return [*CARD_CONFIGS, *named]


def card_metadata(m: dict[str, Any]) -> dict[str, Any]:
    """The card's YAML: one ``datasets`` config per table, with features and sizes.

    ``datasets`` keys its cache of a local directory on the card, so the sizes written here
    also make a rebuilt dataset load afresh instead of from a stale cache.
    """
    import datasets

    from navida_data.schemas import get_schema

    stages = m.get("stages", {})
    configs, infos = [], []
    for table, stage in _card_configs(m):
        st = stages.get(stage, {})
        if not st.get("complete"):
            continue
        files = st["files"][table]
        configs.append({"config_name": table, "data_files": [{"split": "train", "path": f"{table}/*.parquet"}]})
        size = sum(f["bytes"] for f in files)
        rows = sum(f["rows"] for f in files)
        info = datasets.DatasetInfo(
            features=datasets.Features.from_arrow_schema(get_schema(_schema_name(m, table))),
            splits=datasets.SplitDict({"train": datasets.SplitInfo("train", num_bytes=size, num_examples=rows)}),
            download_size=size, dataset_size=size, config_name=table)
        infos.append({"config_name": table, **info._to_yaml_dict()})
    return {"configs": configs, "dataset_info": infos,
            "tags": ["navida", "vision-language-navigation", "inverse-dynamics"]}


def card_text(m: dict[str, Any]) -> str:
    import yaml

    stages = m.get("stages", {})
    counts = stages.get("ingest", {}).get("counts", {})
    rows = {t: sum(f["rows"] for f in stages.get(s, {}).get("files", {}).get(t, []))
            for s in [*layout.STAGES, *(s for _, s in _card_configs(m)[len(CARD_CONFIGS):])]
            for t in layout.stage_tables(s)}
    body = [
        "---",
        yaml.safe_dump(card_metadata(m), sort_keys=False, allow_unicode=True).rstrip(),
        "---",
        "",
        "# NaVIDA training data",
        "",
        f"Built by navida-data {m.get('package_version')} (dataset format {m.get('format_version')}, "
        f"schema v{m.get('schema_version')}). See `manifest.json` for the full config and file hashes.",
        "",
        "| table | rows |",
        "|---|---|",
        *[f"| {t} | {n} |" for t, n in rows.items() if n],
        "",
        f"Input episodes: {counts.get('input_episodes', 0)}, ingested: {counts.get('ingested', 0)}, "
        f"rejected: {counts.get('rejected', 0)} (see `rejects.jsonl`).",
        "",
        "```python",
        "import datasets",
        "ids = datasets.load_dataset(PATH, \"ids\", split=\"train\")",
        "vln = datasets.load_dataset(PATH, \"vln\", split=\"train\")",
        "```",
        "",
        "Samples reference their images as (episode_id, step) in `frames`; the frames table of the "
        "same shard index holds them. Datasets built with `--embed-images` carry an `images` column "
        "that `datasets` decodes as PIL images.",
        "",
    ]
    return "\n".join(body)


def write_card(root: Path, m: dict[str, Any]) -> None:
    write_bytes_atomic(root / layout.CARD, card_text(m).encode())
