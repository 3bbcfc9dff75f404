"""IDS triplets: (frame t, frame t + k, chunk text), one per chunk, ``stop``-only chunks dropped.

As in NaVIDA's release, every record (one instruction of one input episode) is chunked with its own
draws and gives its own triplets, so three instructions over one path give three sets. With
``ids_per = trajectory`` at the chunk stage a trajectory row has one IDS chunking and gives its
triplets once, however many records share it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from navida_data.core.actions import Action, Units
from navida_data.core.hpac import HPACConfig, chunk_episode, episode_rng, record_key
from navida_data.core.prompts import IDS_PROMPT, SYSTEM_PROMPT
from navida_data.core.variants import LETTERS, IdsVariant, mcq_options, mcq_prompt, noise_actions
from navida_data.engine import EngineLike
from navida_data.errors import ConfigError
from navida_data.stages.chunk import chunk_to_dict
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
from navida_data.storage.manifest import load_manifest
from navida_data.storage.model import StageResult
from navida_data.storage.shards import FileRecord, ShardWriter


@dataclass(frozen=True)
class IDSConfig(SampleConfig):
    """chunking: the named chunking to use ("" the default one); variant: plain (the release's),
    mcq or noised (the paper's ablations, :mod:`navida_data.core.variants`); sources: make
    triplets only from trajectories of these sources (a source matches its full name or its last
    ``/`` part: ``r2r`` matches ``navida/r2r``; empty: all); seed: of the variant's draws.
    Anything but the defaults writes its own samples config (:meth:`config_name`)."""

    chunking: str = ""
    variant: IdsVariant = IdsVariant.plain
    sources: tuple[str, ...] = ()
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "variant", IdsVariant(self.variant))  # a pipeline file gives strings
        object.__setattr__(self, "sources", tuple(self.sources))
        for part in (self.chunking, *self.sources):
            if part and not layout.NAME_RE.match(part):
                raise ConfigError(f"{part!r} is not a valid chunking or source name (lower-case letters, digits, _)")

    def config_name(self) -> str:
        """``ids``, or e.g. ``ids_n1``, ``ids_mcq``, ``ids_noised``, ``ids_r2r_rxr``, ``ids_n1_mcq``."""
        parts = ["ids", self.chunking, "" if self.variant == IdsVariant.plain else self.variant.value,
                 *sorted(self.sources)]
        return "_".join(p for p in parts if p)


def source_matches(source: str, wanted: tuple[str, ...]) -> bool:
    return not wanted or source in wanted or source.rsplit("/", 1)[-1] in wanted


def is_stop_only(chunk: dict[str, Any]) -> bool:
    subs = chunk_subs(chunk)
    return len(subs) == 1 and subs[0][0] == Action.STOP


def add_ids_samples(out: SampleColumns, row: dict[str, Any], chunk_rows: list[dict[str, Any]],
                    cfg: SampleConfig, mcq_seed: int | None = None) -> tuple[int, int]:
    """Append the IDS samples of one trajectory row to ``out`` from its IDS chunk rows, one per
    record chunked, ``stop``-only chunks dropped; returns (chunks dropped, MCQ samples dropped).

    With ``mcq_seed`` the samples take the MCQ form (four options, the answer a letter; options
    drawn from the record's own chunk texts, seeded by (seed, record)); a sample with fewer than
    3 distinct distractors is dropped."""
    eid, source, split = row["episode_id"], row["source"], row["split"]
    forward_m, turn_deg = row["forward_m"], row["turn_deg"]
    Units(forward_m, turn_deg)  # checks them
    pools: dict[tuple[str, int], list[str]] = {}
    if mcq_seed is not None:
        pools = {(c["source_episode_id"], c["instruction_index"]):
                 [target_text(chunk_subs(ch), forward_m, turn_deg, cfg.style) for ch in c["chunks"]]
                 for c in chunk_rows}
    rngs: dict[tuple[str, int], np.random.Generator] = {}
    col = out.cols
    dropped = short = 0
    n0 = len(out)
    for k, crow in enumerate(chunk_rows):
        rec = (crow["source_episode_id"], crow["instruction_index"])
        n_rec = len(out)
        for c, chunk in enumerate(crow["chunks"]):
            if is_stop_only(chunk):
                dropped += 1
                continue
            t, n = chunk["start_step"], chunk["num_atomic"]
            subs = chunk_subs(chunk)
            text = target_text(subs, forward_m, turn_deg, cfg.style)
            prompt = IDS_PROMPT
            if mcq_seed is not None:
                rng = rngs.setdefault(rec, episode_rng(mcq_seed, "ids-mcq", record_key(*rec)))
                got = mcq_options(text, pools[rec], rng)
                if got is None:
                    short += 1
                    continue
                prompt, text = mcq_prompt(got[0]), LETTERS[got[1]]
            col["sample_id"].append(f"{eid}:ids:{k:02d}:{c:03d}")
            col["chunk_index"].append(c)
            col["start_step"].append(t)
            col["goal_step"].append(t + n)
            col["num_atomic"].append(n)
            col["prompt"].append(prompt)
            col["target_text"].append(text)
            out.add_target(subs)
            out.add_frames(eid, [t, t + n])
        n_rec = len(out) - n_rec       # the record's samples: its columns in one go
        col["source_episode_id"] += [rec[0]] * n_rec
        col["instruction_index"] += [rec[1]] * n_rec
    n0 = len(out) - n0                 # the row's samples: the row's columns in one go
    for name, value in (("episode_id", eid), ("source", source), ("split", split), ("system_prompt", SYSTEM_PROMPT),
                        ("forward_m", forward_m), ("turn_deg", turn_deg)):
        col[name] += [value] * n0
    return dropped, short


def ids_samples(row: dict[str, Any], chunk_rows: list[dict[str, Any]], cfg: SampleConfig) -> list[dict[str, Any]]:
    """The IDS samples of one trajectory row as dicts (pure): :func:`add_ids_samples`' rows."""
    out = SampleColumns("ids")
    add_ids_samples(out, row, chunk_rows, cfg)
    return out.row_dicts()


def noised_chunk_rows(row: dict[str, Any], chunk_rows: list[dict[str, Any]], hpac: HPACConfig,
                      seed: int) -> list[dict[str, Any]]:
    """The IDS chunk rows re-drawn over noised actions: per record, its actions noised (seeded by
    (seed, record)) and HPAC-chunked with the chunking's config and the record's own draws."""
    out = []
    for crow in chunk_rows:
        key = record_key(crow["source_episode_id"], crow["instruction_index"])
        noised = noise_actions(row["actions"], episode_rng(seed, "ids-noise", key))
        chunks = chunk_episode(noised, key, "ids", hpac)
        out.append({**crow, "chunks": [chunk_to_dict(c) for c in chunks]})
    return out


def ids_shard(root: Path, shard: int, cfg: IDSConfig,
              hpac: HPACConfig | None = None) -> tuple[dict[str, list[FileRecord]], dict[str, int]]:
    """One shard's IDS samples; ``hpac``: the chunking's config for the noised variant (default: the
    manifest's entry of the chunking)."""
    table = cfg.config_name()
    traj, by_ep, frameless = load_inputs(root, shard, "ids",
                                         layout.stage_tables(layout.chunk_stage(cfg.chunking))[0])
    if cfg.variant != IdsVariant.noised:
        hpac = None
    elif hpac is None:
        hpac = HPACConfig.from_stage_config(load_manifest(root)["stages"][layout.chunk_stage(cfg.chunking)]["config"])
    mcq_seed = cfg.seed if cfg.variant == IdsVariant.mcq else None
    frames = shard_frames(root, shard) if cfg.embed_images and traj else None
    schema = "ids_embedded" if cfg.embed_images else "ids"
    dropped = other_source = too_few = 0
    with ShardWriter(root, table, shard, writer_config(root), schema_name=schema) as w:
        out = SampleColumns(schema, w)
        for row in traj:
            if not source_matches(row["source"], cfg.sources):
                other_source += 1
                continue
            crows = by_ep[row["episode_id"]]
            if hpac is not None:
                crows = noised_chunk_rows(row, crows, hpac, cfg.seed)
            start, item = len(out), len(out.frames_step)
            stop_only, short = add_ids_samples(out, row, crows, cfg, mcq_seed)
            dropped += stop_only
            too_few += short
            if frames is not None:
                embed_images(out, start, item, frames)
            out.end_episode()
        out.flush()
    counts = {"samples": out.rows, "dropped_stop_chunks": dropped, "trajectories": len(traj),
              **({"trajectories_without_frames": frameless} if frameless else {})}
    if cfg.sources:
        counts["trajectories_of_other_sources"] = other_source
    if cfg.variant == IdsVariant.mcq:
        counts["dropped_fewer_than_3_distractors"] = too_few
    return {table: w.records}, counts


def ids_spec(cfg: IDSConfig, chunking: HPACConfig | None = None) -> StageSpec:
    """The IDS stage as :func:`~navida_data.stages.runner.run_stages` runs it. ``chunking``: the config of
    the chunking the stage is built on, for the noised variant (which re-chunks noised actions with it)
    where that chunking is not recorded yet because it runs in the same jobs; otherwise the variant reads
    it from the manifest."""
    fn = ids_shard if chunking is None or cfg.variant != IdsVariant.noised else partial(ids_shard, hpac=chunking)
    return StageSpec(cfg.config_name(), cfg, fn, ("ingest", layout.chunk_stage(cfg.chunking)), "build-ids")


def run_build_ids(root: Path, cfg: IDSConfig, engine: EngineLike = None) -> StageResult:
    """Build IDS triplets on ``engine``; writes the samples config :meth:`IDSConfig.config_name`
    (``ids`` by default)."""
    spec = ids_spec(cfg)
    return run_stages(root, [spec], engine)[spec.stage]
