"""A PyTorch ``IterableDataset`` over a dataset directory: IDS and VLN samples with decoded images,
for one split, in equal parts per distributed rank, resumable mid-epoch.

**The epoch.** The samples of one split (``train`` by default; a shard's split comes from its
trajectories, or from the rows' ``split`` column where a shard holds several) are laid out in one
order that every rank computes alike: the shards in an order seeded by (seed, epoch) (in order
without shuffling), and within a shard the configs (``vln`` and ``ids``) interleaved, seeded by
(seed, epoch, shard). By default the interleave is a uniformly random arrangement of all the
shard's samples, so an epoch holds every sample once. With ``ratio`` (one weight per config) each
next sample comes from config *i* with probability ``ratio[i] / sum(ratio)``; the first config sets
the epoch (each of its samples once), the others are cycled or cut to keep the ratio.

**Ranks and workers.** The epoch's N samples are cut into ``world_size`` contiguous, equal parts,
as ``torch.utils.data.DistributedSampler`` does for a map-style dataset: ``drop_last=False`` (the
default, as there) pads with the epoch's first samples to ``ceil(N / world_size)`` each,
``drop_last=True`` drops the last ``N % world_size``. A rank's part is cut the same way into
contiguous parts for its DataLoader workers, whose sizes depend only on the rank's count: every
rank yields the same number of batches, so no rank waits at a collective for another that has run
out. Contiguous parts keep a worker on few shards. With fewer samples than ranks the dataset
refuses to be built.

**Reading.** A worker knows its whole order before it reads anything: each samples row group and
each frames row group it needs is read once, each distinct frame it needs is decoded and resized
once and kept exactly until its last use in that order (VLN and IDS of one shard share the frames),
so mixing costs no extra reads or decodes. Images are decoded with OpenCV to RGB and resized to
308x252 (W x H) as NaVIDA trains. Shuffling (``shuffle_buffer`` > 0) is a bounded buffer over that
order, seeded by (seed, epoch, rank, worker).

**Epochs and resume.** :meth:`NavidaDataset.set_epoch` writes the epoch to shared memory, so
persistent DataLoader workers see it too. :class:`NavidaLoader` (a ``DataLoader`` with
:func:`collate`) knows which samples each worker has delivered: its ``state_dict()`` after *k*
batches, given to ``load_state_dict()`` of a new loader, yields exactly the rest of that epoch.

>>> from navida_data.train import LoaderConfig, NavidaDataset, NavidaLoader
>>> ds = NavidaDataset("shards", LoaderConfig(seed=0))                  # doctest: +SKIP
>>> loader = NavidaLoader(ds, batch_size=8, num_workers=2)             # doctest: +SKIP
>>> batch = next(iter(loader))                                           # doctest: +SKIP
>>> batch["images"].shape, batch["num_images"]   # (sum of images, 3, 252, 308), per sample  # doctest: +SKIP
"""

from __future__ import annotations

import sys
from bisect import bisect_right
from collections import Counter, deque
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from navida_data.errors import ConfigError, DatasetError
from navida_data.reader import INTERPOLATIONS, Decode, Reader
from navida_data.storage import layout
from navida_data.storage.card import shard_splits
from navida_data.storage.manifest import stage_files
from navida_data.storage.schemas import check_schema, image_bytes_array
from navida_data.storage.shards import table_schema_name

T = TypeVar("T")
TEXT_COLUMNS = ("sample_id", "episode_id", "system_prompt", "prompt", "target_text")
STATE_VERSION = 1
_RGB: int = getattr(cv2, "IMREAD_COLOR_RGB", 0)  # OpenCV >= 4.10 decodes straight to RGB


