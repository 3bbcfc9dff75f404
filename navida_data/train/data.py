"""Training examples in memory, read once through the public reader, and batches by step.

The samples of one split (``train`` by default) are read with :class:`navida_data.reader.Reader`;
the frames they use are decoded and resized to the model's size ONCE into one ``uint8`` array
(N, H, W, 3) that is cached on disk (:func:`frame_cache`, keyed by the dataset's manifest hash, the
split, the size and the filter) and memory-mapped by every later run, so training never waits on
JPEG decoding and parallel runs share the pages. A batch is a pure function of ``(seed, step)``: the
step's own generator draws its sample indices, so a run resumed at step ``s`` sees exactly the
batches an uninterrupted run sees, with no sampler state to save.

Episodes: the split's episodes sorted by id; the last ``holdout`` of them are held out (never
trained on: the validation loss of early stopping is measured on them), and ``max_episodes`` takes
the first N of the rest. Every run on a dataset therefore holds out the same episodes whatever its
``max_episodes``.

Why not :class:`navida_data.train.loader.NavidaDataset`: that streaming loader is built for epochs over
datasets larger than memory (shards dealt to workers, a shuffle buffer); the reference model trains on
one split of a small synthetic build, on a subset of its episodes (``--train-episodes``), and resumes
mid-epoch to identical weights, which random access by step gives for free.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
from collections import deque
from collections.abc import Iterable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from navida_data.core.grammar import canonical, parse, render
from navida_data.core.hpac import stable_seed
from navida_data.errors import DatasetError, GrammarError
from navida_data.reader import Decode, Reader, decode_frame_rows
from navida_data.storage.shards import read_shard, write_bytes_atomic
from navida_data.train.config import ModelConfig, Targets
from navida_data.train.model import Example, ids_example, vln_example

FrameKey = tuple[str, int]
CACHE_FORMAT = "navida-data-frame-cache/1"


@dataclass(frozen=True)
class Item:
    """A sample as indices into :attr:`TrainingData.images`."""

    sample_id: str
    task: str
    episode_id: str
    frames: tuple[int, ...]
    instruction: str | None
    target_text: str
    steps: tuple[int, ...] = ()


def model_decode(cfg: ModelConfig, interpolation: str = "area") -> Decode:
    """How training and evaluation decode images for the model (the same for stored and rendered views)."""
    return Decode((cfg.image_w, cfg.image_h), interpolation)


def default_cache_dir() -> Path:
    """``$NAVIDA_CACHE`` or ``$XDG_CACHE_HOME/navida-data`` (``~/.cache/navida-data``)."""
    env = os.environ.get("NAVIDA_CACHE")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "navida-data"


def manifest_hash(root: Path) -> str:
    """The first 16 hex digits of the SHA-256 of the dataset's ``manifest.json`` (what was built, and how)."""
    try:
        return hashlib.sha256((Path(root) / "manifest.json").read_bytes()).hexdigest()[:16]
    except FileNotFoundError:
        raise DatasetError(f"{root}: no manifest.json; build the dataset first") from None


def _read_rows(reader: Reader, root: Path, tasks: Sequence[str], split: str) -> dict[str, list[dict[str, Any]]]:
    rows: dict[str, list[dict[str, Any]]] = {}
    for task in tasks:
        if task not in reader.configs:
            hint = "build-ids" if task == "ids" else "build-vln"
            raise DatasetError(f"{root}: config {task!r} has not been built; run `navida-data {hint} {root}` first")
        rows[task] = [r for k in range(reader.num_shards) for r in reader.iter_shard(task, k, images=False)
                      if r["split"] == split]
    return rows


