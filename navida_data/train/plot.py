"""An evaluated episode drawn over its floor plan: the reference path, the agent's path, start and goal.

The agent's path is replayed from the executed actions of its predictions (the environment is
deterministic), so the predictions JSONL alone is enough to draw any evaluated episode again.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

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
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(out)
    return out
