"""Several inputs in one dataset: the paper's training mixture (R2R, RxR, EnvDrop, ScaleVLN, a
robot's own logs), each input a source with a name and a split.

Each input keeps its own source's rules; the mixture only names things. A trajectory row's
``source`` becomes ``<kind>/<input name>`` (``vlnce/r2r``, ``navida/envdrop``: what ``--sources``
selects by, its full name or its last part), its ``split`` the input's split when the input sets
one, and its ``episode_id`` ``<input name>/<id>`` so ids of different inputs never collide. The
records (``source_episode_ids``, each instruction's ``source_episode_id``) keep the input's own ids:
chunking seeds are per record, so a record is chunked exactly as in a dataset of its input alone.
Tasks are planned input by input, and each task's planned split names its input, so a shard never
holds two inputs or two splits.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from navida_data.errors import ConfigError
from navida_data.sources.base import Episode, Loaded, Source, TaskSize

NAME_RE = re.compile(r"[a-z0-9][a-z0-9_.-]*")
"""An input name: lower case, digits, ``-``, ``_``, ``.`` (it is part of ids and source names)."""


@dataclass(frozen=True)
class Input:
    """One input of a mixture: its name (``r2r``, ``rxr``, ``robot-lab``), its split (None: the
    source's own) and its source."""

    name: str
    split: str | None
    source: Source

    def __post_init__(self) -> None:
        if not NAME_RE.fullmatch(self.name):
            raise ConfigError(f"input name {self.name!r}: use lower-case letters, digits, '-', '_' or '.'")
        if self.split is not None and not NAME_RE.fullmatch(self.split):
            raise ConfigError(f"input {self.name}: split {self.split!r}: use lower-case letters, digits, '-', '_'")

    @property
    def kind(self) -> str:
        return str(self.source.config().get("source", self.source.name)).split("/")[0]


@dataclass(frozen=True)
class MixtureTask:
    """A task of input ``index``: the input source's own task."""

    index: int
    inner: Any


class MixtureSource:
    """Inputs, in the order given, as one source."""

    name = "mixture"

    def __init__(self, inputs: tuple[Input, ...]) -> None:
        if not inputs:
            raise ConfigError("a mixture needs at least one input")
        names = [i.name for i in inputs]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ConfigError(f"input names must differ; repeated: {', '.join(dup)}")
        self.inputs = inputs

    def input_config(self, i: int) -> dict[str, Any]:
        inp = self.inputs[i]
        return {"split": inp.split, **inp.source.config()}

    def config(self) -> dict[str, Any]:
        return {"source": self.name, "inputs": {inp.name: self.input_config(i) for i, inp in enumerate(self.inputs)}}

    def input_fingerprints(self, i: int) -> dict[str, str]:
        src = self.inputs[i].source
        frames = getattr(src, "frame_fingerprints", None)
        return {**src.fingerprints(), **(frames() if frames is not None else {})}

    def fingerprints(self) -> dict[str, str]:
        return {f"{inp.name}:{k}": v for i, inp in enumerate(self.inputs)
                for k, v in self.input_fingerprints(i).items()}

    def list_frame_dirs(self, engine: Any = None) -> None:
        for inp in self.inputs:
            list_dirs = getattr(inp.source, "list_frame_dirs", None)
            if list_dirs is not None:
                list_dirs(engine)

    def count(self) -> int | None:
        counts = [inp.source.count() for inp in self.inputs]
        return None if any(c is None for c in counts) else sum(c or 0 for c in counts)

    def iter_tasks(self) -> Iterator[MixtureTask]:
        for i, inp in enumerate(self.inputs):
            for t in inp.source.iter_tasks():
                yield MixtureTask(i, t)

    def task_sizes(self) -> list[TaskSize]:
        """Each input's planned sizes, the split named ``<input>/<split>`` so that shards cut at
        every change of input or split."""
        out: list[TaskSize] = []
        for inp in self.inputs:
            sizes_of = getattr(inp.source, "task_sizes", None)
            sizes = sizes_of() if sizes_of is not None else [TaskSize() for _ in inp.source.iter_tasks()]
            out += [TaskSize(s.episodes, s.frames, s.bytes, f"{inp.name}/{inp.split or s.split or ''}")
                    for s in sizes]
        return out

    def load(self, task: MixtureTask) -> Loaded:
        inp = self.inputs[task.index]
        res = inp.source.load(task.inner)
        loaded = res if isinstance(res, Loaded) else Loaded(res, [], len(res.row["source_episode_ids"]))
        if loaded.episode is not None:
            self._rename(inp, loaded.episode)
        return loaded

    @staticmethod
    def _rename(inp: Input, ep: Episode) -> None:
        row = ep.row
        row["episode_id"] = f"{inp.name}/{row['episode_id']}"
        row["source"] = f"{inp.kind}/{inp.name}"
        if inp.split is not None:
            row["split"] = inp.split
        if row.get("trajectory_id") is not None:
            row["trajectory_id"] = f"{inp.name}/{row['trajectory_id']}"
