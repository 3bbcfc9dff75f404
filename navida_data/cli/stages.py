"""``chunk``, ``build-ids``, ``build-vln`` and ``build``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from navida_data.cli.options import DatasetDir, EmbedImages, EngineName, JsonOut, OutDir, Overwrite, Seed, Workers
from navida_data.cli.render import console, json_summary, stage_json, stage_summary
from navida_data.core.grammar import Style
from navida_data.core.hpac import Generator, IdsPer
from navida_data.core.variants import IdsVariant
from navida_data.storage.model import StageEntry

TITLES = {"chunk": "chunk", "ids": "build-ids", "vln": "build-vln"}
StyleOpt = Annotated[Style, typer.Option("--style", help="Text style of the targets.")]


def chunk(
    dataset: DatasetDir,
    p: Annotated[float, typer.Option("--p", help="Merge probability of repeated actions.")] = 0.7,
    n: Annotated[int, typer.Option("--n", help="Sub-actions per chunk at most.")] = 3,
    max_units: Annotated[int, typer.Option("--max-units", help="Atomic actions per sub-action at most.")] = 3,
    seed: Seed = 0,
    shared_chunking: Annotated[bool, typer.Option("--shared-chunking",
                                                  help="VLN and IDS use the same chunks.")] = False,
    ids_per: Annotated[IdsPer, typer.Option(
        "--ids-per", help="IDS chunks and triplets per record (one instruction of one input episode, as "
        "NaVIDA's release) or once per trajectory (de-duplicated).")] = IdsPer.record,
    name: Annotated[str, typer.Option("--name", help="Write a named chunking (e.g. n1) beside the default one; "
                                      "build samples on it with --chunking NAME.")] = "",
    generator: Annotated[Generator, typer.Option(
        "--generator", help="How each record's draws are made from its seed: splitmix64 (counter-based, "
        "vectorised per shard) or pcg64 (numpy's PCG64 per record, the earlier default).")] = Generator.splitmix64,
    workers: Workers = 0, engine: EngineName = "local", json_out: JsonOut = False,
) -> None:
    """HPAC-chunk every record (one instruction of one input episode), independently for VLN and IDS."""
    from navida_data.core.hpac import HPACConfig
    from navida_data.engine import EngineConfig
    from navida_data.stages.chunk import run_chunk

    with json_summary(json_out, {}) as summary:
        entry = run_chunk(dataset, HPACConfig(p=p, n=n, max_units=max_units, seed=seed,
                                              shared_chunking=shared_chunking, ids_per=ids_per, generator=generator),
                          EngineConfig(engine, workers), name=name)
        summary.update(stage_json(f"chunk_{name}" if name else "chunk", entry, dataset, entry.get("resumed_shards", 0)))
        stage_summary(f"chunk {name} → {dataset}" if name else f"chunk → {dataset}", entry)


Chunking = Annotated[str, typer.Option("--chunking", help="Use the named chunking (from `chunk --name`); writes "
                                       "the samples config <task>_<name>.")]


def build_ids(dataset: DatasetDir, embed_images: EmbedImages = False, style: StyleOpt = Style.navida,
              chunking: Chunking = "",
              variant: Annotated[IdsVariant, typer.Option("--variant", help="plain (the release's), mcq (four "
                                 "options, the answer a letter) or noised (actions noised before chunking); "
                                 "mcq and noised write configs ids_mcq / ids_noised.")] = IdsVariant.plain,
              sources: Annotated[str, typer.Option("--sources", help="Comma-separated sources (e.g. r2r,rxr) "
                                 "that give triplets; the others give VLN only. Writes config ids_<sources>.")] = "",
              seed: Annotated[int, typer.Option("--seed", help="Seed of the variant's draws.")] = 0,
              workers: Workers = 0, engine: EngineName = "local", json_out: JsonOut = False) -> None:
    """Build IDS triplets (current view, goal view, chunk) from the chunks."""
    from navida_data.engine import EngineConfig
    from navida_data.stages.ids import IDSConfig, run_build_ids

    cfg = IDSConfig(embed_images=embed_images, style=style, chunking=chunking, variant=variant,
                    sources=tuple(x.strip() for x in sources.split(",") if x.strip()), seed=seed)
    with json_summary(json_out, {}) as summary:
        entry = run_build_ids(dataset, cfg, EngineConfig(engine, workers))
        summary.update(stage_json(cfg.config_name(), entry, dataset, entry.get("resumed_shards", 0)))
        stage_summary(f"build-ids → {dataset} ({cfg.config_name()})", entry)


def build_vln(dataset: DatasetDir,
              history: Annotated[int, typer.Option("--history", help="History frames per sample at most.")] = 8,
              embed_images: EmbedImages = False, style: StyleOpt = Style.navida, chunking: Chunking = "",
              workers: Workers = 0, engine: EngineName = "local", json_out: JsonOut = False) -> None:
    """Build chunked VLN samples (instruction, history, current view -> chunk)."""
    from navida_data.engine import EngineConfig
    from navida_data.stages.vln import VLNConfig, run_build_vln

    cfg = VLNConfig(embed_images=embed_images, style=style, history=history, chunking=chunking)
    with json_summary(json_out, {}) as summary:
        entry = run_build_vln(dataset, cfg, EngineConfig(engine, workers))
        summary.update(stage_json(cfg.config_name(), entry, dataset, entry.get("resumed_shards", 0)))
        stage_summary(f"build-vln → {dataset} ({cfg.config_name()})", entry)


def build(pipeline: Annotated[Path, typer.Argument(help="Pipeline config (TOML).", show_default=False)],
          out: OutDir, overwrite: Overwrite = False,
          workers: Annotated[int | None, typer.Option("--workers", "-j", help="Parallel jobs (default: the "
                                                      "pipeline's [engine] workers).")] = None,
          engine: Annotated[str | None, typer.Option("--engine", help="local or ray (default: the pipeline's "
                                                     "[engine] kind).")] = None,
          json_out: JsonOut = False) -> None:
    """Run every stage of a declarative pipeline config."""
    from navida_data.cli.ingest import print_ingest
    from navida_data.pipeline import load_pipeline
    from navida_data.stages.build import engine_for, run_pipeline

    with json_summary(json_out, {}) as summary:
        stages: dict[str, Any] = {}

        def show(stage: str, entry: StageEntry, resumed: int) -> None:
            stages[stage] = stage_json(stage, entry, out, resumed)
            summary.update({"pipeline": str(pipeline), "dataset": str(out), "stages": stages,
                            "complete": all(s["complete"] for s in stages.values())})
            if stage == "ingest":
                print_ingest(entry, out, resumed)
            else:
                stage_summary(f"{TITLES[stage]} → {out}", {**entry, "resumed_shards": resumed})

        pl = load_pipeline(pipeline)  # the whole file is validated before any work
        run_pipeline(pl, out, overwrite, engine_for(pl, engine, workers), on_stage=show)
        console.print(f"[green]built {out}[/green] from {pipeline}")
