"""``navida-data ingest <source>``: one subcommand per input format."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from navida_data.cli.options import (
    EngineName,
    MaxEpisodes,
    MaxRejectFraction,
    OutDir,
    Overwrite,
    Seed,
    Strict,
    Workers,
)
from navida_data.cli.render import console, kv_table
from navida_data.engine import Engine, EngineConfig
from navida_data.ingest import DEFAULT_SHARD_EPISODES, IngestConfig, IngestResult, run_ingest
from navida_data.sources.base import DEFAULT_MAX_PIXELS, Source
from navida_data.sources.frames import FrameCheck

app = typer.Typer(help="Turn trajectories into a dataset directory (trajectories + frames).",
                  no_args_is_help=True)


def run_and_report(source: Source, out: Path, cfg: IngestConfig, overwrite: bool,
                   engine: Engine | EngineConfig | None = None) -> IngestResult | None:
    """Run the ingest and print its summary tables, also when too many episodes were rejected."""
    from navida_data.errors import TooManyRejects
    from navida_data.manifest import load_manifest

    try:
        res = run_ingest(source, out, cfg, overwrite, engine)
    except TooManyRejects:
        _print(load_manifest(out)["stages"]["ingest"], out)
        raise
    _print(load_manifest(out)["stages"]["ingest"], out, res.resumed_shards)
    return res


def _print(stage: dict, out: Path, resumed: int = 0) -> None:  # type: ignore[type-arg]
    counts = stage["counts"]
    order = ("input_episodes", "ingested", "rejected", "trajectories", "frames", "annotated_with_frames",
             "trajectories_without_frames")
    rows = {k: counts[k] for k in order if k in counts}
    rows.update({k: v for k, v in counts.items() if k not in rows and k != "rejects_by_kind"})
    rows["shards"] = stage["num_shards"]
    if resumed:
        rows["shards resumed"] = resumed
    console.print(kv_table(f"ingest → {out}", rows))
    if counts.get("annotated_with_frames") and counts["annotated_with_frames"] < counts["input_episodes"]:
        console.print(f"{counts['annotated_with_frames']} of {counts['input_episodes']} annotated episodes have frames")
    kinds = counts.get("rejects_by_kind") or {}
    if kinds:
        console.print(kv_table(f"rejected input episodes by reason (details in {out / 'rejects.jsonl'})", kinds))


@app.command("synthetic", epilog="Example: navida-data ingest synthetic --episodes 200 --seed 0 --out data/synth")
def synthetic(
    out: OutDir,
    episodes: Annotated[int, typer.Option(help="Episodes to generate.")] = 200,
    seed: Seed = 0,
    episodes_per_scene: Annotated[int, typer.Option(help="Episodes per procedural floor plan.")] = 10,
    instructions: Annotated[int, typer.Option(help="Instructions per episode.")] = 1,
    shard_episodes: MaxEpisodes = DEFAULT_SHARD_EPISODES,
    workers: Workers = 0, engine: EngineName = "local",
    overwrite: Overwrite = False,
) -> None:
    """Render episodes in the embedded synthetic world (procedural floor plans, raycast RGB)."""
    from navida_data.sources.synthetic import SyntheticConfig, SyntheticSource

    src = SyntheticSource(SyntheticConfig(episodes=episodes, seed=seed, episodes_per_scene=episodes_per_scene,
                                          instructions_per_episode=instructions))
    run_and_report(src, out, IngestConfig(max_episodes=shard_episodes), overwrite, EngineConfig(engine, workers))


MaxPixels = Annotated[int, typer.Option("--max-pixels", help="Refuse images whose header declares more pixels.")]
VerifyImages = Annotated[bool, typer.Option("--verify-images/--no-verify-images",
                                            help="Fully decode every image to catch truncated files.")]


def _ingest_cfg(shard_episodes: int, strict: bool, max_reject_fraction: float) -> IngestConfig:
    return IngestConfig(max_episodes=shard_episodes, strict=strict, max_reject_fraction=max_reject_fraction)


@app.command("navida", epilog="Example: navida-data ingest navida --annotations r2r.jsonl --images images/r2r "
             "--out data/r2r --dataset-name r2r")
def navida(
    annotations: Annotated[Path, typer.Option(help="JSON Lines of {episode_id, video_id, instruction, actions}.")],
    images: Annotated[Path, typer.Option(help="Directory of <video_id>/frame_<step>.jpg.")],
    out: OutDir,
    dataset_name: Annotated[str, typer.Option(help="Name recorded as the source (navida/<name>).")] = "r2r",
    max_pixels: MaxPixels = DEFAULT_MAX_PIXELS, verify_images: VerifyImages = True,
    strict: Strict = False, max_reject_fraction: MaxRejectFraction = 0.01,
    shard_episodes: MaxEpisodes = DEFAULT_SHARD_EPISODES, workers: Workers = 0, engine: EngineName = "local",
    overwrite: Overwrite = False,
) -> None:
    """Ingest NaVIDA's release layout (JSONL annotations + per-video frame folders)."""
    from navida_data.sources.navida import NavidaConfig, NavidaSource

    src = NavidaSource(NavidaConfig(annotations, images, dataset_name, FrameCheck(max_pixels, verify_images)))
    run_and_report(src, out, _ingest_cfg(shard_episodes, strict, max_reject_fraction), overwrite,
                   EngineConfig(engine, workers))


