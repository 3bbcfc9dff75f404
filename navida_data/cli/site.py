"""``report``: a static HTML report of a dataset."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from navida_data.cli.options import DatasetDir
from navida_data.cli.render import console, kv_table


def report(dataset: DatasetDir,
           out: Annotated[Path, typer.Option("--out", "-o", help="Report directory to write (REPORT/index.html).",
                                             show_default=False)],
           episodes: Annotated[int, typer.Option("--episodes", help="Episodes to sample for the episode pages.")] = 50,
           episode: Annotated[list[str] | None, typer.Option("--episode", help="Show this episode (repeatable; "
                                                             "replaces the sample).")] = None,
           seed: Annotated[int, typer.Option("--seed", help="Seed of the episode sample.")] = 0,
           thumb_width: Annotated[int, typer.Option("--thumb-width", help="Thumbnail width in pixels.")] = 160,
           ) -> None:
    """Write a static HTML report (overview, rejects, figures, episodes, samples) that opens from file://."""
    import time

    from navida_data.reports.site import ReportConfig, build_report

    t0 = time.perf_counter()
    res = build_report(dataset, out, ReportConfig(episodes=episodes, episode_ids=tuple(episode or ()), seed=seed,
                                                  thumb_width=thumb_width))
    console.print(kv_table(f"report → {out}", {
        "episode pages": res.episodes, "thumbnails": res.thumbnails, "files": res.files,
        "size": f"{res.bytes / 2**20:.2f} MiB", "time": f"{time.perf_counter() - t0:.1f} s",
        "open": (out / "index.html").resolve().as_uri()}))


def export_rerun(dataset: DatasetDir,
                 episode: Annotated[str, typer.Option("--episode", help="The trajectory to export (its episode_id).",
                                                      show_default=False)],
                 out: Annotated[Path, typer.Option("--out", "-o", help="The .rrd file to write.", show_default=False)],
                 ) -> None:
    """One episode as a Rerun recording: frames, 3D path, actions and chunks on a step timeline (viz extra)."""
    from navida_data.reports.site.rrd import export_rerun as run

    res = run(dataset, episode, out)
    console.print(kv_table(f"rerun → {out}", {"episode": res.episode_id, "steps": res.steps, "frames": res.frames,
                                             "chunks": res.chunks, "size": f"{res.bytes / 2**20:.2f} MiB",
                                             "view": f"rerun {out}"}))
