"""Training examples in memory, read once through the public reader, and batches by step.

The samples of one split (``train`` by default) are read with :class:`navida_data.reader.Reader`
(the one join of samples to frames), their images decoded and resized to the model's size once;
each frame is held once however many samples use it. A batch is a pure function of
``(seed, step)``: the step's own generator draws its sample indices, so a run resumed at step ``s``
sees exactly the batches an uninterrupted run sees, with no sampler state to save.

Why not :class:`navida_data.train.loader.NavidaDataset`: that streaming loader is built for epochs over
datasets larger than memory (shards dealt to workers, a shuffle buffer); the reference model trains on
one split of a small synthetic build, on a subset of its episodes (``--train-episodes``), and resumes
mid-epoch to identical weights, which random access by step gives for free.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from navida_data.core.hpac import stable_seed
from navida_data.errors import DatasetError
from navida_data.reader import Decode, Reader, decode_image
from navida_data.train.config import ModelConfig
from navida_data.train.model import Example, ids_example, vln_example

FrameKey = tuple[str, int]


@dataclass(frozen=True)
class Item:
    """A sample as frame keys into :attr:`TrainingData.frames`."""

    sample_id: str
    task: str
    frames: tuple[FrameKey, ...]
    instruction: str | None
    target_text: str


def model_decode(cfg: ModelConfig, interpolation: str = "area") -> Decode:
    """How training and evaluation decode images for the model (the same for stored and rendered views)."""
    return Decode((cfg.image_w, cfg.image_h), interpolation)


class TrainingData:
    """VLN and IDS items of ``split``, restricted to the first ``max_episodes`` episodes by id when given."""

    def __init__(self, root: Path, tasks: Iterable[str], decode: Decode, split: str = "train",
                 max_episodes: int | None = None) -> None:
        self.root = Path(root)
        reader = Reader(self.root)
        self.tasks = tuple(tasks)
        rows: dict[str, list[dict[str, Any]]] = {}
        episodes: set[str] = set()
        for task in self.tasks:
            if task not in reader.configs:
                hint = "build-ids" if task == "ids" else "build-vln"
                raise DatasetError(f"{self.root}: config {task!r} has not been built; run "
                                   f"`navida-data {hint} {self.root}` first")
            rows[task] = []
            for k in range(reader.num_shards):
                for r in reader.iter_shard(task, k, images=False):
                    if r["split"] == split:
                        r["shard"] = k
                        rows[task].append(r)
            episodes.update(r["episode_id"] for r in rows[task])
        if not episodes:
            raise DatasetError(f"{self.root}: no samples of split {split!r}")
        chosen = sorted(episodes)
        if max_episodes is not None:
            if max_episodes > len(chosen):
                raise DatasetError(f"{self.root}: {max_episodes} training episodes asked for, split {split!r} "
                                   f"has {len(chosen)}")
            chosen = chosen[:max_episodes]
        self.episodes = tuple(chosen)
        keep = set(chosen)
        self.items: dict[str, list[Item]] = {}
        for task in self.tasks:
            self.items[task] = [
                Item(r["sample_id"], task, tuple((f["episode_id"], int(f["step"])) for f in r["frames"]),
                     r.get("instruction") if task == "vln" else None, r["target_text"])
                for r in rows[task] if r["episode_id"] in keep]
            if not self.items[task]:
                raise DatasetError(f"{self.root}: no {task} samples in the chosen episodes")
        shards = sorted({r["shard"] for task in self.tasks for r in rows[task] if r["episode_id"] in keep})
        self.frames = self._load_frames(reader, decode, keep, shards)

    def _load_frames(self, reader: Reader, decode: Decode, keep: set[str],
                     shards: list[int]) -> dict[FrameKey, np.ndarray]:
        """Decode each frame the items use, once: the reader resolves the samples' images as stored bytes
        (no decoding) in the shards that hold the chosen episodes, and only their frames are decoded."""
        frames: dict[FrameKey, np.ndarray] = {}
        needed = {k for items in self.items.values() for it in items for k in it.frames}
        for task in self.tasks:
            for r in reader.iter_samples(task, shards, columns=["episode_id"]):
                if r["episode_id"] not in keep:
                    continue
                for ref, blob in zip(r["frames"], r["images"]):
                    key = (ref["episode_id"], int(ref["step"]))
                    if key in needed and key not in frames:
                        frames[key] = decode_image(blob, decode, f"{self.root}: frame {key[1]} of episode {key[0]}")
            if len(frames) == len(needed):
                break
        return frames

    def example(self, item: Item) -> Example:
        imgs = [self.frames[k] for k in item.frames]
        if item.task == "ids":
            return ids_example(imgs[0], imgs[1], item.target_text)
        return vln_example(imgs[:-1], imgs[-1], item.instruction or "", item.target_text)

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
