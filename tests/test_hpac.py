import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from navida_data.core.grammar import expand
from navida_data.core.hpac import (
    Generator,
    HPACConfig,
    batch_draws,
    chunk_episode,
    hpac,
    hpac_batch,
    record_draws,
    record_seeds,
    splitmix64_uniforms,
    stable_seed,
)
from navida_data.errors import ConfigError

actions_st = st.lists(st.integers(1, 3), min_size=0, max_size=120).map(lambda a: a + [0])
cfg_st = st.builds(HPACConfig, p=st.floats(0, 1), n=st.integers(1, 5), max_units=st.integers(1, 3),
                   seed=st.integers(0, 2**31))


def flat(chunks):
    return [a for c in chunks for a in expand(c.sub_actions)]


@given(actions_st, cfg_st, st.text(min_size=1, max_size=12))
def test_chunks_concatenate_and_respect_bounds(actions, cfg, eid):
    chunks = chunk_episode(actions, eid, "ids", cfg)
    assert flat(chunks) == actions
    pos = 0
    for c in chunks:
        assert c.start_step == pos
        pos += c.num_atomic
        assert 1 <= len(c.sub_actions) <= cfg.n
        assert all(1 <= s.count <= cfg.max_units for s in c.sub_actions)
        assert all(s.count == 1 for s in c.sub_actions if s.action == 0)  # STOP never merges
        assert 1 <= c.num_atomic <= cfg.n * cfg.max_units


@given(actions_st, st.integers(1, 5))
def test_p_zero_never_merges(actions, n):
    chunks = chunk_episode(actions, "e", "vln", HPACConfig(p=0.0, n=n))
    assert all(s.count == 1 for c in chunks for s in c.sub_actions)


@given(st.lists(st.floats(0, 1, exclude_max=True), min_size=20, max_size=20))
def test_p_one_merges_every_repeat_up_to_three(draws):
    actions = [1] * 7 + [2] * 2 + [3] * 4 + [0]
    chunks = hpac(actions, draws, p=1.0, n=3)
    assert [[tuple(s) for s in c.sub_actions] for c in chunks] == [
        [(1, 3), (1, 3), (1, 1)], [(2, 2), (3, 3), (3, 1)], [(0, 1)]]


def test_released_walk_uses_one_draw_per_action():
    actions = [1, 1, 1, 1, 2, 0]
    # draws for indices 1..5: merge, no merge (0.9 > p), merge, (new action), STOP
    chunks = hpac(actions, [0.1, 0.9, 0.2, 0.0, 0.0], p=0.7, n=3)
    assert [[tuple(s) for s in c.sub_actions] for c in chunks] == [[(1, 2), (1, 2), (2, 1)], [(0, 1)]]
    assert [c.start_step for c in chunks] == [0, 5]


@given(actions_st, st.integers(0, 1000), st.text(min_size=1, max_size=8))
def test_same_seed_same_chunks(actions, seed, eid):
    cfg = HPACConfig(seed=seed)
    assert chunk_episode(actions, eid, "ids", cfg) == chunk_episode(list(actions), eid, "ids", cfg)


def test_tasks_chunk_independently_unless_shared():
    actions = [1] * 60 + [2] * 30 + [0]
    ind = HPACConfig(seed=3)
    shared = HPACConfig(seed=3, shared_chunking=True)
    assert chunk_episode(actions, "ep", "vln", ind) != chunk_episode(actions, "ep", "ids", ind)
    assert chunk_episode(actions, "ep", "vln", shared) == chunk_episode(actions, "ep", "ids", shared)


def test_stable_seed_is_not_pythons_hash():
    assert stable_seed(0, "ids", "ep") == stable_seed(0, "ids", "ep")
    assert stable_seed(0, "ids", "ep") == 9125367597781435835
    assert len({stable_seed(s, t, e) for s in (0, 1) for t in ("ids", "vln") for e in ("a", "b")}) == 8


def test_config_validation():
    with pytest.raises(ConfigError, match="p must be in"):
        HPACConfig(p=1.5)
    with pytest.raises(ConfigError, match="max_units"):
        HPACConfig(max_units=4)
    with pytest.raises(ConfigError, match="unknown task"):
        chunk_episode([0], "e", "mcq", HPACConfig())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_r2r_val_seen_chunks_mostly_three_to_five(r2r_gt, seed):
    assert len(r2r_gt) == 778
    for task in ("vln", "ids"):
        sizes = [c.num_atomic for eid, gt in r2r_gt.items()
                 for c in chunk_episode(gt["actions"], eid, task, HPACConfig(p=0.7, seed=seed))]
        frac = sum(3 <= s <= 5 for s in sizes) / len(sizes)
        assert 0.60 <= frac <= 0.78, (task, seed, frac)


# --- the generator: SplitMix64 over (record seed, action index), batched per shard ---

M64 = 2**64


def splitmix64_reference(s: int, i: int) -> float:
    """The documented draw of action i (i >= 1) of a record with seed s, in plain Python."""
    z = (s + i * 0x9E3779B97F4A7C15) % M64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) % M64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) % M64
    z ^= z >> 31
    return (z >> 11) * 2.0**-53


keys_st = st.lists(st.text(min_size=0, max_size=10), min_size=0, max_size=8)


