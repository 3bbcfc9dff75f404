"""The IDS ablation of docs/ablation.md, from the current code: ``make ablation`` runs this.

vln vs vln+ids at a scarce and a larger data size, N seeds each, plus the ``noised`` and ``mcq`` IDS
variants at the scarce size; each run trains, then evaluates in closed loop (``eval-nav``, the
release's early-stop rules) and on the IDS triplets (``eval-ids``), all on ``val_unseen``. Budgets:
every run takes the same optimiser steps; ``vln`` draws B VLN samples per step and ``vln+ids`` draws
the same B VLN samples plus B IDS triplets (``--batch-size 2B --ids-ratio 0.5``), so the two are
equal both in optimiser steps and in VLN samples seen (vln+ids sees twice the samples in all).

Runs whose metrics exist are not run again (an interrupted ablation goes on where it stopped; the
wall time of every invocation is added up in OUT/timing.json). The doc is written from the metrics
files: means over seeds, and the paired 95% bootstrap interval of each difference (vln+ids - vln,
same seed and episodes / triplets), resampling seeds and episodes. With runs missing (``--doc-only``
on an unfinished ablation) the doc says so and lists only what finished.

Usage: python scripts/ablation.py [--dataset nav-shards] [--out runs/ablation] [--streams 2] ...
       python scripts/ablation.py --quick        # a tiny build, 2 seeds, a few steps: minutes, checks the chain
       python scripts/ablation.py --doc-only     # the doc from the metrics there (no training)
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
import tomllib
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "navida_data"]
ARMS = ("vln", "vln+ids", "vln+ids_noised", "vln+ids_mcq")
RESAMPLES = 10000
GOALS = (("success", "SR", 0.40, 100, 1), ("ndtw", "nDTW", 0.60, 100, 1), ("ids_score", "IDS score", 0.5, 1, 3))
"""The issue's goals for the reference model: (metric, label, at least, scale, digits); and training <= 30 min."""
GOAL_TRAIN_MIN = 30.0
REFERENCE_ARGS: tuple[str, ...] = (
    "--targets", "canonical", "--ids-pair", "--ids-corr", "--schedule", "cosine", "--patience", "0",
    "--batch-size", "48", "--ids-ratio", "0.667", "--val-ids", "--holdout", "100", "--eval-every", "250",
    "--threads", "2")
"""Options of the reference model's ``navida-data train`` beyond its defaults (the ablation's runs keep the
defaults: the comparison is between objectives, at equal settings). Canonical targets, the pair CNN and the
cost volume carry the IDS score (0.18 -> 0.29 -> 0.5); a half-cosine learning rate with no early stopping
trains to the last step (the plateau rule had halved it 7 times by step 4,700 on 3,580 episodes); 16 VLN
samples and 32 IDS triplets a step (the IDS score follows the triplets seen in all, SR the VLN samples:
docs/training.md, runs x3t, x3b, x3d; the attention instruction encoder, 15% faster a step, lost 10 points of SR:
run x3e); the validation loss of 100 held-out episodes, VLN and IDS (``--val-ids``), picks
the best weights; 2 threads, the machine's cores."""

HALF_WIDTH = 0.05          # conclusive when the SR interval excludes 0, or is narrower than +-5 points

# --quick: a tiny build (24 episodes in 6 scenes, 8 of them val_unseen), 2 seeds, 30 steps, 4 eval episodes
QUICK = {"seeds": 2, "scarce_seeds": 2, "variant_seeds": 2, "reference_steps": 30, "reference_episodes": 4,
         "steps": 30, "batch": 4,
         "eval_every": 10, "scarce": 6, "eval_episodes": 4, "holdout": 2, "max_steps": 120}
QUICK_INGEST = {"episodes": 24, "episodes_per_scene": 4, "val_every": 3, "shards": {"max_episodes": 4}}
# the full ablation: 16 seeds for vln vs vln+ids at the scarce size, 12 at all data (the seeds' spread, not the
# episodes', sets the width of the SR interval: +-6 points at 5 seeds and 300 steps; at 500 steps +-6.1 at 7 seeds
# and +-5.25 at 12 seeds at the scarce size, where the arms' spread is largest), 5 for each variant, every
# val_unseen episode of pipelines/nav.toml (120);
# the reference model 8,200 steps (~0.19 s a step at 2 threads here, trained alone: the 30 minutes of the goal,
# the frame cache's decoding included), scored on the first 800 val_unseen episodes of its build (nav-xl.toml's 800)
FULL = {"seeds": 12, "scarce_seeds": 16, "variant_seeds": 5, "reference_steps": 8200, "reference_episodes": 800,
        "steps": 500, "batch": 16, "eval_every": 100, "scarce": 100, "eval_episodes": 120, "holdout": 20,
        "max_steps": 500}


