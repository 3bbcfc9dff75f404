"""The public reader: a config's samples in shard order, with their images resolved.

Samples reference their images as ``(episode_id, step)``; shard *k* of ``frames/`` holds exactly
the episodes of shard *k* of every samples table, so resolving them is a join local to one shard.
This module is that join, written once: :class:`Reader` streams a samples shard in record batches
and reads the frames shard beside it once, row group by row group, as the samples reach its
episodes (never a whole dataset, never a frame twice in one pass). Shards built with
``--embed-images`` carry their images and need no join. Images come back as the stored encoded
bytes, or decoded with OpenCV to RGB ``uint8`` arrays (H x W x 3), resized to 308x252 (W x H) as
NaVIDA trains unless told otherwise; a frame referenced by several samples is decoded once.

>>> from navida_data.reader import Reader
>>> r = Reader("shards")
>>> for s in r.iter_samples("vln", decode=True):       # doctest: +SKIP
...     s["sample_id"], s["prompt"], s["target_text"], s["images"][0].shape   # (252, 308, 3)
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq

from navida_data.errors import ConfigError, DatasetError
from navida_data.storage import layout
from navida_data.storage.manifest import load_manifest
from navida_data.storage.model import FileEntry
from navida_data.storage.schemas import check_schema, image_bytes, image_bytes_array
from navida_data.storage.shards import iter_batches, read_shard, read_table, shard_files, table_schema_name

DEFAULT_SIZE = (308, 252)
"""NaVIDA's training resolution, (width, height): its collate resizes every image to it."""

INTERPOLATIONS = {"linear": cv2.INTER_LINEAR, "cubic": cv2.INTER_CUBIC, "area": cv2.INTER_AREA,
                  "nearest": cv2.INTER_NEAREST}
"""OpenCV resize filters by name. ``linear`` is the default (the cheapest filter whose loss is far
below JPEG's own); the release resizes with Pillow's default filter, bicubic, which ``cubic``
approximates (OpenCV and Pillow filters never match bit for bit)."""

SAMPLE_TASKS = ("ids", "vln")


def is_samples_config(name: str) -> bool:
    """``ids``, ``vln``, or a named samples config (``ids_mcq``, ``vln_n1``)."""
    return name in SAMPLE_TASKS or (layout.NAMED_TABLE_RE.match(name) is not None and not name.startswith("chunks"))


def task_of(config: str) -> str:
    """``ids`` or ``vln``: the task of a samples config."""
    return config.split("_", 1)[0]
FRAME_KEY = tuple[str, int]


@dataclass(frozen=True)
class Decode:
    """How images are decoded: ``size`` (width, height) to resize to, or None to keep the stored
    size; ``interpolation`` one of :data:`INTERPOLATIONS`."""

    size: tuple[int, int] | None = DEFAULT_SIZE
    interpolation: str = "linear"

    def __post_init__(self) -> None:
        if self.interpolation not in INTERPOLATIONS:
            raise ConfigError(f"unknown interpolation {self.interpolation!r}; expected one of {sorted(INTERPOLATIONS)}")
        if self.size is not None and (len(self.size) != 2 or min(self.size) < 1):
            raise ConfigError(f"image size must be (width, height) > 0, got {self.size}")