@app.command("streamvln", epilog="Example: navida-data ingest streamvln --annotations annotations.json "
             "--root data/trajectory_data/R2R --out data/streamvln-r2r")
def streamvln(
    annotations: Annotated[Path, typer.Option(help="annotations.json: [{id, video, instructions, actions}].")],
    root: Annotated[Path, typer.Option(help="Directory holding <video>/rgb/<n>.jpg.")],
    out: OutDir,
    min_actions: Annotated[int, typer.Option(
        "--min-actions", help="Skip entries with fewer actions entries (StreamVLN's loader uses 4); 0 keeps all.")] = 0,
    max_pixels: MaxPixels = DEFAULT_MAX_PIXELS, verify_images: VerifyImages = True,
    strict: Strict = False, max_reject_fraction: MaxRejectFraction = 0.01,
    shard_episodes: MaxEpisodes = DEFAULT_SHARD_EPISODES, workers: Workers = 0, engine: EngineName = "local",
    overwrite: Overwrite = False,
) -> None:
    """Ingest StreamVLN's layout (the -1 placeholder, STOP appended, one sample per instruction)."""
    from navida_data.sources.streamvln import StreamVLNConfig, StreamVLNSource

    src = StreamVLNSource(StreamVLNConfig(annotations, root, FrameCheck(max_pixels, verify_images), min_actions))
    run_and_report(src, out, _ingest_cfg(shard_episodes, strict, max_reject_fraction), overwrite,
                   EngineConfig(engine, workers))


@app.command("vlnce", epilog="Example: navida-data ingest vlnce --episodes val_seen.json.gz "
             "--gt val_seen_gt.json.gz --out data/r2r-val-seen")
def vlnce(
    episodes: Annotated[Path, typer.Option(help="SPLIT.json.gz of R2R-CE or RxR-CE.")],
    gt: Annotated[Path, typer.Option(help="SPLIT_gt.json.gz (actions, forward_steps, locations).")],
    out: OutDir,
    frames: Annotated[Path | None, typer.Option(help="Frames: <episode_id>/frame_<k>.jpg or JanusVLN's "
                                                "<episode_id>/step_<kkkk>_<action>.png.")] = None,
    languages: Annotated[str, typer.Option(help="RxR languages to keep, comma-separated.")] = "en-US,en-IN",
    turn_deg: Annotated[float, typer.Option(help="Degrees per TURN action in the gt.")] = 15.0,
    max_pixels: MaxPixels = DEFAULT_MAX_PIXELS, verify_images: VerifyImages = True,
    strict: Strict = False, max_reject_fraction: MaxRejectFraction = 0.01,
    shard_episodes: MaxEpisodes = DEFAULT_SHARD_EPISODES, workers: Workers = 0, engine: EngineName = "local",
    overwrite: Overwrite = False,
) -> None:
    """Ingest VLN-CE episodes and ground truth; poses from the start pose rolled out through the actions."""
    from navida_data.sources.vlnce import VLNCEConfig, VLNCESource

    langs = tuple(x.strip() for x in languages.split(",") if x.strip())
    src = VLNCESource(VLNCEConfig(episodes, gt, frames, langs, turn_deg, check=FrameCheck(max_pixels, verify_images)))
    run_and_report(src, out, _ingest_cfg(shard_episodes, strict, max_reject_fraction), overwrite,
                   EngineConfig(engine, workers))