@dataclass(frozen=True)
class Run:
    episodes: int | None          # None: every training episode
    arm: str                      # vln, vln+ids, vln+ids_noised, vln+ids_mcq
    seed: int

    @property
    def name(self) -> str:
        size = "all" if self.episodes is None else f"e{self.episodes}"
        return f"{self.arm.replace('+', '_')}-{size}-s{self.seed}"


def runs(seeds: int, scarce: int, variant_seeds: int | None = None, scarce_seeds: int | None = None) -> list[Run]:
    """Every run of the ablation, in the order they are started (the main comparison first): ``scarce_seeds``
    (default ``seeds``) seeds of vln and vln+ids at the scarce size, ``seeds`` at all data, ``variant_seeds``
    (default ``seeds``) of each variant at the scarce size."""
    n_scarce = seeds if scarce_seeds is None else scarce_seeds
    out = [Run(size, arm, s) for size, n in ((scarce, n_scarce), (None, seeds)) for s in range(n)
           for arm in ("vln", "vln+ids")]
    out += [Run(scarce, arm, s) for s in range(seeds if variant_seeds is None else variant_seeds)
            for arm in ("vln+ids_noised", "vln+ids_mcq")]
    return out


def sh(args: list[str], log: Path) -> float:
    """Run a command (logged to ``log``) under ``nice -n 10``; returns its CPU seconds (user + system)."""
    with open(log, "a") as f:
        f.write("$ " + " ".join(args) + "\n")
        f.flush()
        p = subprocess.Popen(["nice", "-n", "10", *args], stdout=f, stderr=subprocess.STDOUT, cwd=ROOT,
                             env={**os.environ, "NAVIDA_NO_PROGRESS": "1", "OMP_NUM_THREADS": "1"})
        _, status, usage = os.wait4(p.pid, 0)
        p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode:
        raise RuntimeError(f"{' '.join(args)} failed (exit {p.returncode}); see {log}")
    return usage.ru_utime + usage.ru_stime


def train_args(r: Run, a: argparse.Namespace) -> list[str]:
    """The ``navida-data train`` options of run ``r`` (after the dataset and ``--out``)."""
    args = ["--seed", str(r.seed), "--steps", str(a.steps),
            "--patience", "0", "--eval-every", str(a.eval_every), "--checkpoint-every", str(a.eval_every),
            "--holdout", str(a.holdout)]
    if r.episodes is not None:
        args += ["--train-episodes", str(r.episodes)]
    if r.arm == "vln":
        return args + ["--objective", "vln", "--batch-size", str(a.batch)]
    ids = {"vln+ids": "ids", "vln+ids_noised": "ids_noised", "vln+ids_mcq": "ids_mcq"}[r.arm]
    return args + ["--objective", "vln+ids", "--batch-size", str(2 * a.batch), "--ids-ratio", "0.5",
                   "--ids-config", ids]


def done(out: Path, r: Run) -> bool:
    return (out / f"{r.name}.nav.json").exists() and (out / f"{r.name}.ids.json").exists()


def train_and_score(name: str, a: argparse.Namespace, dataset: Path, train: list[str], nav: list[str],
                    episodes: int | None = None) -> str:
    """Train ``OUT/NAME.pt`` (``train``: the options after the checkpoint), score it with ``eval-nav`` (``nav``: its
    options; the first ``episodes`` val_unseen episodes, default ``--eval-episodes``) and ``eval-ids``, and record
    the wall and CPU seconds of each part in ``OUT/NAME.time.json``; a line for the log (``FAILED`` when a
    command failed: the other runs go on, main reports it and exits non-zero)."""
    ck, log = a.out / f"{name}.pt", a.out / f"{name}.log"
    t0 = time.monotonic()
    try:
        cpu = {"train": sh([*CLI, "train", str(dataset), "--out", str(ck), *train], log)}
        t1 = time.monotonic()
        n = a.eval_episodes if episodes is None else episodes
        cpu["eval_nav"] = sh([*CLI, "eval-nav", str(ck), str(dataset), "--release-early-stop", "--max-episodes",
                              str(n), "--max-steps", str(a.max_steps), *nav, "--predictions",
                              str(a.out / f"{name}.nav.jsonl")], log)
        t2 = time.monotonic()
        # eval-ids last: its metrics file marks the run done
        cpu["eval_ids"] = sh([*CLI, "eval-ids", str(ck), str(dataset), "--predictions",
                              str(a.out / f"{name}.ids.jsonl")], log)
        t3 = time.monotonic()
    except RuntimeError as e:
        return f"{name}: FAILED: {e}"
    times = {"train": t1 - t0, "eval_nav": t2 - t1, "eval_ids": t3 - t2, "load": os.getloadavg()[0], "cpu": cpu}
    (a.out / f"{name}.time.json").write_text(json.dumps(times) + "\n")
    return (f"{name}: {t3 - t0:.0f} s (train {t1 - t0:.0f}, eval-nav {t2 - t1:.0f}, eval-ids {t3 - t2:.0f}); "
            f"{sum(cpu.values()):.0f} CPU s")