def _frame_jobs(root: Path, index: dict[FrameKey, int]) -> Iterator[tuple[int, list[int], np.ndarray]]:
    """Per shard of the frames table, the rows that hold frames of ``index`` and each one's place in it."""
    for shard in range(Reader(root).num_shards):
        table = read_shard(root, "frames", shard, columns=["episode_id", "step"])
        rows, places = [], []
        for j, (e, s) in enumerate(zip(table.column("episode_id").to_pylist(), table.column("step").to_pylist())):
            i = index.get((e, int(s)))
            if i is not None:
                rows.append(j)
                places.append(i)
        if rows:
            yield shard, rows, np.asarray(places, np.int64)


def frame_cache(root: Path, split: str, decode: Decode, cache_dir: Path | None,
                needed: set[FrameKey], workers: int = 1) -> tuple[np.ndarray, dict[FrameKey, int]]:
    """The decoded frames of ``needed`` as one (N, H, W, 3) array and each frame's row. Read from the cache
    when it holds this dataset's split at this size (memory-mapped), else decoded from the frames table
    (each frame once; by ``workers`` processes, a shard a job, the same array whatever their number) and
    written there atomically; ``cache_dir=None`` decodes without caching."""
    size = decode.size or (0, 0)
    name = f"{manifest_hash(root)}-{split}-{size[0]}x{size[1]}-{decode.interpolation}"
    if cache_dir is not None:
        keys_path, arr_path = cache_dir / f"{name}.keys.json", cache_dir / f"{name}.npy"
        if keys_path.exists() and arr_path.exists():
            meta = json.loads(keys_path.read_text())
            index = {(e, int(s)): i for i, (e, s) in enumerate(meta["keys"])}
            if meta.get("format") == CACHE_FORMAT and needed <= index.keys():
                return np.load(arr_path, mmap_mode="r"), index
    order = sorted(needed)
    index = {k: i for i, k in enumerate(order)}
    images: np.ndarray | None = None
    found = 0

    def place(decoded: np.ndarray, places: np.ndarray) -> None:
        nonlocal images, found
        if images is None:
            images = np.zeros((len(order), *decoded.shape[1:]), np.uint8)
        images[places] = decoded
        found += len(places)

    jobs = _frame_jobs(Path(root), index)
    if workers <= 1:
        for shard, rows, places in jobs:
            place(decode_frame_rows(root, shard, rows, decode), places)
    else:
        # spawned, not forked: the parent has torch's thread pool (and maybe OpenCV's) running
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            pending: deque[tuple[Future[np.ndarray], np.ndarray]] = deque()
            for shard, rows, places in jobs:
                pending.append((pool.submit(decode_frame_rows, root, shard, rows, decode), places))
                if len(pending) > 2 * workers:          # bounded: at most 2 results per worker waiting
                    fut, at = pending.popleft()
                    place(fut.result(), at)
            while pending:
                fut, at = pending.popleft()
                place(fut.result(), at)
    if images is None or found != len(order):
        raise DatasetError(f"{root}: {len(order) - found} frames that samples of split {split!r} use are missing "
                           f"from the frames table")
    if cache_dir is not None:
        cache_dir.mkdir(parents=True, exist_ok=True)
        tmp = arr_path.with_name(arr_path.name + f".tmp{os.getpid()}.npy")
        np.save(tmp, images)
        os.replace(tmp, arr_path)
        write_bytes_atomic(keys_path, json.dumps({"format": CACHE_FORMAT, "keys": order}).encode())
    return images, index


def _text_input(kind: str, row: dict[str, Any]) -> str | None:
    """What the model reads as text: a VLN sample's instruction; nothing for an IDS triplet, except the
    options of an MCQ one (its answer is a letter of them)."""
    if kind == "vln":
        return str(row.get("instruction") or "")
    prompt = str(row.get("prompt") or "")
    return prompt[prompt.index("Options:"):] if "Options:" in prompt else None


def target_of(text: str, targets: Targets | str = Targets.release) -> str:
    """The decoder's target for a sample's ``target_text`` (:class:`Targets`): the text itself, or
    (``canonical``) its atomic actions in the fewest sub-actions; a text that is not action grammar (an MCQ
    letter) is kept."""
    if Targets(targets) == Targets.release:
        return text
    try:
        subs = parse(text)
    except GrammarError:
        return text
    return render(canonical(subs))