def decode_image(data: bytes, decode: Decode = Decode(), where: str = "image") -> np.ndarray:
    """Decode JPEG/PNG bytes to an RGB ``uint8`` array (H x W x 3), resized as ``decode`` says."""
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise DatasetError(f"{where} cannot be decoded")
    if decode.size is not None and (img.shape[1], img.shape[0]) != tuple(decode.size):
        img = cv2.resize(img, tuple(decode.size), interpolation=INTERPOLATIONS[decode.interpolation])
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def decode_frame_rows(root: Path, shard: int, rows: Sequence[int], decode: Decode) -> np.ndarray:
    """The frames at ``rows`` (row numbers, in that order) of shard ``shard``'s frames table, decoded as
    ``decode`` says: one (len(rows), H, W, 3) ``uint8`` array. The unit of work of
    :func:`navida_data.train.data.frame_cache`'s pool (this module imports no torch: a spawned worker starts
    fast)."""
    table = read_shard(root, "frames", shard, columns=["episode_id", "step", "image"])
    blobs = image_bytes_array(table.column("image"))
    eps, steps = table.column("episode_id"), table.column("step")
    out: np.ndarray | None = None
    for n, j in enumerate(rows):
        img = decode_image(blobs[j].as_py(), decode, f"{root}: frame {steps[j]} of episode {eps[j]}")
        if out is None:
            out = np.empty((len(rows), *img.shape), np.uint8)
        out[n] = img
    return out if out is not None else np.empty((0, 0, 0, 3), np.uint8)


class ShardFrames:
    """The frames of one shard, read lazily by row group as samples ask for their episodes.

    An episode is kept from the row group that holds it until the sample stream has used it and
    moved on (samples of one episode are contiguous in a shard). Row-group statistics of ``episode_id``
    say which groups may hold an episode; a group is read once per pass unless an episode that was
    already dropped is asked for again (then only that episode is re-read).
    """

    def __init__(self, root: Path, shard: int, decode: Decode | None) -> None:
        self.root, self.shard, self.decode = root, shard, decode
        self.groups: list[tuple[pq.ParquetFile, int, str | None, str | None]] = []
        files = shard_files(root, "frames", shard)
        if not files:
            raise DatasetError(f"{root}: shard {shard} of table 'frames' is missing")
        for p in files:
            pf = pq.ParquetFile(p)
            check_schema(pf.schema_arrow, "frames", str(p))
            col = pf.schema_arrow.get_field_index("episode_id")
            for i in range(pf.metadata.num_row_groups):
                st = pf.metadata.row_group(i).column(col).statistics
                lo, hi = (st.min, st.max) if st is not None and st.has_min_max else (None, None)
                self.groups.append((pf, i, lo, hi))
        self.unread = list(range(len(self.groups)))
        self.frames: dict[str, dict[int, bytes]] = {}
        self.decoded: dict[FRAME_KEY, np.ndarray] = {}
        self.done: set[str] = set()
        self.active: dict[int, set[str]] = {}
        self.reads = 0  # row groups read, for tests

    def _read(self, g: int, only: str | None = None) -> None:
        pf, i, _, _ = self.groups[g]
        t = pf.read_row_group(i, columns=["episode_id", "step", "image"])
        self.reads += 1
        for e, s, b in zip(t.column("episode_id").to_pylist(), t.column("step").to_pylist(),
                           image_bytes(t.column("image"))):
            if (only is None and e not in self.done) or e == only:
                self.frames.setdefault(e, {})[s] = b

    def _may_hold(self, g: int, episode: str) -> bool:
        _, _, lo, hi = self.groups[g]
        return lo is None or hi is None or lo <= episode <= hi

    def _ensure(self, episode: str, step: int) -> None:
        if step in self.frames.get(episode, {}):
            return
        if episode in self.done:  # asked for again after it was dropped: re-read just that episode
            self.done.discard(episode)
            for g in range(len(self.groups)):
                if g not in self.unread and self._may_hold(g, episode):
                    self._read(g, only=episode)
        for g in list(self.unread):
            if step in self.frames.get(episode, {}):
                return
            if self._may_hold(g, episode):
                self.unread.remove(g)
                self._read(g)
        if step not in self.frames.get(episode, {}):
            raise DatasetError(f"{self.root}: frame {step} of episode {episode} is missing from frames "
                               f"shard {self.shard}")

    def get(self, refs: list[dict[str, Any]], sample_id: str, stream: int = 0) -> list[Any]:
        """The images of one sample's frame references, bytes or decoded.

        ``stream`` names one of several sample streams read side by side over this shard (e.g.
        its IDS and VLN samples): an episode is dropped when no stream uses it any more."""
        wanted = {r["episode_id"] for r in refs}
        before = self.active.get(stream, set())
        self.active[stream] = wanted
        in_use = set().union(*self.active.values())
        for e in before - in_use:
            self._drop(e)
        out: list[Any] = []
        for r in refs:
            e, s = r["episode_id"], r["step"]
            self._ensure(e, s)
            b = self.frames[e][s]
            if self.decode is None:
                out.append(b)
                continue
            img = self.decoded.get((e, s))
            if img is None:
                img = decode_image(b, self.decode, f"{self.root}: frame {s} of episode {e} (sample {sample_id})")
                self.decoded[(e, s)] = img
            out.append(img)
        return out

    def _drop(self, episode: str) -> None:
        steps = self.frames.pop(episode, {})
        for s in steps:
            self.decoded.pop((episode, s), None)
        self.done.add(episode)


