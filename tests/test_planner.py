"""The geodesic distance field against a priority-queue Dijkstra, the algorithm it replaces."""

import heapq
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from navida_data.world.floorplan import generate_floorplan
from navida_data.world.planner import geodesic, walkable


def _dijkstra(ok, goal):
    rows, cols = ok.shape
    dist = np.full(ok.shape, np.inf)
    dist[goal] = 0.0
    heap = [(0.0, goal[0], goal[1])]
    while heap:
        d, r, c = heapq.heappop(heap)
        if d > dist[r, c]:
            continue
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                rr, cc = r + dr, c + dc
                if (dr or dc) and 0 <= rr < rows and 0 <= cc < cols and ok[rr, cc]:
                    if dr and dc and not (ok[r + dr, c] and ok[r, c + dc]):
                        continue  # no corner cutting
                    nd = d + (math.sqrt(2) if dr and dc else 1.0)
                    if nd < dist[rr, cc]:
                        dist[rr, cc] = nd
                        heapq.heappush(heap, (nd, rr, cc))
    return dist


def test_geodesic_is_dijkstras_to_the_bit_on_floor_plans():
    for seed in range(4):
        plan = generate_floorplan(np.random.default_rng(seed))
        for ok in (walkable(plan), plan.grid == 0):
            cells = np.argwhere(ok)
            for g in cells[np.random.default_rng(seed).integers(len(cells), size=2)]:
                goal = (int(g[0]), int(g[1]))
                assert np.array_equal(geodesic(ok, goal), _dijkstra(ok, goal))


@settings(max_examples=60, deadline=None)
@given(arrays(bool, st.tuples(st.integers(1, 12), st.integers(1, 12)), elements=st.booleans()), st.data())
def test_geodesic_is_dijkstras_on_any_grid_and_goal(ok, data):
    goal = (data.draw(st.integers(0, ok.shape[0] - 1)), data.draw(st.integers(0, ok.shape[1] - 1)))
    assert np.array_equal(geodesic(ok, goal), _dijkstra(ok, goal))
