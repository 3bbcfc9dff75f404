import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from navida_data.core.actions import Action, Pose, Units, rollout
from navida_data.core.discretise import (
    Track,
    discretise,
    gap_threshold_s,
    nearest_frames,
    replay,
    split_track,
)

DT_NS = 50_000_000  # 20 Hz


def polyline_distance(px, pz, x, z):
    ax, az, bx, bz = x[:-1], z[:-1], x[1:], z[1:]
    dx, dz = bx - ax, bz - az
    ll = np.maximum(dx * dx + dz * dz, 1e-18)
    u = np.clip(((px - ax) * dx + (pz - az) * dz) / ll, 0, 1)
    return float(np.min(np.hypot(ax + u * dx - px, az + u * dz - pz)))


def integrate(controls, yaw0=0.0, dt=0.05, sub=10):
    """A smooth track: piecewise-constant (v, w) held for ``sub`` samples each."""
    x = z = 0.0
    yaw = yaw0
    xs, zs, yaws = [x], [z], [yaw]
    for v, w in controls:
        for _ in range(sub):
            yaw += w * dt
            x += -math.sin(yaw) * v * dt
            z += -math.cos(yaw) * v * dt
            xs.append(x)
            zs.append(z)
            yaws.append(yaw)
    t = np.arange(len(xs), dtype=np.int64) * int(dt * 1e9)
    return Track.of(t, xs, zs, np.array([math.atan2(math.sin(a), math.cos(a)) for a in yaws]))


speeds = st.floats(0.3, 0.6)
# curvature radius >= 0.6 m: |w| <= v / 0.6; at least 3.75 m (15 steps: the last partial step is dropped)
controls = st.lists(st.tuples(speeds, st.floats(-1.0, 1.0)), min_size=25, max_size=40).map(
    lambda cs: [(v, w * v / 0.6) for v, w in cs])


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(controls, st.floats(-math.pi, math.pi), st.sampled_from([15.0, 30.0]))
def test_rollout_of_the_actions_follows_random_smooth_tracks(cs, yaw0, turn_deg):
    track = integrate(cs, yaw0)
    units = Units(0.25, turn_deg)
    plans = discretise(track, units)
    assert len(plans) == 1  # no gap, no backward motion
    rep = plans[0].replay
    assert rep.converged and rep.actions[-1] == Action.STOP and Action.STOP not in rep.actions[:-1]
    tol = 0.2
    assert rep.max_deviation_m <= tol
    poses = rollout(Pose(track.x[0], 0.0, track.z[0], track.yaw[0]), rep.actions, units)
    for p in poses:  # the project's own rollout reproduces the agent and stays near the track
        assert polyline_distance(p.x, p.z, track.x, track.z) <= tol + 1e-9
    assert [(p.x, p.z) for p in poses] == [(a[0], a[1]) for a in rep.agent]
    expected = track.path_length() / units.forward_m
    assert abs(rep.actions.count(Action.FORWARD) - expected) <= 0.1 * expected
    assert len(rep.anchors) == len(rep.actions) + 1
    assert rep.anchors == sorted(rep.anchors)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(1, 2_000_000_000), min_size=1, max_size=80))
def test_split_at_gaps_leaves_no_gap_inside_a_segment(steps):
    t = np.concatenate([[0], np.cumsum(steps)]).astype(np.int64)
    n = len(t)
    track = Track.of(t, np.zeros(n), -np.linspace(0, 0.01 * n, n), np.zeros(n))
    gap = gap_threshold_s(t)
    segs = split_track(track)
    assert segs[0].start == 0 and segs[-1].end == n
    for a, b in zip(segs, segs[1:]):
        assert a.end == b.start and a.ended_by == "gap"
        assert (t[b.start] - t[a.end - 1]) / 1e9 > gap
    for s in segs:
        assert np.all(np.diff(t[s.start:s.end]) / 1e9 <= gap)


def test_gap_threshold_defaults():
    t = np.arange(100, dtype=np.int64) * 200_000_000  # 5 Hz: 5x median = 1 s
    assert gap_threshold_s(t) == 1.0
    assert gap_threshold_s(np.arange(100, dtype=np.int64) * 10_000_000) == 0.5
    assert gap_threshold_s(t, 2.0) == 2.0


def test_backward_motion_over_5cm_splits_and_is_dropped():
    n = 100
    z = np.concatenate([-np.linspace(0, 2, n), -2 + np.linspace(0, 0.5, 25)[1:], -1.5 - np.linspace(0, 2, n)[1:]])
    track = Track.of(np.arange(len(z)) * DT_NS, np.zeros(len(z)), z, np.zeros(len(z)))
    segs = split_track(track)
    assert [s.ended_by for s in segs] == ["backward", "end"]
    assert segs[0].end == n and segs[1].start == n + 23
    jitter = z.copy()[:n]
    jitter[50] += 0.03  # 3 cm back: noise, not a split
    assert len(split_track(Track.of(np.arange(n) * DT_NS, np.zeros(n), jitter, np.zeros(n)))) == 1


def test_standing_still_emits_nothing_and_a_turn_in_place_is_turns_only():
    n = 50
    still = Track.of(np.arange(n) * DT_NS, np.full(n, 1.0), np.full(n, 2.0), np.full(n, 0.3))
    assert discretise(still) == []
    spin = Track.of(np.arange(n) * DT_NS, np.zeros(n), np.zeros(n), np.linspace(0, math.pi / 2, n))
    (plan,) = discretise(spin, Units(0.25, 15))
    assert plan.replay.actions == [Action.TURN_LEFT] * 6 + [Action.STOP]


def test_known_actions_are_recovered_from_their_own_rollout():
    units = Units(0.25, 15)
    truth = [1, 1, 1, 2, 2, 2, 1, 1, 1, 1, 3, 3, 3, 3, 3, 3, 1, 1, 1, 1, 1, 0]
    poses = rollout(Pose(0, 0, 0, 0.4), truth, units)
    # a robot that moves continuously between the poses, 10 samples per action
    xs, zs, yaws = [], [], []
    for a, b in zip(poses, poses[1:]):
        for u in np.linspace(0, 1, 10, endpoint=False):
            xs.append(a.x + u * (b.x - a.x))
            zs.append(a.z + u * (b.z - a.z))
            yaws.append(a.yaw + u * math.remainder(b.yaw - a.yaw, 2 * math.pi))
    xs.append(poses[-1].x)
    zs.append(poses[-1].z)
    yaws.append(poses[-1].yaw)
    track = Track.of(np.arange(len(xs)) * DT_NS, xs, zs, yaws)
    rep = replay(track, units)
    assert rep.actions == truth
    assert rep.max_deviation_m < 1e-6


def test_nearest_frames_rejects_far_matches():
    frames = np.array([0, 100, 200, 300], dtype=np.int64)
    got = nearest_frames(np.array([-40, 49, 51, 260, 420]), frames, 50)
    assert got.tolist() == [0, 0, 1, 3, -1]
    assert nearest_frames(np.array([5]), np.array([], dtype=np.int64), 50).tolist() == [-1]
