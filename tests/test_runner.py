"""The one stage runner's per-shard keys: a sample stage's shard depends on its own upstream shards,
so a mixture extended with an input rebuilds only what that input's shards feed, and the dataset
equals one built from scratch."""

from __future__ import annotations

from pathlib import Path

import pytest

from navida_data.stages.build import build
from navida_data.storage import layout
from navida_data.storage.manifest import load_manifest

INPUTS = {  # three small synthetic inputs, two shards each (max_episodes = 2)
    "a": 'name = "a"\nsource = "synthetic"\nepisodes = 4\nseed = 1\nsplit = "train"\n',
    "b": 'name = "b"\nsource = "synthetic"\nepisodes = 3\nseed = 2\nsplit = "val_seen"\n',
    "c": 'name = "c"\nsource = "synthetic"\nepisodes = 4\nseed = 3\nsplit = "train"\n',
}
DOWNSTREAM = ("chunks", "ids", "vln")


def pipeline(tmp: Path, names: tuple[str, ...]) -> Path:
    path = tmp / f"{''.join(names)}.toml"
    path.write_text("[ingest.shards]\nmax_episodes = 2\n" + "".join(f"[[inputs]]\n{INPUTS[n]}" for n in names)
                    + "[chunk]\nseed = 3\n[ids]\n[vln]\n[engine]\nworkers = 1\n")
    return path


def files(root: Path) -> dict[str, bytes]:
    """Every file of the dataset (progress records included), but its lock."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != layout.LOCK}


def stamps(root: Path, tables: tuple[str, ...]) -> dict[str, tuple[int, int]]:
    """(inode, mtime) of every shard file of ``tables`` and their progress records: a rewrite
    (written to a temporary file, then renamed) changes the inode."""
    out = {}
    for t in tables:
        for p in sorted((root / t).glob("*.parquet")):
            st = p.stat()
            out[str(p.relative_to(root))] = (st.st_ino, st.st_mtime_ns)
    for p in sorted((root / layout.PROGRESS_DIR).rglob("shard-*.json")):
        if p.parent.name != "ingest":
            st = p.stat()
            out[str(p.relative_to(root))] = (st.st_ino, st.st_mtime_ns)
    return out


@pytest.mark.parametrize("before,after", [(("a", "b"), ("a", "b", "c")), (("a", "c"), ("a", "b", "c"))],
                         ids=["appended", "inserted"])
def test_adding_an_input_rebuilds_only_what_its_shards_feed_and_equals_a_build_from_scratch(tmp_path, before,
                                                                                           after):
    grown, scratch = tmp_path / "grown", tmp_path / "scratch"
    first = build(pipeline(tmp_path, before), grown)
    n_first = first.ingest.num_shards
    old = stamps(grown, DOWNSTREAM)
    res = build(pipeline(tmp_path, after), grown)
    build(pipeline(tmp_path, after), scratch, engine=2)  # and on two workers: the same bytes
    assert files(grown) == files(scratch)  # shards, progress records, manifest, card, rejects
    # shard numbers are in input order: an appended input's shards come after the others'
    kept = n_first if after[:len(before)] == before else 2  # inserted: only a's shards keep their numbers
    assert res.ingest.resumed_shards == kept and res.ingest.num_shards == n_first + 2
    for stage in ("chunk", "ids", "vln"):
        assert res.stages[stage]["resumed_shards"] == kept, stage
    new = stamps(grown, DOWNSTREAM)
    unchanged = {p for p in old if new.get(p) == old[p]}
    kept_paths = {p for p in old if int(Path(p).name[len("shard-"):][:5]) < kept}
    assert unchanged == kept_paths and len(kept_paths) == kept * (len(DOWNSTREAM) * 2)
    assert len(new) == res.ingest.num_shards * len(DOWNSTREAM) * 2


def test_changing_an_inputs_config_still_rebuilds_every_shard_of_a_sample_stage(tmp_path):
    """A shard's key holds its stage's config: another chunk config rebuilds (and clears) them all."""
    from navida_data.core.hpac import HPACConfig
    from navida_data.stages.chunk import run_chunk

    d = tmp_path / "d"
    build(pipeline(tmp_path, ("a", "b")), d)
    assert run_chunk(d, HPACConfig(seed=3), engine=1)["resumed_shards"] == 4
    assert run_chunk(d, HPACConfig(seed=4), engine=1)["resumed_shards"] == 0
    assert set(load_manifest(d)["stages"]) == {"ingest", "chunk"} and not (d / "vln").exists()
