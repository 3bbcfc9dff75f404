"""IDS triplets: (frame t, frame t + k, chunk text), one per chunk, ``stop``-only chunks dropped.

As in NaVIDA's release, every record (one instruction of one input episode) is chunked with its own
draws and gives its own triplets, so three instructions over one path give three sets. With
``ids_per = trajectory`` at the chunk stage a trajectory row has one IDS chunking and gives its
triplets once, however many records share it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navida_data.actions import Action, Units
from navida_data.reader import ShardFrames
from navida_data.samples.common import SampleConfig, embed_images, load_inputs, target_fields
from navida_data.samples.prompts import IDS_PROMPT, SYSTEM_PROMPT
from navida_data.schemas import to_table
from navida_data.shards import FileRecord, ShardWriter
from navida_data.stage import EngineLike, run_stage


@dataclass(frozen=True)
class IDSConfig(SampleConfig):
    pass


def is_stop_only(chunk: dict[str, Any]) -> bool:
    subs = chunk["sub_actions"]
    return len(subs) == 1 and subs[0]["action"] == Action.STOP


def ids_samples(row: dict[str, Any], chunk_rows: list[dict[str, Any]], cfg: SampleConfig) -> list[dict[str, Any]]:
    """The IDS samples of one trajectory row from its IDS chunk rows, one per record chunked (pure)."""
    units = Units(row["forward_m"], row["turn_deg"])
    eid = row["episode_id"]
    out = []
    for k, crow in enumerate(chunk_rows):
        for c, chunk in enumerate(crow["chunks"]):
            if is_stop_only(chunk):
                continue
            t, n = chunk["start_step"], chunk["num_atomic"]
            out.append({
                "sample_id": f"{eid}:ids:{k:02d}:{c:03d}", "episode_id": eid, "source": row["source"],
                "split": row["split"], "chunk_index": c, "start_step": t,
                "source_episode_id": crow["source_episode_id"], "instruction_index": crow["instruction_index"],
                "goal_step": t + n, "num_atomic": n,
                "system_prompt": SYSTEM_PROMPT, "prompt": IDS_PROMPT, **target_fields(chunk, units, cfg.style),
                "forward_m": units.forward_m, "turn_deg": units.turn_deg,
                "frames": [{"episode_id": eid, "step": t}, {"episode_id": eid, "step": t + n}],
            })
    return out


def ids_shard(root: Path, shard: int, cfg: IDSConfig) -> tuple[dict[str, list[FileRecord]], dict[str, int]]:
    traj, by_ep = load_inputs(root, shard, "ids")
    frames = ShardFrames(root, shard, None) if cfg.embed_images else None
    schema = "ids_embedded" if cfg.embed_images else "ids"
    n = dropped = 0
    with ShardWriter(root, "ids", shard, schema_name=schema) as w:
        for row in traj:
            samples = ids_samples(row, by_ep[row["episode_id"]], cfg)
            dropped += sum(len(c["chunks"]) for c in by_ep[row["episode_id"]]) - len(samples)
            if frames is not None:
                embed_images(samples, frames)
            if samples:
                w.write(to_table(samples, schema))
            n += len(samples)
    return {"ids": w.records}, {"samples": n, "dropped_stop_chunks": dropped, "trajectories": len(traj)}


def run_build_ids(root: Path, cfg: IDSConfig, engine: EngineLike = None,
        *, workers: int | None = None) -> dict[str, Any]:
    """``workers`` is a shorthand for a local engine with that many processes."""
    return run_stage(root, "ids", cfg, ids_shard, engine if workers is None else workers, "build-ids")
