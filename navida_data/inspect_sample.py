"""``inspect``: a contact sheet of one sample's images with its prompt and target, as PNG."""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow.compute as pc

from navida_data import layout
from navida_data.errors import DatasetError
from navida_data.manifest import load_manifest
from navida_data.shards import read_table, shard_files, table_schema_name


def find_sample(root: Path, sample_id: str) -> tuple[str, int, dict[str, Any]]:
    """(task, shard, row) of ``sample_id``; reads only the id column until it is found."""
    m = load_manifest(root)
    task = "ids" if ":ids:" in sample_id else "vln" if ":vln:" in sample_id else None
    tasks = [task] if task else ["ids", "vln"]
    for t in tasks:
        if t not in m["stages"]:
            continue
        for f in m["stages"][t]["files"][t]:
            p = root / f["path"]
            name = table_schema_name(p)
            ids = read_table(p, name, ["sample_id"]).column("sample_id")
            hit = pc.index(ids, sample_id).as_py()
            if hit >= 0:
                row = read_table(p, name).slice(hit, 1).to_pylist()[0]
                return t, layout.shard_of(p), row
    raise DatasetError(f"{root}: no sample with id {sample_id!r} (ids look like "
                       f"'<episode_id>:ids:<record>:<chunk>' or '<episode_id>:vln:<record>:<chunk>')")


def _images(root: Path, shard: int, row: dict[str, Any]) -> list[np.ndarray]:
    if row.get("images"):
        blobs = [im["bytes"] for im in row["images"]]
    else:
        want = {(r["episode_id"], r["step"]) for r in row["frames"]}
        found: dict[tuple[str, int], bytes] = {}
        for p in shard_files(root, "frames", shard):
            t = read_table(p, "frames", ["episode_id", "step", "image"])
            mask = pc.equal(t.column("episode_id"), row["episode_id"])
            for e, s, b in zip(*(t.filter(mask).column(c).to_pylist() for c in ("episode_id", "step", "image"))):
                if (e, s) in want:
                    found[(e, s)] = b
        blobs = []
        for r in row["frames"]:
            if (r["episode_id"], r["step"]) not in found:
                raise DatasetError(f"{root}: frame {r['step']} of episode {r['episode_id']} is missing")
            blobs.append(found[(r["episode_id"], r["step"])])
    out = []
    for b in blobs:
        img = cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise DatasetError(f"{root}: an image of sample {row['sample_id']} cannot be decoded")
        out.append(img[:, :, ::-1])
    return out


def contact_sheet(root: Path, sample_id: str, out: Path) -> dict[str, Any]:
    """Draw the sample to ``out`` (PNG); returns the sample row without image bytes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    task, shard, row = find_sample(root, sample_id)
    images = _images(root, shard, row)
    steps = [r["step"] for r in row["frames"]]
    if task == "ids":
        labels = [f"current (step {steps[0]})", f"goal (step {steps[1]})"]
    else:
        labels = [f"history {i} (step {s})" for i, s in enumerate(steps[:-1])] + [f"current (step {steps[-1]})"]
    cols = min(len(images), 5 if task == "vln" else 2)
    nrows = (len(images) + cols - 1) // cols
    fig = plt.figure(figsize=(3.2 * cols, 2.6 * nrows + 2.2))
    grid = fig.add_gridspec(nrows + 1, cols, height_ratios=[2.6] * nrows + [2.2])
    for i, (img, lab) in enumerate(zip(images, labels)):
        ax = fig.add_subplot(grid[i // cols, i % cols])
        ax.imshow(img)
        ax.set_title(lab, fontsize=9)
        ax.axis("off")
    text = fig.add_subplot(grid[nrows, :])
    text.axis("off")
    body = textwrap.fill(row["prompt"], 24 * cols)
    text.text(0.0, 1.0, f"{row['sample_id']}  [{task.upper()}]\n\n{body}\n\nTARGET: {row['target_text']}",
              fontsize=8, va="top", family="monospace", transform=text.transAxes)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    row.pop("images", None)
    return row
