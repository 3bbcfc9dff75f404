"""``train``, ``eval-nav`` and ``eval-ids``: the small reference model on a dataset's shards."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from navida_data.cli.options import DatasetDir
from navida_data.cli.render import console, kv_table
from navida_data.storage.shards import write_bytes_atomic
from navida_data.train.config import Objective, Schedule, Targets

if TYPE_CHECKING:
    from rich.progress import Progress, TaskID
    from rich.table import Table

    from navida_data.train.trainer import Checkpoint as TrainedCheckpoint

Checkpoint = Annotated[Path, typer.Argument(help="Checkpoint written by `navida-data train`.", show_default=False)]
Split = Annotated[str, typer.Option("--split", help="Split to evaluate on (its scenes were never trained on).")]


def _progress(desc: str, loss: bool = False) -> Progress:
    from rich import progress as rp

    cols = [rp.TextColumn(f"[bold]{desc}"), rp.BarColumn(), rp.MofNCompleteColumn()]
    if loss:
        cols.append(rp.TextColumn("loss {task.fields[loss]}"))
    return rp.Progress(*cols, rp.TimeElapsedColumn(), rp.TimeRemainingColumn(), console=console,
                       disable=os.environ.get("NAVIDA_NO_PROGRESS") == "1")


def train(
    dataset: DatasetDir,
    out: Annotated[Path, typer.Option("--out", "-o", help="Checkpoint file to write (and resume from).",
                                      show_default=False)],
    objective: Annotated[Objective, typer.Option("--objective", help="L_VLN alone, or L_VLN + L_IDS.")]
    = Objective.vln_ids,
    steps: Annotated[int, typer.Option("--steps", help="Optimiser steps at most (a larger number continues a "
                                       "finished checkpoint).")] = 3000,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the weights and the batches.")] = 0,
    ids_ratio: Annotated[float, typer.Option("--ids-ratio", help="Share of IDS triplets in a vln+ids batch.")] = 0.5,
    ids_config: Annotated[str, typer.Option("--ids-config", help="IDS samples of vln+ids: ids, or a variant "
                                            "built by build-ids --variant (ids_noised, ids_mcq).")] = "ids",
    batch_size: Annotated[int, typer.Option("--batch-size", help="Samples per step.")] = 32,
    lr: Annotated[float, typer.Option("--lr", help="Adam's peak learning rate.")] = 1e-3,
    eval_every: Annotated[int, typer.Option("--eval-every", help="Steps between validation losses.")] = 100,
    holdout: Annotated[int, typer.Option("--holdout", help="Training episodes held out for the validation loss "
                                         "(at most a fifth).")] = 20,
    patience: Annotated[int, typer.Option("--patience", help="Validation losses without improvement before "
                                          "stopping early (0: never).")] = 6,
    checkpoint_every: Annotated[int, typer.Option("--checkpoint-every", help="Steps between checkpoints.")] = 100,
    train_episodes: Annotated[int | None, typer.Option("--train-episodes", show_default=False,
                                                       help="Train on the first N training episodes only.")] = None,
    cache_dir: Annotated[Path | None, typer.Option("--cache-dir", show_default=False, help="Where decoded frames "
                                                   "are cached (default $NAVIDA_CACHE or ~/.cache/navida-data).")]
    = None,
    dim: Annotated[int, typer.Option("--dim", help="Width of the model's hidden states (ModelConfig.dim).")] = 128,
    ids_pair: Annotated[bool, typer.Option("--ids-pair/--no-ids-pair", help="IDS triplets also pass a CNN that sees "
                                           "the current and goal views stacked (ModelConfig.ids_pair).")] = False,
    ids_corr: Annotated[bool, typer.Option("--ids-corr/--no-ids-corr", help="IDS triplets also pass a cost volume "
                                           "of the two views' CNN maps (ModelConfig.ids_corr).")] = False,
    corr_dx: Annotated[int, typer.Option("--corr-dx", help="--ids-corr: the cost volume's column offsets either "
                                         "side (ModelConfig.corr_dx; 8 is about 45 degrees).")] = 8,
    corr_raw: Annotated[bool, typer.Option("--corr-raw/--no-corr-raw", help="--ids-corr: its encoder also sees "
                                           "both views' pooled pixels (ModelConfig.corr_raw).")] = False,
    text_encoder: Annotated[str, typer.Option("--text-encoder", help="The instruction encoder: gru (bidirectional) "
                                              "or attention (transformer layers; ModelConfig.text_encoder).")]
    = "gru",
    history_grad: Annotated[bool, typer.Option("--history-grad/--no-history-grad", help="The CNN's gradient flows "
                                               "through the history views too (ModelConfig.history_grad; "
                                               "about twice the cost of a step).")] = False,
    schedule: Annotated[Schedule, typer.Option("--schedule", help="plateau: halve the learning rate when the "
                                               "validation loss stalls; cosine: decay it to 0 at --steps.")]
    = Schedule.plateau,
    lr_patience: Annotated[int, typer.Option("--lr-patience", help="plateau: validation losses without "
                                             "improvement before each halving.")] = 2,
    targets: Annotated[Targets, typer.Option("--targets", help="release: learn the target text as built; "
                                             "canonical: the same actions in the fewest sub-actions (the "
                                             "shards are not changed).")] = Targets.release,
    threads: Annotated[int, typer.Option("--threads", help="torch's CPU threads: deterministic for a given "
                                         "number, which is part of the run's config.")] = 1,
    val_ids: Annotated[bool, typer.Option("--val-ids/--no-val-ids", help="vln+ids: the validation loss (which "
                                          "picks the best weights) also counts the held-out IDS triplets.")]
    = False,
) -> None:
    """Train the reference model (CPU, deterministic for a seed); run it again to resume after a kill."""
    from navida_data.train.config import ModelConfig, TrainConfig
    from navida_data.train.trainer import train as run_train

    cfg = TrainConfig(objective=objective, steps=steps, batch_size=batch_size, ids_ratio=ids_ratio, lr=lr,
                      eval_every=eval_every, holdout=holdout, patience=patience, seed=seed, ids_config=ids_config,
                      checkpoint_every=checkpoint_every, train_episodes=train_episodes, schedule=schedule,
                      lr_patience=lr_patience, targets=targets, threads=threads, val_ids=val_ids,
                      model=ModelConfig(dim=dim, ids_pair=ids_pair, ids_corr=ids_corr, corr_dx=corr_dx,
                                        corr_raw=corr_raw, history_grad=history_grad,
                                        text_encoder=text_encoder))
    with _progress(f"train {objective.value}", loss=True) as bar:
        task = bar.add_task("train", total=steps, loss="-")
        ck = run_train(dataset, out, cfg,
                       on_start=lambda s: bar.update(task, completed=s),
                       on_step=lambda s, loss: bar.update(task, completed=s, loss=f"{loss:.3f}"),
                       log=console.print, cache_dir=cache_dir if cache_dir is not None else "default")
    _report(ck, out)


def _report(ck: TrainedCheckpoint, out: Path) -> None:
    """The run's summary table, its learning curves (``CKPT.curve.png``) and ``CKPT.train.json`` (for scripts)."""
    from navida_data.train.trainer import timing_summary

    cfg = ck.config
    first = sum(ck.losses[:10]) / max(1, len(ck.losses[:10]))
    last = sum(ck.losses[-10:]) / max(1, len(ck.losses[-10:]))
    t = timing_summary(ck)
    rows: dict[str, object] = {
        "objective": cfg.objective.value, "steps": ck.step, "training episodes": len(ck.episodes),
        "image size": f"{cfg.model.image_w}x{cfg.model.image_h}", "loss (first 10 steps)": f"{first:.4f}",
        "loss (last 10 steps)": f"{last:.4f}"}
    if ck.val_losses:
        best = min(v for _, v in ck.val_losses)
        rows["validation loss (best)"] = f"{best:.4f} at step {ck.best_step}" + (
            " (stopped early)" if ck.stopped_early else "")
        rows["learning-rate halvings"] = ck.decays
    rows["train seconds"] = f"{ck.seconds:.1f}"
    rows["steps/s, samples/s"] = f"{t['steps_per_s']:.2f}, {t['samples_per_s']:.1f}"
    shares = (f"{100 * t['share'][k]:.0f}%" for k in ("data", "step", "val"))
    rows["time: batches / steps / validation"] = " / ".join(shares)
    from navida_data.train.plot import draw_learning_curve

    rows["learning curves"] = str(draw_learning_curve(
        ck.losses, ck.val_losses, out.with_name(out.name + ".curve.png"), ck.best_step if ck.best else None,
        f"{out.name}: {cfg.objective.value}, {len(ck.episodes)} training episodes, batch {cfg.batch_size}"))
    summary = {"objective": cfg.objective.value, "steps": ck.step, "best_step": ck.best_step if ck.best else None,
               "best_val_loss": min(v for _, v in ck.val_losses) if ck.val_losses else None,
               "stopped_early": ck.stopped_early, "lr_halvings": ck.decays, "train_seconds": ck.seconds,
               "training_episodes": len(ck.episodes), "batch_size": cfg.batch_size, **t,
               "curve": rows["learning curves"]}
    write_bytes_atomic(out.with_name(out.name + ".train.json"), (json.dumps(summary, indent=1) + "\n").encode())
    console.print(kv_table(f"train → {out}", rows))


