"""Exports for trainers: NaVIDA's training JSONL, and Qwen2.5-VL chat messages, each with its images.

``navida-jsonl`` writes the records NaVIDA's training script reads (``src/train/train.py``, made by
its ``src/data/prepare_training_data.py``): ``system``, ``conversations`` (the user turn's
``value`` is the prompt, its ``image`` the frame paths; the assistant's ``value`` the chunk text),
``action_history`` (the texts of the record's earlier chunks), ``episode_id`` as a string and
``task type`` (``vln`` or ``idm``); VLN records first, then IDS, as the release writes them. A VLN
record carries every frame 0..t, as the script subsamples the history itself.

``messages`` writes what that script's ``convert_example`` assembles from such a record at
training time: a system turn, a user turn whose content interleaves the images in the release's
order with its fixed text pieces and the rest of the prompt (split at ``current observation`` for
VLN and at ``goal view. `` for IDS, as the release splits), and the assistant's answer; with the
image paths in content order beside them (``images``), the shape generic VLM fine-tuning tools read.

Both stream shard by shard (memory does not grow with the dataset) and write each frame once, as
``images/<episode_id>/frame_<step>.<jpg|png>`` beside the JSONL, with the bytes the dataset stores.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import quote

from navida_data.engine import tracked
from navida_data.errors import DatasetError
from navida_data.reader import Reader, ShardFrames, task_of
from navida_data.storage.shards import read_shard, write_json_atomic

NAVIDA_JSONL = "navida_train_data.jsonl"
MESSAGES_JSONL = "messages.jsonl"
IMAGES_DIR = "images"
MARKER = "export.json"
OWNED = frozenset({NAVIDA_JSONL, MESSAGES_JSONL, IMAGES_DIR, MARKER})
TASK_TYPE = {"vln": "vln", "ids": "idm"}

# The fixed text pieces of the release's convert_example (src/train/train.py)
VLN_LEAD = ("Imagine you are a robot programmed for navigation tasks. You have been given a video of "
            "historical observations")
VLN_MID = "and an image of the current observation"
VLN_SPLIT = "current observation"
IDS_LEAD = "Imagine you are a robot programmed for navigation tasks. You have been given an image of current view"
IDS_MID = "and an image of the goal view"
IDS_SPLIT = "goal view. "


@dataclass(frozen=True)
class ExportConfig:
    """configs: sample configs to export, in order (the release writes VLN, then IDS);
    relative_paths: image paths relative to the export directory instead of absolute;
    overwrite: replace an earlier export in the directory."""

    configs: tuple[str, ...] = ("vln", "ids")
    relative_paths: bool = False
    overwrite: bool = False


def image_name(episode_id: str, step: int, data: bytes) -> str:
    """The file an image is written to, relative to the export directory."""
    ext = "png" if data[:8] == b"\x89PNG\r\n\x1a\n" else "jpg"
    return f"{IMAGES_DIR}/{quote(episode_id, safe='-_.')}/frame_{step}.{ext}"


def user_content(config: str, prompt: str, images: list[str], sample_id: str) -> list[dict[str, str]]:
    """The user turn's content of a sample as the release's convert_example builds it; ``images``
    are the sample's images in prompt order (VLN: history then current; IDS: current, goal)."""
    if task_of(config) == "vln":
        parts = prompt.split(VLN_SPLIT)
        if len(parts) < 2 or len(images) < 2:
            raise DatasetError(f"sample {sample_id}: its prompt is not NaVIDA's VLN prompt (no "
                               f"{VLN_SPLIT!r}) or it has fewer than 2 images")
        return [{"type": "text", "text": VLN_LEAD}, *({"type": "image", "image": p} for p in images[:-1]),
                {"type": "text", "text": VLN_MID}, {"type": "image", "image": images[-1]},
                {"type": "text", "text": parts[1]}]
    parts = prompt.split(IDS_SPLIT)
    if len(parts) < 2 or len(images) != 2:
        raise DatasetError(f"sample {sample_id}: its prompt is not NaVIDA's IDS prompt (no {IDS_SPLIT!r}) "
                           f"or it does not have 2 images")
    return [{"type": "text", "text": IDS_LEAD}, {"type": "image", "image": images[0]},
            {"type": "text", "text": IDS_MID}, {"type": "image", "image": images[1]},
            {"type": "text", "text": parts[1]}]


