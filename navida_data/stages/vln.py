"""Chunked VLN samples: per instruction (record), one per chunk of that record's own chunking.

History of a chunk starting at step t: frames 0..t-1 subsampled to ``history`` keeping both
ends (index ``round(i * (L - 1) / (history - 1))``, Python's round), all of them when
L <= history; at t = 0 the current frame is the single history image.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navida_data.core.actions import Units
from navida_data.core.prompts import SYSTEM_PROMPT, vln_prompt
from navida_data.errors import ConfigError, DatasetError
from navida_data.stages.chunk import row_records
from navida_data.stages.runner import EngineLike, run_stage
from navida_data.stages.samples import (
    SampleConfig,
    embed_images,
    load_inputs,
    shard_frames,
    target_fields,
    writer_config,
)
from navida_data.storage import layout
from navida_data.storage.model import StageResult
from navida_data.storage.schemas import to_table
from navida_data.storage.shards import FileRecord, ShardWriter


@dataclass(frozen=True)
class VLNConfig(SampleConfig):
    history: int = 8
    chunking: str = ""
    """The named chunking to use ("" the default one); a named one writes config ``vln_<name>``."""

    def __post_init__(self) -> None:
        if self.history < 2:
            raise ConfigError(f"--history must be >= 2 (both ends are kept), got {self.history}")
        if self.chunking and not layout.NAME_RE.match(self.chunking):
            raise ConfigError(f"{self.chunking!r} is not a valid chunking name (lower-case letters, digits, _)")

    def config_name(self) -> str:
        return f"vln_{self.chunking}" if self.chunking else "vln"


def history_steps(t: int, history: int = 8) -> list[int]:
    """History frame indices for a chunk starting at step ``t``."""
    if t == 0:
        return [0]
    if t <= history:
        return list(range(t))
    return [round(i * (t - 1) / (history - 1)) for i in range(history)]


def vln_samples(row: dict[str, Any], chunk_rows: list[dict[str, Any]], cfg: VLNConfig) -> list[dict[str, Any]]:
    """The VLN samples of one trajectory row: per instruction (record), one per chunk of that
    record's own chunking (pure)."""
    units = Units(row["forward_m"], row["turn_deg"])
    eid = row["episode_id"]
    by_record = {(c["source_episode_id"], c["instruction_index"]): c["chunks"] for c in chunk_rows}
    out = []
    for j, (ins, rec) in enumerate(zip(row["instructions"], row_records(row))):
        chunks = by_record.get((rec.source_episode_id, rec.instruction_index))
        if chunks is None:
            raise DatasetError(f"episode {eid}: no vln chunks for record {rec.source_episode_id}/"
                               f"{rec.instruction_index}; run `navida-data chunk` again")
        prompt = vln_prompt(ins["text"])
        for c, chunk in enumerate(chunks):
            t = chunk["start_step"]
            hist = history_steps(t, cfg.history)
            out.append({
                "sample_id": f"{eid}:vln:{j:02d}:{c:03d}", "episode_id": eid, "source": row["source"],
                "split": row["split"], "chunk_index": c, "start_step": t,
                "source_episode_id": rec.source_episode_id, "instruction_index": rec.instruction_index,
                "instruction": ins["text"], "language": ins["language"], "history_steps": hist,
                "num_atomic": chunk["num_atomic"], "system_prompt": SYSTEM_PROMPT, "prompt": prompt,
                **target_fields(chunk, units, cfg.style), "forward_m": units.forward_m,
                "turn_deg": units.turn_deg,
                "frames": [{"episode_id": eid, "step": s} for s in hist] + [{"episode_id": eid, "step": t}],
            })
    return out


def vln_shard(root: Path, shard: int, cfg: VLNConfig) -> tuple[dict[str, list[FileRecord]], dict[str, int]]:
    table = cfg.config_name()
    traj, by_ep = load_inputs(root, shard, "vln", layout.stage_tables(layout.chunk_stage(cfg.chunking))[0])
    frames = shard_frames(root, shard) if cfg.embed_images else None
    schema = "vln_embedded" if cfg.embed_images else "vln"
    n = no_instruction = 0
    with ShardWriter(root, table, shard, writer_config(root), schema_name=schema) as w:
        for row in traj:
            if not row["instructions"]:
                no_instruction += 1
                continue
            samples = vln_samples(row, by_ep[row["episode_id"]], cfg)
            if frames is not None:
                embed_images(samples, frames)
            w.write(to_table(samples, schema))
            n += len(samples)
    return {table: w.records}, {"samples": n, "episodes_without_instructions": no_instruction}


def run_build_vln(root: Path, cfg: VLNConfig, engine: EngineLike = None) -> StageResult:
    """Build chunked VLN samples on ``engine``; writes the samples config :meth:`VLNConfig.config_name`."""
    return run_stage(root, cfg.config_name(), cfg, vln_shard, engine, "build-vln",
                     upstream=("ingest", layout.chunk_stage(cfg.chunking)))