class Reader:
    """A dataset directory opened for reading (read-only; files are read in place).

    ``configs`` lists the sample configs that are built (``ids``, ``vln``); ``num_shards`` the
    shards of the dataset. :meth:`iter_samples` is the one way to get samples with their images.
    """

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)
        self.manifest = load_manifest(self.root)
        ingest = self.manifest["stages"].get("ingest")
        self.num_shards = int(ingest.get("num_shards", 0)) if ingest else 0

    @property
    def configs(self) -> list[str]:
        """The built samples configs: ``ids``, ``vln``, then named ones (``ids_mcq``, ``vln_n1``, ...)."""
        st = self.manifest["stages"]
        built = [c for c, e in st.items() if is_samples_config(c) and e["complete"]]
        return [c for c in SAMPLE_TASKS if c in built] + sorted(c for c in built if c not in SAMPLE_TASKS)

    def _files(self, config: str) -> list[FileEntry]:
        st = self.manifest["stages"].get(config)
        if not is_samples_config(config):
            raise DatasetError(f"{self.root}: unknown samples config {config!r}; this dataset has {self.configs}")
        if not st or not st["complete"]:
            hint = "build-ids" if task_of(config) == "ids" else "build-vln"
            raise DatasetError(f"{self.root}: config {config!r} has not been built; run "
                               f"`navida-data {hint} {self.root}` first (named configs: see its options)")
        return list(st["files"][config])

    def num_samples(self, config: str) -> int:
        """Samples in ``config`` (from the manifest; no file is read)."""
        return sum(int(f["rows"]) for f in self._files(config))

    def shard_samples(self, config: str) -> dict[int, int]:
        """Samples per shard of ``config``, from the manifest."""
        out = {k: 0 for k in range(self.num_shards)}
        for f in self._files(config):
            k = layout.shard_of(Path(f["path"]))
            out[k] = out.get(k, 0) + int(f["rows"])
        return out

    def is_embedded(self, config: str) -> bool:
        """Whether ``config`` was built with ``--embed-images``."""
        self._files(config)
        return bool(self.manifest["stages"][config].get("config", {}).get("embed_images", False))

    def iter_samples(self, config: str, shards: Iterable[int] | None = None, *, images: bool = True,
                     decode: Decode | bool | None = None, columns: list[str] | None = None,
                     batch_rows: int = 1024) -> Iterator[dict[str, Any]]:
        """Yield the samples of ``config`` (``"ids"`` or ``"vln"``), shard by shard in order.

        Each sample is its row as a dict (``columns`` to read fewer; ``sample_id`` and ``frames``
        are always read) plus ``images``, in prompt order: encoded bytes, or decoded RGB arrays
        when ``decode`` is True or a :class:`Decode`. ``images=False`` skips the frames entirely.
        ``shards`` restricts the shards read (in the order given).
        """
        self._files(config)
        dec = Decode() if decode is True else (decode or None)
        for k in (range(self.num_shards) if shards is None else shards):
            yield from self.iter_shard(config, int(k), images=images, decode=dec, columns=columns,
                                       batch_rows=batch_rows)

    def iter_shard(self, config: str, shard: int, *, images: bool = True, decode: Decode | None = None,
                   columns: list[str] | None = None, batch_rows: int = 1024, frames: ShardFrames | None = None,
                   stream: int = 0) -> Iterator[dict[str, Any]]:
        """The samples of one shard (see :meth:`iter_samples`). Several configs of one shard can
        be read side by side over one ``frames`` (a :class:`ShardFrames` of that shard, whose
        ``decode`` then applies), each with its own ``stream`` number: every frame is then read
        and decoded once for all of them."""
        if not 0 <= shard < self.num_shards:
            raise DatasetError(f"{self.root}: no shard {shard} (the dataset has {self.num_shards})")
        embedded = self.is_embedded(config)
        files = shard_files(self.root, config, shard)
        if not files:
            raise DatasetError(f"{self.root}: shard {shard} of table {config!r} is missing")
        cols = columns
        if columns is not None:
            cols = list(dict.fromkeys(["sample_id", "frames", *columns, *(["images"] if embedded and images else [])]))
        elif embedded and not images:
            cols = [f.name for f in pq.read_schema(files[0]) if f.name != "images"]
        if not images or embedded:
            frames = None
        elif frames is None:
            frames = ShardFrames(self.root, shard, decode)
        elif frames.shard != shard or frames.root != self.root:
            raise ValueError(f"frames of shard {frames.shard} given to read shard {shard}")
        for p in files:
            for batch in iter_batches(p, table_schema_name(p), batch_rows, cols):
                for row in batch.to_pylist():
                    if frames is not None:
                        row["images"] = frames.get(row["frames"], row["sample_id"], stream)
                    elif images:  # embedded
                        blobs = [im["bytes"] for im in row.pop("images")]
                        row["images"] = blobs if decode is None else [
                            decode_image(b, decode, f"{p}: an image of sample {row['sample_id']}") for b in blobs]
                    yield row

    def _find(self, sample_id: str, config: str | None = None) -> tuple[str, int, dict[str, Any]]:
        task = "ids" if ":ids:" in sample_id else "vln" if ":vln:" in sample_id else None
        for c in [config] if config else self.configs:
            if c not in self.configs or (config is None and task is not None and task_of(c) != task):
                continue
            for f in self._files(c):
                p = self.root / f["path"]
                name = table_schema_name(p)
                hit = pc.index(read_table(p, name, ["sample_id"]).column("sample_id"), sample_id).as_py()
                if hit >= 0:
                    return c, layout.shard_of(p), read_table(p, name).slice(hit, 1).to_pylist()[0]
        raise DatasetError(f"{self.root}: no sample with id {sample_id!r} (ids look like "
                           f"'<episode_id>:ids:<record>:<chunk>' or '<episode_id>:vln:<record>:<chunk>')")

    def find_sample(self, sample_id: str, config: str | None = None) -> tuple[str, int, dict[str, Any]]:
        """(config, shard, row without images) of ``sample_id`` (in ``config``, else the first config
        that has it); reads only the id column of each samples file until it is found."""
        config, shard, row = self._find(sample_id, config)
        row.pop("images", None)
        return config, shard, row

    def sample(self, sample_id: str, *, decode: Decode | bool | None = None,
               config: str | None = None) -> dict[str, Any]:
        """One sample by id with its ``images`` (and its ``config``); reads only the frames row
        groups that may hold its episode."""
        config, shard, row = self._find(sample_id, config)
        dec = Decode() if decode is True else (decode or None)
        if "images" in row:
            blobs = [im["bytes"] for im in row.pop("images")]
            row["images"] = blobs if dec is None else [
                decode_image(b, dec, f"{self.root}: an image of sample {sample_id}") for b in blobs]
        else:
            row["images"] = ShardFrames(self.root, shard, dec).get(row["frames"], sample_id)
        row["config"] = config
        return row
