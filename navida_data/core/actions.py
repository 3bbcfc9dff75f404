"""Atomic actions, their units, and the kinematic rollout of an action sequence.

Poses use Habitat's convention everywhere: ``y`` is up, the floor is the ``x``-``z`` plane, an
agent with ``yaw`` (radians, about +y) faces ``(-sin yaw, 0, -cos yaw)``, and TURN_LEFT adds to
``yaw``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from navida_data.errors import ConfigError


class Action(IntEnum):
    """Habitat / VLN-CE discrete action ids."""

    STOP = 0
    FORWARD = 1
    TURN_LEFT = 2
    TURN_RIGHT = 3


VALID_ACTIONS = frozenset(int(a) for a in Action)


@dataclass(frozen=True)
class Units:
    """The size of one atomic step: ``forward_m`` metres, ``turn_deg`` degrees."""

    forward_m: float = 0.25
    turn_deg: float = 15.0

    def __post_init__(self) -> None:
        if not (self.forward_m > 0 and math.isfinite(self.forward_m)):
            raise ConfigError(f"forward_m must be a positive number, got {self.forward_m}")
        if not (0 < self.turn_deg <= 180):
            raise ConfigError(f"turn_deg must be in (0, 180], got {self.turn_deg}")

    @property
    def forward_cm(self) -> int:
        return int(round(self.forward_m * 100))


@dataclass(frozen=True)
class Pose:
    """Position in metres and yaw in radians (Habitat convention, see module docstring)."""

    x: float
    y: float
    z: float
    yaw: float


def heading(yaw: float) -> tuple[float, float]:
    """Unit forward direction (dx, dz) on the floor for ``yaw``."""
    return -math.sin(yaw), -math.cos(yaw)


def wrap_angle(a: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def rollout(start: Pose, actions: Iterable[int], units: Units = Units()) -> list[Pose]:
    """Poses before each action and after the last one (len(actions) + 1 poses).

    STOP leaves the pose unchanged. Unknown action ids raise ``ValueError``.
    """
    x, y, z, yaw = start.x, start.y, start.z, start.yaw
    turn = math.radians(units.turn_deg)
    poses = [Pose(x, y, z, yaw)]
    for a in actions:
        if a == Action.FORWARD:
            dx, dz = heading(yaw)
            x += units.forward_m * dx
            z += units.forward_m * dz
        elif a == Action.TURN_LEFT:
            yaw = wrap_angle(yaw + turn)
        elif a == Action.TURN_RIGHT:
            yaw = wrap_angle(yaw - turn)
        elif a != Action.STOP:
            raise ValueError(f"unknown action id {a}")
        poses.append(Pose(x, y, z, yaw))
    return poses


def forward_positions(start: Pose, actions: Sequence[int], units: Units = Units()) -> np.ndarray:
    """Positions (k, 3) at the start and after each FORWARD step, as VLN-CE gt ``locations``."""
    poses = rollout(start, actions, units)
    pts = [poses[0]] + [poses[i + 1] for i, a in enumerate(actions) if a == Action.FORWARD]
    return np.array([[p.x, p.y, p.z] for p in pts], dtype=np.float64)


def yaw_from_quaternion(qx: float, qy: float, qz: float, qw: float) -> float:
    """Yaw about +y of a Habitat rotation quaternion (x, y, z, w)."""
    # Rotate the forward vector (0, 0, -1) and read the heading off its floor projection.
    fx = -(2 * (qx * qz + qw * qy))
    fz = -(1 - 2 * (qx * qx + qy * qy))
    return math.atan2(-fx, -fz)


def ids_score(pred_final: Pose, true_final: Pose, sigma_p: float = 0.1,
              sigma_theta: float = math.pi / 12) -> float:
    """The paper's IDS score between two final poses."""
    dp = math.dist((pred_final.x, pred_final.y, pred_final.z), (true_final.x, true_final.y, true_final.z))
    d = abs(pred_final.yaw - true_final.yaw) % (2 * math.pi)
    dtheta = min(d, 2 * math.pi - d)
    return math.exp(-dp / sigma_p) * math.exp(-dtheta / sigma_theta)