def do_run(r: Run, a: argparse.Namespace) -> str:
    if done(a.out, r):
        return f"{r.name}: done before"
    return train_and_score(r.name, a, a.dataset, train_args(r, a), [])


def reference_done(out: Path) -> bool:
    return all((out / f"reference.{ext}").exists() for ext in ("nav.json", "ids.json", "pt.train.json", "time.json"))


def do_reference(a: argparse.Namespace) -> str:
    """The reference model: ``navida-data train`` with its defaults (vln+ids) and :data:`REFERENCE_ARGS` on
    every training episode of ``--reference-dataset``, ``--reference-steps`` steps; scored with the baselines
    on the first ``--reference-episodes`` val_unseen episodes (``eval-nav --baselines``) and on every
    val_unseen triplet (``eval-ids``)."""
    if reference_done(a.out):
        return "reference: done before"
    return train_and_score("reference", a, a.reference_dataset, ["--steps", str(a.reference_steps), *REFERENCE_ARGS],
                           ["--baselines"], a.reference_episodes)


def _schedule(args: Sequence[str]) -> str:
    """How ``navida-data train ARGS`` sets its learning rate and when it stops, in words."""
    if "cosine" in args:
        return "the learning rate decaying along a half cosine to zero at the last step, no early stopping"
    return "learning-rate halving on plateaus, early stopping"


def _per_step(args: Sequence[str]) -> str:
    """The VLN samples and IDS triplets of a ``vln+ids`` step of ``navida-data train ARGS`` (its ``--batch-size``
    and ``--ids-ratio``, else the defaults), split as the trainer splits it (:meth:`TrainConfig.counts`)."""
    from navida_data.train.config import TrainConfig  # no torch: the CLI's own config

    args = list(args)
    ratio = float(args[args.index("--ids-ratio") + 1]) if "--ids-ratio" in args else TrainConfig.ids_ratio
    batch = int(args[args.index("--batch-size") + 1]) if "--batch-size" in args else TrainConfig.batch_size
    counts = TrainConfig(batch_size=batch, ids_ratio=ratio).counts()
    return f"{counts['vln']} VLN samples + {counts['ids']} IDS triplets"


def reference_section(out: Path, reference_steps: int, dataset: Path | None = None) -> str:
    """The reference model's figures against the issue's goals (empty until its run has finished)."""
    opts = " ".join(REFERENCE_ARGS)
    command = f"navida-data train{' ' + opts if opts else ''}"
    if not reference_done(out) or not (out / "reference.time.json").exists():
        return REFERENCE_MISSING.format(steps=reference_steps, command=command)
    nav = json.loads((out / "reference.nav.json").read_text())
    ids = json.loads((out / "reference.ids.json").read_text())
    tr = json.loads((out / "reference.pt.train.json").read_text())
    tm = json.loads((out / "reference.time.json").read_text())
    policies = {"model (vln+ids)": nav, **nav.get("baselines", {})}
    rows = ["| policy | SR % | OSR % | SPL % | nDTW % | NE (m) | steps | collisions/ep |",
            "|---|---|---|---|---|---|---|---|"]
    for name, m in policies.items():
        rows.append(f"| {name} | {100 * m['success']:.1f} | {100 * m['oracle_success']:.1f} | {100 * m['spl']:.1f} | "
                    f"{100 * m['ndtw']:.1f} | {m['ne']:.2f} | {m['steps']:.1f} | {m.get('collisions', 0.0):.1f} |")
    got = {"success": nav["success"], "ndtw": nav["ndtw"], "ids_score": ids["ids_score"]}
    goals = ["| goal | measured | met |", "|---|---|---|"]
    for key, label, least, scale, digits in GOALS:
        where = f" ({int(nav['episodes'])} episodes)" if key != "ids_score" else f" ({int(ids['samples'])} triplets)"
        goals.append(f"| {label} >= {scale * least:g} | {scale * got[key]:.{digits}f}{where} | "
                     f"{'yes' if got[key] >= least else 'NO'} |")
    train_min = tm["train"] / 60
    goals.append(f"| training <= {GOAL_TRAIN_MIN:g} min on this machine | {train_min:.1f} min (the whole `train` "
                 f"command) | {'yes' if train_min <= GOAL_TRAIN_MIN else 'NO'} |")
    best = (f"best validation loss {tr['best_val_loss']:.4f} at step {tr['best_step']}" if tr.get("best_step")
            else "no validation loss")
    share = tr["share"]
    where = "the ablation's dataset"
    if dataset is not None and (dataset / "manifest.json").exists():
        counts = dataset_counts(dataset) or "see its manifest"
        where = f"`{dataset.name}` (manifest hash `{manifest_digest(dataset)}`; {counts})"
    return REFERENCE.format(
        command=command, dataset=where, max_steps=reference_steps, steps=tr["steps"], best=best,
        early=" (stopped early)" if tr["stopped_early"] else "", schedule=_schedule(REFERENCE_ARGS),
        per_step=_per_step(REFERENCE_ARGS),
        halvings="" if "cosine" in REFERENCE_ARGS else f"; {tr['lr_halvings']} learning-rate halvings",
        loop_min=tr["train_seconds"] / 60, cmd_min=train_min,
        cpu_min=tm["cpu"]["train"] / 60, sps=tr["steps_per_s"], samples=tr["samples_per_s"],
        data=100 * share["data"], step=100 * share["step"], val=100 * share["val"], episodes=tr["training_episodes"],
        curve=_curve(Path(tr["curve"]), out), n_eval=int(nav["episodes"]), eval_min=tm["eval_nav"] / 60,
        ids_s=tm["eval_ids"], table="\n".join(rows),
        goals="\n".join(goals), load=tm["load"])


