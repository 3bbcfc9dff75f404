import pytest
from hypothesis import given
from hypothesis import strategies as st

from navida_data.core.grammar import expand
from navida_data.core.hpac import HPACConfig, chunk_episode, hpac, stable_seed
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
