"""``inspect``: a contact sheet of one sample's images with its prompt and target, as PNG."""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Any

from navida_data.reader import Decode, Reader


def contact_sheet(root: Path, sample_id: str, out: Path) -> dict[str, Any]:
    """Draw the sample to ``out`` (PNG); returns the sample row without image bytes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    row = Reader(root).sample(sample_id, decode=Decode(size=None))
    task, images = row.pop("config"), row.pop("images")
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
    return row