def messages_of(config: str, sample: dict[str, Any], images: list[str]) -> list[dict[str, Any]]:
    """System, user and assistant turns of one sample (Qwen2.5-VL content lists)."""
    return [{"role": "system", "content": [{"type": "text", "text": sample["system_prompt"]}]},
            {"role": "user", "content": user_content(config, sample["prompt"], images, sample["sample_id"])},
            {"role": "assistant", "content": [{"type": "text", "text": sample["target_text"]}]}]


def check_export_dir(out: Path, overwrite: bool) -> None:
    """Refuse a directory holding anything but an earlier export; an earlier export needs ``overwrite``."""
    if out.exists() and not out.is_dir():
        raise DatasetError(f"{out} is not a directory; choose another --out")
    if not out.exists() or not any(out.iterdir()):
        return
    names = sorted(p.name for p in out.iterdir())
    foreign = [n for n in names if n not in OWNED and ".tmp-" not in n]
    if foreign or not (out / MARKER).exists():
        raise DatasetError(f"{out} is not empty and is not a navida-data export (it holds "
                           f"{', '.join(names[:5])}{' ...' if len(names) > 5 else ''}); choose a new or empty --out")
    if not overwrite:
        raise DatasetError(f"{out} holds an earlier export; pass --overwrite to replace it")
    for n in names:
        p = out / n
        shutil.rmtree(p) if p.is_dir() else p.unlink()


class _ImageWriter:
    """Writes each frame once per shard (tmp + rename) and names it as the records do."""

    def __init__(self, out: Path, relative: bool) -> None:
        self.out, self.relative = out, relative
        self.prefix = "" if relative else str(out.resolve()) + os.sep
        self.written: set[tuple[str, int]] = set()
        self.count = 0

    def new_shard(self) -> None:
        self.written.clear()

    def paths(self, refs: list[dict[str, Any]], blobs: list[bytes]) -> list[str]:
        out = []
        for r, b in zip(refs, blobs):
            name = image_name(r["episode_id"], r["step"], b)
            key = (r["episode_id"], r["step"])
            if key not in self.written:
                p = self.out / name
                p.parent.mkdir(parents=True, exist_ok=True)
                tmp = p.with_name(f"{p.name}.tmp-{os.getpid()}")
                tmp.write_bytes(b)
                os.replace(tmp, p)
                self.written.add(key)
                self.count += 1
            out.append(self.prefix + name)
        return out


class _History:
    """The chunk texts of the record being exported (its samples are contiguous)."""

    def __init__(self) -> None:
        self.key: Any = None
        self.texts: list[str] = []

    def earlier(self, key: Any) -> list[str]:
        if key != self.key:
            self.key, self.texts = key, []
        return self.texts


def _episode_order(reader: Reader, shard: int) -> list[str]:
    return read_shard(reader.root, "trajectories", shard, columns=["episode_id"]).column("episode_id").to_pylist()


def _by_episode(reader: Reader, shard: int, configs: tuple[str, ...]
                ) -> Iterator[tuple[int, str, dict[str, Any]]]:
    """(config index, config, sample) of one shard, episode by episode (all configs of an episode
    together), each config in its own order: one pass over the shard's frames serves them all."""
    streams = [reader.iter_shard(c, shard, images=False) for c in configs]
    heads: list[dict[str, Any] | None] = [next(s, None) for s in streams]
    for eid in _episode_order(reader, shard):
        for i, c in enumerate(configs):
            while (h := heads[i]) is not None and h["frames"][0]["episode_id"] == eid:
                yield i, c, h
                heads[i] = next(streams[i], None)
    for i, h in enumerate(heads):
        if h is not None:
            raise DatasetError(f"{reader.root}: sample {h['sample_id']} of shard {shard} is out of the "
                               f"shard's episode order; rebuild {configs[i]} with `navida-data build-{configs[i]}`")


