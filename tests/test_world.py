import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navida_data.core.actions import Pose
from navida_data.world.floorplan import generate_floorplan
from navida_data.world.planner import walkable
from navida_data.world.render import HEIGHT, WIDTH, Renderer


def plan(seed=0):
    return generate_floorplan(np.random.default_rng(seed))


def test_floorplan_is_deterministic_connected_and_furnished():
    a, b = plan(5), plan(5)
    assert np.array_equal(a.grid, b.grid) and a.landmarks == b.landmarks
    for seed in range(10):
        p = plan(seed)
        n, _ = cv2.connectedComponents((p.grid == 0).astype(np.uint8), connectivity=4)
        assert n - 1 == 1, f"seed {seed}: free space is not one connected region"
        assert len(p.rooms) >= 2 and p.doors
        assert len({lm.name for lm in p.landmarks}) == len(p.landmarks) >= 1


def _free_pose(p, yaw):
    ok = walkable(p)
    r, c = np.argwhere(ok)[len(np.argwhere(ok)) // 2]
    return Pose((c + 0.5) * 0.25, 0.0, (r + 0.5) * 0.25, yaw)


def test_render_shape_and_determinism():
    p = plan(1)
    r = Renderer(p)
    pose = _free_pose(p, 0.3)
    img = r.render(pose)
    assert img.shape == (HEIGHT, WIDTH, 3) and img.dtype == np.uint8
    assert np.array_equal(img, Renderer(plan(1)).render(pose))
    jpg = r.render_jpeg(pose)
    assert jpg[:2] == b"\xff\xd8" and cv2.imdecode(np.frombuffer(jpg, np.uint8), 1).shape == (HEIGHT, WIDTH, 3)
    assert img.std() > 10  # a real view, not a flat image


def _ray_dist(r, pose):
    perp = r._cast(pose.x, pose.z, pose.yaw)[0]
    return perp * np.sqrt(1 + r.offsets ** 2)


def _mad(a, b):
    return float(np.abs(a.astype(int) - b.astype(int)).mean())


def test_turns_shift_the_view_consistently():
    p = plan(2)
    r = Renderer(p)
    turn = math.radians(15)
    better = 0
    for yaw_deg in range(0, 360, 45):
        pose = _free_pose(p, math.radians(yaw_deg))
        left = Pose(pose.x, pose.y, pose.z, pose.yaw + turn)
        # geometry: the world ray of base column i is seen at column j after turning left
        base_d, left_d = _ray_dist(r, pose), _ray_dist(r, left)
        ang = np.arctan(r.offsets)
        j = WIDTH / 2 + r.f * np.tan(ang + turn) - 0.5
        inside = (j >= 0) & (j <= WIDTH - 1)
        assert inside.sum() > WIDTH // 2
        moved = np.interp(j[inside], np.arange(WIDTH), left_d)
        # compare away from depth edges
        smooth = np.abs(np.gradient(base_d))[inside] < 0.05
        assert np.median(np.abs(moved - base_d[inside])[smooth]) < 0.05
        # pixels: the left turn looks like the base view shifted right by f * tan(15 deg)
        a, b = r.render(pose), r.render(left)
        s = int(round(r.f * math.tan(turn)))
        band = slice(100, 220)
        shifted = _mad(a[:, band], b[:, band.start + s:band.stop + s])
        better += shifted < min(_mad(a[:, band], b[:, band]), _mad(a[:, band], b[:, band.start - s:band.stop - s]))
    assert better >= 6


def test_forward_step_changes_perspective():
    p = plan(3)
    r = Renderer(p)
    pose = _free_pose(p, 0.0)
    yaw = max((math.radians(d) for d in range(0, 360, 15)),
              key=lambda y: r._cast(pose.x, pose.z, y)[0][WIDTH // 2])
    a_pose = Pose(pose.x, 0, pose.z, yaw)
    b_pose = Pose(pose.x - 0.25 * math.sin(yaw), 0, pose.z - 0.25 * math.cos(yaw), yaw)
    d0 = r._cast(a_pose.x, a_pose.z, yaw)[0][WIDTH // 2 - 1:WIDTH // 2 + 1].mean()
    d1 = r._cast(b_pose.x, b_pose.z, yaw)[0][WIDTH // 2 - 1:WIDTH // 2 + 1].mean()
    assert d0 - d1 == pytest.approx(0.25, abs=1e-3)
    a, b = r.render(a_pose), r.render(b_pose)
    assert _mad(a, b) > 3
    # the centre of the view grows by d0 / d1: zooming the old view explains the new one
    zoom = d0 / d1
    h, w = int(HEIGHT / zoom / 2), int(WIDTH / zoom / 2)
    crop = a[HEIGHT // 2 - h:HEIGHT // 2 + h, WIDTH // 2 - w:WIDTH // 2 + w]
    zoomed = cv2.resize(crop, (WIDTH, HEIGHT), interpolation=cv2.INTER_LINEAR)
    centre = (slice(60, 180), slice(80, 240))
    assert _mad(zoomed[centre], b[centre]) < _mad(a[centre], b[centre])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(st.booleans(), min_size=5, max_size=5), min_size=1, max_size=7))
def test_cell_rects_cover_the_mask_exactly_once(rows):
    from navida_data.world.floorplan import CELL_M, cell_rects

    mask = np.array(rows, bool)
    cover = np.zeros(mask.shape, int)
    for x0, z0, x1, z1 in cell_rects(mask):
        cover[round(z0 / CELL_M):round(z1 / CELL_M), round(x0 / CELL_M):round(x1 / CELL_M)] += 1
    assert (cover == mask).all()


def test_wall_rects_of_a_plan_are_its_walls_and_blocks():
    from navida_data.world.floorplan import CELL_M, WALL, wall_rects

    plan = generate_floorplan(np.random.default_rng(3))
    walls, blocks = wall_rects(plan)
    area = sum((x1 - x0) * (z1 - z0) for x0, z0, x1, z1 in walls) / CELL_M**2
    assert round(area) == int((plan.grid == WALL).sum()) and len(walls) < (plan.grid == WALL).sum() / 3
    assert round(sum((x1 - x0) * (z1 - z0) for x0, z0, x1, z1 in blocks) / CELL_M**2) == int((plan.grid > WALL).sum())
