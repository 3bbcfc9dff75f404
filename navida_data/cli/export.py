"""``export``: a dataset or an episode in other tools' formats."""

from __future__ import annotations

import typer

from navida_data.cli import site

app = typer.Typer(help="Export a dataset or an episode in other tools' formats.", no_args_is_help=True)
app.command("rerun", epilog="Example: navida-data export rerun shards --episode synth-s0-000000 "
            "--out ep.rrd")(site.export_rerun)
