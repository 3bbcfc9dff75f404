"""Shared fixtures: small synthetic datasets built in tmp dirs, and the shared real data."""

from __future__ import annotations

import gzip
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import pytest
from hypothesis import settings

# property tests check results, not speed: no per-example deadline (hypothesis's default, 200 ms of
# wall time, fails an example that a busy 2-core CI machine merely ran slowly)
settings.register_profile("navida", deadline=None)
settings.load_profile("navida")

os.environ.setdefault("NAVIDA_NO_PROGRESS", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
# datasets reads its cache location at import: keep the suite out of ~/.cache
os.environ["HF_HOME"] = tempfile.mkdtemp(prefix="navida-test-hf-")
os.environ["HF_DATASETS_CACHE"] = os.path.join(os.environ["HF_HOME"], "datasets")
os.environ["NAVIDA_CACHE"] = tempfile.mkdtemp(prefix="navida-test-cache-")  # training's frame cache

from navida_data.core.hpac import HPACConfig  # noqa: E402
from navida_data.sources.synthetic import SyntheticConfig, SyntheticSource  # noqa: E402
from navida_data.stages.chunk import run_chunk  # noqa: E402
from navida_data.stages.ids import IDSConfig, run_build_ids  # noqa: E402
from navida_data.stages.ingest import IngestConfig, run_ingest  # noqa: E402
from navida_data.stages.vln import VLNConfig, run_build_vln  # noqa: E402


def _shared() -> Path:
    """The shared real data: $NAVIDA_SHARED, else ../shared beside the checkout, else /work/shared."""
    for c in (os.environ.get("NAVIDA_SHARED"), Path(__file__).resolve().parents[2] / "shared", "/work/shared"):
        if c and (Path(c) / "data").is_dir():
            return Path(c)
    return Path(__file__).resolve().parents[2] / "shared"


SHARED = _shared()
R2R_VAL_SEEN = SHARED / "data" / "r2r-ce" / "val_seen"


def build_synthetic(root: Path, episodes: int = 6, seed: int = 0, shard_episodes: int = 3, workers: Any = 1,
                    embed: bool = False, episodes_per_scene: int = 3, val_every: int | None = None) -> Path:
    """A complete synthetic dataset at ``root``. ``workers``: a number of local workers, or an engine;
    ``val_every``: every k-th scene is val_unseen (the source's default when None)."""
    extra = {} if val_every is None else {"val_every": val_every}
    src = SyntheticSource(SyntheticConfig(episodes=episodes, seed=seed, episodes_per_scene=episodes_per_scene, **extra))
    run_ingest(src, root,
               IngestConfig(max_episodes=shard_episodes), engine=workers)
    run_chunk(root, HPACConfig(seed=seed), workers)
    run_build_ids(root, IDSConfig(embed_images=embed), workers)
    run_build_vln(root, VLNConfig(embed_images=embed), workers)
    return root


@pytest.fixture(scope="session")
def synth_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A complete 6-episode synthetic dataset (2 shards). Tests must not modify it."""
    return build_synthetic(tmp_path_factory.mktemp("synth") / "d")


@pytest.fixture(scope="session")
def r2r_gt() -> dict[str, dict]:
    if not R2R_VAL_SEEN.exists():
        pytest.skip("shared R2R-CE data not present")
    with gzip.open(R2R_VAL_SEEN / "val_seen_gt.json.gz") as f:
        return json.load(f)


@pytest.fixture(scope="session")
def synth_val_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A complete 6-episode synthetic dataset with a ``val_unseen`` scene (episodes 4, 5; 3 shards)."""
    return build_synthetic(tmp_path_factory.mktemp("synthval") / "d", episodes_per_scene=2, val_every=3)
