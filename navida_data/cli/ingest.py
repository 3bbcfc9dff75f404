"""``navida-data ingest <source>``: one subcommand per input format."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from navida_data.cli.options import MaxEpisodes, MaxRejectFraction, OutDir, Overwrite, Seed, Strict, Workers
from navida_data.cli.render import console, kv_table
from navida_data.ingest import IngestConfig, IngestResult, run_ingest
from navida_data.sources.base import Source

app = typer.Typer(help="Turn trajectories into a dataset directory (trajectories + frames).",
                  no_args_is_help=True)


def run_and_report(source: Source, out: Path, cfg: IngestConfig, overwrite: bool) -> IngestResult:
    from navida_data.errors import TooManyRejects

    try:
        res = run_ingest(source, out, cfg, overwrite)
    except TooManyRejects:
        from navida_data.manifest import load_manifest

        counts = load_manifest(out)["stages"]["ingest"]["counts"]
        _print(counts, out)
        raise
    _print({"input_episodes": res.input_episodes, "ingested": res.ingested, "rejected": res.rejected,
            "frames": res.frames, "episodes_without_frames": res.frameless,
            "rejects_by_kind": res.reason_counts}, out, res.num_shards, res.resumed_shards)
    return res


def _print(counts: dict, out: Path, shards: int | None = None, resumed: int = 0) -> None:  # type: ignore[type-arg]
    rows = {k: v for k, v in counts.items() if k != "rejects_by_kind"}
    if shards is not None:
        rows["shards"] = shards
    if resumed:
        rows["shards resumed"] = resumed
    console.print(kv_table(f"ingest → {out}", rows))
    kinds = counts.get("rejects_by_kind") or {}
    if kinds:
        console.print(kv_table(f"rejected episodes by reason (details in {out / 'rejects.jsonl'})", kinds))


@app.command("synthetic", epilog="Example: navida-data ingest synthetic --episodes 200 --seed 0 --out data/synth")
def synthetic(
    out: OutDir,
    episodes: Annotated[int, typer.Option(help="Episodes to generate.")] = 200,
    seed: Seed = 0,
    episodes_per_scene: Annotated[int, typer.Option(help="Episodes per procedural floor plan.")] = 10,
    instructions: Annotated[int, typer.Option(help="Instructions per episode.")] = 1,
    shard_episodes: MaxEpisodes = 10_000,
    workers: Workers = 0,
    overwrite: Overwrite = False,
) -> None:
    """Render episodes in the embedded synthetic world (procedural floor plans, raycast RGB)."""
    from navida_data.sources.synthetic import SyntheticConfig, SyntheticSource

    src = SyntheticSource(SyntheticConfig(episodes=episodes, seed=seed, episodes_per_scene=episodes_per_scene,
                                          instructions_per_episode=instructions))
    run_and_report(src, out, IngestConfig(workers=workers, max_episodes=shard_episodes), overwrite)


__all__ = ["app", "run_and_report", "Strict", "MaxRejectFraction"]
