"""The renderer's fast path against direct computations, and what the frames must keep showing."""

import math

import numpy as np
import pytest

from navida_data.core.actions import Action, Pose
from navida_data.sources.synthetic import SyntheticConfig, SyntheticSource
from navida_data.world.floorplan import CELL_M, COLOURS, generate_floorplan
from navida_data.world.planner import walkable
from navida_data.world.render import (
    _KINDS,
    CAMERA_HEIGHT_M,
    HEIGHT,
    TEXTURE_PERIOD_M,
    WIDTH,
    Renderer,
    _texture,
    texture_atlas,
)
from navida_data.world.scene import load_scene

MIN_STEP_CHANGE = 2.0
"""Mean absolute pixel change (0-255, all channels) that every forward step and every 15-degree
turn must exceed. Measured with this renderer, the smallest over every 7th episode of the default
240-episode build: 3.7 for a forward step, 6.2 for a left turn, 2.5 for a right turn; over the 24
episodes of ``benchmarks/render.py``: 2.6, 8.7 and 2.5."""


def _poses(plan, n, seed):
    rng = np.random.default_rng(seed)
    ok = np.argwhere(walkable(plan))
    return [Pose((c + rng.uniform(0.1, 0.9)) * CELL_M, 0.0, (r + rng.uniform(0.1, 0.9)) * CELL_M,
                 float(rng.uniform(-math.pi, math.pi))) for r, c in ok[rng.integers(len(ok), size=n)]]


def _reference_cast(plan, x, z, ray_x, ray_z):
    """Grid DDA, one ray at a time, one cell at a time: (perpendicular distance in cells, cell)."""
    gx, gz = x / CELL_M, z / CELL_M
    mx, mz = math.floor(gx), math.floor(gz)
    dx = abs(1 / ray_x) if ray_x else math.inf
    dz = abs(1 / ray_z) if ray_z else math.inf
    sx, sz = (-1 if ray_x < 0 else 1), (-1 if ray_z < 0 else 1)
    side_x = (gx - mx) * dx if ray_x < 0 else (mx + 1 - gx) * dx
    side_z = (gz - mz) * dz if ray_z < 0 else (mz + 1 - gz) * dz
    while True:
        if side_x < side_z:
            mx, side_x, t = mx + sx, side_x + dx, side_x
        else:
            mz, side_z, t = mz + sz, side_z + dz, side_z
        if plan.grid[mz, mx] != 0:
            return t, (mz, mx)


def test_cast_matches_a_ray_by_ray_dda():
    for seed in range(3):
        plan = generate_floorplan(np.random.default_rng(seed))
        r = Renderer(plan)
        for pose in _poses(plan, 8, seed):
            dist, _, _, material, _, ray_x, ray_z = r._cast(pose.x, pose.z, pose.yaw)
            for c in range(0, WIDTH, 7):
                t, cell = _reference_cast(plan, pose.x, pose.z, ray_x[c], ray_z[c])
                assert dist[c] == pytest.approx(t * CELL_M, abs=1e-9)
                assert material[c] == plan.grid[cell]


def test_floor_and_ceiling_pixels_show_the_cell_under_them():
    """Each floor pixel (and its mirror on the ceiling) has the colour of its row and of the cell its
    ray meets the floor in, computed directly."""
    plan = generate_floorplan(np.random.default_rng(4))
    r = Renderer(plan)
    half = HEIGHT // 2
    y = (np.arange(half, HEIGHT) + 0.5 - HEIGHT / 2)[:, None]
    pal = r._pal[:, :3]
    checked = 0
    for pose in _poses(plan, 8, 4):
        img = r.render(pose)
        dist, *_, ray_x, ray_z = r._cast(pose.x, pose.z, pose.yaw)
        d = CAMERA_HEIGHT_M * r.f / y                                   # floor distance of each row
        fx, fz = (pose.x + d * ray_x[None]) / CELL_M, (pose.z + d * ray_z[None]) / CELL_M
        seen = d < dist[None] - 0.05                                    # not hidden by a wall
        # away from cell edges, where rounding may pick the neighbour
        clear = seen & (np.abs(fx - np.rint(fx)) > 1e-3) & (np.abs(fz - np.rint(fz)) > 1e-3)
        rows, cols = np.nonzero(clear)
        code = r.codes[fz[clear].astype(int), fx[clear].astype(int)]
        assert np.array_equal(img[half + rows, cols], pal[r._floor_base[rows, 0] + code])
        ceiling_rows = half - 1 - rows
        assert np.array_equal(img[ceiling_rows, cols], pal[r._ceil_base[ceiling_rows, 0] + code])
        checked += len(rows)
    assert checked > 5000


