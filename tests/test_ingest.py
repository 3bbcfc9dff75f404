import json
from pathlib import Path

import pytest

from navida_data import layout
from navida_data.errors import DatasetError, InputError, TooManyRejects
from navida_data.ingest import IngestConfig, run_ingest
from navida_data.manifest import load_manifest
from navida_data.sources.base import Episode
from navida_data.sources.synthetic import SyntheticConfig, SyntheticSource

CFG = SyntheticConfig(episodes=7, seed=2, episodes_per_scene=4)


def tree(root: Path) -> dict[str, bytes]:
    skip = {layout.PROGRESS_DIR}
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.relative_to(root).parts[0] not in skip}


class Interrupted(SyntheticSource):
    def __init__(self, cfg, at):
        super().__init__(cfg)
        self.at = at

    def load(self, i):
        if i == self.at:
            raise KeyboardInterrupt
        return super().load(i)


class Flaky(SyntheticSource):
    """Rejects every episode whose index is in ``bad``."""

    def __init__(self, cfg, bad):
        super().__init__(cfg)
        self.bad = bad

    def load(self, i):
        if i in self.bad:
            raise InputError("ann.jsonl", "broken on purpose", self.episode_id(i), line=i + 1, kind="test")
        return super().load(i)


def test_shards_are_byte_identical_whatever_the_workers(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    run_ingest(SyntheticSource(CFG), a, IngestConfig(workers=1, max_episodes=3))
    run_ingest(SyntheticSource(CFG), b, IngestConfig(workers=2, max_episodes=3))
    ta = tree(a)
    assert ta == tree(b)
    assert sum(k.startswith("frames/") for k in ta) == 3  # 3 + 3 + 1 episodes


def test_interrupted_ingest_resumes_to_the_same_bytes(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    run_ingest(SyntheticSource(CFG), a, IngestConfig(workers=1, max_episodes=3))
    with pytest.raises(KeyboardInterrupt):
        run_ingest(Interrupted(CFG, at=5), b, IngestConfig(workers=1, max_episodes=3))
    assert "ingest" not in load_manifest(b)["stages"]  # claimed as a dataset, ingest not recorded
    assert len(list((b / layout.PROGRESS_DIR / "ingest").glob("shard-*.json"))) == 1
    assert not list(b.rglob("*.tmp-*"))
    res = run_ingest(SyntheticSource(CFG), b, IngestConfig(workers=1, max_episodes=3))
    assert res.resumed_shards == 1
    assert tree(a) == tree(b)


def test_counts_add_up_and_rejects_are_reported(tmp_path):
    d = tmp_path / "d"
    with pytest.raises(TooManyRejects, match="2 of 7 input episodes rejected"):
        run_ingest(Flaky(CFG, {1, 4}), d, IngestConfig(workers=1, max_episodes=3))
    m = load_manifest(d)
    c = m["stages"]["ingest"]["counts"]
    assert (c["input_episodes"], c["ingested"], c["rejected"]) == (7, 5, 2)
    assert not m["stages"]["ingest"]["complete"]
    rejects = [json.loads(x) for x in (d / layout.REJECTS).read_text().splitlines()]
    assert [r["episode_id"] for r in rejects] == ["synth-s2-000001", "synth-s2-000004"]
    assert rejects[0]["file"] == "ann.jsonl" and rejects[0]["line"] == 2 and rejects[0]["reason"] == "broken on purpose"
    # allowing more rejects finishes the same dataset without redoing the work
    res = run_ingest(Flaky(CFG, {1, 4}), d, IngestConfig(workers=1, max_episodes=3, max_reject_fraction=0.5))
    assert (res.input_episodes, res.ingested, res.rejected) == (7, 5, 2)
    assert load_manifest(d)["stages"]["ingest"]["complete"]


def test_strict_fails_at_first_bad_episode(tmp_path):
    with pytest.raises(InputError, match=r"ann.jsonl:2 \(episode synth-s2-000001\): broken on purpose"):
        run_ingest(Flaky(CFG, {1}), tmp_path / "d", IngestConfig(workers=1, strict=True))


def test_duplicate_episode_ids_are_rejected(tmp_path):
    class Dup(SyntheticSource):
        def load(self, i):
            ep = super().load(i)
            if i == 2:
                ep = Episode({**ep.row, "episode_id": self.episode_id(0)}, ep.frames, origin="dup.jsonl")
            return ep

    res = run_ingest(Dup(SyntheticConfig(episodes=3, seed=2)), tmp_path / "d",
                     IngestConfig(workers=1, max_reject_fraction=1.0))
    assert res.rejected == 1 and res.rejects[0]["kind"] == "duplicate"
    assert "duplicate episode id" in res.rejects[0]["reason"] and res.rejects[0]["file"] == "dup.jsonl"


def test_refuses_to_mix_datasets(tmp_path):
    d = tmp_path / "d"
    run_ingest(SyntheticSource(SyntheticConfig(episodes=2, seed=1)), d, IngestConfig(workers=1))
    with pytest.raises(DatasetError, match="--overwrite"):
        run_ingest(SyntheticSource(SyntheticConfig(episodes=2, seed=2)), d, IngestConfig(workers=1))
    run_ingest(SyntheticSource(SyntheticConfig(episodes=2, seed=2)), d, IngestConfig(workers=1), overwrite=True)
    assert load_manifest(d)["stages"]["ingest"]["source"]["seed"] == 2
