"""Generators of small inputs in the exact on-disk form of each layout (written to tmp dirs)."""

from __future__ import annotations

import gzip
import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np

JANUS_NAMES = {0: "stop", 1: "move_forward", 2: "turn_left", 3: "turn_right"}


def image(step: int, fmt: str = "jpg", w: int = 64, h: int = 48) -> bytes:
    rng = np.random.default_rng(step)
    img = np.zeros((h, w, 3), np.uint8)
    img[:] = rng.integers(0, 255, 3)
    cv2.putText(img, str(step), (4, h - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2)
    ok, buf = cv2.imencode("." + fmt, img)
    assert ok
    return buf.tobytes()


def write_navida(root: Path, lines: list[dict[str, Any] | str], frames: dict[str, int],
                 name: str = "frame_{k}.jpg") -> tuple[Path, Path]:
    """annotations.jsonl (records or raw lines) and images/<video_id>/frame_<k>.jpg, ``frames[video]`` of them."""
    ann = root / "annotations.jsonl"
    root.mkdir(parents=True, exist_ok=True)
    with open(ann, "wb") as f:
        for ln in lines:
            f.write((ln if isinstance(ln, str) else json.dumps(ln)).encode() + b"\n")
    images = root / "images"
    for video, n in frames.items():
        d = images / video
        d.mkdir(parents=True, exist_ok=True)
        for k in range(n):
            (d / name.format(k=k)).write_bytes(image(k))
    images.mkdir(exist_ok=True)
    return ann, images


def navida_line(eid: Any, video: str, actions: list[int], text: str = "walk past the sofa and stop") -> dict[str, Any]:
    return {"episode_id": eid, "video_id": video, "instruction": text, "actions": actions}


def write_streamvln(root: Path, entries: list[dict[str, Any]], frames: dict[str, int],
                    first: int = 1) -> tuple[Path, Path]:
    """annotations.json and <video>/rgb/<n>.jpg numbered from ``first``."""
    root.mkdir(parents=True, exist_ok=True)
    ann = root / "annotations.json"
    ann.write_text(json.dumps(entries))
    for video, n in frames.items():
        d = root / video / "rgb"
        d.mkdir(parents=True, exist_ok=True)
        for k in range(n):
            (d / f"{k + first:03d}.jpg").write_bytes(image(k))
    return ann, root


def streamvln_entry(eid: int, video: str, actions: list[int], instructions: list[str] | None = None) -> dict[str, Any]:
    return {"id": eid, "video": video, "instructions": instructions or ["go to the kitchen", "enter the kitchen"],
            "actions": [-1] + actions}


def write_vlnce_subset(src_dir: Path, out: Path, n_episodes: int, split: str = "val_seen",
                       edit: Any = None) -> tuple[Path, Path]:
    """The first ``n_episodes`` of the shared R2R-CE split (read in place) as a new json.gz pair in ``out``."""
    with gzip.open(src_dir / f"{split}.json.gz") as f:
        doc = json.load(f)
    with gzip.open(src_dir / f"{split}_gt.json.gz") as f:
        gt = json.load(f)
    eps = doc["episodes"][:n_episodes]
    g = {str(e["episode_id"]): gt[str(e["episode_id"])] for e in eps}
    if edit is not None:
        edit(eps, g)
    out.mkdir(parents=True, exist_ok=True)
    ep_path, gt_path = out / f"{split}.json.gz", out / f"{split}_gt.json.gz"
    with gzip.open(ep_path, "wt") as f:
        json.dump({"episodes": eps}, f)
    with gzip.open(gt_path, "wt") as f:
        json.dump(g, f)
    return ep_path, gt_path


def write_frames_for(root: Path, episode_id: str, actions: list[int], style: str = "navida",
                     extra: bool = False) -> None:
    """Frames for one VLN-CE episode: NaVIDA ``frame_<k>.jpg`` or JanusVLN ``step_<kkkk>_<action>.png``."""
    d = root / episode_id
    d.mkdir(parents=True, exist_ok=True)
    n = len(actions) + (1 if extra else 0)
    for k in range(n):
        if style == "navida":
            (d / f"frame_{k}.jpg").write_bytes(image(k))
        else:
            a = actions[k] if k < len(actions) else 0
            (d / f"step_{k:04d}_{JANUS_NAMES[a]}.png").write_bytes(image(k, "png"))
