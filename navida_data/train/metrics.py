"""VLN-CE navigation metrics and the IDS score, pure functions over plain arrays.

Definitions (VLN-CE's measures, as NaVIDA's evaluator reads them, success radius 3.0 m):

- ``NE`` (navigation error): distance from the final position to the goal.
- ``SR`` (success): the agent called STOP and its final distance to the goal is < 3.0 m (habitat's
  ``Success``: an episode that runs out of steps does not succeed, wherever it ends).
- ``OSR`` (oracle success): the distance to the goal was < 3.0 m at some position of the path.
- ``SPL``: ``success * d0 / max(d0, path_length)``, ``d0`` the geodesic start-goal distance and
  ``path_length`` the sum of the Euclidean lengths of the agent's steps.
- ``nDTW``: ``exp(-DTW(path, gt) / (len(gt) * 3.0))`` with Euclidean point distances, where
  ``path`` is the agent's positions with consecutive duplicates dropped (VLN-CE appends a position
  only when it changed) and ``gt`` the reference locations (start plus one per forward step).
  DTW here is exact; VLN-CE calls ``fastdtw``, which equals it on paths this short or overestimates.

Distances to the goal are whatever the caller measures (the environment passes geodesic distances
on the floor plan, as VLN-CE's ``DistanceToGoal`` does); positions are (x, y, z) metres.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from navida_data.core.actions import Pose, Units, ids_score, rollout
from navida_data.core.grammar import SubAction, expand

SUCCESS_RADIUS_M = 3.0


def dtw(a: np.ndarray, b: np.ndarray) -> float:
    """Exact dynamic-time-warping distance between point sequences ``a`` (n, d) and ``b`` (m, d)."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    if len(a) == 0 or len(b) == 0:
        raise ValueError("DTW of an empty path")
    cost = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    prev = np.cumsum(cost[0])
    for i in range(1, len(a)):
        cur = np.empty_like(prev)
        cur[0] = prev[0] + cost[i, 0]
        # cur[j] = cost[i, j] + min(prev[j], prev[j-1], cur[j-1]); the last term is sequential
        best_prev = np.minimum(prev[1:], prev[:-1])
        for j in range(1, len(b)):
            cur[j] = cost[i, j] + min(best_prev[j - 1], cur[j - 1])
        prev = cur
    return float(prev[-1])


def dedup(path: np.ndarray) -> np.ndarray:
    """Drop consecutive repeated positions (VLN-CE's nDTW records a position only when it moved)."""
    path = np.asarray(path, np.float64)
    if len(path) == 0:
        return path
    keep = np.ones(len(path), bool)
    keep[1:] = np.any(path[1:] != path[:-1], axis=1)
    return path[keep]


def ndtw(path: np.ndarray, gt: np.ndarray, radius_m: float = SUCCESS_RADIUS_M) -> float:
    """Normalised DTW of the agent's path against the reference locations."""
    gt = np.asarray(gt, np.float64)
    return math.exp(-dtw(dedup(path), gt) / (len(gt) * radius_m))


def path_length(path: np.ndarray) -> float:
    path = np.asarray(path, np.float64)
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if len(path) > 1 else 0.0


@dataclass(frozen=True)
class EpisodeMetrics:
    """One episode's scores; ``steps`` counts atomic actions, STOP included."""

    episode_id: str
    ne: float
    success: float
    oracle_success: float
    spl: float
    ndtw: float
    path_length: float
    steps: int
    stopped: bool

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


def episode_metrics(episode_id: str, path: np.ndarray, gt_locations: np.ndarray,
                    distances_to_goal: Sequence[float], geodesic_start_m: float, stopped: bool, steps: int,
                    radius_m: float = SUCCESS_RADIUS_M) -> EpisodeMetrics:
    """Score one episode.

    ``path``: (k, 3) positions from the start pose after every atomic action (k = steps + 1);
    ``distances_to_goal``: the distance to the goal at each of those positions; ``stopped``: whether the
    episode ended by the agent's STOP (not by the step limit).
    """
    d = np.asarray(distances_to_goal, np.float64)
    if len(d) != len(path):
        raise ValueError(f"{len(d)} distances for {len(path)} positions")
    ne = float(d[-1])
    success = float(stopped and ne < radius_m)
    pl = path_length(path)
    spl = success * geodesic_start_m / max(geodesic_start_m, pl) if geodesic_start_m > 0 else success
    return EpisodeMetrics(episode_id, ne, success, float((d < radius_m).any()), float(spl),
                          ndtw(path, gt_locations, radius_m), pl, steps, stopped)


SUMMARY_KEYS = ("ne", "success", "oracle_success", "spl", "ndtw", "path_length", "steps")


def summarise(results: Sequence[EpisodeMetrics]) -> dict[str, float]:
    """Means over episodes (SR, OSR, SPL, nDTW as fractions in [0, 1]); ``episodes`` the count."""
    if not results:
        raise ValueError("no episodes to summarise")
    out = {k: float(np.mean([getattr(r, k) for r in results])) for k in SUMMARY_KEYS}
    out["episodes"] = float(len(results))
    return out


def ids_score_of(start: Pose, predicted: Sequence[SubAction], target: Sequence[SubAction],
                 units: Units = Units()) -> float:
    """The paper's IDS score: both action sequences rolled out from ``start``, final poses compared."""
    pred_final = rollout(start, expand(predicted), units)[-1]
    true_final = rollout(start, expand(target), units)[-1]
    return ids_score(pred_final, true_final)
