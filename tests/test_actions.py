import math

import pytest

from navida_data.core.actions import Action, Pose, Units, forward_positions, ids_score, rollout, yaw_from_quaternion
from navida_data.errors import ConfigError


def test_rollout_follows_habitat_convention():
    start = Pose(0.0, 0.0, 0.0, 0.0)  # facing -z
    poses = rollout(start, [Action.FORWARD, Action.TURN_LEFT] + [Action.TURN_LEFT] * 5 + [Action.FORWARD, 0])
    assert len(poses) == 10
    assert poses[1].z == pytest.approx(-0.25) and poses[1].x == pytest.approx(0.0)
    # six left turns of 15 degrees face -x
    assert poses[7].yaw == pytest.approx(math.pi / 2)
    assert poses[8].x == pytest.approx(-0.25) and poses[8].z == pytest.approx(-0.25)
    assert poses[9] == poses[8]  # STOP does not move


def test_rollout_units_and_unknown_action():
    p = rollout(Pose(0, 0, 0, 0), [Action.TURN_RIGHT], Units(turn_deg=30))[-1]
    assert p.yaw == pytest.approx(-math.pi / 6)
    with pytest.raises(ValueError, match="unknown action id 7"):
        rollout(Pose(0, 0, 0, 0), [7])
    with pytest.raises(ConfigError):
        Units(forward_m=0)


def test_forward_positions_only_after_forward_steps():
    pts = forward_positions(Pose(1, 2, 3, 0), [2, 1, 1, 3, 0])
    assert pts.shape == (3, 3)
    assert pts[0].tolist() == [1, 2, 3]


@pytest.mark.parametrize("deg", [0, 15, 90, -120, 180])
def test_yaw_from_quaternion_about_up_axis(deg):
    t = math.radians(deg)
    yaw = yaw_from_quaternion(0.0, math.sin(t / 2), 0.0, math.cos(t / 2))
    assert math.cos(yaw - t) == pytest.approx(1.0)


def test_ids_score():
    p = Pose(0, 0, 0, 0)
    assert ids_score(p, p) == 1.0
    assert ids_score(Pose(0.1, 0, 0, 0), p) == pytest.approx(math.exp(-1))
    assert ids_score(Pose(0, 0, 0, math.pi / 12), p) == pytest.approx(math.exp(-1))
    assert ids_score(Pose(0, 0, 0, 2 * math.pi - 0.01), p) == pytest.approx(math.exp(-0.01 / (math.pi / 12)))