@given(st.integers(0, 2**31), st.sampled_from(["vln", "ids"]), st.text(max_size=12), st.integers(0, 200))
def test_record_draws_are_the_documented_splitmix64_outputs(seed, task, key, n):
    draws = record_draws(n, key, task, HPACConfig(seed=seed))
    s = stable_seed(seed, task, key)
    assert draws.tolist() == [splitmix64_reference(s, i) for i in range(1, n)]
    assert ((draws >= 0.0) & (draws < 1.0)).all()


def test_splitmix64_extremes_stay_in_unit_interval():
    seeds = np.array([0, 1, 2**63, M64 - 1, 0x9E3779B97F4A7C15], dtype=np.uint64)
    for i in (1, 2, 2**31, 2**40):
        u = splitmix64_uniforms(seeds, np.full(len(seeds), i, dtype=np.int64))
        assert u.tolist() == [splitmix64_reference(int(s), i) for s in seeds]
        assert ((u >= 0.0) & (u < 1.0)).all()


def test_draws_are_pinned():
    # changing these values changes every dataset's chunks: give the new definition a new generator name
    assert record_draws(4, "ep\x1f0", "vln", HPACConfig()).tolist() == [
        splitmix64_reference(stable_seed(0, "vln", "ep\x1f0"), i) for i in (1, 2, 3)]
    assert round(float(record_draws(2, "k", "vln", HPACConfig())[0]), 12) == 0.875614701415


def test_draws_look_uniform():
    u = batch_draws(record_seeds([f"r{i}" for i in range(2000)], "ids", HPACConfig()),
                    np.arange(0, 2000 * 51 + 1, 51))
    u = np.delete(u, np.arange(0, len(u), 51))  # index 0 of each record is not a draw
    assert len(u) == 100_000
    assert abs(u.mean() - 0.5) < 0.005 and abs(u.var() - 1 / 12) < 0.002
    hist = np.histogram(u, bins=20, range=(0, 1))[0]
    chi2 = ((hist - 5000) ** 2 / 5000).sum()
    assert chi2 < 43.8  # 19 degrees of freedom, p = 0.001
    assert abs(np.corrcoef(u[:-1], u[1:])[0, 1]) < 0.02  # consecutive draws of a record


@given(st.lists(st.tuples(st.text(max_size=6), st.integers(0, 40)), min_size=1, max_size=12),
       st.integers(0, 2**31), st.data())
def test_a_record_draws_the_same_alone_and_in_any_batch(records, seed, data):
    cfg = HPACConfig(seed=seed)
    order = data.draw(st.permutations(range(len(records))))
    batch = [records[i] for i in order]
    offsets = np.concatenate(([0], np.cumsum([n for _, n in batch])))
    draws = batch_draws(record_seeds([k for k, _ in batch], "ids", cfg), offsets)
    for j, (key, n) in enumerate(batch):
        alone = record_draws(n, key, "ids", cfg)
        assert draws[offsets[j] + 1:offsets[j + 1]].tolist() == alone.tolist()
        assert (batch_draws(record_seeds([key], "ids", cfg), np.array([0, n]))[1:] == alone).all()


def test_pcg64_generator_keeps_the_earlier_draws():
    cfg = HPACConfig(seed=4, generator="pcg64")
    assert cfg.generator is Generator.pcg64
    want = np.random.Generator(np.random.PCG64(stable_seed(4, "ids", "e\x1f1"))).random(9)
    assert (record_draws(10, "e\x1f1", "ids", cfg) == want).all()
    seeds = record_seeds(["e\x1f1", "x"], "ids", cfg)
    assert (batch_draws(seeds, np.array([0, 10, 13]), cfg.generator)[1:10] == want).all()
    walk = [1] * 30 + [0]
    assert chunk_episode(walk, "e", "ids", cfg) != chunk_episode(walk, "e", "ids", HPACConfig(seed=4))


def test_generator_is_validated_and_old_stage_configs_read_as_pcg64():
    with pytest.raises(ConfigError, match="generator must be one of"):
        HPACConfig(generator="mt19937")
    old = {"p": 0.7, "n": 3, "max_units": 3, "seed": 0, "shared_chunking": False, "ids_per": "record"}
    assert HPACConfig.from_stage_config(old).generator is Generator.pcg64
    assert HPACConfig.from_stage_config({**old, "generator": "splitmix64"}) == HPACConfig()


# --- the batched walk equals the plain one ---

batch_st = st.lists(st.lists(st.sampled_from([0, 1, 1, 1, 2, 3]), max_size=40), max_size=8)


@given(batch_st, cfg_st, st.data())
def test_hpac_batch_equals_the_walk_record_by_record(records, cfg, data):
    offsets = np.concatenate(([0], np.cumsum([len(r) for r in records]))).astype(np.int64)
    flat = np.array([a for r in records for a in r], dtype=np.int8)
    draws = np.array(data.draw(st.lists(st.floats(0, 1, exclude_max=True), min_size=len(flat), max_size=len(flat))))
    cols = hpac_batch(flat, offsets, draws, cfg.p, cfg.n, cfg.max_units)
    assert len(cols.chunk_offsets) == len(records) + 1
    for r, acts in enumerate(records):
        assert cols.record(r) == hpac(acts, draws[offsets[r] + 1:offsets[r + 1]], cfg.p, cfg.n, cfg.max_units)
