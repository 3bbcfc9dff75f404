"""``navida-data ingest <source>``: one subcommand per input format.

A subcommand's own options are its source's, declared once on the source's config dataclass
(:mod:`navida_data.sources.options`; the image checks ``--max-pixels`` / ``--verify-images`` of the
sources with image files among them) and turned into typer options by :func:`command`, which builds
the source by keyword through :mod:`navida_data.sources.registry`. Ingest's own options, which
every subcommand has (``--strict``, ``--max-reject-fraction``, ``--shard-episodes``, ``--shard-rows``,
``--shard-bytes``, ``--shard-row-group-bytes``), are derived the same way from
:class:`~navida_data.stages.ingest.IngestConfig` (and its :class:`~navida_data.storage.shards.WriterConfig`),
declared once there for the pipeline file too. The others every subcommand shares (``--out``,
``--workers``, ``--engine``, ``--overwrite``, ``--json``) are declared in :data:`COMMON`; the
subcommand receives them as one :class:`Common`.

``ingest NAME`` imports source NAME's module only (and ``ingest --help`` none): :func:`lazy_app` lists the
subcommands from :data:`SUBCOMMANDS` and builds one when it runs; ``app`` has them all built.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from navida_data.cli.help import Command, LazyGroup, Loader, typer_command
from navida_data.cli.options import EngineName, JsonOut, OutDir, Overwrite, Workers
from navida_data.sources import registry
from navida_data.sources.options import cli_parameters, cli_values, make_config
from navida_data.words import plural

if TYPE_CHECKING:
    from navida_data.engine import EngineLike
    from navida_data.sources.base import Source
    from navida_data.sources.mcap.source import LogPlan
    from navida_data.stages.ingest import IngestConfig, IngestResult
    from navida_data.storage.model import StageEntry


@dataclass(frozen=True)
class Common:
    """The options shared by every ``ingest`` subcommand (the source's own come from its config)."""

    out: Path
    workers: int = 0
    engine: str = "local"
    overwrite: bool = False
    json: bool = False
    summary: dict[str, Any] = field(default_factory=dict, compare=False)
    """Filled by :meth:`run` with the ingest's ``--json`` summary."""

    def run(self, source: Source, cfg: IngestConfig) -> IngestResult | None:
        from navida_data.engine import EngineConfig

        return run_and_report(source, self.out, cfg, self.overwrite, EngineConfig(self.engine, self.workers),
                              self.summary)


COMMON: dict[str, Any] = {
    "out": OutDir, "workers": Workers, "engine": EngineName, "overwrite": Overwrite, "json": JsonOut,
}
"""Annotation of each shared option that is not ingest's config (the defaults are :class:`Common`'s)."""

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "synthetic": ("Render episodes in the embedded synthetic world (procedural floor plans, raycast RGB).",
                  "Example: navida-data ingest synthetic --episodes 200 --seed 0 --out data/synth"),
    "navida": ("Ingest NaVIDA's release layout (JSONL annotations + per-video frame folders).",
               "Example: navida-data ingest navida --annotations r2r.jsonl --images images/r2r --out data/r2r "
               "--dataset-name r2r"),
    "streamvln": ("Ingest StreamVLN's layout (the -1 placeholder, STOP appended, one sample per instruction).",
                  "Example: navida-data ingest streamvln --annotations annotations.json "
                  "--root data/trajectory_data/R2R --out data/streamvln-r2r"),
    "vlnce": ("Ingest VLN-CE episodes and ground truth; poses from the start pose rolled out through the actions.",
              "Example: navida-data ingest vlnce --episodes val_seen.json.gz --gt val_seen_gt.json.gz "
              "--out data/r2r-val-seen"),
    "mcap": ("Ingest robot logs: poses discretised into VLN-CE actions, the camera image nearest each step.",
             "Example: navida-data ingest mcap robot.mcap --out data/robot --instruction 'Go to the kitchen.'"),
}
"""``ingest NAME``: (help, epilog), in help order; the options are the source's (its config
dataclass, :mod:`navida_data.sources.options`) and :data:`COMMON`."""


def function(kind: str) -> Callable[..., None]:
    """The function of ``ingest KIND``: its source's options (from the config dataclass) and the shared ones
    as parameters; it builds the source by keyword through the registry and runs the ingest."""
    from navida_data.stages.ingest import IngestConfig

    cls = registry.config_class(kind)
    defaults = {f.name: f.default for f in fields(Common)}
    own, ingest = cli_parameters(cls), cli_parameters(IngestConfig)
    clash = {p.name for p in own} & (set(COMMON) | {p.name for p in ingest})
    assert not clash, f"ingest {kind}: {clash} are shared options"
    shared = [inspect.Parameter(n, inspect.Parameter.KEYWORD_ONLY, annotation=COMMON[n],
                                default=inspect.Parameter.empty if n == "out" else defaults[n]) for n in COMMON]
    required = [p for p in own if p.default is inspect.Parameter.empty]
    optional = [p for p in own if p.default is not inspect.Parameter.empty]

    def wrapper(**kw: Any) -> None:
        from navida_data.cli.render import json_summary

        common = Common(**{n: kw.pop(n) for n in COMMON})
        with json_summary(common.json, common.summary):
            cfg = make_config(IngestConfig, cli_values(IngestConfig, kw))
            src = registry.make(kind, cli_values(cls, kw))
            plans = getattr(src, "log_plans", None)
            if plans is not None:  # robot logs: the topics and clock each log is read with, before the work
                print_plans(plans())
            common.run(src, cfg)

    params = required + shared[:1] + optional + shared[1:3] + ingest + shared[3:]
    wrapper.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]
    wrapper.__annotations__ = {p.name: p.annotation for p in params}
    wrapper.__doc__ = SUBCOMMANDS[kind][0]
    wrapper.__name__ = kind
    return wrapper