def load(out: Path, r: Run) -> dict[str, Any]:
    """A finished run's metrics: the eval-nav summary and per-episode rows, the IDS score and per-triplet scores."""
    nav = json.loads((out / f"{r.name}.nav.json").read_text())
    ids = json.loads((out / f"{r.name}.ids.json").read_text())
    per_triplet = {}
    pred = out / f"{r.name}.ids.jsonl"
    if pred.exists():
        for line in pred.read_text().splitlines():
            row = json.loads(line)
            per_triplet[row["sample_id"]] = float(row["score"])
    return {"nav": nav, "ids": ids, "ids_per": per_triplet}


# ---- statistics -------------------------------------------------------------------------------------

def bootstrap_mean(diff: np.ndarray, rng: np.random.Generator, n: int = RESAMPLES) -> tuple[float, float, float]:
    """Mean of a (seeds, items) array of paired differences, and its 95% percentile bootstrap interval,
    resampling seeds and items (episodes or triplets) independently with replacement."""
    diff = np.asarray(diff, np.float64)
    if diff.ndim == 1:
        diff = diff[:, None]
    s, e = diff.shape
    means = np.empty(n)
    for i in range(0, n, 500):                               # in blocks: bounded memory
        k = min(500, n - i)
        rows = rng.integers(s, size=(k, s))
        cols = rng.integers(e, size=(k, e))
        means[i:i + k] = diff[rows[:, :, None], cols[:, None, :]].mean(axis=(1, 2))
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(diff.mean()), float(lo), float(hi)


def paired(a_runs: Sequence[dict[str, Any]], b_runs: Sequence[dict[str, Any]], key: str) -> np.ndarray:
    """(seeds, episodes) of b - a for an eval-nav metric, paired by seed (same order) and episode id."""
    def table(rs: Sequence[dict[str, Any]]) -> list[dict[str, float]]:
        return [{e["episode_id"]: float(e[key]) for e in r["nav"]["per_episode"]} for r in rs]
    ta, tb = table(a_runs), table(b_runs)
    ids = sorted(set.intersection(*(set(t) for t in ta + tb)))
    if not ids:
        raise ValueError("no episode evaluated in every run")
    return np.array([[b[i] - a[i] for i in ids] for a, b in zip(ta, tb)])


def paired_ids(a_runs: Sequence[dict[str, Any]], b_runs: Sequence[dict[str, Any]]) -> np.ndarray:
    """(seeds, triplets) of b - a in IDS score, paired by seed and sample id; (seeds, 1) of the summary
    scores when per-triplet predictions are missing."""
    if all(r["ids_per"] for r in [*a_runs, *b_runs]):
        ids = sorted(set.intersection(*(set(r["ids_per"]) for r in [*a_runs, *b_runs])))
        if ids:
            return np.array([[b["ids_per"][i] - a["ids_per"][i] for i in ids] for a, b in zip(a_runs, b_runs)])
    return np.array([[b["ids"]["ids_score"] - a["ids"]["ids_score"]] for a, b in zip(a_runs, b_runs)])


def conclusive(lo: float, hi: float, half_width: float = HALF_WIDTH) -> str:
    """The issue's rule on the SR difference's interval (fractions): it excludes 0, or is narrower than +-5 points."""
    if lo > 0:
        return "yes: excludes 0 (vln+ids better)"
    if hi < 0:
        return "yes: excludes 0 (vln better)"
    if (hi - lo) / 2 < half_width:
        return "yes: narrower than ±5 points (no difference larger than 5 points)"
    return "no"


ANSWER = {
    "yes: excludes 0 (vln+ids better)": "IDS triplets make the agent better (the interval excludes 0)",
    "yes: excludes 0 (vln better)": "IDS triplets make the agent worse (the interval excludes 0)",
    "yes: narrower than ±5 points (no difference larger than 5 points)":
        "no difference larger than 5 points either way (the interval is narrower than ±5 points)",
    "no": "not conclusive (the interval includes 0 and is wider than ±5 points)",
}
"""What each verdict of :func:`conclusive` says about the paper's claim, in the doc's answer."""