def _default(ckpt: Path, split: str, kind: str, ext: str) -> Path:
    return ckpt.with_name(f"{ckpt.name}.{split}.{kind}.{ext}")


def _metrics_path(predictions: Path) -> Path:
    """The metrics JSON beside a predictions file: P.jsonl -> P.json."""
    name = predictions.name[:-len(".jsonl")] if predictions.name.endswith(".jsonl") else predictions.name
    return predictions.with_name(name + ".json")


MIN_EVAL_EPISODES = 100


def _nav_row(name: str, m: dict[str, float]) -> list[str]:
    return [name, f"{100 * m['success']:.1f}", f"{100 * m['oracle_success']:.1f}", f"{100 * m['spl']:.1f}",
            f"{100 * m['ndtw']:.1f}", f"{m['ne']:.2f}", f"{m['steps']:.1f}", f"{m['collisions']:.1f}"]


def _nav_table(title: str, rows: list[list[str]]) -> Table:
    from rich.table import Table

    t = Table(title=title, title_justify="left")
    for h in ("policy", "SR %", "OSR %", "SPL %", "nDTW %", "NE (m)", "steps", "collisions"):
        t.add_column(h, justify="left" if h == "policy" else "right")
    for r in rows:
        t.add_row(*r)
    return t


def eval_nav(
    ckpt: Checkpoint,
    dataset: DatasetDir,
    split: Split = "val_unseen",
    max_episodes: Annotated[int | None, typer.Option("--max-episodes", show_default=False,
                                                     help="Evaluate the first N episodes only.")] = None,
    max_steps: Annotated[int, typer.Option("--max-steps", help="Atomic actions per episode at most.")] = 500,
    baselines: Annotated[bool, typer.Option(
        "--baselines", help="Also the oracle, always-stop, constant-forward and random policies on the same "
        "episodes, in the same table.")] = False,
    plots: Annotated[Path | None, typer.Option(
        "--plots", show_default=False, help="Also draw each episode's path over its floor plan: DIR/EPISODE.png.")]
    = None,
    release_early_stop: Annotated[bool, typer.Option(
        "--release-early-stop", help="Also NaVIDA's evaluator's rules: STOP after 25 steps with the same distance "
        "to the goal, or after 400 steps.")] = False,
    predictions: Annotated[Path | None, typer.Option(
        "--predictions", show_default=False, help="JSONL of what the agent did (default CKPT.SPLIT.nav.jsonl; "
        "metrics beside it, .json).")]
    = None,
) -> None:
    """Drive the model in the synthetic world's unseen scenes (every episode of the split by default);
    report NE, SR, OSR, SPL and nDTW, with the trivial policies beside it (--baselines)."""
    from navida_data.train.agent import BASELINES, count_episodes, evaluate_nav, nav_prediction_rows, write_jsonl
    from navida_data.train.evaluate import ModelPolicy
    from navida_data.train.trainer import load_checkpoint

    ck = load_checkpoint(ckpt, best=True, optimizer=False)
    total = count_episodes(dataset, split)
    if max_episodes is not None:
        total = min(total, max_episodes)
    if total < MIN_EVAL_EPISODES:
        console.print(f"[yellow]note: {total} episodes of {split}; figures on fewer than {MIN_EVAL_EPISODES} "
                      f"episodes are noisy (build more, e.g. pipelines/nav.toml)[/yellow]")
    policies = {"model": ModelPolicy(ck), **({k: f() for k, f in BASELINES.items()} if baselines else {})}
    summaries, runs = {}, []
    with _progress(f"eval-nav {split}") as bar:
        for name, policy in policies.items():
            task = bar.add_task(name, total=total)

            def advance(_run: object, t: TaskID = task) -> None:
                bar.advance(t)
            summaries[name], got = evaluate_nav(dataset, policy, split, max_episodes, max_steps, release_early_stop,
                                                on_episode=advance)
            if name == "model":
                runs = got
    summary = summaries["model"]
    pred_path = predictions or _default(ckpt, split, "nav", "jsonl")
    write_jsonl(pred_path, nav_prediction_rows(runs))
    if plots is not None:
        from navida_data.train.env import iter_episodes
        from navida_data.train.plot import draw_episode

        by_key = {r.metrics.episode_id: r for r in runs}
        for ep in iter_episodes(dataset, split):
            run = by_key.get(ep.key)
            if run is not None:
                executed = [a for p in run.predictions for a in p["executed"]]
                draw_episode(ep, executed, plots / f"{ep.key.replace(':', '-')}.png")
    result = {"checkpoint": str(ckpt), "dataset": str(dataset), "split": split, "max_steps": max_steps,
              "release_early_stop": release_early_stop, **summary,
              "baselines": {k: v for k, v in summaries.items() if k != "model"},
              "per_episode": [r.metrics.to_dict() for r in runs]}
    json_path = _metrics_path(pred_path)
    write_bytes_atomic(json_path, (json.dumps(result, indent=1) + "\n").encode())
    console.print(_nav_table(f"eval-nav {ckpt} on {dataset} ({split}, {int(summary['episodes'])} episodes)",
                             [_nav_row(k, v) for k, v in summaries.items()]))
    console.print(f"predictions: {pred_path}\nmetrics: {json_path}")


