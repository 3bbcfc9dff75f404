"""A PyTorch ``IterableDataset`` over a dataset directory: IDS and VLN samples with decoded images.

Shards are the unit of work: the dataset's shards are dealt out to the (rank, DataLoader worker)
pairs, ``rank * num_workers + worker`` taking every ``world_size * num_workers``-th shard of the
epoch's shard order, so the union over all ranks and workers is the dataset, each sample once.
Within a shard the configs (``vln`` and ``ids``) are read side by side over one pass of the
shard's frames (:class:`navida_data.reader.ShardFrames`), so every frame is read and decoded once
per shard pass however many samples reference it; images are decoded with OpenCV to RGB and
resized to 308x252 (W x H) as NaVIDA trains.

Mixing: by default a shard's samples are interleaved in proportion to the configs' counts (each
next sample comes from a config with probability remaining / total remaining), so an epoch holds
every sample once. With ``ratio`` (one weight per config) each next sample comes from config
*i* with probability ``ratio[i] / sum(ratio)``; the first config sets the epoch (each of its
samples once), the others are cycled or cut to keep the ratio. Shuffling is seeded: the shard
order by (seed, epoch), the interleave and a bounded buffer of ``shuffle_buffer`` samples by
(seed, epoch, rank, worker).

>>> from torch.utils.data import DataLoader
>>> from navida_data.train.loader import LoaderConfig, NavidaDataset, collate
>>> ds = NavidaDataset("shards", LoaderConfig(seed=0))                  # doctest: +SKIP
>>> batch = next(iter(DataLoader(ds, batch_size=8, num_workers=2, collate_fn=collate)))  # doctest: +SKIP
>>> batch["images"].shape, batch["num_images"]   # (sum of images, 3, 252, 308), per sample  # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import cv2
import numpy as np
import torch
from torch.utils.data import IterableDataset, get_worker_info

from navida_data.errors import ConfigError
from navida_data.reader import Decode, Reader, ShardFrames

T = TypeVar("T")
TEXT_COLUMNS = ("sample_id", "episode_id", "system_prompt", "prompt", "target_text")


@dataclass(frozen=True)
class LoaderConfig:
    """configs: sample configs to read, mixed; ratio: one weight per config (None: in proportion
    to their counts); shuffle_buffer: samples held for shuffling (0: shard order, no shuffle);
    seed: of the shard order, the interleave and the buffer; decode: size and filter of the
    images; rank / world_size: this process's place in distributed training (None: from
    ``torch.distributed`` when it is initialised, else 0 of 1)."""

    configs: tuple[str, ...] = ("vln", "ids")
    ratio: tuple[float, ...] | None = None
    shuffle_buffer: int = 1024
    seed: int = 0
    decode: Decode = field(default_factory=Decode)
    rank: int | None = None
    world_size: int | None = None

    def __post_init__(self) -> None:
        if not self.configs or len(set(self.configs)) != len(self.configs):
            raise ConfigError(f"loader configs must be distinct and non-empty, got {self.configs}")
        if self.ratio is not None and (len(self.ratio) != len(self.configs) or min(self.ratio) < 0
                                       or self.ratio[0] <= 0):
            raise ConfigError(f"ratio needs one weight >= 0 per config {self.configs} (the first > 0), "
                              f"got {self.ratio}")
        if self.shuffle_buffer < 0:
            raise ConfigError(f"shuffle_buffer must be >= 0, got {self.shuffle_buffer}")
        if (self.rank is None) != (self.world_size is None):
            raise ConfigError("give both rank and world_size, or neither")
        if self.world_size is not None and self.rank is not None and not 0 <= self.rank < self.world_size:
            raise ConfigError(f"rank {self.rank} is not in 0..{self.world_size - 1}")


def shuffled(items: Iterable[T], buffer: int, rng: np.random.Generator) -> Iterator[T]:
    """``items`` shuffled within a bounded buffer: each incoming item replaces a uniformly drawn
    buffered one, which is yielded; the last ``buffer`` items are yielded in a random order."""
    buf: list[T] = []
    for x in items:
        if len(buf) < buffer:
            buf.append(x)
            continue
        i = int(rng.integers(buffer))
        out, buf[i] = buf[i], x
        yield out
    for i in rng.permutation(len(buf)):
        yield buf[i]


def worker_shards(num_shards: int, rank: int, world_size: int, worker: int, num_workers: int,
                  order: Sequence[int] | None = None) -> list[int]:
    """The shards of one (rank, worker): every ``world_size * num_workers``-th of ``order``."""
    order = list(range(num_shards)) if order is None else list(order)
    return order[rank * num_workers + worker::world_size * num_workers]


class NavidaDataset(IterableDataset):  # type: ignore[type-arg]
    """IDS and VLN samples of a dataset directory as dicts of tensors and strings.

    Each sample: ``images`` its N images in prompt order, a list of ``uint8`` tensors (3, H, W)
    (read-only views: a frame shared by several samples is decoded once and shared),
    ``config`` (``vln`` or ``ids``), and the text columns ``sample_id``, ``episode_id``,
    ``system_prompt``, ``prompt``, ``target_text``. Batch them with :func:`collate`. Call
    :meth:`set_epoch` before each epoch for a new shuffle.
    """

    def __init__(self, root: Path | str, cfg: LoaderConfig = LoaderConfig()) -> None:
        super().__init__()
        self.root, self.cfg, self.epoch = Path(root), cfg, 0
        reader = Reader(self.root)
        self.num_shards = reader.num_shards
        self.counts = {c: reader.shard_samples(c) for c in cfg.configs}  # checks each config is built

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def num_samples(self) -> dict[str, int]:
        """Samples per config in the dataset (one epoch delivers these with the default mixing)."""
        return {c: sum(v.values()) for c, v in self.counts.items()}

    def _place(self) -> tuple[int, int, int, int]:
        if self.cfg.rank is not None and self.cfg.world_size is not None:
            rank, world = self.cfg.rank, self.cfg.world_size
        elif torch.distributed.is_available() and torch.distributed.is_initialized():
            rank, world = torch.distributed.get_rank(), torch.distributed.get_world_size()
        else:
            rank, world = 0, 1
        wi = get_worker_info()
        return rank, world, (wi.id if wi else 0), (wi.num_workers if wi else 1)

    def shards(self) -> list[int]:
        """This process's shards for the current epoch, in order."""
        rank, world, worker, nw = self._place()
        order = list(range(self.num_shards))
        if self.cfg.shuffle_buffer:
            order = [int(k) for k in np.random.default_rng([self.cfg.seed, self.epoch]).permutation(order)]
        return worker_shards(self.num_shards, rank, world, worker, nw, order)

    def __iter__(self) -> Iterator[dict[str, Any]]:
        rank, world, worker, nw = self._place()
        if get_worker_info() is not None:
            cv2.setNumThreads(1)
        rng = np.random.default_rng([self.cfg.seed, self.epoch, rank, worker])
        reader = Reader(self.root)
        rows: Iterator[dict[str, Any]] = (row for k in self.shards() for row in self._mix(reader, k, rng))
        if self.cfg.shuffle_buffer:
            rows = shuffled(rows, self.cfg.shuffle_buffer, rng)
        for row in rows:
            yield _to_torch(row)

    def _stream(self, reader: Reader, config: str, shard: int, frames: ShardFrames, i: int) -> Iterator[dict[str, Any]]:
        for row in reader.iter_shard(config, shard, decode=self.cfg.decode, columns=list(TEXT_COLUMNS),
                                     frames=frames, stream=i):
            row["config"] = config
            yield row

    def _mix(self, reader: Reader, shard: int, rng: np.random.Generator) -> Iterator[dict[str, Any]]:
        configs = self.cfg.configs
        frames = ShardFrames(self.root, shard, self.cfg.decode)
        left = np.array([self.counts[c].get(shard, 0) for c in configs], dtype=np.int64)
        streams = [self._stream(reader, c, shard, frames, i) for i, c in enumerate(configs)]
        if self.cfg.ratio is None:
            while left.sum() > 0:
                i = int(rng.choice(len(configs), p=left / left.sum()))
                left[i] -= 1
                yield next(streams[i])
            return
        w = np.array([r if left[i] > 0 else 0.0 for i, r in enumerate(self.cfg.ratio)], dtype=np.float64)
        while left[0] > 0:  # the first config sets the epoch
            i = int(rng.choice(len(configs), p=w / w.sum()))
            row = next(streams[i], None)
            if row is None:  # cycle the others
                streams[i] = self._stream(reader, configs[i], shard, frames, i)
                row = next(streams[i])
            left[0] -= i == 0
            yield row


def _to_torch(row: dict[str, Any]) -> dict[str, Any]:
    row.pop("frames", None)
    # (3, H, W) views of the (H, W, 3) frames decoded once: no copy until collate
    row["images"] = [torch.from_numpy(a).permute(2, 0, 1) for a in row.pop("images")]
    return row


def collate(batch: list[dict[str, Any]]) -> dict[str, Any]:
    """A batch: ``images`` all samples' images stacked (sum N, 3, H, W; in channels-last memory
    format, which torch convolutions take as it is: ``.contiguous()`` makes it NCHW), ``num_images`` a
    long tensor of N per sample, and the string fields as lists (the layout Qwen2.5-VL-style
    processors take: a flat image list and one text per sample)."""
    hwc = torch.stack([im.permute(1, 2, 0) for b in batch for im in b["images"]])  # one copy
    out: dict[str, Any] = {"images": hwc.permute(0, 3, 1, 2),
                           "num_images": torch.tensor([len(b["images"]) for b in batch], dtype=torch.long)}
    for k in ("config", *TEXT_COLUMNS):
        out[k] = [b[k] for b in batch]
    return out