@dataclass(frozen=True)
class LoaderConfig:
    """configs: sample configs to read, mixed; ratio: one weight per config (None: in proportion
    to their counts); split: the split read (``train``; None: every split); shuffle_buffer:
    samples held for shuffling (0: the epoch's order, shards in order); seed: of the shard order,
    the interleave and the buffer; decode: size and filter of the images; rank / world_size: this
    process's place in distributed training (None: from ``torch.distributed`` when it is
    initialised at construction, else 0 of 1); drop_last: drop the epoch's last ``N % world_size``
    samples instead of padding every rank to ``ceil(N / world_size)`` with the epoch's first ones
    (``DistributedSampler``'s option, with its default)."""

    configs: tuple[str, ...] = ("vln", "ids")
    ratio: tuple[float, ...] | None = None
    shuffle_buffer: int = 1024
    seed: int = 0
    decode: Decode = field(default_factory=Decode)
    rank: int | None = None
    world_size: int | None = None
    split: str | None = "train"
    drop_last: bool = False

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
        if self.split is not None and not self.split:
            raise ConfigError("split must be a split's name (e.g. 'train') or None for every split")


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


def mix_plan(counts: Sequence[int], ratio: Sequence[float] | None,
             rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One shard's interleave of its configs: per sample, (config index, position among that
    config's samples). ``ratio`` None: a uniformly random arrangement of all ``counts`` samples;
    else i.i.d. draws by ``ratio`` (configs without samples left out) until every sample of the
    first config is drawn, the others' positions cycling."""
    n = np.asarray(counts, dtype=np.int64)
    if ratio is None:
        cfg = rng.permutation(np.repeat(np.arange(len(n)), n))
    elif n[0] == 0:
        cfg = np.zeros(0, dtype=np.int64)
    else:
        w = np.where(n > 0, np.asarray(ratio, dtype=np.float64), 0.0)
        p, need, parts = w / w.sum(), int(n[0]), []
        while need > 0:
            d = rng.choice(len(n), size=int(need / p[0] * 1.1) + 8, p=p)
            firsts = np.flatnonzero(d == 0)
            if len(firsts) >= need:
                d = d[:firsts[need - 1] + 1]
            parts.append(d)
            need -= int((d == 0).sum())
        cfg = np.concatenate(parts)
    pos = np.zeros(len(cfg), dtype=np.int64)
    for i, k in enumerate(n):
        sel = cfg == i
        if k:
            pos[sel] = np.arange(int(sel.sum())) % k
    return cfg, pos


def rank_positions(n: int, world_size: int, rank: int, drop_last: bool = False) -> np.ndarray:
    """The positions (in the epoch's order of ``n`` samples) that ``rank`` reads: a contiguous
    ``n // world_size`` (``drop_last``) or ``ceil(n / world_size)``, the padding wrapping to the
    epoch's first samples."""
    m = n // world_size if drop_last else -(-n // world_size)
    return np.arange(rank * m, (rank + 1) * m, dtype=np.int64) % max(n, 1)


def worker_span(m: int, num_workers: int, worker: int) -> tuple[int, int]:
    """[start, stop) of ``worker``'s contiguous part of a rank's ``m`` samples (sizes differ by <= 1)."""
    base, extra = divmod(m, num_workers)
    start = worker * base + min(worker, extra)
    return start, start + base + (worker < extra)


def batches_of(samples: int, batch_size: int, drop_last: bool) -> int:
    return samples // batch_size if drop_last else -(-samples // batch_size)


def round_robin(batches: Sequence[int]) -> Iterator[int]:
    """The worker of each batch a ``DataLoader`` yields (``in_order``) over an iterable dataset
    whose workers make ``batches[w]`` batches each: round robin, exhausted workers skipped."""
    left = list(batches)
    while any(left):
        for w, b in enumerate(left):
            if b:
                left[w] -= 1
                yield w


@dataclass(frozen=True)
class _Part:
    """One shard's files of one table: paths, and the first row of each row group (and the total)."""

    paths: tuple[Path, ...]
    starts: tuple[int, ...]  # len = row groups + 1
    groups: tuple[tuple[int, int], ...]  # (file index, row group in file) per row group

    @property
    def rows(self) -> int:
        return self.starts[-1]

    def locate(self, row: int) -> tuple[int, int]:
        g = bisect_right(self.starts, row) - 1  # once per sample and frame: no numpy call
        return g, row - self.starts[g]

    def read(self, g: int, columns: list[str], opened: dict[Path, pq.ParquetFile] | None = None) -> pa.Table:
        """Row group ``g``; ``opened`` keeps each file's parsed footer for the next read of it."""
        f, i = self.groups[g]
        path = self.paths[f]
        pf = opened.get(path) if opened is not None else None
        if pf is None:
            pf = pq.ParquetFile(path)
            if opened is not None:
                opened[path] = pf
        return pf.read_row_group(i, columns=columns)


def _parts(root: Path, files: Iterable[Any], table: str) -> dict[int, _Part]:
    """The files a manifest lists for ``table``, by shard, each checked to exist and to hold the
    table's schema."""
    by_shard: dict[int, list[Path]] = {}
    for f in files:
        p = root / f["path"]
        k = layout.shard_of(p)
        if not p.is_file():
            raise DatasetError(f"{root}: shard {k} of table {table!r} is missing ({f['path']} is listed in the "
                               f"manifest but not on disk)")
        by_shard.setdefault(k, []).append(p)
    out: dict[int, _Part] = {}
    for k, paths in by_shard.items():
        starts, groups = [0], []
        for j, p in enumerate(sorted(paths)):
            try:
                pf = pq.ParquetFile(p)
            except (OSError, pa.ArrowInvalid) as e:
                raise DatasetError(f"{p}: cannot read Parquet file: {e}") from e
            check_schema(pf.schema_arrow, table_schema_name(p), str(p))
            for i in range(pf.metadata.num_row_groups):
                starts.append(starts[-1] + pf.metadata.row_group(i).num_rows)
                groups.append((j, i))
        out[k] = _Part(tuple(sorted(paths)), tuple(starts), tuple(groups))
    return out


@dataclass
class _Plan:
    """An epoch's samples in order (the same on every rank): shard, config index, row in the shard."""

    shard: np.ndarray
    cfg: np.ndarray
    row: np.ndarray

    def __len__(self) -> int:
        return len(self.shard)


class NavidaDataset(IterableDataset):  # type: ignore[type-arg]
    """IDS and VLN samples of one split of a dataset directory as dicts of tensors and strings.

    Each sample: ``images`` its N images in prompt order, a list of ``uint8`` tensors (3, H, W)
    (read-only views: a frame shared by several samples is decoded once and shared),
    ``config`` (``vln`` or ``ids``), and the text columns ``sample_id``, ``episode_id``,
    ``system_prompt``, ``prompt``, ``target_text``. Batch them with :func:`collate` (or use
    :class:`NavidaLoader`). Call :meth:`set_epoch` before each epoch for a new shuffle; it reaches
    persistent workers. Every file the epoch needs is checked at construction.
    """

    def __init__(self, root: Path | str, cfg: LoaderConfig = LoaderConfig()) -> None:
        super().__init__()
        self.root, self.cfg = Path(root), cfg
        reader = Reader(self.root)
        self.num_shards = reader.num_shards
        m = reader.manifest
        for c in cfg.configs:
            reader.shard_samples(c)  # a clear error when a config is not built
        self.embedded = {c: reader.is_embedded(c) for c in cfg.configs}
        self.tables = {c: _parts(self.root, stage_files(m, c, c), c) for c in cfg.configs}
        self.rows = self._split_rows(shard_splits(self.root, m) if cfg.split is not None else {})
        wanted = sorted({k for c in cfg.configs if not self.embedded[c] for k, r in self.rows[c].items() if len(r)})
        frames = _parts(self.root, stage_files(m, "ingest", "frames"), "frames") if wanted else {}
        for k in wanted:
            if k not in frames:
                raise DatasetError(f"{self.root}: shard {k} of table 'frames' is missing (the manifest lists no "
                                   f"frames file for it)")
        self.frames = frames
        self.rank, self.world_size = self._rank_world()
        self._epoch = torch.zeros(1, dtype=torch.int64).share_memory_()
        self._resume: dict[str, Any] | None = None
        self._plans: dict[int, _Plan] = {}
        n = len(self.plan(0))
        if n < self.world_size:
            what = f"split {cfg.split!r}" if cfg.split is not None else "the dataset"
            raise ConfigError(f"{self.root}: {n} samples of {what} in configs {list(cfg.configs)} for "
                              f"{self.world_size} ranks: a rank would get nothing")

    def _rank_world(self) -> tuple[int, int]:
        if self.cfg.rank is not None and self.cfg.world_size is not None:
            return self.cfg.rank, self.cfg.world_size
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            return torch.distributed.get_rank(), torch.distributed.get_world_size()
        return 0, 1

    def _split_rows(self, split_of: dict[int, str]) -> dict[str, dict[int, np.ndarray]]:
        """Per config and shard, the rows of the split: all of a shard of that split, none of a
        shard of another, and the matching rows of a shard of several (from the ``split`` column)."""
        out: dict[str, dict[int, np.ndarray]] = {}
        for c, parts in self.tables.items():
            out[c] = {}
            for k, part in sorted(parts.items()):
                sp = split_of.get(k)
                if self.cfg.split is None or sp == self.cfg.split:
                    out[c][k] = np.arange(part.rows, dtype=np.int64)
                elif sp is not None and sp != "mixed":
                    out[c][k] = np.zeros(0, dtype=np.int64)
                else:
                    col = pa.concat_arrays([pq.ParquetFile(p).read(columns=["split"]).column("split").combine_chunks()
                                            for p in part.paths])
                    out[c][k] = np.flatnonzero(np.asarray(col.to_numpy(zero_copy_only=False)) == self.cfg.split)
        return out

    @property
    def epoch(self) -> int:
        return int(self._epoch[0])

    def set_epoch(self, epoch: int) -> None:
        """The epoch of the next iteration (shared memory: persistent workers see it too)."""
        self._epoch[0] = int(epoch)

    def num_samples(self) -> dict[str, int]:
        """Samples of the split per config (one epoch delivers these, over all ranks, with the
        default mixing and no padding)."""
        return {c: int(sum(len(r) for r in v.values())) for c, v in self.rows.items()}

    def plan(self, epoch: int) -> _Plan:
        """The epoch's samples in order, as every rank computes it."""
        if epoch not in self._plans:
            self._plans = {epoch: self._make_plan(epoch)}
        return self._plans[epoch]

    def _make_plan(self, epoch: int) -> _Plan:
        cfg = self.cfg
        order = list(range(self.num_shards))
        if cfg.shuffle_buffer:
            order = [int(k) for k in np.random.default_rng([cfg.seed, epoch]).permutation(order)]
        shards, cfgs, rows = [], [], []
        empty = np.zeros(0, dtype=np.int64)
        for k in order:
            idx = [self.rows[c].get(k, empty) for c in cfg.configs]
            if not sum(len(r) for r in idx):
                continue
            ci, pos = mix_plan([len(r) for r in idx], cfg.ratio, np.random.default_rng([cfg.seed, epoch, k]))
            row = np.zeros(len(ci), dtype=np.int64)
            for i, r in enumerate(idx):
                sel = ci == i
                row[sel] = r[pos[sel]]
            shards.append(np.full(len(ci), k, dtype=np.int64))
            cfgs.append(ci)
            rows.append(row)
        if not shards:
            return _Plan(empty, empty, empty)
        return _Plan(np.concatenate(shards), np.concatenate(cfgs), np.concatenate(rows))

    def samples_per_rank(self, epoch: int | None = None) -> int:
        """Samples each rank reads in ``epoch`` (the current one by default)."""
        n = len(self.plan(self.epoch if epoch is None else epoch))
        return n // self.world_size if self.cfg.drop_last else -(-n // self.world_size)

    def worker_sizes(self, num_workers: int, epoch: int | None = None) -> list[int]:
        """Samples each of ``num_workers`` DataLoader workers (0: the process itself) reads."""
        m, nw = self.samples_per_rank(epoch), max(num_workers, 1)
        return [b - a for a, b in (worker_span(m, nw, w) for w in range(nw))]

    def num_batches(self, batch_size: int, num_workers: int, drop_last: bool = False,
                    epoch: int | None = None) -> int:
        """Batches per rank and epoch of a ``DataLoader`` (the same on every rank)."""
        return sum(batches_of(s, batch_size, drop_last) for s in self.worker_sizes(num_workers, epoch))

    def order(self, epoch: int, worker: int = 0, num_workers: int = 1) -> np.ndarray:
        """Positions in ``plan(epoch)`` that one worker of this rank yields, in order."""
        plan = self.plan(epoch)
        pos = rank_positions(len(plan), self.world_size, self.rank, self.cfg.drop_last)
        a, b = worker_span(len(pos), num_workers, worker)
        mine = pos[a:b]
        if self.cfg.shuffle_buffer:
            rng = np.random.default_rng([self.cfg.seed, epoch, self.rank, worker])
            mine = np.fromiter(shuffled(mine.tolist(), self.cfg.shuffle_buffer, rng), dtype=np.int64, count=len(mine))
        return mine

    def resume_counts(self, num_workers: int) -> list[int]:
        """Samples each worker already delivered in the current epoch (a loaded state), else zeros."""
        nw, r = max(num_workers, 1), self._resume
        if r is None or r["epoch"] != self.epoch:
            return [0] * nw
        if r["num_workers"] != nw:
            raise ConfigError(f"a loader state saved with {r['num_workers']} worker(s) resumes only with as many "
                              f"(num_workers={num_workers} here; 0 counts as 1)")
        return list(r["consumed"])

    def __iter__(self) -> Iterator[dict[str, Any]]:
        epoch, wi = self.epoch, get_worker_info()
        worker, nw = (wi.id, wi.num_workers) if wi is not None else (0, 1)
        skip = self.resume_counts(nw)[worker]
        self._resume = None  # this process's copy: a resumed epoch is resumed once
        if wi is not None:
            cv2.setNumThreads(1)
        return self._samples(self.plan(epoch), self.order(epoch, worker, nw)[skip:])

    def _samples(self, plan: _Plan, order: np.ndarray) -> Iterator[dict[str, Any]]:
        shard_of = plan.shard[order]
        by_shard: dict[int, np.ndarray] = {}
        if len(order):
            srt = np.argsort(shard_of, kind="stable")
            cut = np.flatnonzero(np.diff(shard_of[srt])) + 1
            by_shard = {int(shard_of[g[0]]): g for g in np.split(srt, cut)}
        live: dict[int, _ShardWork] = {}
        buffers = Buffers()
        for p, i in enumerate(order.tolist()):
            k = int(plan.shard[i])
            w = live.get(k)
            if w is None:
                at = by_shard[k]
                w = live[k] = _ShardWork(self, k, at, plan.cfg[order[at]], plan.row[order[at]], buffers)
            yield w.sample(p, int(plan.cfg[i]), int(plan.row[i]))
            if w.left == 0:
                del live[k]


class Buffers:
    """Arrays for resized images, reused once nothing but this pool refers to them (their
    reference count: a tensor made by ``torch.from_numpy`` holds its array). Writing every frame
    into fresh memory costs page faults that made decoding ~1.5x slower than decoding into
    memory that is used again. An array comes back with :meth:`release` when its frame's last
    sample is delivered; :meth:`get` looks at the ``tries`` longest-released ones (a consumer may
    still hold the samples) and else makes a new one. At most ``limit`` arrays are kept."""

    def __init__(self, limit: int = 4096, tries: int = 4) -> None:
        self.idle: deque[np.ndarray] = deque()
        self.limit, self.tries, self.free = limit, tries, 0

    def release(self, a: np.ndarray) -> None:
        if len(self.idle) < self.limit:
            self.idle.append(a)

    def get(self, shape: tuple[int, int, int]) -> np.ndarray:
        for _ in range(min(self.tries, len(self.idle))):
            a = self.idle[0]
            if sys.getrefcount(a) <= self.free and a.shape == shape:
                self.idle.popleft()
                return a
            self.idle.rotate(-1)
        a = np.empty(shape, dtype=np.uint8)
        self.free = sys.getrefcount(a) + 1  # this name's, the call's and the pool's: no one else's
        return a


def decode_rgb(data: bytes, decode: Decode, where: str, buffers: Buffers | None = None) -> np.ndarray:
    """JPEG/PNG bytes to an RGB ``uint8`` array (H x W x 3) resized as ``decode`` says (into one
    of ``buffers`` where given); the same pixels as :func:`navida_data.reader.decode_image`
    (OpenCV decodes straight to RGB here)."""
    img = cv2.imdecode(np.frombuffer(data, np.uint8), _RGB or cv2.IMREAD_COLOR)
    if img is None:
        raise DatasetError(f"{where} cannot be decoded")
    if not _RGB:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if decode.size is not None and (img.shape[1], img.shape[0]) != tuple(decode.size):
        w, h = decode.size
        dst = buffers.get((h, w, 3)) if buffers is not None else None
        img = cv2.resize(img, (w, h), dst=dst, interpolation=INTERPOLATIONS[decode.interpolation])
    return img


def _chw(a: np.ndarray) -> torch.Tensor:
    """A (3, H, W) view of an (H, W, 3) image: no copy until :func:`collate`."""
    return torch.from_numpy(a).permute(2, 0, 1)


class _ShardWork:
    """What one worker holds of one shard while it delivers its samples there: the samples row
    groups in use, and the frames (encoded until first use, decoded until last use).

    ``at``: the positions in the worker's order of this shard's samples, ``cfg``/``row`` theirs."""

    def __init__(self, ds: NavidaDataset, shard: int, at: np.ndarray, cfg: np.ndarray, row: np.ndarray,
                 buffers: Buffers) -> None:
        self.ds, self.shard, self.left, self.buffers = ds, shard, len(at), buffers
        self.configs = ds.cfg.configs
        self.cols: dict[tuple[int, int], dict[str, list[Any]]] = {}
        self.opened: dict[Path, pq.ParquetFile] = {}  # for this shard's life
        self.uses: Counter[tuple[int, int]] = Counter()
        for c, r in zip(cfg.tolist(), row.tolist()):
            self.uses[(c, self.ds.tables[self.configs[c]][shard].locate(r)[0])] += 1
        self.refs: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        need = [i for i, c in enumerate(self.configs) if not ds.embedded[c] and (cfg == i).any()]
        if need:
            self._frames_plan(need, at, cfg, row)

    def _frames_plan(self, need: list[int], at: np.ndarray, cfg: np.ndarray, row: np.ndarray) -> None:
        part = self.ds.frames[self.shard]
        fr = pa.concat_tables([self._file(p).read(columns=["episode_id", "step"]) for p in part.paths])
        fid_of = {key: i for i, key in enumerate(zip(fr.column("episode_id").to_pylist(),
                                                      fr.column("step").to_pylist()))}
        self.fparts, self.last = part, np.full(part.rows, -1, dtype=np.int64)
        for i in need:
            table = self.ds.tables[self.configs[i]][self.shard]
            col = pa.concat_arrays([self._file(p).read(columns=["frames"]).column("frames").combine_chunks()
                                    for p in table.paths])
            flat = col.flatten()
            keys = zip(flat.field("episode_id").to_pylist(), flat.field("step").to_pylist())
            fids = np.array([fid_of.get(key, -1) for key in keys], dtype=np.int64)
            offsets = np.asarray(col.offsets.to_numpy(), dtype=np.int64)
            self.refs[i] = (fids, offsets)
            sel = cfg == i
            for p, r in zip(at[sel].tolist(), row[sel].tolist()):
                f = fids[offsets[r]:offsets[r + 1]]
                if (f < 0).any():
                    ref = flat[int(offsets[r] + np.flatnonzero(f < 0)[0])].as_py()
                    raise DatasetError(f"{self.ds.root}: frame {ref['step']} of episode {ref['episode_id']} is missing "
                                       f"from frames shard {self.shard}")
                np.maximum.at(self.last, f, p)
        self.read_groups: set[int] = set()
        self.encoded: dict[int, bytes] = {}
        self.decoded: dict[int, tuple[torch.Tensor, np.ndarray]] = {}  # (3, H, W) views, the (H, W, 3) arrays

    def _file(self, path: Path) -> pq.ParquetFile:
        pf = self.opened.get(path)
        if pf is None:
            pf = self.opened[path] = pq.ParquetFile(path)
        return pf

    def _columns(self, c: int, g: int) -> dict[str, list[Any]]:
        cols = self.cols.get((c, g))
        if cols is None:
            names = [*TEXT_COLUMNS, *(["images"] if self.ds.embedded[self.configs[c]] else [])]
            t = self.ds.tables[self.configs[c]][self.shard].read(g, names, self.opened)
            cols = self.cols[(c, g)] = {n: t.column(n).to_pylist() for n in names}
        return cols

    def _frame(self, f: int, sample_id: str) -> torch.Tensor:
        got = self.decoded.get(f)
        if got is not None:
            return got[0]
        b = self.encoded.pop(f, None)
        if b is None:
            g, _ = self.fparts.locate(f)
            if g in self.read_groups:
                raise RuntimeError(f"frame {f} of shard {self.shard} was dropped before its last use")
            self.read_groups.add(g)
            lo, hi = self.fparts.starts[g], self.fparts.starts[g + 1]
            group = self.fparts.read(g, ["image"], self.opened)
            images = image_bytes_array(group.column("image"))  # datasets Image structs
            for j in np.flatnonzero(self.last[lo:hi] >= 0).tolist():
                if lo + j not in self.decoded:
                    self.encoded[lo + j] = images[j].as_py()
            b = self.encoded.pop(f)
        arr = decode_rgb(b, self.ds.cfg.decode, f"{self.ds.root}: frame {f} of frames shard {self.shard} "
                                                f"(sample {sample_id})", self.buffers)
        self.decoded[f] = (_chw(arr), arr)
        return self.decoded[f][0]

    def sample(self, p: int, c: int, r: int) -> dict[str, Any]:
        """The sample at position ``p`` of the worker's order: row ``r`` of config ``c``."""
        config = self.configs[c]
        g, j = self.ds.tables[config][self.shard].locate(r)
        cols = self._columns(c, g)
        out: dict[str, Any] = {n: cols[n][j] for n in TEXT_COLUMNS}
        out["config"] = config
        if self.ds.embedded[config]:
            out["images"] = [_chw(decode_rgb(im["bytes"], self.ds.cfg.decode, f"an image of sample {out['sample_id']}"))
                             for im in cols["images"][j]]
        else:
            fids, offsets = self.refs[c]
            f = fids[offsets[r]:offsets[r + 1]].tolist()
            out["images"] = [self._frame(x, out["sample_id"]) for x in f]
            for x in f:
                if self.last[x] == p and x in self.decoded:
                    self.buffers.release(self.decoded.pop(x)[1])
        self.uses[(c, g)] -= 1
        if not self.uses[(c, g)]:
            del self.cols[(c, g)]
        self.left -= 1
        return out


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


class NavidaLoader(DataLoader):  # type: ignore[type-arg]
    """A ``DataLoader`` over a :class:`NavidaDataset` (``collate_fn`` :func:`collate` unless given)
    with an exact ``len`` and a mid-epoch state.

    ``state_dict()`` says which samples of the current epoch each worker has delivered (the same
    on every rank, so rank 0's is enough); ``load_state_dict(state)`` on a new loader, before it
    is iterated, makes the next iteration of that epoch yield exactly the rest. It needs the same
    ``num_workers`` and dataset settings (world size, split, configs, seed, drop_last); the batch
    size may change. Batches are yielded in the order torch's ``DataLoader`` gives them for an
    iterable dataset (round robin over the workers), which is what the state counts.
    """

    dataset: NavidaDataset

    def __init__(self, dataset: NavidaDataset, batch_size: int | None = 1, **kwargs: Any) -> None:
        if not isinstance(dataset, NavidaDataset):
            raise ConfigError("NavidaLoader reads a NavidaDataset")
        if kwargs.get("in_order") is False:
            raise ConfigError("NavidaLoader counts batches in order: in_order=False is not supported")
        kwargs.setdefault("collate_fn", collate)
        super().__init__(dataset, batch_size=batch_size, **kwargs)
        self._consumed: list[int] | None = None
        self._state_epoch = -1

    def _batching(self) -> tuple[int, bool]:
        return (self.batch_size, self.drop_last) if self.batch_size is not None else (1, False)

    def __len__(self) -> int:
        bs, dl = self._batching()
        ds = self.dataset
        sizes, done = ds.worker_sizes(self.num_workers), ds.resume_counts(self.num_workers)
        return sum(batches_of(s - d, bs, dl) for s, d in zip(sizes, done))

    def __iter__(self) -> Iterator[Any]:  # type: ignore[override]
        ds, (bs, dl) = self.dataset, self._batching()
        epoch, sizes = ds.epoch, ds.worker_sizes(self.num_workers)
        consumed = ds.resume_counts(self.num_workers)
        it = super().__iter__()  # the workers now hold the resume point; this process's copy is spent
        ds._resume = None
        self._consumed, self._state_epoch = consumed, epoch
        owners = round_robin([batches_of(s - d, bs, dl) for s, d in zip(sizes, consumed)])
        for batch in it:
            w = next(owners, None)
            if w is None:
                raise RuntimeError("the DataLoader yielded more batches than the dataset's workers hold")
            consumed[w] = min(consumed[w] + bs, sizes[w])
            yield batch

    def state_dict(self) -> dict[str, Any]:
        """The current epoch and the samples each worker has delivered in it."""
        ds = self.dataset
        nw = max(self.num_workers, 1)
        consumed = list(self._consumed) if self._consumed is not None and self._state_epoch == ds.epoch else [0] * nw
        return {"version": STATE_VERSION, "epoch": ds.epoch, "num_workers": nw, "consumed": consumed,
                "world_size": ds.world_size, "samples_per_rank": ds.samples_per_rank(),
                "dataset": _fingerprint(ds)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Resume mid-epoch: the next iteration yields the rest of ``state``'s epoch."""
        ds = self.dataset
        if state.get("version") != STATE_VERSION:
            raise ConfigError(f"loader state version {state.get('version')!r}; this loader reads {STATE_VERSION}")
        if self.persistent_workers and getattr(self, "_iterator", None) is not None:
            raise ConfigError("load_state_dict must come before the loader's first iteration (its persistent "
                              "workers are running)")
        if state["world_size"] != ds.world_size or state["dataset"] != _fingerprint(ds):
            raise ConfigError(f"the loader state is of another dataset or world size ({state['world_size']} ranks, "
                              f"{state['dataset']}); this loader: {ds.world_size} ranks, {_fingerprint(ds)}")
        ds.set_epoch(int(state["epoch"]))
        if state["samples_per_rank"] != ds.samples_per_rank():
            raise ConfigError("the loader state's epoch has another number of samples than this dataset's")
        ds._resume = {"epoch": int(state["epoch"]), "num_workers": int(state["num_workers"]),
                      "consumed": [int(x) for x in state["consumed"]]}
        ds.resume_counts(self.num_workers)  # the worker count must match


def _fingerprint(ds: NavidaDataset) -> dict[str, Any]:
    c = ds.cfg
    return {"configs": list(c.configs), "ratio": None if c.ratio is None else list(c.ratio), "split": c.split,
            "seed": c.seed, "shuffle_buffer": c.shuffle_buffer, "drop_last": c.drop_last,
            "samples": ds.num_samples()}
