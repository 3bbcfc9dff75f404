"""storage.card: the card's YAML written without PyYAML equals PyYAML's, or is left to it."""

from __future__ import annotations

import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from navida_data.storage.card import block_yaml, card_metadata
from navida_data.storage.manifest import load_manifest

WORDS = ["a", "config_name", "train", "val_unseen", "ids/shard-00000-000.parquet", "n<1K", "10K<n<100K", "n>1T",
         "0", "12", "007", "yes", "No", "null", "on", "a: b", "x #y", "#license", "a:", "-x", "1.5", "2001-12-14",
         "", " lead", "trail ", "a b", "NaVIDA training data (synthetic)", "https://example.org/terms#x", "ü", "é b",
         "large_string", "x" * 130, " ".join(["word"] * 20), "=", "<<", "~", "a,b", "(c)", "a  b"]


def _dump(data):
    return yaml.dump(data, Dumper=getattr(yaml, "CDumper", yaml.Dumper), sort_keys=False, allow_unicode=True)


scalars = st.one_of(st.sampled_from(WORDS), st.integers(-10**12, 10**12), st.booleans(),
                    st.floats(allow_nan=False, allow_infinity=False), st.none())
trees = st.recursive(scalars, lambda kids: st.one_of(st.lists(kids, max_size=3),
                                                     st.dictionaries(st.sampled_from(WORDS), kids, max_size=3)),
                     max_leaves=12)


@settings(max_examples=400, deadline=None)
@given(st.dictionaries(st.sampled_from(WORDS), trees, min_size=1, max_size=4))
def test_block_yaml_is_pyyamls_text_or_leaves_it_to_pyyaml(data):
    got = block_yaml(data)
    if got is not None:
        assert got == _dump(data)


def test_the_cards_of_real_datasets_take_the_fast_path(synth_dataset, synth_val_dataset):
    for root in (synth_dataset, synth_val_dataset):
        data = card_metadata(load_manifest(root), {})
        assert block_yaml(data) == _dump(data)


def test_what_it_does_not_write_is_none():
    assert block_yaml({"a": 1.5}) is None and block_yaml({"a": []}) is None and block_yaml({"a": "yes"}) is None
    assert block_yaml({"a": "x: y"}) is None and block_yaml({}) is None
    want = "a:\n  '0': STOP\n  b:\n  - 1\n  - true\n  - n<1K\n"
    assert block_yaml({"a": {"0": "STOP", "b": [1, True, "n<1K"]}}) == want


SAFE = ["a", "config_name", "train", "val_unseen", "ids/shard-00000-000.parquet", "n<1K", "10K<n<100K", "n>1T", "0",
        "12", "NaVIDA training data (synthetic)", "https://example.org/terms#x", "large_string", "a,b", "x=1"]
safe_trees = st.recursive(st.one_of(st.sampled_from(SAFE), st.integers(-10**6, 10**6), st.booleans()),
                          lambda kids: st.one_of(st.lists(kids, min_size=1, max_size=3),
                                                 st.dictionaries(st.sampled_from(SAFE), kids, min_size=1, max_size=3)),
                          max_leaves=12)


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.sampled_from(SAFE), safe_trees, min_size=1, max_size=4))
def test_the_shapes_it_takes_are_written_as_pyyaml_writes_them(data):
    def nested_list(x, in_list=False):
        if isinstance(x, list):
            return in_list or any(nested_list(v, True) for v in x)
        return isinstance(x, dict) and any(nested_list(v) for v in x.values())
    got = block_yaml(data)
    assert got == _dump(data) if got is not None else nested_list(data)  # only a list in a list is left out
