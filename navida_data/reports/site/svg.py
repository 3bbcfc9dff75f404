"""Inline SVG of an episode's path on the floor plane (x right, z down, as seen from above)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from html import escape

from navida_data.core.actions import heading
from navida_data.world.floorplan import Rect

SIZE_PX = 440
MARGIN_PX = 28
HEADING_M = 0.18


@dataclass(frozen=True)
class FloorMap:
    """Maps floor coordinates (x, z in metres) into the SVG's pixel box, one scale for both axes."""

    x0: float
    z0: float
    scale: float  # px per metre

    @classmethod
    def fit(cls, points: list[tuple[float, float]]) -> FloorMap:
        xs, zs = [p[0] for p in points], [p[1] for p in points]
        span = max(max(xs) - min(xs), max(zs) - min(zs), 1.0)
        scale = (SIZE_PX - 2 * MARGIN_PX) / span
        cx, cz = (max(xs) + min(xs)) / 2, (max(zs) + min(zs)) / 2
        return cls(cx - SIZE_PX / 2 / scale, cz - SIZE_PX / 2 / scale, scale)

    def __call__(self, x: float, z: float) -> tuple[float, float]:
        return round((x - self.x0) * self.scale, 1), round((z - self.z0) * self.scale, 1)


def _pts(seq: list[tuple[float, float]]) -> str:
    return " ".join(f"{x},{y}" for x, y in seq)


def _rects(fm: FloorMap, rects: list[Rect], cls: str) -> list[str]:
    """The rectangles that reach into the view, as SVG rects of class ``cls``."""
    out = []
    for x0, z0, x1, z1 in rects:
        (px0, py0), (px1, py1) = fm(x0, z0), fm(x1, z1)
        if px1 < 0 or py1 < 0 or px0 > SIZE_PX or py0 > SIZE_PX:
            continue
        out.append(f'<rect class="{cls}" x="{px0}" y="{py0}" width="{round(px1 - px0, 1)}" '
                   f'height="{round(py1 - py0, 1)}"/>')
    return out


def path_svg(poses: list[dict[str, float]], gt: list[list[float]] | None,
             goal: list[float] | None = None, walls: tuple[list[Rect], list[Rect]] | None = None,
             ) -> tuple[str, list[tuple[float, float]]]:
    """The SVG and each pose's pixel position (for the page's frame cursor).

    Poses: the agent's pose before each action and after the last (blue, with a heading tick each);
    ``gt``: VLN-CE ground-truth locations (orange rings), so a replay deviation is visible;
    ``goal``: the goal position when the source records one; ``walls``: the floor plan's walls and
    landmark blocks (the synthetic world's scenes), drawn under the path.
    """
    floor = [(p["x"], p["z"]) for p in poses] + [(g[0], g[2]) for g in gt or []]
    if goal is not None and len(goal) == 3:
        floor.append((goal[0], goal[2]))
    fm = FloorMap.fit(floor)
    px = [fm(p["x"], p["z"]) for p in poses]
    parts = [f'<svg class="path" viewBox="0 0 {SIZE_PX} {SIZE_PX}" width="{SIZE_PX}" height="{SIZE_PX}" '
             'xmlns="http://www.w3.org/2000/svg" role="img" aria-label="path on the floor plane">',
             f'<rect width="{SIZE_PX}" height="{SIZE_PX}" class="bg"/>']
    # a 1 m grid aligned to whole metres
    step = 1.0 if fm.scale >= 12 else 5.0
    gx = math.ceil(fm.x0 / step) * step
    while (gx - fm.x0) * fm.scale < SIZE_PX:
        x = round((gx - fm.x0) * fm.scale, 1)
        parts.append(f'<line class="grid" x1="{x}" y1="0" x2="{x}" y2="{SIZE_PX}"/>')
        gx += step
    gz = math.ceil(fm.z0 / step) * step
    while (gz - fm.z0) * fm.scale < SIZE_PX:
        y = round((gz - fm.z0) * fm.scale, 1)
        parts.append(f'<line class="grid" x1="0" y1="{y}" x2="{SIZE_PX}" y2="{y}"/>')
        gz += step
    if walls is not None:
        parts += _rects(fm, walls[0], "wall") + _rects(fm, walls[1], "block")
    if gt:
        g = [fm(p[0], p[2]) for p in gt]
        parts.append(f'<polyline class="gt" points="{_pts(g)}"/>')
        parts += [f'<circle class="gt-pt" cx="{x}" cy="{y}" r="4"><title>gt location {i}</title></circle>'
                  for i, (x, y) in enumerate(g)]
    parts.append(f'<polyline class="traj" points="{_pts(px)}"/>')
    for k, (p, (x, y)) in enumerate(zip(poses, px)):
        dx, dz = heading(p["yaw"])
        hx, hy = fm(p["x"] + HEADING_M * dx, p["z"] + HEADING_M * dz)
        parts.append(f'<line class="head" x1="{x}" y1="{y}" x2="{hx}" y2="{hy}"><title>step {k}</title></line>')
    if goal is not None and len(goal) == 3:
        x, y = fm(goal[0], goal[2])
        parts.append(f'<path class="goal" d="M{x - 6},{y - 6}L{x + 6},{y + 6}M{x - 6},{y + 6}L{x + 6},{y - 6}">'
                     '<title>goal</title></path>')
    (sx, sy), (ex, ey) = px[0], px[-1]
    parts.append(f'<circle class="start" cx="{sx}" cy="{sy}" r="6"><title>start (step 0)</title></circle>')
    parts.append(f'<rect class="end" x="{ex - 5}" y="{ey - 5}" width="10" height="10">'
                 f'<title>end (step {len(poses) - 1})</title></rect>')
    parts.append(f'<circle id="cursor" class="cursor" cx="{sx}" cy="{sy}" r="9" visibility="hidden"/>')
    bar = round(step * fm.scale, 1)
    parts.append(f'<line class="scale" x1="10" y1="{SIZE_PX - 12}" x2="{10 + bar}" y2="{SIZE_PX - 12}"/>'
                 f'<text class="scale-label" x="{14 + bar}" y="{SIZE_PX - 8}">{step:g} m</text>')
    parts.append(f'<text class="axis-label" x="{SIZE_PX - 8}" y="16" text-anchor="end">{escape("x →, z ↓")}</text>')
    parts.append("</svg>")
    return "".join(parts), px
