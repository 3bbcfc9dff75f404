"""navida-data's command line: wiring of the commands, and the one-line error policy."""

from __future__ import annotations

import os
import sys

import typer

from navida_data import __version__
from navida_data.cli import export, ingest, report, site, stages, train

app = typer.Typer(name="navida-data", help="Build NaVIDA's HPAC-chunked IDS and VLN training data.",
                  no_args_is_help=True, pretty_exceptions_enable=False, add_completion=False)
app.add_typer(ingest.app, name="ingest")
app.add_typer(export.app, name="export")
app.command("chunk", epilog="Example: navida-data chunk data/synth --p 0.7 --n 3 --seed 0")(stages.chunk)
app.command("build-ids", epilog="Example: navida-data build-ids data/synth --embed-images")(stages.build_ids)
app.command("build-vln", epilog="Example: navida-data build-vln data/synth --history 8")(stages.build_vln)
app.command("build", epilog="Example: navida-data build pipelines/synthetic.toml --out shards")(stages.build)
app.command("stats", epilog="Example: navida-data stats shards --plot stats.png")(report.stats)
app.command("validate", epilog="Example: navida-data validate shards")(report.validate)
app.command("inspect", epilog="Example: navida-data inspect shards --sample synth-s0-000000:ids:00:000 "
            "--out sample.png")(report.inspect)
app.command("report", epilog="Example: navida-data report shards --out report")(site.report)
app.command("schemas", epilog="Example: navida-data schemas --out schemas")(report.schemas)
app.command("train", epilog="Example: navida-data train shards --objective vln+ids --steps 200 "
            "--out runs/ck.pt")(train.train)
app.command("eval-nav", epilog="Example: navida-data eval-nav runs/ck.pt shards --split val_unseen")(train.eval_nav)
app.command("eval-ids", epilog="Example: navida-data eval-ids runs/ck.pt shards --split val_unseen")(train.eval_ids)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"navida-data {__version__}")
        raise typer.Exit()


@app.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="Print the version and exit.")) -> None:
    """Build NaVIDA's HPAC-chunked IDS and VLN training data."""


def main() -> None:
    """Entry point: a NavidaError (or an OS error such as a full disk) is one line on stderr and
    exit 1; usage errors are Typer's. ``NAVIDA_DEBUG=1`` shows the traceback."""
    from navida_data.errors import NavidaError

    try:
        app()
    except (NavidaError, OSError) as e:
        if os.environ.get("NAVIDA_DEBUG"):
            raise
        print(f"navida-data: error: {e}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        print("navida-data: interrupted; run the same command again to resume", file=sys.stderr)
        sys.exit(130)
