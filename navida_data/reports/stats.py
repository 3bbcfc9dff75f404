"""Dataset statistics as map/reduce: per-shard counts (pure numpy/python) merged by one function.

Includes the paper's two figures: the distribution of atomic actions per HPAC chunk in the IDS
data, and chunk size along normalised navigation progress (10 bins).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from navida_data.core.actions import Action
from navida_data.engine import tracked
from navida_data.errors import ConfigError
from navida_data.storage.manifest import load_manifest, require_stage, shard_ids
from navida_data.storage.model import Manifest
from navida_data.storage.shards import read_shard

PROGRESS_BINS = 10
LENGTH_BIN = 10
COUNTED = {
    "ids": "chunks of the IDS chunkings that make a triplet: stop-only chunks are left out (build-ids drops them)",
    "vln": "every chunk of every record's VLN chunking (each gives one sample)",
}
"""Which chunks the figures of each task count."""


def _stop_only(chunk: dict[str, Any]) -> bool:
    subs = chunk["sub_actions"]
    return len(subs) == 1 and subs[0]["action"] == Action.STOP


def shard_stats(traj: list[dict[str, Any]], chunks: list[dict[str, Any]]) -> dict[str, Any]:
    """Counts of one shard. ``traj``: rows with source, split, actions, num_frames; ``chunks``: rows
    of the chunks table."""
    s: dict[str, Any] = {
        "episodes": Counter(), "input_episodes": Counter(), "stop_only": Counter(), "frames": Counter(),
        "actions": Counter(), "length": Counter(),
        "atomic": {"vln": Counter(), "ids": Counter()}, "subs": {"vln": Counter(), "ids": Counter()},
        "progress": {t: np.zeros((3, PROGRESS_BINS)).tolist() for t in ("vln", "ids")},
    }
    for r in traj:
        key = f"{r['source']}/{r['split']}"
        s["episodes"][key] += 1
        s["input_episodes"][key] += len(r.get("source_episode_ids") or [None])
        s["frames"][key] += r["num_frames"]
        s["actions"].update(Action(a).name for a in r["actions"])
        s["length"][len(r["actions"]) // LENGTH_BIN * LENGTH_BIN] += 1
    for row in chunks:
        task, n = row["task"], max(row["num_actions"], 1)
        prog = np.array(s["progress"][task])
        for c in row["chunks"]:
            if task == "ids" and _stop_only(c):
                s["stop_only"]["ids"] += 1
                continue  # not an IDS triplet
            s["atomic"][task][c["num_atomic"]] += 1
            s["subs"][task][len(c["sub_actions"])] += 1
            b = min(int((c["start_step"] + c["num_atomic"] / 2) / n * PROGRESS_BINS), PROGRESS_BINS - 1)
            prog[0, b] += 1
            prog[1, b] += c["num_atomic"]
            prog[2, b] += c["num_atomic"] ** 2
        s["progress"][task] = prog.tolist()
    return s


def merge(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """Merge two shard stats (pure)."""
    out: dict[str, Any] = {}
    for k in a:
        if isinstance(a[k], Counter):
            out[k] = a[k] + b[k]
        elif k == "progress":
            out[k] = {t: (np.array(a[k][t]) + np.array(b[k][t])).tolist() for t in a[k]}
        else:
            out[k] = {t: a[k][t] + b[k][t] for t in a[k]}
    return out


def collect(root: Path, tokenizer: str | None = None, image_size: tuple[int, int] = (308, 252)) -> dict[str, Any]:
    """Aggregate stats of the dataset at ``root`` (needs ingest and chunk), with the token budget
    of each built samples config (:func:`token_budget`)."""
    m = load_manifest(root)
    require_stage(m, root, "ingest", "navida-data ingest ...")
    require_stage(m, root, "chunk", f"navida-data chunk {root}")
    total: dict[str, Any] | None = None
    shards = shard_ids(m)
    for k in tracked(shards, "stats", len(shards)):
        traj = read_shard(root, "trajectories", k,
                          columns=["source", "split", "source_episode_ids", "actions", "num_frames"]).to_pylist()
        chunks = read_shard(root, "chunks", k).to_pylist()
        s = shard_stats(traj, chunks)
        total = s if total is None else merge(total, s)
    assert total is not None
    out = summarise(total, m)
    out["token_budget"] = token_budget(root, tokenizer, image_size)
    return out


def _hist(c: Counter[Any]) -> dict[str, int]:
    return {str(k): int(c[k]) for k in sorted(c)}


def summarise(s: dict[str, Any], m: Manifest) -> dict[str, Any]:
    """JSON-ready summary with derived figures."""
    out: dict[str, Any] = {
        "episodes": _hist(s["episodes"]), "input_episodes": _hist(s["input_episodes"]),
        "frames": _hist(s["frames"]),
        "action_mix": _hist(s["actions"]),
        "episode_length": {f"{k}-{k + LENGTH_BIN - 1}": int(v) for k, v in sorted(s["length"].items())},
        "samples": {t: st["counts"].get("samples") if (st := m["stages"].get(t)) else None for t in ("ids", "vln")},
        "rejected": m["stages"]["ingest"]["counts"]["rejected"],
        "chunking": m["stages"]["chunk"]["config"],
    }
    for task in ("ids", "vln"):
        atomic = s["atomic"][task]
        total = sum(atomic.values())
        prog = np.array(s["progress"][task])
        cnt = np.maximum(prog[0], 1)
        mean = prog[1] / cnt
        std = np.sqrt(np.maximum(prog[2] / cnt - mean ** 2, 0))
        out[task] = {
            "counted": COUNTED[task],
            "chunks": int(total),
            "atomic_per_chunk": _hist(atomic),
            "sub_actions_per_chunk": _hist(s["subs"][task]),
            "fraction_3_to_5": (sum(atomic[k] for k in (3, 4, 5)) / total) if total else 0.0,
            "mean_atomic_per_chunk": (sum(k * v for k, v in atomic.items()) / total) if total else 0.0,
            "progress_bins": {"count": prog[0].astype(int).tolist(), "mean_atomic": mean.round(4).tolist(),
                              "std_atomic": std.round(4).tolist()},
        }
    out["ids"]["stop_only_chunks_left_out"] = int(s["stop_only"]["ids"])
    return out


# The token budget of a sample under Qwen2.5-VL (its processor is Qwen2-VL's): each image is resized
# to multiples of patch * merge pixels (``smart_resize``) and gives one token per merge x merge patches
PATCH, MERGE = 14, 2
MIN_PIXELS, MAX_PIXELS = 56 * 56, 28 * 28 * 1280
"""Qwen2-VL's image processor defaults (Qwen2.5-VL's checkpoints keep the minimum; a processor
built with another ``max_pixels`` changes the count only for images larger than 1280 tokens)."""
PERCENTILES = (50, 95)


def smart_resize(height: int, width: int, factor: int = PATCH * MERGE, min_pixels: int = MIN_PIXELS,
                 max_pixels: int = MAX_PIXELS) -> tuple[int, int]:
    """(height, width) an image is resized to by Qwen2-VL's image processor: each side rounded
    (Python's round, half to even) to a multiple of ``factor``, then scaled down (floor) or up (ceil)
    by one factor to keep the area within [min_pixels, max_pixels], the aspect ratio near."""
    if min(height, width) < 1:
        raise ConfigError(f"image size must be > 0, got {width}x{height}")
    if max(height, width) / min(height, width) > 200:
        raise ConfigError(f"aspect ratio of {width}x{height} is over 200, which Qwen2-VL's processor refuses")
    h, w = round(height / factor) * factor, round(width / factor) * factor
    if h * w > max_pixels:
        beta = math.sqrt(height * width / max_pixels)
        h, w = math.floor(height / beta / factor) * factor, math.floor(width / beta / factor) * factor
    elif h * w < min_pixels:
        beta = math.sqrt(min_pixels / (height * width))
        h, w = math.ceil(height * beta / factor) * factor, math.ceil(width * beta / factor) * factor
    return h, w


def image_tokens(width: int, height: int, patch: int = PATCH, merge: int = MERGE) -> int:
    """Tokens one image of ``width`` x ``height`` takes in Qwen2.5-VL: 308x252 gives 11 x 9 = 99."""
    h, w = smart_resize(height, width, patch * merge)
    return (h // (patch * merge)) * (w // (patch * merge))


def load_tokenizer(spec: str) -> Callable[[list[str]], list[int]]:
    """Token counts of texts: ``spec`` a ``tokenizer.json`` (the ``tokenizers`` library), or a
    directory or model name ``transformers.AutoTokenizer`` loads (the ``vlm`` extra)."""
    p = Path(spec)
    try:
        if p.is_file():
            from tokenizers import Tokenizer

            tok = Tokenizer.from_file(str(p))
            return lambda texts: [len(e.ids) for e in tok.encode_batch(texts, add_special_tokens=False)]
        from transformers import AutoTokenizer

        auto = AutoTokenizer.from_pretrained(spec)
    except ImportError as e:
        raise ConfigError(f"--tokenizer needs the vlm extra (pip install 'navida-data[vlm]'): {e}") from e
    except (OSError, ValueError) as e:
        raise ConfigError(f"--tokenizer {spec}: cannot load a tokenizer from it ({str(e).splitlines()[0]})") from e
    return lambda texts: [len(ids) for ids in auto(texts, add_special_tokens=False)["input_ids"]]


def sample_text(row: dict[str, Any]) -> str:
    """The text of a sample a model reads and writes: system prompt, prompt, answer."""
    return "\n".join(str(row.get(k) or "") for k in ("system_prompt", "prompt", "target_text"))


def shard_budget(rows: list[dict[str, Any]], count_tokens: Callable[[list[str]], list[int]] | None,
                 per_image: int) -> dict[str, Counter[int]]:
    """Histograms of one samples shard: images per sample, words, and where tokens are counted,
    text tokens and text + image tokens per sample."""
    texts = [sample_text(r) for r in rows]
    images = [len(r["frames"]) for r in rows]
    out: dict[str, Counter[int]] = {"images": Counter(images), "words": Counter(len(t.split()) for t in texts)}
    if count_tokens is not None:
        tokens = count_tokens(texts)
        out["text_tokens"] = Counter(tokens)
        out["tokens"] = Counter(t + n * per_image for t, n in zip(tokens, images))
    return out


def percentiles(hist: Counter[int]) -> dict[str, int]:
    """p50, p95 (nearest rank) and max of a histogram of ints."""
    n, out = sum(hist.values()), {}  # type: ignore[var-annotated]
    if not n:
        return {}
    keys = sorted(hist)
    cum = np.cumsum([hist[k] for k in keys])
    for p in PERCENTILES:
        out[f"p{p}"] = int(keys[int(np.searchsorted(cum, math.ceil(p / 100 * n)))])
    out["max"] = int(keys[-1])
    return out


def token_budget(root: Path, tokenizer: str | None = None, image_size: tuple[int, int] = (308, 252)) -> dict[str, Any]:
    """Per built samples config: images per sample, image tokens (Qwen2.5-VL's rule at
    ``image_size``, W x H, the size the loader resizes to), words and, with a ``tokenizer``, text
    tokens and text + image tokens per sample, each as p50/p95/max."""
    from navida_data.reader import Reader

    reader = Reader(root)
    count = load_tokenizer(tokenizer) if tokenizer else None
    per_image = image_tokens(*image_size)
    rule = {"model": "Qwen2.5-VL", "patch": PATCH, "merge": MERGE, "image_size": list(image_size),
            "resized_to": list(smart_resize(image_size[1], image_size[0])[::-1]), "tokens_per_image": per_image,
            "tokenizer": tokenizer}
    out: dict[str, Any] = {"rule": rule, "configs": {}}
    for config in reader.configs:
        total: dict[str, Counter[int]] = {}
        for k in range(reader.num_shards):
            rows = list(reader.iter_shard(config, k, images=False, columns=["system_prompt", "prompt", "target_text"]))
            for key, hist in shard_budget(rows, count, per_image).items():
                total[key] = total.get(key, Counter()) + hist
        image_tok = Counter({n * per_image: c for n, c in total["images"].items()})
        entry = {"samples": sum(total["images"].values()), "images_per_sample": percentiles(total["images"]),
                 "image_tokens": percentiles(image_tok), "words": percentiles(total["words"])}
        if "text_tokens" in total:
            entry["text_tokens"] = percentiles(total["text_tokens"])
            entry["tokens"] = percentiles(total["tokens"])
        out["configs"][config] = entry
    return out


def plot(summary: dict[str, Any], path: Path) -> None:
    """The paper's two figures, plus sub-actions per chunk and the action mix, as one PNG."""
    import matplotlib.pyplot as plt

    fig = figure(summary)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def figure(summary: dict[str, Any]) -> Any:
    """The matplotlib figure of :func:`plot` (the caller closes it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    fig, ax = plt.subplots(2, 2, figsize=(11, 8))
    ids = summary["ids"]
    ks = [int(k) for k in ids["atomic_per_chunk"]]
    vs = list(ids["atomic_per_chunk"].values())
    tot = max(sum(vs), 1)
    ax[0, 0].bar(ks, [100 * v / tot for v in vs], color="#4c72b0")
    ax[0, 0].set(title="(a) Atomic actions per HPAC chunk (IDS triplets; stop-only chunks left out)",
                 xlabel="atomic actions per chunk",
                 ylabel="% of chunks", xticks=range(1, 10))
    centres = (np.arange(PROGRESS_BINS) + 0.5) / PROGRESS_BINS
    for task, colour in (("ids", "#4c72b0"), ("vln", "#dd8452")):
        pb = summary[task]["progress_bins"]
        mean, std = np.array(pb["mean_atomic"]), np.array(pb["std_atomic"])
        ax[0, 1].plot(centres, mean, "o-", color=colour, label=task.upper())
        ax[0, 1].fill_between(centres, mean - std, mean + std, color=colour, alpha=0.15)
    ax[0, 1].set(title="(b) Chunk size along navigation progress", xlabel="normalised progress",
                 ylabel="atomic actions per chunk", xlim=(0, 1))
    ax[0, 1].legend()
    width = 0.4
    for off, task, colour in ((-width / 2, "ids", "#4c72b0"), (width / 2, "vln", "#dd8452")):
        d = summary[task]["sub_actions_per_chunk"]
        ax[1, 0].bar([int(k) + off for k in d], list(d.values()), width, color=colour, label=task.upper())
    subs = sorted({int(k) for task in ("ids", "vln") for k in summary[task]["sub_actions_per_chunk"]})
    ax[1, 0].set(title="Sub-actions per chunk", xlabel="sub-actions", ylabel="chunks", xticks=subs)
    ax[1, 0].yaxis.set_major_locator(MaxNLocator(integer=True))  # counts of chunks: whole numbers
    ax[1, 0].legend()
    mix = summary["action_mix"]
    ax[1, 1].bar(list(mix), list(mix.values()), color="#55a868")
    ax[1, 1].set(title="Atomic action mix", ylabel="actions")
    fig.suptitle(f"navida-data: {sum(summary['episodes'].values())} trajectories "
                 f"({sum(summary['input_episodes'].values())} input episodes), {ids['chunks']} IDS chunks, "
                 f"p={summary['chunking']['p']}, n={summary['chunking']['n']}")
    ax[1, 1].yaxis.set_major_locator(MaxNLocator(integer=True))
    fig.tight_layout()
    return fig
