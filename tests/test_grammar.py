import itertools
import random
import re

import pytest
from hypothesis import given
from hypothesis import strategies as st

from navida_data.core.actions import Units
from navida_data.core.grammar import Style, SubAction, canonical, expand, parse, read_model_output, render
from navida_data.errors import GrammarError

S = SubAction


def test_render_navida_release_text():
    subs = [S(1, 3), S(2, 2), S(3, 1), S(0, 1)]
    assert render(subs) == "forward 75 cm, turn left 30 degree, turn right 15 degree, stop"


def test_render_other_styles():
    subs = [S(1, 3), S(2, 1)]
    assert render(subs, style=Style.navila) == "The next action is move forward 75 cm, turn left 15 degree."
    assert render(subs + [S(0, 1)], style=Style.streamvln) == "↑↑↑←STOP"
    assert render([S(2, 2)], Units(turn_deg=30)) == "turn left 60 degree"


def test_parse_follows_navidas_evaluator():
    assert parse("forward 75 cm, turn left 30 degree") == [S(1, 3), S(2, 2)]
    assert parse("stop") == [S(0, 1)]
    # the first integer, min(3, round(value / unit)), Python's round
    assert parse("forward 200 cm") == [S(1, 3)]
    assert parse("turn right 22 degree") == [S(3, 1)]
    assert parse("Turn Right 40 degrees") == [S(3, 3)]
    assert parse("forward 50 cm.") == [S(1, 2)]


@pytest.mark.parametrize("text,reason", [("", "empty"), ("jump 3 times", "no action keyword"),
                                         ("forward cm", "no number"), ("forward 5 cm", "less than half a step")])
def test_parse_errors_are_clear(text, reason):
    with pytest.raises(GrammarError, match=reason):
        parse(text)


subactions = st.lists(st.tuples(st.integers(1, 3), st.integers(1, 3)), min_size=1, max_size=6).map(
    lambda xs: [S(a, c) for a, c in xs])


@given(subactions, st.booleans())
def test_render_then_parse_roundtrip(subs, with_stop):
    if with_stop:
        subs = subs + [S(0, 1)]
    assert parse(render(subs)) == subs


@given(subactions, st.sampled_from([15.0, 30.0]))
def test_roundtrip_with_units(subs, turn):
    u = Units(turn_deg=turn)
    assert parse(render(subs, u), u) == subs


