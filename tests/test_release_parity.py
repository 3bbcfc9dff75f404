"""navida-data against NaVIDA's released sample making, on real R2R-CE val_seen records.

The release's ``src/data/prepare_training_data.py`` (VLN and IDM passes over each JSONL record)
and ``convert_example`` in ``src/train/train.py`` (what the model is shown) are re-implemented
below from their documented behaviour, with one change: ``random.random()`` is replaced by the
draws navida-data uses for the same record, so both sides chunk with the same draws. Both run on
the same NaVIDA-layout input (real instructions and gt actions, small generated frames) and must
agree on every prompt, target, frame list and per-episode sample count.
"""

from __future__ import annotations

import gzip
import json
import os
import re
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

from navida_data.core.hpac import HPACConfig, record_draws, record_key
from tests.conftest import R2R_VAL_SEEN
from tests.test_cli import ok

pytestmark = pytest.mark.skipif(not R2R_VAL_SEEN.exists(), reason="shared R2R-CE data not present")

SEED = 0
N_EPISODES = 36  # the first 12 paths of val_seen, three instructions each

SYSTEM = "You are a helpful assistant."
VLN_TEMPLATE = ("Imagine you are a robot programmed for navigation tasks. You have been given a video of "
                "historical observations and an image of the current observation. Your assigned task is: '{}'. "
                "Analyze this series of images to decide your next move, which could involve turning left or "
                "right by a specific degree or moving forward a certain distance.")
IDM_TEMPLATE = ("Imagine you are a robot programmed for navigation tasks. You have been given an image of "
                "current view and an image of the goal view. Analyze the two images to predict the navigation "
                "action that would move the robot from the current viewpoint to the goal view, which could "
                "involve turning left or right by a specific degree or moving forward a certain distance.")
FORWARD_CM, TURN_DEG = 25, 15


# --- the release, re-implemented --------------------------------------------------------------

def _phrase(a: int) -> str:
    return {0: "stop", 1: f"forward {FORWARD_CM} cm", 2: f"turn left {TURN_DEG} degree",
            3: f"turn right {TURN_DEG} degree"}[a]


def _merge(text: str, a: int) -> str | None:
    """The last sub-action of ``text`` grown by one ``a``, or None past three units."""
    head, sep, last = text.rpartition(", ")
    amount = int(re.search(r"-?\d+", last).group()) + int(re.search(r"-?\d+", _phrase(a)).group())
    limit = 3 * (FORWARD_CM if a == 1 else TURN_DEG)
    if amount > limit:
        return None
    word = {1: "forward", 2: "turn left", 3: "turn right"}[a]
    unit = "cm" if a == 1 else "degree"
    return f"{head}{sep}{word} {amount} {unit}"


