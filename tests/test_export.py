import json

import pytest
from typer.testing import CliRunner

from navida_data.cli.main import app
from navida_data.errors import DatasetError
from navida_data.export import ExportConfig, export_messages, export_navida_jsonl
from navida_data.reader import Reader
from navida_data.storage.schemas import image_bytes
from navida_data.storage.shards import read_shard


def uniform_sample_with_ends(data, n):
    if len(data) <= n:
        return data
    return [data[round(i * (len(data) - 1) / (n - 1))] for i in range(n)]


def convert_example(example):
    """NaVIDA's convert_example (src/train/train.py), re-implemented from its documented behaviour:
    the system turn; per user/assistant pair, a user content list of fixed text pieces with the
    images interleaved (VLN: up to 8 history images subsampled with both ends from all but the
    last image, or the only image; then the current image; the prompt's text after
    "current observation". IDS ("idm"): current and goal image; the text after "goal view. ");
    then the assistant's answer."""
    msgs = [{"role": "system", "content": [{"type": "text", "text": example["system"]}]}]
    conv = example["conversations"]
    for i in range(0, len(conv), 2):
        imgs = conv[i]["image"] if isinstance(conv[i]["image"], list) else [conv[i]["image"]]
        c = []
        if example["task type"] == "vln":
            c.append({"type": "text", "text": "Imagine you are a robot programmed for navigation tasks. "
                                              "You have been given a video of historical observations"})
            hist = uniform_sample_with_ends(imgs[:-1], 8) if len(imgs) > 1 else [imgs[-1]]
            c += [{"type": "image", "image": p} for p in hist]
            c.append({"type": "text", "text": "and an image of the current observation"})
            c.append({"type": "image", "image": imgs[-1]})
            c.append({"type": "text", "text": conv[i]["value"].split("current observation")[1]})
        else:
            assert example["task type"] == "idm"
            c.append({"type": "text", "text": "Imagine you are a robot programmed for navigation tasks. "
                                              "You have been given an image of current view"})
            c.append({"type": "image", "image": imgs[0]})
            c.append({"type": "text", "text": "and an image of the goal view"})
            c.append({"type": "image", "image": imgs[1]})
            c.append({"type": "text", "text": conv[i]["value"].split("goal view. ")[1]})
        msgs.append({"role": "user", "content": c})
        msgs.append({"role": "assistant", "content": [{"type": "text", "text": conv[i + 1]["value"]}]})
    return msgs


def _lines(p):
    return [json.loads(x) for x in p.read_text(encoding="utf-8").splitlines()]


@pytest.fixture(scope="module")
def exports(synth_dataset, tmp_path_factory):
    base = tmp_path_factory.mktemp("export")
    cfg = ExportConfig(relative_paths=True)
    a = export_navida_jsonl(synth_dataset, base / "navida", cfg)
    b = export_messages(synth_dataset, base / "messages", cfg)
    return base, a, b


def test_navida_jsonl_records_and_images(synth_dataset, exports):
    base, summary, _ = exports
    r = Reader(synth_dataset)
    recs = _lines(base / "navida" / "navida_train_data.jsonl")
    samples = [("vln", s) for s in r.iter_samples("vln", images=False)] + \
              [("ids", s) for s in r.iter_samples("ids", images=False)]
    assert len(recs) == len(samples) == sum(summary["records"].values())
    frames = {}
    for k in range(r.num_shards):
        t = read_shard(synth_dataset, "frames", k, columns=["episode_id", "step", "image"])
        cols = (t.column("episode_id").to_pylist(), t.column("step").to_pylist(), image_bytes(t.column("image")))
        frames.update({(e, s): b for e, s, b in zip(*cols)})
    history: dict = {}
    for rec, (c, s) in zip(recs, samples):
        assert list(rec) == ["system", "conversations", "action_history", "episode_id", "task type"]
        record = str(s.get("source_episode_id") or s["episode_id"])
        assert rec["task type"] == {"vln": "vln", "ids": "idm"}[c] and rec["episode_id"] == record
        user, asst = rec["conversations"]
        assert user["from"] == "user" and user["value"] == s["prompt"] and asst == {"from": "assistant",
                                                                                    "value": s["target_text"]}
        steps = list(range(s["start_step"] + 1)) if c == "vln" else [f["step"] for f in s["frames"]]
        assert user["image"] == [f"images/{s['episode_id']}/frame_{t}.jpg" for t in steps]
        for t, p in zip(steps, user["image"]):
            assert (base / "navida" / p).read_bytes() == frames[(s["episode_id"], t)]
        key = (c, record, s.get("instruction_index"))
        assert rec["action_history"] == history.get(key, [])
        history.setdefault(key, []).append(s["target_text"])
    written = list((base / "navida" / "images").rglob("*.jpg"))
    referenced = {p for rec in recs for p in rec["conversations"][0]["image"]}
    assert len(written) == len(referenced) == summary["images"]  # each frame once


def test_round_trip_convert_example_gives_the_messages_export(exports):
    base, _, msum = exports
    recs = _lines(base / "navida" / "navida_train_data.jsonl")
    msgs = _lines(base / "messages" / "messages.jsonl")
    assert len(recs) == len(msgs)
    for rec, m in zip(recs, msgs):
        assert convert_example(rec) == m["messages"]
        assert m["images"] == [p["image"] for t in m["messages"] for p in t["content"] if p["type"] == "image"]
        for p in m["images"]:
            assert (base / "messages" / p).is_file()
    ids = next(m for m in msgs if m["task type"] == "idm")
    assert ids["messages"][1]["content"][4]["text"].startswith("Analyze the two images")
    assert len(list((base / "messages" / "images").rglob("*.jpg"))) == msum["images"]


def test_cli_export_paths_and_refusals(synth_dataset, tmp_path):
    runner = CliRunner()
    out = tmp_path / "e"
    res = runner.invoke(app, ["export", "messages", str(synth_dataset), "--out", str(out), "--configs", "ids"])
    assert res.exit_code == 0, res.output
    first = _lines(out / "messages.jsonl")[0]
    assert first["images"][0].startswith(str(out.resolve()) + "/images/")
    with pytest.raises(DatasetError, match="pass --overwrite"):
        export_messages(synth_dataset, out)
    res = runner.invoke(app, ["export", "navida-jsonl", str(synth_dataset), "--out", str(out), "--overwrite"])
    assert res.exit_code == 0, res.output
    assert not (out / "messages.jsonl").exists() and (out / "navida_train_data.jsonl").exists()
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("user's")
    with pytest.raises(DatasetError, match="is not a navida-data export"):
        export_navida_jsonl(synth_dataset, mine, ExportConfig(overwrite=True))
    assert (mine / "notes.txt").read_text() == "user's"