def _fmt(vals: Sequence[float], scale: float = 100.0, digits: int = 1) -> str:
    v = np.array(vals, np.float64) * scale
    return f"{v.mean():.{digits}f} ± {v.std(ddof=1) if len(v) > 1 else 0.0:.{digits}f}"


def _ci(m: float, lo: float, hi: float, scale: float, digits: int) -> str:
    return f"{scale * m:+.{digits}f} [{scale * lo:+.{digits}f}, {scale * hi:+.{digits}f}]"


# ---- the doc ----------------------------------------------------------------------------------------

def tables(todo: Sequence[Run], res: dict[Run, dict[str, Any]], rng: np.random.Generator) -> tuple[str, str]:
    """The results table (means over seeds) and the differences table (paired bootstrap), of finished runs.
    A difference is computed over the seeds where both arms finished."""
    lines = ["| train episodes | arm | seeds | SR % | SPL % | nDTW % | NE (m) | IDS score |",
             "|---|---|---|---|---|---|---|---|"]
    diffs = ["| train episodes | arm vs vln | seeds | SR diff (95% CI) | SPL diff | nDTW diff | IDS score diff | "
             "conclusive (SR) |", "|---|---|---|---|---|---|---|---|"]
    answers: list[str] = []
    sizes = sorted({r.episodes for r in todo}, key=lambda x: (x is None, x or 0))
    for size in sizes:
        label = "all" if size is None else str(size)
        for arm in ARMS:
            got = [res[r] for r in todo if r.episodes == size and r.arm == arm and r in res]
            if not got:
                continue
            lines.append(f"| {label} | {arm} | {len(got)} | " + " | ".join(
                [_fmt([g["nav"]["success"] for g in got]), _fmt([g["nav"]["spl"] for g in got]),
                 _fmt([g["nav"]["ndtw"] for g in got]), _fmt([g["nav"]["ne"] for g in got], 1.0, 2),
                 _fmt([g["ids"]["ids_score"] for g in got], 1.0, 3)]) + " |")
            if arm == "vln":
                continue
            pairs = [(res[Run(size, "vln", r.seed)], res[r]) for r in todo if r.episodes == size and r.arm == arm
                     and r in res and Run(size, "vln", r.seed) in res]
            if not pairs:
                continue
            base, other = [p[0] for p in pairs], [p[1] for p in pairs]
            cells = [bootstrap_mean(paired(base, other, k), rng) for k in ("success", "spl", "ndtw")]
            ids = bootstrap_mean(paired_ids(base, other), rng)
            if arm == "vln+ids":
                answers.append(f"- {'the first ' + label if size is not None else 'all'} training episodes, "
                               f"{len(pairs)} seeds: SR of `vln+ids` minus `vln` {_ci(*cells[0], 100, 1)} points: "
                               f"{ANSWER[conclusive(cells[0][1], cells[0][2])]}.")
            diffs.append(f"| {label} | {arm} | {len(pairs)} | " + " | ".join(_ci(*c, 100, 1) for c in cells)
                         + f" | {_ci(*ids, 1, 3)} | {conclusive(cells[0][1], cells[0][2])} |")
    return "\n".join(lines), "\n".join(diffs) + "\n\nThe answer, by the rule above:\n\n" + "\n".join(answers)


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True).stdout.strip()


def code_commit() -> str:
    """This checkout's commit, marked when its code differs from it."""
    dirty = _git("status", "--porcelain", "navida_data", "scripts")
    return _git("rev-parse", "--short", "HEAD") + (" (with uncommitted changes)" if dirty else "")


def manifest_digest(dataset: Path) -> str:
    """The dataset's manifest hash, as ``navida_data.train.data.manifest_hash`` gives it (without importing torch)."""
    return hashlib.sha256((dataset / "manifest.json").read_bytes()).hexdigest()[:16]


def dataset_counts(dataset: Path) -> str:
    """'N episodes ingested' from the dataset's manifest (empty when it does not say)."""
    m = json.loads((dataset / "manifest.json").read_text())
    n = m.get("stages", {}).get("ingest", {}).get("counts", {}).get("ingested")
    return f"{n:,} episodes ingested" if isinstance(n, int) else ""


