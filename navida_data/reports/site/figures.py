"""The paper's figures and the other statistics, per source/split, computed with ``stats``' own
map/reduce (so the report and ``navida-data stats`` always agree) and drawn as PNG files."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from navida_data.reports.site.data import complete, read_column, stage_files
from navida_data.reports.stats import merge, plot, shard_stats, summarise
from navida_data.storage.model import Manifest
from navida_data.storage.shards import shard_files


def split_stats(root: Path, m: Manifest, shards: list[int],
                advance: Callable[[], None] = lambda: None) -> dict[str, dict[str, Any]]:
    """``stats`` summaries per source/split (needs the chunk stage; empty without it)."""
    if not complete(m, "chunk"):
        return {}
    totals: dict[str, dict[str, Any]] = {}
    for k in shards:
        traj = [r for p in shard_files(root, "trajectories", k)
                for r in read_column(p, ["episode_id", "source", "split", "actions", "num_frames"]).to_pylist()]
        chunk_cols = ["episode_id", "task", "num_actions", "chunks"]
        chunks = [r for p in stage_files(m, root, "chunks", k) for r in read_column(p, chunk_cols).to_pylist()]
        key_of = {r["episode_id"]: f"{r['source']}/{r['split']}" for r in traj}
        for key in sorted(set(key_of.values())):
            s = shard_stats([r for r in traj if key_of[r["episode_id"]] == key],
                            [c for c in chunks if key_of.get(c["episode_id"]) == key])
            totals[key] = s if key not in totals else merge(totals[key], s)
        advance()
    return {key: summarise(s, m) for key, s in sorted(totals.items())}


def write_figures(summaries: dict[str, dict[str, Any]], out_dir: Path, name_of: Callable[[str], str]) -> dict[str, str]:
    """One PNG per source/split; returns key -> path relative to the report root."""
    paths = {}
    for key, s in summaries.items():
        rel = f"figures/{name_of(key)}.png"
        plot(s, out_dir / rel)
        paths[key] = rel
    return paths