def test_atlas_samples_every_texture_and_repeats_along_the_wall():
    atlas = texture_atlas()
    n_u = atlas.shape[1] // len(_KINDS)
    blocks = [atlas[:, i * n_u:(i + 1) * n_u] for i in range(len(_KINDS))]
    assert all(b.std() > 1 for b in blocks)                               # a pattern, not flat
    assert len({b.tobytes() for b in blocks}) == len(_KINDS)              # all different
    u = np.linspace(0.003, 1.997, 101)
    v = np.linspace(0.0, 2.5, 101)
    for k in _KINDS:
        np.testing.assert_allclose(_texture(k, u, v), _texture(k, u + TEXTURE_PERIOD_M, v), atol=1e-6)


def test_frames_show_each_face_in_its_own_colour():
    """At the horizon each column's pixel has the colour (hue) of the room wall or landmark its ray hits,
    over views that together see several rooms and landmarks."""
    rooms, landmarks = set(), set()
    for seed in range(4):
        plan = generate_floorplan(np.random.default_rng(seed))
        r = Renderer(plan)
        for pose in _poses(plan, 10, seed):
            img = r.render(pose).astype(float)
            _, _, _, material, room, _, _ = r._cast(pose.x, pose.z, pose.yaw)
            want = np.array([COLOURS[plan.landmarks[m - 2].colour] if m >= 2 else
                             COLOURS[plan.rooms[q].colour] if q < len(plan.rooms) else (128, 128, 128)
                             for m, q in zip(material, room)], float)
            got = img[HEIGHT // 2]
            cos = (got * want).sum(1) / (np.linalg.norm(got, axis=1) * np.linalg.norm(want, axis=1) + 1e-9)
            assert np.median(cos) > 0.999 and np.mean(cos > 0.99) > 0.95
            rooms.update((seed, int(q)) for q, m in zip(room, material) if m == 1)
            landmarks.update((seed, int(m)) for m in material if m >= 2)
    assert len(rooms) >= 8 and len(landmarks) >= 4


@pytest.fixture(scope="module")
def episode_views():
    """The first episode of each of 4 scenes of the default build, as actions and rendered views."""
    src = SyntheticSource(SyntheticConfig(episodes=40))
    out = []
    for i in range(0, 40, 10):
        row = src.load(i).row
        _, _, r = load_scene(row["scene_id"])
        out.append((row["actions"], [r.render(Pose(**p)).astype(np.int16) for p in row["poses"]]))
    return out


def test_every_forward_step_and_turn_changes_the_view(episode_views):
    changes: dict[int, list[float]] = {Action.FORWARD: [], Action.TURN_LEFT: [], Action.TURN_RIGHT: []}
    for actions, imgs in episode_views:
        for k, a in enumerate(actions):
            if a in changes:
                changes[a].append(float(np.abs(imgs[k + 1] - imgs[k]).mean()))
    for a, mads in changes.items():
        assert mads, f"no {Action(a).name} in the sample"
        assert min(mads) > MIN_STEP_CHANGE, f"{Action(a).name}: a step changed the view by {min(mads):.2f}"


def test_rendering_is_repeatable():
    plan = generate_floorplan(np.random.default_rng(7))
    pose = _poses(plan, 1, 7)[0]
    a, b = Renderer(plan), Renderer(plan)
    first = a.render(pose)
    a.render(Pose(pose.x, 0.0, pose.z, pose.yaw + 1.0))   # per-frame buffers must not leak into the next
    assert np.array_equal(first, a.render(pose)) and np.array_equal(first, b.render(pose))
