"""Aggregate the ablation runs of scripts/ablation.sh into the markdown table of docs/ablation.md.

Usage: python scripts/ablation_table.py runs/ablation
Reads RUN.pt.val_unseen.nav.json and RUN.pt.val_unseen.ids.json for every run RUN = OBJ-eN-sS and
prints, per (episodes, objective), the mean and the sample standard deviation over seeds.
"""

from __future__ import annotations

import json
import re
import statistics
import sys
from pathlib import Path

NAME = re.compile(r"(?P<obj>vln(?:_ids)?)-e(?P<episodes>\d+)-s(?P<seed>\d+)\.pt\.val_unseen\.nav\.json")
COLUMNS = (("SR", "nav", "success", 100), ("OSR", "nav", "oracle_success", 100), ("SPL", "nav", "spl", 100),
           ("nDTW", "nav", "ndtw", 100), ("NE (m)", "nav", "ne", 1), ("steps", "nav", "steps", 1),
           ("IDS score", "ids", "ids_score", 1), ("unparseable %", "ids", "unparseable", 100))


def main(out: Path) -> None:
    groups: dict[tuple[int, str], list[dict[str, dict[str, float]]]] = {}
    for p in sorted(out.glob("*.nav.json")):
        m = NAME.fullmatch(p.name)
        if not m:
            continue
        ids = p.with_name(p.name.replace(".nav.json", ".ids.json"))
        if not ids.exists():
            continue
        run = {"nav": json.loads(p.read_text()), "ids": json.loads(ids.read_text())}
        groups.setdefault((int(m["episodes"]), m["obj"].replace("_", "+")), []).append(run)
    head = "| train episodes | objective | seeds | " + " | ".join(c[0] for c in COLUMNS) + " |"
    print(head)
    print("|" + "---|" * (3 + len(COLUMNS)))
    for (episodes, obj), runs in sorted(groups.items()):
        cells = []
        for _, kind, key, scale in COLUMNS:
            vals = [r[kind][key] * scale for r in runs]
            sd = statistics.stdev(vals) if len(vals) > 1 else 0.0
            digits = 3 if key == "ids_score" else 2 if scale == 1 else 1
            cells.append(f"{statistics.mean(vals):.{digits}f} ± {sd:.{digits}f}")
        print(f"| {episodes} | {obj} | {len(runs)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "runs/ablation"))
