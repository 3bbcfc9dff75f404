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
from navida_data.core.history import history_tuple
from navida_data.core.prompts import SYSTEM_PROMPT, vln_prompt
from navida_data.core.records import row_records
from navida_data.engine import EngineLike
from navida_data.errors import ConfigError, DatasetError
from navida_data.stages.runner import StageSpec, run_stages
from navida_data.stages.samples import (
    SampleColumns,
    SampleConfig,
    chunk_subs,
    embed_images,
    load_inputs,
    shard_frames,
    target_text,
    writer_config,
)
from navida_data.storage import layout
from navida_data.storage.model import StageResult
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


def add_vln_samples(out: SampleColumns, row: dict[str, Any], chunk_rows: list[dict[str, Any]],
                    cfg: VLNConfig) -> None:
    """Append the VLN samples of one trajectory row to ``out``: per instruction (record), one per
    chunk of that record's own chunking."""
    eid, source, split = row["episode_id"], row["source"], row["split"]
    forward_m, turn_deg = row["forward_m"], row["turn_deg"]
    Units(forward_m, turn_deg)  # checks them
    by_record = {(c["source_episode_id"], c["instruction_index"]): c["chunks"] for c in chunk_rows}
    col = out.cols
    n0 = len(out)
    for j, (ins, rec) in enumerate(zip(row["instructions"], row_records(row))):
        chunks = by_record.get((rec.source_episode_id, rec.instruction_index))
        if chunks is None:
            raise DatasetError(f"episode {eid}: no vln chunks for record {rec.source_episode_id}/"
                               f"{rec.instruction_index}; run `navida-data chunk` again")
        prompt = vln_prompt(ins["text"])
        n_rec = len(out)
        for c, chunk in enumerate(chunks):
            t = chunk["start_step"]
            hist = history_tuple(t, cfg.history)
            subs = chunk_subs(chunk)
            col["sample_id"].append(f"{eid}:vln:{j:02d}:{c:03d}")
            col["chunk_index"].append(c)
            col["start_step"].append(t)
            col["num_atomic"].append(chunk["num_atomic"])
            col["target_text"].append(target_text(subs, forward_m, turn_deg, cfg.style))
            out.history_len.append(len(hist))
            out.history.extend(hist)
            out.add_target(subs)
            out.add_frames(eid, [*hist, t])
        n_rec = len(out) - n_rec       # the record's samples: its columns in one go
        for name, value in (("source_episode_id", rec.source_episode_id), ("instruction_index", rec.instruction_index),
                            ("instruction", ins["text"]), ("language", ins["language"]), ("prompt", prompt)):
            col[name] += [value] * n_rec
    n0 = len(out) - n0                 # the row's samples: the row's columns in one go
    for name, value in (("episode_id", eid), ("source", source), ("split", split), ("system_prompt", SYSTEM_PROMPT),
                        ("forward_m", forward_m), ("turn_deg", turn_deg)):
        col[name] += [value] * n0


def vln_samples(row: dict[str, Any], chunk_rows: list[dict[str, Any]], cfg: VLNConfig) -> list[dict[str, Any]]:
    """The VLN samples of one trajectory row as dicts (pure): :func:`add_vln_samples`' rows."""
    out = SampleColumns("vln")
    add_vln_samples(out, row, chunk_rows, cfg)
    return out.row_dicts()


def vln_shard(root: Path, shard: int, cfg: VLNConfig) -> tuple[dict[str, list[FileRecord]], dict[str, int]]:
    table = cfg.config_name()
    traj, by_ep, frameless = load_inputs(root, shard, "vln",
                                         layout.stage_tables(layout.chunk_stage(cfg.chunking))[0])
    frames = shard_frames(root, shard) if cfg.embed_images and traj else None
    schema = "vln_embedded" if cfg.embed_images else "vln"
    no_instruction = 0
    with ShardWriter(root, table, shard, writer_config(root), schema_name=schema) as w:
        out = SampleColumns(schema, w)
        for row in traj:
            if not row["instructions"]:
                no_instruction += 1
                continue
            start, item = len(out), len(out.frames_step)
            add_vln_samples(out, row, by_ep[row["episode_id"]], cfg)
            if frames is not None:
                embed_images(out, start, item, frames)
            out.end_episode()
        out.flush()
    return {table: w.records}, {"samples": out.rows, "episodes_without_instructions": no_instruction,
                                **({"trajectories_without_frames": frameless} if frameless else {})}


def vln_spec(cfg: VLNConfig) -> StageSpec:
    """The VLN stage as :func:`~navida_data.stages.runner.run_stages` runs it."""
    return StageSpec(cfg.config_name(), cfg, vln_shard, ("ingest", layout.chunk_stage(cfg.chunking)), "build-vln")


def run_build_vln(root: Path, cfg: VLNConfig, engine: EngineLike = None) -> StageResult:
    """Build chunked VLN samples on ``engine``; writes the samples config :meth:`VLNConfig.config_name`."""
    spec = vln_spec(cfg)
    return run_stages(root, [spec], engine)[spec.stage]