def eval_ids(
    ckpt: Checkpoint,
    dataset: DatasetDir,
    split: Split = "val_unseen",
    max_samples: Annotated[int | None, typer.Option("--max-samples", show_default=False,
                                                    help="Score the first N triplets only.")] = None,
    predictions: Annotated[Path | None, typer.Option(
        "--predictions", show_default=False, help="JSONL of the predicted chunks (default CKPT.SPLIT.ids.jsonl; "
        "metrics beside it, .json).")]
    = None,
) -> None:
    """Predict the chunk of every IDS triplet of a split; report the IDS score and the unparseable share."""
    from navida_data.reader import Reader
    from navida_data.train.agent import write_jsonl
    from navida_data.train.evaluate import evaluate_ids
    from navida_data.train.trainer import load_checkpoint

    ck = load_checkpoint(ckpt, best=True, optimizer=False)
    with _progress(f"eval-ids {split}") as bar:
        total = sum(1 for r in Reader(dataset).iter_samples("ids", images=False, columns=["split"])
                    if r["split"] == split)
        task = bar.add_task("triplets", total=min(total, max_samples) if max_samples else total)
        summary, results = evaluate_ids(dataset, ck, split, max_samples, on_batch=lambda n: bar.advance(task, n))
    pred_path = predictions or _default(ckpt, split, "ids", "jsonl")
    write_jsonl(pred_path, [r.to_dict() for r in results])
    json_path = _metrics_path(pred_path)
    write_bytes_atomic(json_path, (json.dumps({"checkpoint": str(ckpt), "dataset": str(dataset), "split": split,
                                               **summary}, indent=1) + "\n").encode())
    console.print(kv_table(f"eval-ids {ckpt} on {dataset} ({split})", {
        "triplets": int(summary["samples"]), "IDS score": f"{summary['ids_score']:.4f}",
        "unparseable (%)": f"{100 * summary['unparseable']:.1f}",
        "exact chunk (%)": f"{100 * summary['exact']:.1f}",
        "predictions": str(pred_path), "metrics": str(json_path)}))
