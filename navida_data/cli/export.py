"""``export``: a dataset in the formats trainers read (``navida-jsonl``, ``messages``), and one episode as a
Rerun recording (``rerun``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from navida_data.cli import site
from navida_data.cli.help import Command, Group
from navida_data.cli.options import DatasetDir
from navida_data.cli.render import console, kv_table

app = typer.Typer(help="Export a dataset in the formats trainers read, or one episode to Rerun.", no_args_is_help=True,
                  cls=Group)

ExportOut = Annotated[Path, typer.Option("--out", "-o", help="Export directory to write (new or empty).",
                                         show_default=False)]
Configs = Annotated[str, typer.Option("--configs", help="Sample configs to export, in order, comma-separated.")]
Relative = Annotated[bool, typer.Option("--relative-paths", help="Image paths relative to --out (default: absolute).")]
ReplaceExport = Annotated[bool, typer.Option("--overwrite", help="Replace an earlier export in --out.")]


def _run(kind: str, dataset: Path, out: Path, configs: str, relative: bool, overwrite: bool) -> None:
    from navida_data.export import ExportConfig, export_messages, export_navida_jsonl

    cfg = ExportConfig(tuple(c.strip() for c in configs.split(",") if c.strip()), relative, overwrite)
    fn = export_navida_jsonl if kind == "navida-jsonl" else export_messages
    res = fn(dataset, out, cfg)
    console.print(kv_table(f"export {kind} → {out}", {**{f"{c} records": n for c, n in res["records"].items()},
                                                      "images written": res["images"],
                                                      "file": str(out / res["file"])}))


@app.command("navida-jsonl", cls=Command, epilog="Example: navida-data export navida-jsonl shards --out export/navida")
def navida_jsonl(dataset: DatasetDir, out: ExportOut, configs: Configs = "vln,ids", relative_paths: Relative = False,
                 overwrite: ReplaceExport = False) -> None:
    """The JSONL records NaVIDA's training script reads, with their images (each frame once)."""
    _run("navida-jsonl", dataset, out, configs, relative_paths, overwrite)


@app.command("messages", cls=Command, epilog="Example: navida-data export messages shards --out export/messages")
def messages(dataset: DatasetDir, out: ExportOut, configs: Configs = "vln,ids", relative_paths: Relative = False,
             overwrite: ReplaceExport = False) -> None:
    """Qwen2.5-VL chat messages as NaVIDA assembles them at training time, JSONL plus images."""
    _run("messages", dataset, out, configs, relative_paths, overwrite)


app.command("rerun", cls=Command, epilog="Example: navida-data export rerun shards --episode synth-s0-000000 "
            "--out ep.rrd")(site.export_rerun)
