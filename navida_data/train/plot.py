"""An evaluated episode drawn over its floor plan (the reference path, the agent's path, start and goal),
and a training run's learning curves.

The agent's path is replayed from the executed actions of its predictions (the environment is
deterministic), so the predictions JSONL alone is enough to draw any evaluated episode again. The
learning curves are the checkpoint's own record: the training loss of every step and the validation
loss of every evaluation (``navida-data train`` writes them beside the checkpoint, ``CKPT.curve.png``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from navida_data.train.env import NavEnv, NavEpisode
from navida_data.train.metrics import SUCCESS_RADIUS_M
from navida_data.world.floorplan import CELL_M, COLOURS


def replay(episode: NavEpisode, executed: Sequence[int]) -> NavEnv:
    """The environment after the executed actions (positions, distances, collisions)."""
    env = NavEnv(episode, max_steps=max(len(executed), 1))
    for a in executed:
        if env.done:
            break
        env.step(int(a))
    return env


def _save(fig: Any, out: Path) -> Path:
    import matplotlib.pyplot as plt

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(out)
    return out


def moving_average(values: Sequence[float], window: int) -> np.ndarray:
    """The mean of each value and the ``window - 1`` before it (fewer at the start)."""
    v = np.asarray(values, np.float64)
    if not len(v):
        return v
    c = np.concatenate([[0.0], np.cumsum(v)])
    idx = np.arange(1, len(v) + 1)
    return (c[idx] - c[np.maximum(idx - window, 0)]) / np.minimum(idx, window)


def draw_learning_curve(losses: Sequence[float], val_losses: Sequence[tuple[int, float]], out: Path,
                        best_step: int | None = None, title: str = "") -> Path:
    """Write a PNG of the training loss (per step, and its moving average) and the validation loss (per
    evaluation; the best one marked) over optimiser steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4))
    steps = np.arange(1, len(losses) + 1)
    if len(losses):
        ax.plot(steps, losses, color="tab:blue", alpha=0.25, lw=0.8, label="training loss (weighted)")
        window = max(1, min(50, len(losses) // 10))
        ax.plot(steps, moving_average(losses, window), color="tab:blue", lw=1.5,
                label=f"training loss, mean of {window}")
    if val_losses:
        vs, vv = zip(*val_losses)
        ax.plot(vs, vv, "o-", color="tab:orange", ms=3, lw=1.5, label="validation loss (held-out episodes)")
        if best_step is not None and best_step in vs:
            best = vv[vs.index(best_step)]
            ax.plot([best_step], [best], "*", color="tab:red", ms=12, label=f"best: {best:.4f} at step {best_step}")
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("token cross-entropy")
    ax.set_title(title or "learning curves", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=7)
    return _save(fig, out)


def draw_episode(episode: NavEpisode, executed: Sequence[int], out: Path, title: str = "") -> Path:
    """Write a PNG of the floor plan with the gt path (green), the agent's path (red), start and goal."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    env = replay(episode, executed)
    grid = env.plan.grid
    img = np.full(grid.shape + (3,), 245, np.uint8)
    img[grid == 1] = (60, 60, 60)
    for i, lm in enumerate(env.plan.landmarks):
        img[grid == 2 + i] = COLOURS[lm.colour]
    rows, cols = grid.shape
    fig, ax = plt.subplots(figsize=(6, 6 * rows / cols))
    ax.imshow(img, extent=(0, cols * CELL_M, rows * CELL_M, 0), interpolation="nearest")
    gt = episode.gt_locations
    path = np.array(env.positions)
    ax.plot(gt[:, 0], gt[:, 2], "-", color="tab:green", lw=2, label="reference")
    ax.plot(path[:, 0], path[:, 2], "-", color="tab:red", lw=1.5, label="agent")
    ax.plot(episode.start.x, episode.start.z, "o", color="black", label="start")
    gx, _, gz = episode.goal
    ax.plot(gx, gz, "*", color="gold", markersize=14, markeredgecolor="black", label="goal")
    ax.add_patch(plt.Circle((gx, gz), SUCCESS_RADIUS_M, fill=False, ls="--", color="goldenrod"))
    m = env.metrics()
    ax.set_title(title or f"{episode.key}: NE {m.ne:.2f} m, SR {m.success:.0f}, nDTW {m.ndtw:.2f}", fontsize=9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.legend(loc="upper right", fontsize=7)
    return _save(fig, out)