class TrainingData:
    """VLN and IDS items of ``split``: the first ``max_episodes`` of its episodes by id, after the last
    ``holdout`` (at most a fifth of the split's episodes: :attr:`holdout`) are set aside;
    ``holdout_only`` gives those instead."""

    def __init__(self, root: Path, tasks: Iterable[str], decode: Decode, split: str = "train",
                 max_episodes: int | None = None, holdout: int = 0, holdout_only: bool = False,
                 cache_dir: Path | None = None, targets: Targets | str = Targets.release, workers: int = 1) -> None:
        self.root = Path(root)
        self.tasks = tuple(tasks)
        reader = Reader(self.root)
        built: list[str] = [t for t in sorted(reader.configs) if t.startswith(("vln", "ids")) and t not in self.tasks]
        rows = _read_rows(reader, self.root, [*self.tasks, *built], split)
        episodes = sorted({r["episode_id"] for task_rows in rows.values() for r in task_rows})
        if not episodes:
            raise DatasetError(f"{self.root}: no samples of split {split!r}")
        holdout = self.holdout = min(holdout, len(episodes) // 5)
        rest, held = episodes[:len(episodes) - holdout], episodes[len(episodes) - holdout:]
        chosen = held if holdout_only else rest
        if max_episodes is not None and not holdout_only:
            if max_episodes > len(chosen):
                raise DatasetError(f"{self.root}: {max_episodes} training episodes asked for, split {split!r} "
                                   f"has {len(chosen)}" + (f" besides the {holdout} held out" if holdout else ""))
            chosen = chosen[:max_episodes]
        self.episodes = tuple(chosen)
        keep = set(chosen)
        # the cache holds every frame the split's samples use, so runs on any subset of it share one cache
        needed = {(f["episode_id"], int(f["step"])) for task_rows in rows.values() for r in task_rows
                  for f in r["frames"]}
        self.images, index = frame_cache(self.root, split, decode, cache_dir, needed, workers)
        for task in built:
            rows.pop(task)
        self.items: dict[str, list[Item]] = {}
        for task in self.tasks:
            kind = "ids" if task.startswith("ids") else "vln"
            self.items[task] = [
                Item(r["sample_id"], kind, r["episode_id"],
                     tuple(index[(f["episode_id"], int(f["step"]))] for f in r["frames"]),
                     _text_input(kind, r), target_of(r["target_text"], targets),
                     tuple(int(f["step"]) for f in r["frames"]))
                for r in rows[task] if r["episode_id"] in keep]
            if not self.items[task]:
                raise DatasetError(f"{self.root}: no {task} samples in the chosen episodes")
        self.num_frames = len({k for items in self.items.values() for it in items for k in it.frames})

    def example(self, item: Item) -> Example:
        imgs = [self.images[k] for k in item.frames]
        if item.task == "ids":
            ex = ids_example(imgs[0], imgs[1], item.target_text)
            return ex if item.instruction is None else replace(ex, instruction=item.instruction)
        return vln_example(imgs[:-1], imgs[-1], item.instruction or "", item.target_text, item.steps)

    def batch(self, seed: int, step: int, counts: dict[str, int]) -> list[Example]:
        """The examples of training step ``step``: ``counts[task]`` items of each task, drawn with
        replacement by the step's own generator."""
        rng = np.random.Generator(np.random.PCG64(stable_seed(seed, "train-batch", str(step))))
        out: list[Example] = []
        for task in self.tasks:
            n = counts.get(task, 0)
            if n:
                idx = rng.integers(len(self.items[task]), size=n)
                out.extend(self.example(self.items[task][int(i)]) for i in idx)
        return out

    def counts(self) -> dict[str, int]:
        return {t: len(v) for t, v in self.items.items()}