def release_records(lines: list[dict], images: Path, draws) -> list[dict]:
    """prepare_training_data.py: VLN records of every line, then IDM records of every line."""
    out = []
    for task in ("vln", "idm"):
        for rec in lines:
            actions = rec["actions"]
            assert actions[-1] == 0
            d = images / str(rec["video_id"])
            files = sorted(os.listdir(d), key=lambda x: int(x.split("_")[1].split(".")[0]))
            paths = [str(d / f) for f in files]
            if len(paths) != len(actions) + 1:
                paths.append(paths[-1])
            assert len(paths) == len(actions) + 1
            u = draws(task, str(rec["episode_id"]), len(actions))
            base = {"system": SYSTEM, "episode_id": str(rec["episode_id"]), "task type": task}
            if task == "vln":
                cur = {"value": VLN_TEMPLATE.format(rec["instruction"]), "image": [paths[0]]}
                answer, pending = _phrase(actions[0]), []
                for i in range(1, len(actions)):
                    grown = _merge(answer, actions[i]) if actions[i] == actions[i - 1] and actions[i] else None
                    if u[i - 1] <= 0.7 and grown is not None:
                        answer = grown
                        pending.append(paths[i])
                    elif answer.count(",") < 2:
                        answer += ", " + _phrase(actions[i])
                        pending.append(paths[i])
                    else:
                        out.append({**base, "user": dict(cur, image=list(cur["image"])), "answer": answer})
                        cur["image"] += pending + [paths[i]]
                        pending, answer = [], _phrase(actions[i])
                out.append({**base, "user": dict(cur, image=list(cur["image"])), "answer": answer})
            else:
                cur = {"value": IDM_TEMPLATE, "image": [paths[0], paths[1]]}
                answer = _phrase(actions[0])
                for i in range(1, len(actions)):
                    grown = _merge(answer, actions[i]) if actions[i] == actions[i - 1] and actions[i] else None
                    if u[i - 1] <= 0.7 and grown is not None:
                        answer = grown
                        cur["image"][-1] = paths[i + 1]
                    elif answer.count(",") < 2:
                        answer += ", " + _phrase(actions[i])
                        cur["image"][-1] = paths[i + 1]
                    else:
                        out.append({**base, "user": dict(cur, image=list(cur["image"])), "answer": answer})
                        cur["image"] = [paths[i], paths[i + 1]]
                        answer = _phrase(actions[i])
                if answer != "stop":
                    out.append({**base, "user": dict(cur, image=list(cur["image"])), "answer": answer})
    return out


def _uniform_with_ends(items: list, n: int = 8) -> list:
    if len(items) <= n:
        return items
    return [items[round(i * (len(items) - 1) / (n - 1))] for i in range(n)]


def convert_example(rec: dict) -> dict:
    """train.py's convert_example: the model's images in order, the user text, the answer."""
    imgs, value = rec["user"]["image"], rec["user"]["value"]
    if rec["task type"] == "vln":
        history = _uniform_with_ends(imgs[:-1]) if len(imgs) > 1 else [imgs[-1]]
        shown = history + [imgs[-1]]
        texts = ["Imagine you are a robot programmed for navigation tasks. You have been given a video of "
                 "historical observations", "and an image of the current observation",
                 value.split("current observation")[1]]
    else:
        shown = [imgs[0], imgs[1]]
        texts = ["Imagine you are a robot programmed for navigation tasks. You have been given an image of "
                 "current view", "and an image of the goal view", value.split("goal view. ")[1]]
    return {"system": rec["system"], "texts": texts, "images": shown, "answer": rec["answer"]}


# --- the shared input -------------------------------------------------------------------------