def run_note(times: Sequence[dict[str, Any]], total_runs: int) -> str:
    """What the runs took: wall seconds (range; medians per part) and CPU seconds (in all; medians per part)."""
    if not times:
        return ""
    parts = ("train", "eval_nav", "eval_ids")
    walls = [sum(t[k] for k in parts) for t in times]
    note = (f"; a run took {min(walls):.0f}-{max(walls):.0f} s wall (medians: training "
            f"{np.median([t['train'] for t in times]):.0f} s, eval-nav {np.median([t['eval_nav'] for t in times]):.0f}"
            f" s, eval-ids {np.median([t['eval_ids'] for t in times]):.0f} s)")
    cpu = [t["cpu"] for t in times if "cpu" in t]
    if cpu:
        total = sum(sum(c.values()) for c in cpu)
        note += (f". CPU time, the figure that does not depend on the others' load: {total:,.0f} s for the "
                 f"{len(cpu)} runs that recorded it ({total / len(cpu):.0f} s a run; medians: training "
                 f"{np.median([c['train'] for c in cpu]):.0f} s, eval-nav {np.median([c['eval_nav'] for c in cpu]):.0f}"
                 f" s, eval-ids {np.median([c['eval_ids'] for c in cpu]):.0f} s), so the {total_runs} runs take "
                 f"about {total / len(cpu) * total_runs / 2 / 60:.0f} min of wall time on 2 free cores")
    return note


def _curve(p: Path, out: Path) -> str:
    """Where the learning curves are, as the doc names them: under the repository, else in the ablation's
    output folder (``OUT/...``: its absolute path is this machine's)."""
    if p.is_relative_to(ROOT):
        return str(p.relative_to(ROOT))
    return f"OUT/{p.relative_to(out)}" if p.is_relative_to(out) else p.name


def _rel(p: Path) -> str:
    return str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else str(p)


def timing(out: Path) -> dict[str, Any]:
    p = out / "timing.json"
    return json.loads(p.read_text()) if p.exists() else {"invocations": []}


def add_invocation(out: Path, seconds: float, finished: int, start: str | None = None) -> dict[str, Any]:
    """Record an invocation's wall seconds in OUT/timing.json (the entry of the same ``start`` is updated:
    an invocation records itself after every run, so a kill loses at most the time since the last)."""
    t = timing(out)
    entry = {"start": start or f"{dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M:%S} UTC", "commit": code_commit(),
             "seconds": round(seconds, 1),
             "finished_runs": finished, "end": f"{dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC",
             "load": round(os.getloadavg()[0], 2)}
    t["invocations"] = [i for i in t["invocations"] if start is None or i.get("start") != start] + [entry]
    tmp = out / "timing.json.tmp"
    tmp.write_text(json.dumps(t, indent=1) + "\n")
    tmp.replace(out / "timing.json")
    return t


