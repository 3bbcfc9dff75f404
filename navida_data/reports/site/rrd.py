"""``export rerun``: one episode as a Rerun recording (``.rrd``), for people who inspect robot data
in the Rerun viewer.

On the ``step`` timeline: the episode's frames (the stored JPEG/PNG bytes, not re-encoded), the
agent's position and heading, the atomic action taken at each frame, and each HPAC chunk (VLN and
IDS) as a text annotation at its first step. Static: the whole path as a 3D line strip and, when the
source has them, the VLN-CE ground-truth locations. World coordinates are Habitat's (y up).
Needs the optional extra ``navida-data[viz]`` (``rerun-sdk``), imported only here.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navida_data.core.actions import Action, Units, heading
from navida_data.errors import ConfigError, DatasetError
from navida_data.reports.site.data import choose_episodes, complete, episode_index, iter_episode_data
from navida_data.reports.site.html import chunk_text, chunking_rows
from navida_data.storage.manifest import load_manifest

HEADING_M = 0.3
MEDIA_TYPES = {b"\xff\xd8": "image/jpeg", b"\x89P": "image/png"}


@dataclass(frozen=True)
class RerunExport:
    """What was written: the file, the episode, and what it holds."""

    out: Path
    episode_id: str
    steps: int
    frames: int
    chunks: int
    bytes: int


def _rerun() -> Any:
    try:
        import rerun as rr
    except ImportError:
        raise ConfigError("export rerun needs the Rerun SDK: pip install 'navida-data[viz]' "
                          "(the rerun-sdk package)") from None
    return rr


def export_rerun(root: Path, episode_id: str, out: Path) -> RerunExport:
    """Write ``episode_id`` of the dataset at ``root`` to ``out`` (an ``.rrd`` file), atomically."""
    rr = _rerun()
    m = load_manifest(root)
    if not complete(m, "ingest"):
        raise DatasetError(f"{root}: the ingest stage is not complete")
    shards = list(range(int(m["stages"]["ingest"]["num_shards"])))
    ref = choose_episodes(episode_index(root, m, shards), 0, 0, [episode_id])
    ep = next(iter_episode_data(root, m, ref))
    row = ep.row
    units = Units(row["forward_m"], row["turn_deg"])
    poses = row["poses"] or []
    actions = row["actions"]
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f"{out.name}.tmp-{os.getpid()}")
    rec = rr.RecordingStream("navida-data", recording_id=f"{root.resolve().name}/{episode_id}")
    try:
        rec.save(str(tmp))
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
        instr = "\n\n".join(f"{i + 1}. {x['text']}" for i, x in enumerate(row["instructions"]))
        rec.log("episode", rr.TextDocument(f"# {episode_id}\n\n{row['source']} / {row['split']}, scene "
                                           f"{row['scene_id']}, {len(actions)} actions, {row['num_frames']} frames"
                                           f"\n\n{instr}", media_type="text/markdown"), static=True)
        if poses:
            rec.log("world/path", rr.LineStrips3D([[[p["x"], p["y"], p["z"]] for p in poses]],
                                                  colors=[[29, 78, 216]]), static=True)
        gt = ep.gt_locations
        if gt:
            rec.log("world/gt_locations", rr.Points3D(gt, colors=[[234, 88, 12]], radii=0.05), static=True)
        n_steps = max(len(poses), len(actions) + 1, row["num_frames"])
        n_chunks = 0
        starts: dict[int, list[tuple[str, str]]] = {}
        rows = chunking_rows(ep)
        per_task: dict[str, int] = {}
        for label, task, chunks in rows:
            n = per_task[task] = per_task.get(task, -1) + 1
            several = sum(t == task for _, t, _ in rows) > 1
            entity = f"chunks/{task}/{n}" if several else f"chunks/{task}"  # one entity per chunking
            for j, c in enumerate(chunks):
                starts.setdefault(c["start_step"], []).append((entity, (
                    f"{label} #{j} (steps {c['start_step']}-{c['start_step'] + c['num_atomic'] - 1}): "
                    f"{chunk_text(c, units)}")))
                n_chunks += 1
        for k in range(n_steps):
            rec.set_time("step", sequence=k)
            if k in ep.frames:
                data = ep.frames[k]
                rec.log("camera/rgb", rr.EncodedImage(contents=data, media_type=MEDIA_TYPES.get(data[:2],
                                                                                                "image/jpeg")))
            if k < len(poses):
                p = poses[k]
                dx, dz = heading(p["yaw"])
                pos = [p["x"], p["y"], p["z"]]
                rec.log("world/agent", rr.Points3D([pos], radii=0.08, colors=[[245, 158, 11]]),
                        rr.Arrows3D(origins=[pos], vectors=[[HEADING_M * dx, 0.0, HEADING_M * dz]]))
            if k < len(actions):
                a = actions[k]
                name = Action(a).name if a in Action._value2member_map_ else str(a)
                rec.log("actions", rr.TextLog(f"step {k}: {name}", level="INFO"))
            for entity, text in starts.get(k, []):
                rec.log(entity, rr.TextLog(text, level="INFO"))
        rec.flush()
    except BaseException:
        rec.disconnect()
        tmp.unlink(missing_ok=True)
        raise
    rec.disconnect()
    os.replace(tmp, out)
    return RerunExport(out, episode_id, n_steps, len(ep.frames), n_chunks, out.stat().st_size)
