"""Options shared by several commands, declared once."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

DatasetDir = Annotated[Path, typer.Argument(help="Dataset directory (made by `ingest`).", show_default=False)]
OutDir = Annotated[Path, typer.Option("--out", "-o", help="Dataset directory to write.", show_default=False)]
Workers = Annotated[int, typer.Option("--workers", "-j", help="Parallel jobs (0: one per core, or every CPU "
                                      "of the Ray cluster).")]
EngineName = Annotated[str, typer.Option("--engine", help="Where jobs run: local (process pool) or ray "
                                         "(a local Ray, or the cluster at RAY_ADDRESS).")]
Seed = Annotated[int, typer.Option("--seed", help="Seed; the same seed gives byte-identical shards.")]
EmbedImages = Annotated[bool, typer.Option("--embed-images", help="Embed the images (Hugging Face Image) "
                                           "instead of (episode_id, step) references.")]
Overwrite = Annotated[bool, typer.Option("--overwrite", help="Replace a dataset already in --out.")]
JsonOut = Annotated[bool, typer.Option("--json", help="Print the summary as one JSON object on stdout (counts, "
                                      "output paths, seconds) for scripts; the tables go to stderr.")]
