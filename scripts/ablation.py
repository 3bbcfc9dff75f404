"""The IDS ablation of docs/ablation.md, from the current code: ``make ablation`` runs this.

vln vs vln+ids at a scarce and a larger data size, N seeds each, plus the ``noised`` and ``mcq`` IDS
variants at the scarce size; each run trains, then evaluates in closed loop (``eval-nav``, the
release's early-stop rules) and on the IDS triplets (``eval-ids``), all on ``val_unseen``. Budgets:
every run takes the same optimiser steps; ``vln`` draws B VLN samples per step and ``vln+ids`` draws
the same B VLN samples plus B IDS triplets (``--batch-size 2B --ids-ratio 0.5``), so the two are
equal both in optimiser steps and in VLN samples seen (vln+ids sees twice the samples in all).

Runs whose metrics exist are not run again (an interrupted ablation goes on where it stopped).
The doc is written from the metrics files: means over seeds, and the paired 95% bootstrap interval
of each difference (vln+ids - vln, same seed and episodes), resampling seeds and episodes.

Usage: python scripts/ablation.py [--dataset nav-shards] [--out runs/ablation] [--streams 2] ...
"""

from __future__ import annotations

import argparse
import datetime as dt
import hashlib
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "navida_data"]
METRICS = ("success", "spl", "ndtw", "ne")


@dataclass(frozen=True)
class Run:
    episodes: int | None          # None: every training episode
    arm: str                      # vln, vln+ids, vln+ids_noised, vln+ids_mcq
    seed: int

    @property
    def name(self) -> str:
        size = "all" if self.episodes is None else f"e{self.episodes}"
        return f"{self.arm.replace('+', '_')}-{size}-s{self.seed}"


def runs(seeds: int, scarce: int) -> list[Run]:
    out = [Run(size, arm, s) for size in (scarce, None) for s in range(seeds) for arm in ("vln", "vln+ids")]
    out += [Run(scarce, arm, s) for s in range(seeds) for arm in ("vln+ids_noised", "vln+ids_mcq")]
    return out


def sh(args: list[str], log: Path) -> None:
    with open(log, "a") as f:
        f.write("$ " + " ".join(args) + "\n")
        f.flush()
        p = subprocess.run(["nice", "-n", "10", *args], stdout=f, stderr=subprocess.STDOUT, cwd=ROOT,
                           env={**os.environ, "NAVIDA_NO_PROGRESS": "1", "OMP_NUM_THREADS": "1"})
    if p.returncode:
        raise RuntimeError(f"{' '.join(args)} failed (exit {p.returncode}); see {log}")


def train_args(r: Run, a: argparse.Namespace, ck: Path) -> list[str]:
    args = [*CLI, "train", str(a.dataset), "--out", str(ck), "--seed", str(r.seed), "--steps", str(a.steps),
            "--patience", "0", "--eval-every", str(a.eval_every), "--checkpoint-every", str(a.steps)]
    if r.episodes is not None:
        args += ["--train-episodes", str(r.episodes)]
    if r.arm == "vln":
        return args + ["--objective", "vln", "--batch-size", str(a.batch)]
    ids = {"vln+ids": "ids", "vln+ids_noised": "ids_noised", "vln+ids_mcq": "ids_mcq"}[r.arm]
    return args + ["--objective", "vln+ids", "--batch-size", str(2 * a.batch), "--ids-ratio", "0.5",
                   "--ids-config", ids]


def do_run(r: Run, a: argparse.Namespace) -> str:
    ck = a.out / f"{r.name}.pt"
    nav, ids = a.out / f"{r.name}.nav.json", a.out / f"{r.name}.ids.json"
    log = a.out / f"{r.name}.log"
    t0 = time.monotonic()
    if not (nav.exists() and ids.exists()):
        sh(train_args(r, a, ck), log)
        sh([*CLI, "eval-nav", str(ck), str(a.dataset), "--release-early-stop", "--max-episodes", str(a.eval_episodes),
            "--predictions", str(a.out / f"{r.name}.nav.jsonl")], log)
        sh([*CLI, "eval-ids", str(ck), str(a.dataset), "--predictions", str(a.out / f"{r.name}.ids.jsonl")], log)
    return f"{r.name}: {time.monotonic() - t0:.0f} s"


def load(a: argparse.Namespace, r: Run) -> dict[str, object]:
    nav = json.loads((a.out / f"{r.name}.nav.json").read_text())
    ids = json.loads((a.out / f"{r.name}.ids.json").read_text())
    return {"nav": nav, "ids": ids}