def _frame(traj: int, k: int) -> bytes:
    img = np.zeros((12, 16, 3), np.uint8)
    img[:, :8] = (k % 256, k // 256, traj % 256)
    img[:, 8:] = (traj * 7 % 256, k * 13 % 256, 99)
    ok_, buf = cv2.imencode(".jpg", img)
    assert ok_
    return buf.tobytes()


@pytest.fixture(scope="module")
def navida_input(tmp_path_factory):
    with gzip.open(R2R_VAL_SEEN / "val_seen.json.gz") as f:
        eps = json.load(f)["episodes"][:N_EPISODES]
    with gzip.open(R2R_VAL_SEEN / "val_seen_gt.json.gz") as f:
        gt = json.load(f)
    root = tmp_path_factory.mktemp("navida-layout")
    images = root / "images" / "r2r"
    lines = []
    for e in eps:
        acts = gt[str(e["episode_id"])]["actions"]
        video = f"traj{e['trajectory_id']}"
        lines.append({"episode_id": e["episode_id"], "video_id": video,
                      "instruction": e["instruction"]["instruction_text"], "actions": acts})
        d = images / video
        if not d.exists():  # one folder per path; every other path has N frames (the last is duplicated)
            d.mkdir(parents=True)
            n = len(acts) + (1 if int(e["trajectory_id"]) % 2 else 0)
            for k in range(n):
                (d / f"frame_{k}.jpg").write_bytes(_frame(int(e["trajectory_id"]), k))
    ann = root / "r2r.jsonl"
    ann.write_text("".join(json.dumps(ln) + "\n" for ln in lines))
    return lines, ann, images


# --- the comparison ---------------------------------------------------------------------------

def _release_side(lines, images, cfg):
    def draws(task, eid, n):
        return record_draws(n, record_key(eid, 0), "vln" if task == "vln" else "ids", cfg)

    per_ep: dict[tuple[str, str], list] = defaultdict(list)
    for rec in release_records(lines, images, draws):
        ex = convert_example(rec)
        task = "vln" if rec["task type"] == "vln" else "ids"
        per_ep[(task, rec["episode_id"])].append(
            (ex["system"], ex["texts"], rec["user"]["value"], ex["answer"],
             [Path(p).read_bytes() for p in ex["images"]]))
    return per_ep


def _navida_side(out: Path):
    frames = {}
    for p in sorted((out / "frames").glob("*.parquet")):
        for r in pq.read_table(p, columns=["episode_id", "step", "image"]).to_pylist():
            frames[(r["episode_id"], r["step"])] = r["image"]["bytes"]
    cut = {"vln": ("Imagine you are a robot programmed for navigation tasks. You have been given a video of "
                   "historical observations", "and an image of the current observation", "current observation"),
           "ids": ("Imagine you are a robot programmed for navigation tasks. You have been given an image of "
                   "current view", "and an image of the goal view", "goal view. ")}
    per_ep: dict[tuple[str, str], list] = defaultdict(list)
    for task in ("vln", "ids"):
        rows = [r for p in sorted((out / task).glob("*.parquet")) for r in pq.read_table(p).to_pylist()]
        rows.sort(key=lambda r: (r["source_episode_id"], r["chunk_index"]))
        for r in rows:
            head, mid, sep = cut[task]
            per_ep[(task, r["source_episode_id"])].append(
                (r["system_prompt"], [head, mid, r["prompt"].split(sep)[1]], r["prompt"], r["target_text"],
                 [frames[(f["episode_id"], f["step"])] for f in r["frames"]]))
    return per_ep


def test_navida_data_makes_the_releases_samples_on_real_val_seen_records(navida_input, tmp_path):
    lines, ann, images = navida_input
    out = tmp_path / "out"
    ok("ingest", "navida", "--annotations", ann, "--images", images, "--out", out, "--workers", "1")
    ok("chunk", out, "--seed", SEED, "--workers", "1")
    ok("build-ids", out, "--workers", "1")
    ok("build-vln", out, "--workers", "1")
    release, ours = _release_side(lines, images, HPACConfig(seed=SEED)), _navida_side(out)

    # per-episode sample counts, then every sample: system, user text, prompt, target, images
    assert {k: len(v) for k, v in ours.items()} == {k: len(v) for k, v in release.items()}
    diffs = [(k, i) for k in release for i, (a, b) in enumerate(zip(release[k], ours[k])) if a != b]
    assert diffs == []
    n_vln = sum(len(v) for (t, _), v in release.items() if t == "vln")
    n_ids = sum(len(v) for (t, _), v in release.items() if t == "ids")
    assert len({e for _, e in release}) == N_EPISODES and n_ids > 0.8 * n_vln > 300
    # the instructions are the real ones, trailing space and all
    assert all(ln["instruction"].endswith(" ") for ln in lines)
    assert all(f"'{ln['instruction']}'. Analyze" in release[("vln", str(ln["episode_id"]))][0][2] for ln in lines)
    # the rows really share frames: 12 paths, each stored once
    traj = [r for p in sorted((out / "trajectories").glob("*.parquet")) for r in pq.read_table(p).to_pylist()]
    assert len(traj) == N_EPISODES // 3


def test_the_comparison_sees_a_different_draw(navida_input, tmp_path):
    """The check is not vacuous: the release side with another seed's draws differs."""
    lines, _, images = navida_input
    a = _release_side(lines[:3], images, HPACConfig(seed=SEED))
    b = _release_side(lines[:3], images, HPACConfig(seed=SEED + 1))
    assert a != b
