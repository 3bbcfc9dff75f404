"""VLN-CE metrics and the IDS score on hand-computed paths."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navida_data.core.actions import Action, Pose
from navida_data.core.grammar import SubAction
from navida_data.train.metrics import dedup, dtw, episode_metrics, ids_score_of, ndtw, path_length, summarise


def xs(*v: float) -> np.ndarray:
    return np.array([[x, 0.0, 0.0] for x in v])


def test_dtw_by_hand():
    assert dtw(xs(0, 1, 2), xs(0, 1, 2)) == 0.0
    assert dtw(xs(0), xs(0, 1, 2)) == 3.0              # one point matched to all three
    assert dtw(xs(0, 1, 2), xs(0, 2)) == 1.0           # 0-0, 1-0 or 1-2 (cost 1), 2-2
    assert dtw(xs(0, 1, 2), xs(0, 2, 4)) == 3.0        # 0-0, 1-2 (1), 2-2, 2-4 (2)
    with pytest.raises(ValueError):
        dtw(xs(), xs(0))


def test_ndtw_drops_repeated_positions():
    path = xs(0, 1, 1, 1, 2)                           # a turn or a collision repeats a position
    assert np.array_equal(dedup(path), xs(0, 1, 2))
    assert ndtw(path, xs(0, 2)) == pytest.approx(math.exp(-1 / (2 * 3.0)))
    assert ndtw(xs(0, 1, 2), xs(0, 1, 2)) == 1.0


def test_episode_metrics_by_hand():
    # goal at x = 4, d0 = 4; the agent walks to x = 2 (a collision repeats x = 1) and stops
    m = episode_metrics("e", xs(0, 1, 1, 2), xs(0, 2, 4), [4, 3, 3, 2], 4.0, stopped=True, steps=3)
    assert (m.ne, m.success, m.oracle_success, m.path_length) == (2.0, 1.0, 1.0, 2.0)
    assert m.spl == 1.0                                # 1 * 4 / max(4, 2)
    assert m.ndtw == pytest.approx(math.exp(-3 / (3 * 3.0)))


def test_success_needs_stop_and_strictly_inside_the_radius():
    # the step limit ends the episode 1 m from the goal: no success, but oracle success
    m = episode_metrics("e", xs(0, 3), xs(0, 4), [4, 1], 4.0, stopped=False, steps=500)
    assert (m.success, m.oracle_success, m.spl) == (0.0, 1.0, 0.0)
    # exactly 3.0 m is outside (VLN-CE: distance < success_distance)
    m = episode_metrics("e", xs(0, 1), xs(0, 4), [4, 3.0], 4.0, stopped=True, steps=1)
    assert (m.success, m.oracle_success) == (0.0, 0.0)
    # passing the goal and coming back counts for OSR only
    m = episode_metrics("e", xs(0, 4, 0), xs(0, 4), [4, 0, 4], 4.0, stopped=True, steps=2)
    assert (m.success, m.oracle_success) == (0.0, 1.0)


def test_spl_penalises_a_detour():
    # d0 = 4, the agent walks 8 m (out 6, back 2) and stops 0 m from the goal
    m = episode_metrics("e", xs(0, 6, 4), xs(0, 4), [4, 2, 0], 4.0, stopped=True, steps=2)
    assert m.path_length == 8.0 and m.spl == 0.5
    assert path_length(xs(0)) == 0.0


def test_summarise_means():
    a = episode_metrics("a", xs(0, 2), xs(0, 2), [2, 0], 2.0, True, 1)
    b = episode_metrics("b", xs(0), xs(0, 5), [5], 5.0, False, 0)
    s = summarise([a, b])
    assert s["success"] == 0.5 and s["episodes"] == 2 and s["ne"] == 2.5


def test_ids_score():
    start = Pose(1.0, 0.0, 2.0, 0.3)
    f = int(Action.FORWARD)
    left = int(Action.TURN_LEFT)
    assert ids_score_of(start, [SubAction(f, 3)], [SubAction(f, 3)]) == 1.0
    assert ids_score_of(start, [SubAction(f, 2)], [SubAction(f, 3)]) == pytest.approx(math.exp(-0.25 / 0.1))
    assert ids_score_of(start, [SubAction(left, 1)], [SubAction(left, 2)]) == pytest.approx(math.exp(-1.0))
    # the same final pose by another route scores 1
    assert ids_score_of(start, [SubAction(left, 1), SubAction(int(Action.TURN_RIGHT), 1)],
                        [SubAction(int(Action.STOP), 1)]) == pytest.approx(1.0)