def paired_interval(a_runs: list[dict], b_runs: list[dict], key: str, rng: np.random.Generator,
                    n: int = 10000) -> tuple[float, float, float]:
    """Mean of b - a (per seed, per episode), and its 95% bootstrap interval over seeds and episodes."""
    da = np.array([[e[key] for e in r["nav"]["per_episode"]] for r in a_runs], np.float64)
    db = np.array([[e[key] for e in r["nav"]["per_episode"]] for r in b_runs], np.float64)
    diff = db - da                                    # (seeds, episodes), paired by seed and episode
    s, e = diff.shape
    means = np.empty(n)
    for i in range(n):
        rows = rng.integers(s, size=s)
        cols = rng.integers(e, size=e)
        means[i] = diff[rows][:, cols].mean()
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(diff.mean()), float(lo), float(hi)


def ids_interval(a_runs: list[dict], b_runs: list[dict], rng: np.random.Generator,
                 n: int = 10000) -> tuple[float, float, float]:
    d = np.array([b["ids"]["ids_score"] - a["ids"]["ids_score"] for a, b in zip(a_runs, b_runs)])
    means = np.array([d[rng.integers(len(d), size=len(d))].mean() for _ in range(n)])
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(d.mean()), float(lo), float(hi)


def _fmt(vals: list[float], scale: float = 100.0, digits: int = 1) -> str:
    v = np.array(vals) * scale
    return f"{v.mean():.{digits}f} ± {v.std(ddof=1) if len(v) > 1 else 0.0:.{digits}f}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", type=Path, default=ROOT / "nav-shards")
    ap.add_argument("--pipeline", type=Path, default=ROOT / "pipelines" / "nav.toml")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "ablation")
    ap.add_argument("--doc", type=Path, default=ROOT / "docs" / "ablation.md")
    ap.add_argument("--streams", type=int, default=2)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--batch", type=int, default=16, help="VLN samples per step (vln+ids adds as many IDS)")
    ap.add_argument("--eval-every", type=int, default=100)
    ap.add_argument("--scarce", type=int, default=100, help="training episodes of the scarce size")
    ap.add_argument("--eval-episodes", type=int, default=100)
    a = ap.parse_args()
    t0 = time.monotonic()
    a.out.mkdir(parents=True, exist_ok=True)
    log = a.out / "setup.log"
    if not (a.dataset / "manifest.json").exists():
        sh([*CLI, "build", str(a.pipeline), "--out", str(a.dataset)], log)
    configs = json.loads((a.dataset / "manifest.json").read_text())["stages"]
    for variant in ("noised", "mcq"):
        if f"ids_{variant}" not in configs:
            sh([*CLI, "build-ids", str(a.dataset), "--variant", variant], log)
    todo = runs(a.seeds, a.scarce)
    with ThreadPoolExecutor(a.streams) as pool:
        for line in pool.map(lambda r: do_run(r, a), todo):
            print(line, flush=True)
    wall = time.monotonic() - t0
    write_doc(a, todo, wall)
    print(f"wrote {a.doc} ({wall:.0f} s)")


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True).stdout.strip()


