"""Replay an episode's actions from its start pose and compare with ground-truth locations.

VLN-CE gt ``locations`` hold the position at the start and after each FORWARD step; they are
compared on the floor plane. A replay at
the wrong turn unit (30 deg data at 15 deg or the reverse) drifts by metres; when the other unit
fits, the report names it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from navida_data.core.actions import Pose, Units, forward_positions

ALTERNATIVE_TURN_DEG = (15.0, 30.0)


def deviations(start: Pose, actions: list[int], gt: np.ndarray, units: Units) -> np.ndarray:
    """Distance on the floor (x, z) between replayed and gt positions after each forward step (metres).

    The height is left out: gt locations follow the navmesh up and down stairs, which the
    discrete actions do not encode.
    """
    pos = forward_positions(start, actions, units)
    n = min(len(pos), len(gt))
    d = np.linalg.norm(pos[:n][:, [0, 2]] - gt[:n][:, [0, 2]], axis=1)
    if len(pos) != len(gt):
        d = np.append(d, np.inf)
    return d


def replay_episode(row: dict[str, Any], info: dict[str, Any], tolerance_m: float = 0.5) -> dict[str, Any]:
    """Replay one trajectory row; returns max/mean deviation, ok, and a message when not ok."""
    p0 = row["poses"][0]
    start = Pose(p0["x"], p0["y"], p0["z"], p0["yaw"])
    gt = np.asarray(info["gt_locations"], dtype=np.float64)
    units = Units(row["forward_m"], row["turn_deg"])
    d = deviations(start, row["actions"], gt, units)
    res: dict[str, Any] = {"episode_id": row["episode_id"], "max_m": float(d.max()) if len(d) else 0.0,
                           "mean_m": float(d[np.isfinite(d)].mean()) if np.isfinite(d).any() else 0.0,
                           "turn_deg": units.turn_deg, "ok": True, "message": ""}
    if not np.isfinite(d).all():
        res.update(ok=False, message=f"replay gives {len(d) - 1} forward positions for {len(gt)} gt locations")
        return res
    if res["max_m"] <= tolerance_m:
        return res
    res["ok"] = False
    for alt in ALTERNATIVE_TURN_DEG:
        if alt == units.turn_deg:
            continue
        d2 = deviations(start, row["actions"], gt, Units(units.forward_m, alt))
        if np.isfinite(d2).all() and d2.max() <= tolerance_m:
            res["message"] = (f"wrong turn unit: replayed at {units.turn_deg:g} deg the path drifts up to "
                              f"{res['max_m']:.2f} m from gt, at {alt:g} deg it fits within {d2.max():.3f} m; "
                              f"ingest with --turn-deg {alt:g}")
            res["suggested_turn_deg"] = alt
            return res
    res["message"] = (f"replay deviates from gt locations by up to {res['max_m']:.3f} m "
                      f"(mean {res['mean_m']:.3f} m, tolerance {tolerance_m} m)")
    return res
