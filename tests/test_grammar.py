import pytest
from hypothesis import given
from hypothesis import strategies as st

from navida_data.actions import Units
from navida_data.errors import GrammarError
from navida_data.grammar import Style, SubAction, expand, parse, render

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


@given(subactions)
def test_streamvln_has_one_symbol_per_atomic_action(subs):
    assert len(render(subs, style=Style.streamvln)) == len(expand(subs))