def _export(root: Path, out: Path, cfg: ExportConfig, jsonl: str, desc: str,
            record: Any) -> dict[str, Any]:
    reader = Reader(root)
    for c in cfg.configs:
        reader.num_samples(c)  # built?
    check_export_dir(out, cfg.overwrite)
    out.mkdir(parents=True, exist_ok=True)
    images = _ImageWriter(out, cfg.relative_paths)
    parts = {c: out / f"{jsonl}.{c}.tmp-{os.getpid()}" for c in cfg.configs}
    counts = dict.fromkeys(cfg.configs, 0)
    total = sum(reader.num_samples(c) for c in cfg.configs)
    files = {c: open(p, "w", encoding="utf-8") for c, p in parts.items()}
    try:
        def rows() -> Iterator[None]:
            for k in range(reader.num_shards):
                frames = ShardFrames(root, k, None)
                images.new_shard()
                history = _History()
                for i, c, s in _by_episode(reader, k, cfg.configs):
                    line = record(c, s, frames, i, images, history)
                    files[c].write(json.dumps(line, ensure_ascii=False) + "\n")
                    counts[c] += 1
                    yield None
        for _ in tracked(rows(), desc, total):
            pass
        for f in files.values():
            f.close()
        tmp = out / f"{jsonl}.tmp-{os.getpid()}"
        with open(tmp, "wb") as dst:
            for c in cfg.configs:
                with open(parts[c], "rb") as src:
                    shutil.copyfileobj(src, dst, 1 << 20)
            dst.flush()
            os.fsync(dst.fileno())
        os.replace(tmp, out / jsonl)
    finally:
        for f in files.values():
            f.close()
        for p in parts.values():
            p.unlink(missing_ok=True)
    summary = {"dataset": str(root), "file": jsonl, "records": counts, "images": images.count,
               "relative_paths": cfg.relative_paths}
    write_json_atomic(out / MARKER, summary)
    return summary


def export_navida_jsonl(root: Path, out: Path, cfg: ExportConfig = ExportConfig()) -> dict[str, Any]:
    """Write ``OUT/navida_train_data.jsonl`` and its images (see the module doc)."""

    def record(c: str, s: dict[str, Any], frames: ShardFrames, i: int, images: _ImageWriter,
               history: _History) -> dict[str, Any]:
        eid = str(s.get("source_episode_id") or s["episode_id"])  # the record's input episode
        key = (c, eid, s.get("instruction_index"))
        if task_of(c) == "vln":
            refs = [{"episode_id": s["frames"][-1]["episode_id"], "step": t} for t in range(s["start_step"] + 1)]
        else:
            refs = s["frames"]
        paths = images.paths(refs, frames.get(refs, s["sample_id"], i))
        earlier = history.earlier(key)
        if len(earlier) != s["chunk_index"]:
            raise DatasetError(f"{root}: sample {s['sample_id']} is chunk {s['chunk_index']} but follows "
                               f"{len(earlier)} samples of its record; rebuild the samples")
        rec = {"system": s["system_prompt"],
               "conversations": [{"from": "user", "value": s["prompt"], "image": paths},
                                 {"from": "assistant", "value": s["target_text"]}],
               "action_history": list(earlier), "episode_id": eid, "task type": TASK_TYPE[task_of(c)]}
        earlier.append(s["target_text"])
        return rec

    return _export(root, out, cfg, NAVIDA_JSONL, "export navida-jsonl", record)


def export_messages(root: Path, out: Path, cfg: ExportConfig = ExportConfig()) -> dict[str, Any]:
    """Write ``OUT/messages.jsonl`` (``messages`` + ``images`` per sample) and its images."""

    def record(c: str, s: dict[str, Any], frames: ShardFrames, i: int, images: _ImageWriter,
               history: _History) -> dict[str, Any]:
        paths = images.paths(s["frames"], frames.get(s["frames"], s["sample_id"], i))
        msgs = messages_of(c, s, paths)
        order = [p["image"] for m in msgs for p in m["content"] if p["type"] == "image"]
        return {"id": s["sample_id"], "task type": TASK_TYPE[task_of(c)], "messages": msgs, "images": order}

    return _export(root, out, cfg, MESSAGES_JSONL, "export messages", record)
