"""``export rerun``: the .rrd is written and read back with the Rerun SDK's own reader
(``rerun.chunk.RrdReader``): entities, rows on the step timeline, images, actions and chunks."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from navida_data.errors import DatasetError

rr = pytest.importorskip("rerun", reason="the viz extra (rerun-sdk) is not installed: pip install 'navida-data[viz]'")
RrdReader = pytest.importorskip("rerun.chunk", reason="this rerun-sdk has no RrdReader").RrdReader

from navida_data.reports.site.rrd import export_rerun  # noqa: E402


def read_back(path: Path) -> dict[str, list[dict]]:
    reader = RrdReader(path)
    assert [s.application_id for s in reader.recordings()] == ["navida-data"]
    out: dict[str, list[dict]] = {}
    for c in reader.stream().to_chunks():
        out.setdefault(c.entity_path, []).extend(c.to_record_batch().to_pylist())
    return out


def test_episode_is_written_and_read_back(synth_dataset: Path, tmp_path: Path) -> None:
    traj = pq.read_table(synth_dataset / "trajectories").to_pylist()[1]
    eid = traj["episode_id"]
    out = tmp_path / "ep.rrd"
    res = export_rerun(synth_dataset, eid, out)
    assert out.exists() and res.bytes == out.stat().st_size and res.frames == traj["num_frames"]
    assert not list(tmp_path.glob("*.tmp-*"))
    ents = read_back(out)
    images = ents["/camera/rgb"]
    assert sorted(r["step"] for r in images) == list(range(traj["num_frames"]))
    frames = pq.read_table(synth_dataset / "frames", filters=[("episode_id", "=", eid)]).to_pylist()
    first = next(r for r in images if r["step"] == 0)
    stored = next(f["image"]["bytes"] for f in frames if f["step"] == 0)
    assert bytes(first["EncodedImage:blob"][0]) == stored  # not re-encoded
    actions = sorted(ents["/actions"], key=lambda r: r["step"])
    names = {0: "STOP", 1: "FORWARD", 2: "TURN_LEFT", 3: "TURN_RIGHT"}
    assert [r["TextLog:text"][0] for r in actions] == [f"step {k}: {names[a]}" for k, a in enumerate(traj["actions"])]
    agent = sorted(ents["/world/agent"], key=lambda r: r["step"])
    assert len(agent) == len(traj["poses"])
    p = traj["poses"][-1]
    assert agent[-1]["Points3D:positions"][0] == pytest.approx([p["x"], p["y"], p["z"]], abs=1e-5)
    assert "Arrows3D:vectors" in agent[0]
    strip = ents["/world/path"][0]["LineStrips3D:strips"][0]
    assert len(strip) == len(traj["poses"])
    chunks = pq.read_table(synth_dataset / "chunks", filters=[("episode_id", "=", eid)]).to_pylist()
    for task in ("vln", "ids"):  # every chunking of the episode, one entity each
        logged = [r["step"] for path, rows in ents.items() if path.startswith(f"/chunks/{task}") for r in rows]
        assert sorted(logged) == sorted(c["start_step"] for r in chunks if r["task"] == task for c in r["chunks"])
    assert eid in ents["/episode"][0]["TextDocument:text"][0]


def test_frameless_episode_with_gt_locations(tmp_path: Path) -> None:
    from tests.conftest import R2R_VAL_SEEN
    from tests.fixtures import write_vlnce_subset

    if not R2R_VAL_SEEN.exists():
        pytest.skip("shared R2R-CE data not present")
    from navida_data.sources.vlnce import VLNCEConfig, VLNCESource
    from navida_data.stages.ingest import IngestConfig, run_ingest

    ep, gt = write_vlnce_subset(R2R_VAL_SEEN, tmp_path / "in", 3)
    d = tmp_path / "d"
    run_ingest(VLNCESource(VLNCEConfig(ep, gt)), d, IngestConfig(), engine=1)
    row = pq.read_table(d / "trajectories").to_pylist()[0]
    out = tmp_path / "vs.rrd"
    res = export_rerun(d, row["episode_id"], out)
    assert res.frames == 0
    ents = read_back(out)
    assert "/camera/rgb" not in ents
    gt_pts = ents["/world/gt_locations"][0]["Points3D:positions"]
    assert len(gt_pts) == len(json.loads(row["info"])["gt_locations"])


def test_unknown_episode_is_one_clear_error(synth_dataset: Path, tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no trajectory with id 'nope'"):
        export_rerun(synth_dataset, "nope", tmp_path / "x.rrd")
    assert not (tmp_path / "x.rrd").exists()


def test_cli_export_rerun(synth_dataset: Path, tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from navida_data.cli.main import app

    eid = pq.read_table(synth_dataset / "trajectories", columns=["episode_id"]).column(0)[0].as_py()
    out = tmp_path / "ep.rrd"
    res = CliRunner().invoke(app, ["export", "rerun", str(synth_dataset), "--episode", eid, "--out", str(out)],
                             catch_exceptions=False)
    assert res.exit_code == 0, res.output
    assert out.exists() and "steps" in res.output
    assert "/camera/rgb" in read_back(out)
