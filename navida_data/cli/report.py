"""``stats``, ``validate``, ``inspect`` and ``schemas``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from navida_data.cli.options import DatasetDir
from navida_data.cli.render import bar, console, hist_table, kv_table
from navida_data.words import plural


def stats(dataset: DatasetDir,
          as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of tables.")] = False,
          plot: Annotated[Path | None, typer.Option("--plot", help="Write the figures to this PNG.")] = None,
          tokenizer: Annotated[str | None, typer.Option(
              "--tokenizer", help="Count text tokens too: a tokenizer.json, or a tokenizer directory or model name "
                                  "(the vlm extra).")] = None,
          image_size: Annotated[str, typer.Option(
              "--image-size", help="W x H the images reach the model at (the loader's resize) for the image tokens.")]
          = "308x252") -> None:
    """Chunk-size distributions (the paper's figures), action mix, lengths, counts, and the token budget per sample."""
    from navida_data.reports.stats import collect
    from navida_data.reports.stats import plot as draw

    try:
        w, h = (int(x) for x in image_size.lower().split("x"))
    except ValueError:
        raise typer.BadParameter(f"expected WxH such as 308x252, got {image_size!r}",
                                 param_hint="--image-size") from None
    s = collect(dataset, tokenizer, (w, h))
    if plot is not None:
        draw(s, plot)
    if as_json:
        typer.echo(json.dumps(s, indent=2, sort_keys=True))
        return
    counts = Table(title="trajectories, input episodes and frames per source/split", title_justify="left")
    for c in ("source/split", "trajectories", "input episodes", "frames"):
        counts.add_column(c, justify="right")
    for k, v in s["episodes"].items():
        counts.add_row(k, f"{v:,}", f"{s['input_episodes'].get(k, 0):,}", f"{s['frames'].get(k, 0):,}")
    console.print(counts)
    console.print(kv_table("samples", {"ids": s["samples"]["ids"], "vln": s["samples"]["vln"],
                                       "rejected episodes": s["rejected"]}))
    for task in ("ids", "vln"):
        t = s[task]
        console.print(f"{task.upper()} figures count {t['counted']}"
                      + (f" ({t['stop_only_chunks_left_out']:,} left out)" if task == "ids" else ""))
        console.print(hist_table(f"{task.upper()}: atomic actions per chunk ({plural(t['chunks'], 'chunk')}, "
                                 f"{100 * t['fraction_3_to_5']:.1f}% in 3-5, mean {t['mean_atomic_per_chunk']:.2f})",
                                 t["atomic_per_chunk"], "atomic"))
        console.print(hist_table(f"{task.upper()}: sub-actions per chunk", t["sub_actions_per_chunk"], "sub-actions"))
        pb = t["progress_bins"]
        prog = Table(title=f"{task.upper()}: chunk size along normalised progress", title_justify="left")
        for c in ("progress", "chunks", "mean atomic", "std", ""):
            prog.add_column(c, justify="right" if c else "left")
        top = max(pb["mean_atomic"]) or 1
        for i, (n, mu, sd) in enumerate(zip(pb["count"], pb["mean_atomic"], pb["std_atomic"])):
            prog.add_row(f"{i / 10:.1f}-{(i + 1) / 10:.1f}", f"{n:,}", f"{mu:.2f}", f"{sd:.2f}", bar(mu, top))
        console.print(prog)
    console.print(hist_table("atomic action mix", s["action_mix"], "action"))
    console.print(hist_table("episode length (actions)", s["episode_length"], "actions"))
    console.print(budget_table(s["token_budget"]))
    if plot is not None:
        console.print(f"figures written to {plot}")


def budget_table(b: dict[str, Any]) -> Table:
    """Images, image tokens, words and tokens per sample (p50 / p95 / max) per config."""
    r = b["rule"]
    t = Table(title=f"token budget per sample: {r['tokens_per_image']} tokens per {r['image_size'][0]}x"
                    f"{r['image_size'][1]} image ({r['model']}: patch {r['patch']}, merge {r['merge']})"
                    + (f", text tokens of {r['tokenizer']}" if r["tokenizer"] else ""), title_justify="left")
    for c in ("config", "samples", "per sample", "p50", "p95", "max"):
        t.add_column(c, justify="left" if c in ("config", "per sample") else "right")
    names = {"images_per_sample": "images", "image_tokens": "image tokens", "words": "words",
             "text_tokens": "text tokens", "tokens": "text + image tokens"}
    for config, e in b["configs"].items():
        for i, (k, label) in enumerate((k, v) for k, v in names.items() if k in e):
            t.add_row(config if not i else "", f"{e['samples']:,}" if not i else "", label,
                      *(f"{e[k].get(p, 0):,}" for p in ("p50", "p95", "max")))
    return t


def validate(dataset: DatasetDir,
             no_hashes: Annotated[bool, typer.Option("--no-hashes", help="Skip the sha256 check of files.")] = False,
             tolerance: Annotated[float, typer.Option("--tolerance",
                                                      help="Replay tolerance in metres (on the floor).")] = 0.5,
             as_json: Annotated[bool, typer.Option("--json", help="Print the full report, with the replay "
                                                   "deviation of every episode, as JSON.")] = False) -> None:
    """Check schemas, hashes and invariants; replay episodes that carry ground truth."""
    from dataclasses import asdict

    from navida_data.reports.validate import MAX_LISTED
    from navida_data.reports.validate import validate as run

    rep = run(dataset, hashes=not no_hashes, replay_tolerance_m=tolerance)
    if as_json:
        typer.echo(json.dumps({"ok": rep.ok, "checked": dict(rep.checked),
                               "problems": [asdict(p) for p in rep.problems],
                               "replay": rep.replay}, indent=2))
        if not rep.ok:
            raise typer.Exit(1)
        return
    t = Table(title=f"validate {dataset}", title_justify="left")
    for c in ("check", "items", "problems"):
        t.add_column(c, justify="right" if c != "check" else "left")
    for check, nprob in rep.by_check().items():
        t.add_row(check, f"{rep.checked.get(check, 0):,}", f"[red]{nprob}[/red]" if nprob else "0")
    console.print(t)
    if rep.replay:
        mx = max(r["max_m"] for r in rep.replay)
        mean = sum(r["mean_m"] for r in rep.replay) / len(rep.replay)
        flagged = sum(not r["ok"] for r in rep.replay)
        console.print(kv_table("replay against ground-truth locations", {
            "episodes replayed": len(rep.replay), "max deviation (m)": f"{mx:.4f}",
            "mean deviation (m)": f"{mean:.4f}", "over tolerance": flagged}))
    for p in rep.problems[:MAX_LISTED]:
        ep = f" episode {p.episode}" if p.episode else ""
        console.print(f"[red]{p.check}[/red] {p.where}{ep}: {p.message}", highlight=False)
    if len(rep.problems) > MAX_LISTED:
        console.print(f"... and {len(rep.problems) - MAX_LISTED} more problems")
    if not rep.ok:
        raise typer.Exit(1)
    console.print("[green]ok[/green]")


def inspect(dataset: DatasetDir,
            sample: Annotated[str, typer.Option("--sample", help="Sample id, e.g. synth-s0-000000:ids:00:000.")],
            out: Annotated[Path, typer.Option("--out", "-o", help="PNG to write.")]) -> None:
    """Draw one sample's images with its prompt and target to a PNG contact sheet."""
    from navida_data.reports.inspect import contact_sheet

    row = contact_sheet(dataset, sample, out)
    console.print(kv_table(row["sample_id"], {"target": row["target_text"],
                                              "frames": [r["step"] for r in row["frames"]],
                                              "written": str(out)}))


def schemas(out: Annotated[Path, typer.Option("--out", "-o", help="Directory for the JSON files.")] = Path("schemas")
            ) -> None:
    """Export the versioned Arrow schemas as JSON (the files in schemas/)."""
    from navida_data.storage.schemas import export_schemas

    for p in export_schemas(out):
        console.print(str(p))