def write_doc(a: argparse.Namespace, todo: Sequence[Run], commit: str | None = None) -> str:
    """Write the doc from the metrics in ``a.out`` (whatever finished); returns its text."""
    rng = np.random.default_rng(0)
    res = {r: load(a.out, r) for r in todo if done(a.out, r)}
    if not res:
        raise SystemExit(f"{a.out}: no finished run to write {a.doc} from")
    manifest = manifest_digest(a.dataset)
    if commit is None:               # the code the runs ran (each invocation records it), else this checkout's
        # in the order the invocations ran (the timing file keeps them in that order), each once
        made = list(dict.fromkeys(i["commit"] for i in timing(a.out)["invocations"] if i.get("commit")))
        commit = " and ".join(made) if made else code_commit()
    table, diffs = tables(todo, res, rng)
    invocations = timing(a.out)["invocations"]
    wall = sum(i["seconds"] for i in invocations)
    loads = [i["load"] for i in invocations] or [os.getloadavg()[0]]
    run_times = [json.loads(p.read_text()) for p in sorted(a.out.glob("*.time.json"))
                 if p.name != "reference.time.json"]
    first = next(iter(res.values()))["nav"]
    status = "" if len(res) == len(todo) else PARTIAL.format(done=len(res), total=len(todo), missing=", ".join(
        r.name for r in todo if r not in res))
    text = DOC.format(
        status=status, date=f"{dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC", commit=commit, manifest=manifest,
        dataset=a.dataset.name, pipeline=_rel(a.out / "quick.toml" if a.quick else a.pipeline),
        counts=dataset_counts(a.dataset) or "see its manifest",
        wall=f"{wall:,.0f} s ({wall / 60:.1f} min) in {len(invocations)} invocation(s)",
        per_run=run_note(run_times, len(todo)),
        load=f"{min(loads):.1f}-{max(loads):.1f}", seeds=a.seeds, steps=a.steps, batch=a.batch,
        batch2=2 * a.batch, scarce=a.scarce, episodes=int(first["episodes"]), holdout=a.holdout,
        vln_seen=a.steps * a.batch, streams=a.streams, eval_every=a.eval_every, seeds_1=a.seeds - 1,
        vseeds_1=a.variant_seeds - 1, sseeds_1=a.scarce_seeds - 1,
        max_steps=a.max_steps, table=table, diffs=diffs,
        reference=reference_section(a.out, a.reference_steps, a.reference_dataset) if a.reference_steps else "",
        # the command that makes the doc; --doc-only only rewrote it from the same metrics
        cmd=" ".join(["python scripts/ablation.py",
                      *(x for x in getattr(a, "argv", sys.argv[1:]) if x != "--doc-only")]))
    a.doc.parent.mkdir(parents=True, exist_ok=True)
    tmp = a.doc.with_name(a.doc.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(a.doc)
    return text


REFERENCE_MISSING = """
## The reference model against the goals

Not measured yet: the reference run (`{command}`, at most {steps} steps, then `eval-nav --baselines` and
`eval-ids`) has not finished; the same command runs it.
"""

REFERENCE = """
## The reference model against the goals

`{command}` (`vln+ids`, {per_step} a step, {schedule}) on every training episode
({episodes}) of {dataset}, at most {max_steps} steps: it took
{steps} steps{early} ({best}{halvings}), {loop_min:.1f} min in the training loop and
{cmd_min:.1f} min for the whole command (start-up included, and the decoding of the frames into the cache when
this command found none: the first `train` on a dataset makes it; {cpu_min:.1f} CPU min), at
{sps:.2f} steps/s and {samples:.1f} samples/s; the time went to batches {data:.0f}%, optimiser steps {step:.0f}%,
validation {val:.0f}% (training does not wait on data). Learning curves: `{curve}`. Then `eval-nav
--baselines --release-early-stop` on the first {n_eval} `val_unseen` episodes of its build ({eval_min:.1f} min for
the model and the four baselines) and `eval-ids` on every `val_unseen` triplet ({ids_s:.0f} s). Load average
{load:.1f} at its end.

{table}

{goals}
"""

PARTIAL = """
> **Partial:** {done} of {total} runs have finished; the tables below cover only those (a difference
> over only the seeds where both arms finished), so they are not the ablation's answer yet. Missing: {missing}.
> The same command resumes the ablation (finished runs are not run again).
"""

DOC = """# The IDS ablation, measured on the synthetic world
{status}
The paper's claim: adding IDS triplets (current view, goal view -> the action chunk between them) to
VLN training, in one shared action space, makes the navigation agent better, most of all when data is
scarce. This page measures that claim at small scale with the reference model of `navida_data.train`,
in closed loop in the synthetic world's unseen scenes. It is written by `make ablation`
(`{cmd}`) from the current code; do not edit it by hand.

- Made: {date}, commit {commit}, dataset `{dataset}` (manifest hash `{manifest}`; {counts}).
- Wall time: {wall} on this 2-core machine ({streams} runs at a time under `nice -n 10` or more, load average
  {load} at the ends of the invocations; the machine is shared, so the time depends on the others'
  load){per_run}.

## Setting

- Data: `navida-data build {pipeline}`; two data sizes, the first {scarce} training episodes by id
  (scarce) and every training episode (all but the {holdout} held out for the validation loss); the IDS
  triplets come from the same training episodes (no extra trajectories).
- Arms: `vln` (L_VLN only, {batch} VLN samples per step) and `vln+ids` (L_VLN + L_IDS: the same {batch} VLN
  samples plus {batch} IDS triplets per step, `--batch-size {batch2} --ids-ratio 0.5`); at the scarce size
  also `vln+ids` with the `ids_noised` and `ids_mcq` variants (`navida-data build-ids --variant ...`).
- Budgets, stated both ways. Equal optimiser steps: every run takes {steps} optimiser steps. Equal VLN
  samples seen: every arm sees {steps} x {batch} = {vln_seen} VLN samples. `vln+ids` sees {batch} IDS
  triplets per step on top, so twice the samples in all and about twice the compute per step.
  Learning-rate warm-up then halving on plateaus of the validation loss (every {eval_every} steps); no
  early stopping (`--patience 0`), so each run takes its full budget; evaluation uses its best weights.
- Seeds 0..{sseeds_1} for `vln` and `vln+ids` at the scarce size, 0..{seeds_1} at all data, 0..{vseeds_1} for each
  variant (weights and batches).
- Evaluation: `eval-nav --release-early-stop` on the first {episodes} `val_unseen` episodes (scenes never
  trained on), NaVIDA's evaluator rules (lenient reading, first 2 sub-actions executed, STOP after 25 steps
  with an unchanged distance to the goal or after 400 steps; {max_steps}-step limit), VLN-CE metrics (success
  radius 3.0 m; SPL against the shortest path under the environment's own rules); `eval-ids` on every
  `val_unseen` IDS triplet (the plain `ids` config).

## Results

Means ± sample standard deviation over seeds (SR, SPL, nDTW in %, NE in metres, IDS score in [0, 1]).

{table}

Differences to `vln` at the same size (paired by seed and by episode, or by triplet for the IDS score),
with 95% percentile bootstrap intervals ({resamples:,} resamples of seeds and of episodes). Conclusive
means: the SR interval excludes 0, or it is narrower than ±5 points.

{diffs}
{reference}""".replace("{resamples:,}", f"{RESAMPLES:,}")


# ---- setup and main ---------------------------------------------------------------------------------

def _toml(d: dict[str, Any], prefix: str = "") -> str:
    """A TOML document of nested tables of scalars (what a pipeline config holds)."""
    def scalar(v: Any) -> str:
        return json.dumps(v) if isinstance(v, str) else str(v).lower() if isinstance(v, bool) else repr(v)
    flat = [f"{k} = {scalar(v)}" for k, v in d.items() if not isinstance(v, dict)]
    out = ([f"[{prefix}]"] if prefix and flat else []) + flat
    for k, v in d.items():
        if isinstance(v, dict):
            out += ["", _toml(v, f"{prefix}.{k}" if prefix else k)]
    return "\n".join(out).strip("\n")


def quick_pipeline(src: Path, dst: Path) -> Path:
    """``src`` (the navigation pipeline) with a tiny ingest (:data:`QUICK_INGEST`), written to ``dst``."""
    cfg = tomllib.loads(src.read_text())
    for k, v in QUICK_INGEST.items():
        if isinstance(v, dict):
            cfg["ingest"].setdefault(k, {}).update(v)
        else:
            cfg["ingest"][k] = v
    dst.write_text("# written by scripts/ablation.py --quick\n" + _toml(cfg) + "\n")
    return dst


def parse(argv: Sequence[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="tiny build, 2 seeds, few steps and episodes (minutes); "
                    "defaults --out runs/ablation-quick and --doc OUT/ablation.md")
    ap.add_argument("--doc-only", action="store_true", help="only write the doc from the finished runs' metrics")
    ap.add_argument("--dataset", type=Path)
    ap.add_argument("--pipeline", type=Path, default=ROOT / "pipelines" / "nav.toml")
    ap.add_argument("--reference-dataset", type=Path, help="the reference model's dataset (default "
                    "nav-xxl-shards, built from --reference-pipeline if absent; with --quick the ablation's)")
    ap.add_argument("--reference-pipeline", type=Path, default=ROOT / "pipelines" / "nav-xxl.toml")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--doc", type=Path)
    ap.add_argument("--streams", type=int, default=2)
    for k, v in FULL.items():
        ap.add_argument(f"--{k.replace('_', '-')}", type=int, default=None,
                        help=f"default {v} ({QUICK[k]} with --quick)")
    a = ap.parse_args(list(argv))
    for k, v in (QUICK if a.quick else FULL).items():
        if getattr(a, k) is None:
            setattr(a, k, v)
    a.out = a.out or ROOT / "runs" / ("ablation-quick" if a.quick else "ablation")
    a.dataset = a.dataset or (a.out / "quick-shards" if a.quick else ROOT / "nav-shards")
    a.reference_dataset = a.reference_dataset or (a.dataset if a.quick else ROOT / "nav-xxl-shards")
    a.doc = a.doc or (a.out / "ablation.md" if a.quick else ROOT / "docs" / "ablation.md")
    a.argv = list(argv)
    return a


def setup(a: argparse.Namespace) -> None:
    """Build the dataset and the reference model's (if absent), and the noised / mcq IDS variants (if absent)."""
    log = a.out / "setup.log"
    if not (a.dataset / "manifest.json").exists():
        pipeline = quick_pipeline(a.pipeline, a.out / "quick.toml") if a.quick else a.pipeline
        sh([*CLI, "build", str(pipeline), "--out", str(a.dataset)], log)
    if a.reference_steps and not (a.reference_dataset / "manifest.json").exists():
        sh([*CLI, "build", str(a.reference_pipeline), "--out", str(a.reference_dataset)], log)
    configs = json.loads((a.dataset / "manifest.json").read_text())["stages"]
    for variant in ("noised", "mcq"):
        if f"ids_{variant}" not in configs:
            sh([*CLI, "build-ids", str(a.dataset), "--variant", variant], log)


def main(argv: Sequence[str] | None = None) -> None:
    a = parse(sys.argv[1:] if argv is None else argv)
    todo = runs(a.seeds, a.scarce, a.variant_seeds, a.scarce_seeds)
    a.out.mkdir(parents=True, exist_ok=True)
    failed = 0
    if not a.doc_only:
        t0, start = time.monotonic(), f"{dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M:%S} UTC"

        def record() -> None:
            add_invocation(a.out, time.monotonic() - t0, sum(done(a.out, r) for r in todo), start)
        try:
            setup(a)
            record()
            if a.reference_steps:        # alone on the machine: its training time is one of the goals
                line = do_reference(a)
                print(line, flush=True)
                failed += "FAILED" in line
                record()
            with ThreadPoolExecutor(a.streams) as pool:
                for line in pool.map(lambda r: do_run(r, a), todo):
                    print(line, flush=True)
                    failed += "FAILED" in line
                    record()
        finally:
            record()
    write_doc(a, todo)
    n = sum(done(a.out, r) for r in todo)
    print(f"wrote {a.doc} ({n} of {len(todo)} runs finished)")
    if failed:
        raise SystemExit(f"{failed} run(s) failed; see their logs in {a.out}")


if __name__ == "__main__":
    main()
