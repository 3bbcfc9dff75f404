"""``build``: every stage of a pipeline file, in order, under one writer lock.

The sequence lives here, not in the CLI: ingest, then chunk, build-ids and build-vln where the
pipeline has them, all on one engine. The sample stages run as one job per shard
(:func:`~navida_data.stages.runner.run_stages`): a worker takes its shard through the three in turn,
and their manifest entries are recorded together. A caller that wants to show progress between
stages (the CLI prints a table per stage) passes ``on_stage``; it is called with each stage's
manifest entry as soon as that stage is recorded (the sample stages' one after the other, once every
shard is through them), and for ingest also when too many episodes were rejected, before the error
propagates.
"""

from __future__ import annotations

from contextlib import closing, nullcontext
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

from navida_data.engine import EngineConfig, EngineLike, LocalEngine, make_engine
from navida_data.stages.chunk import chunk_spec
from navida_data.stages.ids import ids_spec
from navida_data.stages.ingest import IngestResult, OnStage, ingest_stage
from navida_data.stages.runner import run_stages
from navida_data.stages.vln import vln_spec
from navida_data.storage.dataset_dir import writing
from navida_data.storage.model import StageResult

if TYPE_CHECKING:
    from navida_data.pipeline import Pipeline


@dataclass
class BuildResult:
    """What a build did: the ingest's result and the entry of every later stage it ran, in order."""

    ingest: IngestResult
    stages: dict[str, StageResult] = field(default_factory=dict)


def engine_for(pl: Pipeline, kind: str | None = None, workers: int | None = None) -> EngineConfig:
    """The pipeline's ``[engine]`` with ``kind`` and ``workers`` overriding it where given (what the
    CLI's ``--engine`` and ``--workers`` do)."""
    return replace(pl.engine, kind=pl.engine.kind if kind is None else kind,
                   workers=pl.engine.workers if workers is None else workers)


def run_pipeline(pl: Pipeline, out: Path, overwrite: bool = False, engine: EngineLike = None,
                 on_stage: OnStage | None = None) -> BuildResult:
    """Run every stage of ``pl`` into ``out`` on ``engine`` (an engine, an :class:`EngineConfig` or a
    number of local processes, as every stage takes; default: the pipeline's ``[engine]``). A rerun
    resumes each stage where it stopped."""
    eng = make_engine(pl.engine if engine is None else engine)
    if isinstance(eng, LocalEngine) and eng is not engine:  # made here: its workers stay warm across stages
        eng.keep = True

    def done(stage: str, entry: StageResult) -> None:
        result.stages[stage] = entry
        if on_stage is not None:
            on_stage(stage, entry, entry["resumed_shards"])

    # one writer lock for every stage; a kept pool is joined before the lock is released (its workers hold it)
    with writing(out, overwrite), (closing(eng) if isinstance(eng, LocalEngine) else nullcontext()):
        result = BuildResult(ingest_stage(pl.source, out, pl.ingest, overwrite, eng, on_stage))
        # the sample stages as one job per shard: a worker takes its shard through chunk, ids and vln
        specs = {"chunk": chunk_spec(pl.chunk)}
        if pl.ids is not None:
            specs["ids"] = ids_spec(pl.ids, pl.chunk if pl.ids.chunking == "" else None)
        if pl.vln is not None:
            specs["vln"] = vln_spec(pl.vln)
        entries = run_stages(out, list(specs.values()), eng)
        for stage, spec in specs.items():
            done(stage, entries[spec.stage])
    return result


def build(pipeline: Path, out: Path, overwrite: bool = False, engine: EngineLike = None,
          on_stage: OnStage | None = None) -> BuildResult:
    """Validate the whole pipeline file, then run it (see :func:`run_pipeline`)."""
    from navida_data.pipeline import load_pipeline

    return run_pipeline(load_pipeline(pipeline), out, overwrite, engine, on_stage)