@given(subactions, st.booleans())
def test_canonical_keeps_the_atomic_actions_in_the_fewest_sub_actions(subs, with_stop):
    if with_stop:
        subs = subs + [S(0, 1)]
    can = canonical(subs)
    assert expand(can) == expand(subs)
    runs = [list(g) for _, g in itertools.groupby(expand(subs))]
    # a run of n equal moves takes ceil(n / 3) sub-actions, all full but the last
    assert len(can) == sum(-(-len(r) // 3) if r[0] else len(r) for r in runs)
    assert all(a.action != b.action or a.count == 3 for a, b in zip(can, can[1:]))
    assert canonical(can) == can and parse(render(can)) == can


def test_canonical_merges_the_release_split():
    assert render(canonical(parse("forward 25 cm, forward 75 cm, forward 25 cm"))) == "forward 75 cm, forward 50 cm"
    assert render(canonical(parse("turn left 15 degree, turn left 15 degree, stop"))) == "turn left 30 degree, stop"


@given(subactions)
def test_streamvln_has_one_symbol_per_atomic_action(subs):
    assert len(render(subs, style=Style.streamvln)) == len(expand(subs))


# --- the release evaluator's lenient reading (src/eval/eval.py), rule by rule -------------------
# "R" marks one uniformly random action from 1..3 (the release's random.randint(1, 3)); the
# expected draw comes from a second generator with the same seed, in the same order.
LENIENT_CASES = [
    # the amount: first signed integer, min(3, round(amount / unit)), Python's round
    ("forward 25 cm", [1]),
    ("forward 75 cm", [1, 1, 1]),
    ("forward 100 cm", [1, 1, 1]),
    ("forward 12 cm", ["R"]),                 # rounds to zero steps -> random
    ("forward 13 cm", [1]),
    ("forward 37 cm", [1]),
    ("forward 38 cm", [1, 1]),
    ("forward 37.5 cm", [1]),                 # the first integer is 37
    ("forward 62.5 cm", [1, 1]),
    ("forward 1e3 cm", ["R"]),                # reads 1
    ("forward -25 cm", ["R"]),                # negative -> no steps -> random
    ("forward 0 cm", ["R"]),
    ("forward 2 steps", ["R"]),
    ("forward ٥٠ cm", [1, 1]),                # \d matches any Unicode digit, as in the release
    # no number means one unit
    ("forward cm", [1]),
    ("forward", [1]),
    ("move forward", [1]),
    ("turn right", [3]),
    ("turn left", [2]),
    # turns
    ("turn left 15 degree", [2]),
    ("turn left 45 degree", [2, 2, 2]),
    ("turn left 90 degree", [2, 2, 2]),
    ("turn left 7 degree", ["R"]),
    ("turn left 8 degree", [2]),
    ("turn left 22 degree", [2]),
    ("turn left 23 degree", [2, 2]),
    ("turn right 30 degree", [3, 3]),
    ("TURN RIGHT 30 DEGREE", [3, 3]),
    # "stop" anywhere in a piece is STOP; keyword order stop, forward, left, right (substrings)
    ("stop", [0]),
    ("STOP", [0]),
    ("forward 25 cm then stop", [0]),
    ("nonstop forward 50 cm", [0]),
    ("turn left 15 degree,forward 50 cm", [1]),   # one piece; "forward" wins over "left"; 15 cm
    ("turn right to go forward 50", [1, 1]),
    ("left and right 30", [2, 2]),
    # <answer> tags, taken per piece after the split
    ("<answer>stop</answer>", [0]),
    ("<answer>forward 50 cm</answer>", [1, 1]),
    ("<answer>turn left</answer> stop", [2]),     # only the text inside the tags counts
    ("<ANSWER>stop</ANSWER>", [0]),               # tags are case-sensitive; "stop" still found
    ("<answer>\nforward 50 cm\n</answer>", [1, 1]),
    ("<answer>forward 25 cm, turn left 30 degree</answer>", [1, 2, 2]),
    # the split is on ", " only; the whole text is stripped first
    ("forward 25 cm, turn left 30 degree", [1, 2, 2]),
    ("forward 25 cm,turn left 15 degree", [1]),
    ("  forward 50 cm  ", [1, 1]),
    ("forward 50 cm.", [1, 1]),
    ("turn right 15 degree\n", [3]),
    # only the first select_action_idx = 2 sub-actions are executed
    ("forward 25 cm, turn left 30 degree, turn right 45 degree", [1, 2, 2]),
    ("stop, forward 50 cm", [0, 1, 1]),
    ("forward 50 cm, stop", [1, 1, 0]),
    ("forward 25 cm, jump, stop", [1, "R"]),
    # empty and unknown text, zero-step pieces: one random action each
    ("", ["R"]),
    ("   ", ["R"]),
    ("jump three times", ["R"]),
    ("jump, forward 25 cm", ["R", 1]),
    ("forward 12 cm, forward 12 cm", ["R", "R"]),
]


def _expected(tokens, seed):
    rng = random.Random(seed)
    return [rng.randint(1, 3) if t == "R" else t for t in tokens]


@pytest.mark.parametrize("text,tokens", LENIENT_CASES)
@pytest.mark.parametrize("seed", [41, 7])
def test_read_model_output_follows_the_release_evaluator(text, tokens, seed):
    reading = read_model_output(text, rng=random.Random(seed))
    assert reading.actions == _expected(tokens, seed)
    assert reading.random_draws == tokens.count("R")
    assert expand(reading.subactions) == reading.actions


@pytest.mark.parametrize("text,units,tokens", [
    ("turn left 30 degree", Units(turn_deg=30), [2]),
    ("turn left 15 degree", Units(turn_deg=30), ["R"]),        # round(0.5) == 0
    ("turn left 45 degree", Units(turn_deg=30), [2, 2]),       # round(1.5) == 2
    ("turn right", Units(turn_deg=30), [3]),
    ("forward 25 cm", Units(forward_m=0.5), ["R"]),
    ("forward 75 cm", Units(forward_m=0.5), [1, 1]),
])
def test_read_model_output_uses_the_units(text, units, tokens):
    assert read_model_output(text, units, rng=3).actions == _expected(tokens, 3)


def test_read_model_output_draws_advance_one_generator_like_the_release():
    rng, twin = random.Random(41), random.Random(41)
    got = [read_model_output(t, rng=rng).actions for t in ["", "forward 25 cm", "jump", "forward 12 cm"]]
    assert got == [[twin.randint(1, 3)], [1], [twin.randint(1, 3)], [twin.randint(1, 3)]]
    # an int seed is a fresh generator: the same text reads the same every time
    assert read_model_output("", rng=5) == read_model_output("", rng=5)


def test_read_model_output_limits_and_departure():
    assert read_model_output("forward 25 cm, stop, turn left", max_subactions=3).actions == [1, 0, 2]
    assert read_model_output("forward " + "9" * 400 + " cm").actions == [1, 1, 1]  # release: OverflowError
    assert read_model_output("forward -" + "9" * 400 + " cm", rng=2).actions == _expected(["R"], 2)
    with pytest.raises(ValueError, match="max_subactions"):
        read_model_output("stop", max_subactions=0)


class _ReleaseAgent:
    """The evaluator's act() as described by the release: read every piece, keep the first two,
    then queue each one's atomic steps, drawing a random action for an unreadable or empty piece."""

    def __init__(self, seed):
        self.random = random.Random(seed)

    @staticmethod
    def piece(out):
        m = re.search(r"<answer>(.*?)</answer>", out)
        out = (m.group(1).strip() if m else out.strip()).lower()
        if "stop" in out:
            return 0, None
        for word, idx, unit in (("forward", 1, 25), ("left", 2, 15), ("right", 3, 15)):
            if word in out:
                n = re.search(r"-?\d+", out)
                return idx, unit if n is None else float(n.group())
        return None, None

    def act(self, text):
        pending = []
        for idx, numeric in [self.piece(p) for p in text.strip().split(", ")][:2]:
            queue = [0] if idx == 0 else []
            if idx in (1, 2, 3):
                queue = [idx] * len(range(min(3, round(numeric / (25 if idx == 1 else 15)))))
            if idx is None or not queue:
                queue = [self.random.randint(1, 3)]
            pending.extend(queue)
        return pending


_words = st.sampled_from(["forward", "turn", "left", "right", "stop", "cm", "degree", "then", "jump",
                          ", ", ",", " ", "<answer>", "</answer>", "-", ".", "\n", "STOP", "Forward"])
_texts = st.lists(st.one_of(_words, st.integers(0, 120).map(str)), max_size=12).map("".join)


@given(st.lists(_texts, min_size=1, max_size=5), st.integers(0, 2**16))
def test_read_model_output_matches_the_release_agent(texts, seed):
    agent, rng = _ReleaseAgent(seed), random.Random(seed)
    for t in texts:
        assert read_model_output(t, rng=rng).actions == agent.act(t)