def write_doc(a: argparse.Namespace, todo: list[Run], wall: float) -> None:
    rng = np.random.default_rng(0)
    res = {r: load(a, r) for r in todo}
    manifest = hashlib.sha256((a.dataset / "manifest.json").read_bytes()).hexdigest()[:16]
    commit = _git("rev-parse", "--short", "HEAD") + (" (with uncommitted changes)" if _git("status", "--porcelain",
                                                                                             "navida_data") else "")
    sizes = sorted({r.episodes for r in todo}, key=lambda x: (x is None, x))
    arms = ["vln", "vln+ids", "vln+ids_noised", "vln+ids_mcq"]
    lines = ["| train episodes | arm | seeds | SR % | SPL % | nDTW % | NE (m) | IDS score |", "|---|---|---|---|---|---|---|---|"]
    diffs = ["| train episodes | arm vs vln | SR diff (95% CI) | SPL diff | nDTW diff | IDS score diff | conclusive |",
             "|---|---|---|---|---|---|---|"]
    for size in sizes:
        label = "all" if size is None else str(size)
        base = [res[r] for r in todo if r.episodes == size and r.arm == "vln"]
        for arm in arms:
            got = [res[r] for r in todo if r.episodes == size and r.arm == arm]
            if not got:
                continue
            lines.append(f"| {label} | {arm} | {len(got)} | " + " | ".join(
                [_fmt([g["nav"]["success"] for g in got]), _fmt([g["nav"]["spl"] for g in got]),
                 _fmt([g["nav"]["ndtw"] for g in got]), _fmt([g["nav"]["ne"] for g in got], 1.0, 2),
                 _fmt([g["ids"]["ids_score"] for g in got], 1.0, 3)]) + " |")
            if arm == "vln":
                continue
            cells = []
            for key in ("success", "spl", "ndtw"):
                m, lo, hi = paired_interval(base, got, key, rng)
                cells.append((m, lo, hi))
            im, ilo, ihi = ids_interval(base, got, rng)
            sr = cells[0]
            conclusive = "yes: excludes 0" if sr[1] > 0 or sr[2] < 0 else (
                "yes: narrower than ±5" if (sr[2] - sr[1]) / 2 < 0.05 else "no")
            diffs.append(f"| {label} | {arm} | " + " | ".join(
                f"{100 * m:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}]" for m, lo, hi in cells)
                + f" | {im:+.3f} [{ilo:+.3f}, {ihi:+.3f}] | {conclusive} |")
    first = res[todo[0]]["nav"]
    load_avg = os.getloadavg()[0]
    text = DOC.format(
        date=f"{dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC", commit=commit, manifest=manifest, dataset=a.dataset.name,
        wall=f"{wall:,.0f} s ({wall / 60:.1f} min)", load=f"{load_avg:.1f}", seeds=a.seeds, steps=a.steps,
        batch=a.batch, batch2=2 * a.batch, scarce=a.scarce, episodes=int(first["episodes"]),
        streams=a.streams, eval_every=a.eval_every, seeds_1=a.seeds - 1, table="\n".join(lines), diffs="\n".join(diffs),
        cmd=" ".join(["python scripts/ablation.py", *sys.argv[1:]]))
    tmp = a.doc.with_name(a.doc.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(a.doc)


DOC = """# The IDS ablation, measured on the synthetic world

The paper's claim: adding IDS triplets (current view, goal view -> the action chunk between them) to
VLN training, in one shared action space, makes the navigation agent better, most of all when data is
scarce. This page measures that claim at small scale with the reference model of `navida_data.train`,
in closed loop in the synthetic world's unseen scenes. It is written by `make ablation`
(`{cmd}`) from the current code; do not edit it by hand.

- Made: {date}, commit {commit}, dataset `{dataset}` (manifest hash `{manifest}`).
- Wall time: {wall} for the whole run on this machine ({streams} runs at a time under `nice -n 10`; load
  average {load} at the end; the machine is shared, so the time depends on the others' load).

## Setting

- Data: `navida-data build pipelines/nav.toml` (1,200 episodes in 120 procedural scenes; every 10th
  scene is `val_unseen`). Two data sizes: the first {scarce} training episodes by id (scarce), and every
  training episode (all but the 20 held out for the validation loss).
- Arms: `vln` (L_VLN only, {batch} VLN samples per step) and `vln+ids` (L_VLN + L_IDS: the same {batch} VLN
  samples plus {batch} IDS triplets per step, `--batch-size {batch2} --ids-ratio 0.5`); at the scarce size
  also `vln+ids` with the `ids_noised` and `ids_mcq` variants (`navida-data build-ids --variant ...`).
  The IDS triplets come from the same training episodes (no extra trajectories).
- Budgets, stated both ways: every run takes {steps} optimiser steps (equal optimiser steps), and the
  `vln+ids` arms see exactly the VLN samples the `vln` arm sees (equal VLN samples seen: {steps} x {batch});
  `vln+ids` sees {batch} IDS triplets per step on top, so twice the samples in all and about twice the
  compute. Learning-rate warm-up then halving on plateaus of the validation loss (every {eval_every} steps);
  no early stopping (`--patience 0`), so each run takes its full budget; evaluation uses its best weights.
- Seeds 0..{seeds_1} per arm and size (weights and batches).
- Evaluation: `eval-nav --release-early-stop` on the first {episodes} `val_unseen` episodes (scenes never
  trained on), NaVIDA's evaluator rules (lenient reading, first 2 sub-actions executed, STOP after 25 steps
  with an unchanged distance to the goal or after 400 steps; 500-step limit), VLN-CE metrics (success
  radius 3.0 m; SPL against the shortest path under the environment's own rules); `eval-ids` on every
  `val_unseen` IDS triplet.

## Results

Means ± sample standard deviation over seeds (SR, SPL, nDTW in %, NE in metres, IDS score in [0, 1]).

{table}

Differences to `vln` at the same size (paired by seed and episode), with 95% bootstrap intervals
(10,000 resamples of seeds and of episodes). Conclusive means: the SR interval excludes 0, or it is
narrower than ±5 points.

{diffs}
"""

if __name__ == "__main__":
    main()