def command(app: typer.Typer, kind: str) -> None:
    """Register ``ingest KIND`` on ``app``."""
    app.command(kind, epilog=SUBCOMMANDS[kind][1], cls=Command)(function(kind))


class Subcommands(LazyGroup):
    """``ingest``'s group: every subcommand listed from :data:`SUBCOMMANDS`, its source imported when it runs."""

    def lazy_commands(self) -> dict[str, tuple[str | Callable[[], str], Loader]]:
        return {kind: (help_, partial(typer_command, partial(command, kind=kind)))
                for kind, (help_, _) in SUBCOMMANDS.items()}


def lazy_app(kinds: tuple[str, ...] = ()) -> typer.Typer:
    """The ``ingest`` group with subcommands ``kinds`` built, the others listed (built when they run)."""
    app = typer.Typer(help="Turn trajectories into a dataset directory (trajectories + frames).",
                      no_args_is_help=True, cls=Subcommands)
    for kind in kinds:
        command(app, kind)
    return app


def __getattr__(name: str) -> Any:
    if name == "app":  # every subcommand built, for tests and :func:`navida_data.cli.main.build_app`
        return lazy_app(tuple(SUBCOMMANDS))
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def run_and_report(source: Source, out: Path, cfg: IngestConfig, overwrite: bool,
                   engine: EngineLike = None, summary: dict[str, Any] | None = None) -> IngestResult | None:
    """Run the ingest and print its summary tables, also when too many episodes were rejected;
    ``summary`` gets its ``--json`` summary."""
    from navida_data.stages.ingest import ingest_stage

    def show(_: str, entry: StageEntry, resumed: int) -> None:
        if summary is not None:
            from navida_data.cli.render import stage_json

            summary.update(stage_json("ingest", entry, out, resumed))
        print_ingest(entry, out, resumed)

    return ingest_stage(source, out, cfg, overwrite, engine, on_stage=show)


def frames_line(counts: dict[str, Any]) -> str | None:
    """How many annotated episodes came with frames, when some did not: of the input episodes the
    filters kept (``--min-actions``, ``--languages``...), those ingested with frames, and those whose
    frames this release does not have (``annotated_with_frames`` counts kept episodes whose
    trajectory has frames; an episode rejected for another reason is in neither)."""
    from navida_data.stages.ingest import FILTERED

    kinds = counts.get("rejects_by_kind") or {}
    with_frames = int(counts.get("annotated_with_frames") or 0)
    absent = kinds.get("frames_not_released", 0) + kinds.get("missing_frames", 0)
    considered = counts["input_episodes"] - sum(kinds.get(k, 0) for k in FILTERED)
    if not (with_frames or absent) or with_frames >= considered:
        return None
    return (f"{with_frames:,} of the {plural(considered, 'annotated episode')} the filters kept were ingested "
            f"with frames; {absent:,} {'has' if absent == 1 else 'have'} no frames in this input")


def print_ingest(stage: StageEntry, out: Path, resumed: int = 0) -> None:
    from navida_data.cli.render import console, kv_table

    counts = stage["counts"]
    order = ("input_episodes", "ingested", "rejected", "trajectories", "frames", "annotated_with_frames",
             "trajectories_without_frames")
    rows = {k: counts[k] for k in order if k in counts}
    rows.update({k: v for k, v in counts.items() if k not in rows and k not in ("rejects_by_kind", "by_input")})
    rows["shards"] = stage["num_shards"]
    if resumed:
        rows["shards resumed"] = resumed
    console.print(kv_table(f"ingest → {out}", rows))
    line = frames_line(counts)
    if line:
        console.print(line)
    for name, c in (counts.get("by_input") or {}).items():
        console.print(kv_table(f"input {name}", c))
    kinds = counts.get("rejects_by_kind") or {}
    if kinds:
        console.print(kv_table(f"rejected input episodes by reason (details in {out / 'rejects.jsonl'})", kinds))


def print_plans(plans: list[LogPlan]) -> None:
    """The topics and clock each log was read with, and any damage found in it (one line each)."""
    from navida_data.cli.render import console

    for p in plans:
        console.print(f"{p.log}: poses from {p.pose_topic} ({p.pose_kind}), images from "
                      f"{p.image_topic or 'nowhere (no image topic: no frames)'}, {p.clock} clock, "
                      f"{plural(p.messages, 'message')}, {plural(p.episodes, 'episode')}", soft_wrap=True, markup=False)
        for note in p.notes:
            console.print(f"{p.log}: {note}", soft_wrap=True, markup=False)
        for prob in p.problems:
            console.print(f"{p.log}: {prob.message}", soft_wrap=True, markup=False, style="yellow")

