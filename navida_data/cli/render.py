"""Rich tables for stage summaries."""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from navida_data.storage import layout

console = Console()
BAR_WIDTH = 30


def bar(value: float, total: float) -> str:
    n = int(round(BAR_WIDTH * value / total)) if total else 0
    return "█" * n


def kv_table(title: str, rows: Mapping[str, Any]) -> Table:
    t = Table(title=title, title_justify="left")
    t.add_column("")
    t.add_column("value", justify="right")
    for k, v in rows.items():
        t.add_row(str(k), f"{v:,}" if isinstance(v, int) else str(v))
    return t


def hist_table(title: str, hist: Mapping[str, int], key: str = "value") -> Table:
    total = sum(hist.values())
    t = Table(title=title, title_justify="left")
    t.add_column(key, justify="right")
    t.add_column("count", justify="right")
    t.add_column("%", justify="right")
    t.add_column("", style="cyan")
    for k, v in hist.items():
        t.add_row(str(k), f"{v:,}", f"{100 * v / total:.1f}" if total else "-", bar(v, max(hist.values())))
    return t


def stage_summary(title: str, entry: Mapping[str, Any]) -> None:
    rows = dict(entry.get("counts", {}))
    shards = {layout.shard_of(Path(f["path"])) for fs in entry.get("files", {}).values() for f in fs}
    resumed = int(entry.get("resumed_shards", 0))
    rows["shards written"] = len(shards) - resumed
    if resumed:
        rows["shards resumed"] = resumed
    console.print(kv_table(title, rows))


def stage_json(stage: str, entry: Mapping[str, Any], root: Path, resumed: int = 0) -> dict[str, Any]:
    """A stage's summary for ``--json``: whether it is complete, its counts, the files it wrote
    (paths under ``root``, per table) and the shards written and resumed."""
    files = entry.get("files", {})
    shards = {layout.shard_of(Path(f["path"])) for fs in files.values() for f in fs}
    out: dict[str, Any] = {"stage": stage, "dataset": str(root), "complete": bool(entry.get("complete")),
                           "counts": dict(entry.get("counts", {})),
                           "outputs": {t: [str(root / f["path"]) for f in fs] for t, fs in files.items()},
                           "shards_written": len(shards) - resumed, "shards_resumed": resumed}
    if stage == "ingest":
        out["outputs"]["rejects"] = [str(root / layout.REJECTS)]
    if entry.get("incomplete_reason"):
        out["incomplete_reason"] = entry["incomplete_reason"]
    return out


@contextmanager
def json_summary(enabled: bool, summary: dict[str, Any]) -> Iterator[dict[str, Any]]:
    """With ``enabled`` (``--json``): the tables go to stderr while the command runs, and ``summary``
    (filled in by the command) is printed on stdout as one JSON object with ``seconds``, also when
    the command fails after filling it (e.g. an ingest over the reject limit), before the error."""
    if not enabled:
        yield summary
        return
    start = time.perf_counter()
    before = None if console.file is sys.stdout else console.file  # None: rich's own (the stdout of the moment)
    console.file = sys.stderr
    try:
        yield summary
    finally:
        console.file = before  # type: ignore[assignment]
        if summary:
            summary["seconds"] = round(time.perf_counter() - start, 3)
            sys.stdout.write(json.dumps(summary) + "\n")
            sys.stdout.flush()
