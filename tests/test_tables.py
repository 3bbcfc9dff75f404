"""core.tables: strict checks of TOML tables, every problem located and named."""

from __future__ import annotations

import math
from enum import StrEnum

import pytest
from hypothesis import given
from hypothesis import strategies as st

from navida_data.core.tables import Given, Key, Table, TableErrors


class Colour(StrEnum):
    red = "red"
    blue = "blue"


SHARDS = Table("Shards", {"max_bytes": Key("int", ge=1)})
T = Table("T", {
    "n": Key("int", ge=1, le=3), "p": Key("float", ge=0.0, le=1.0), "rate": Key("float", gt=0),
    "on": Key("bool"), "name": Key("str", min_length=1), "colour": Key("choice", enum=Colour),
    "kind": Key("choice", choices=("local", "ray")), "langs": Key("list", item=Key("str"), min_length=1),
    "xyz": Key("list", item=Key("float"), min_length=3, max_length=3), "verify": Key("choice", enum=Colour,
                                                                                      or_bool=True),
    "source": Key("str", required=True), "shards": Key("table", table=SHARDS)})


def problems(doc: dict) -> list[str]:
    with pytest.raises(TableErrors) as e:
        T.check({"source": "s", **doc})
    return [f"{'.'.join(p.tables)}|{p.key}: {p.what}" for p in e.value.problems]


def test_valid_values_come_back_typed_and_only_the_given_keys():
    got = T.check({"source": "s", "n": 2, "p": 1, "colour": "blue", "verify": False, "xyz": [1, 2.5, 3],
                   "shards": {"max_bytes": 10}})
    assert got.given().keys() == {"source", "n", "p", "colour", "verify", "xyz", "shards"}
    assert got.p == 1.0 and isinstance(got.p, float)           # an integer is a number
    assert got.colour is Colour.blue and got.verify is False and got.xyz == [1.0, 2.5, 3.0]
    assert isinstance(got.shards, Given) and got.shards.given() == {"max_bytes": 10}
    assert got.name is None                                      # unset: None, not in given()
    with pytest.raises(AttributeError):
        got.nonsense  # noqa: B018
    assert T.check({"source": "s", "verify": "red"}).verify is Colour.red


@pytest.mark.parametrize(("doc", "expected"), [
    ({"n": True}, "|n: expected an integer, got True"),
    ({"n": 8.0}, "|n: expected an integer, got 8.0"),
    ({"n": "2"}, "|n: expected an integer, got '2'"),
    ({"n": 0}, "|n: expected an integer >= 1, got 0"),
    ({"n": 4}, "|n: expected an integer <= 3, got 4"),
    ({"p": math.nan}, "|p: expected a finite number, got nan"),
    ({"p": math.inf}, "|p: expected a finite number, got inf"),
    ({"p": 1.5}, "|p: expected a number <= 1.0, got 1.5"),
    ({"p": False}, "|p: expected a number, got False"),
    ({"rate": 0}, "|rate: expected a number > 0, got 0"),
    ({"on": "yes"}, "|on: expected true or false, got 'yes'"),
    ({"name": ""}, "|name: expected a string of at least 1 character, got ''"),
    ({"colour": "green"}, "|colour: expected one of 'red' or 'blue', got 'green'"),
    ({"kind": "k8s"}, "|kind: expected one of 'local' or 'ray', got 'k8s'"),
    ({"langs": "en"}, "|langs: expected a list, got 'en'"),
    ({"langs": []}, "|langs: expected at least 1 item, got []"),
    ({"langs": ["en", 3]}, "|langs[1]: expected a string, got 3"),
    ({"xyz": [1, 2]}, "|xyz: expected at least 3 items, got [1, 2]"),
    ({"xyz": [1, 2, 3, 4]}, "|xyz: expected at most 3 items, got [1, 2, 3, 4]"),
    ({"verify": "fast"}, "|verify: expected one of 'red' or 'blue' (or true / false), got 'fast'"),
    ({"shards": 5}, "|shards: expected a table, got 5"),
    ({"shards": {"max_bytes": -1}}, "shards|max_bytes: expected an integer >= 1, got -1"),
    ({"shards": {"max_byte": 1}}, "shards|max_byte: unknown key (allowed: max_bytes), got 1"),
    ({"colr": "red"}, "|colr: unknown key (allowed: colour, kind, langs, n, name, on, p, rate, shards, source, "
                      "verify, xyz), got 'red'"),
])
def test_each_problem_names_its_key_the_expectation_and_the_value(doc, expected):
    assert problems(doc) == [expected]


def test_every_problem_is_reported_and_a_required_key_is_named():
    with pytest.raises(TableErrors) as e:
        T.check({"n": 0, "on": 1, "extra": 2})
    assert [p.key for p in e.value.problems] == ["n", "on", "source", "extra"]
    assert "missing; it is required" in str(e.value)


@given(st.integers(-10, 10))
def test_an_integer_key_takes_exactly_the_integers_in_its_bounds(v):
    table = Table("B", {"k": Key("int", ge=-2, lt=5)})
    if -2 <= v < 5:
        assert table.check({"k": v}).k == v
    else:
        with pytest.raises(TableErrors, match=f"k: expected an integer {'>=' if v < -2 else '<'} "):
            table.check({"k": v})


@given(st.one_of(st.booleans(), st.integers(), st.floats(), st.text(max_size=3), st.none(), st.lists(st.integers())))
def test_a_number_key_takes_finite_numbers_only_never_a_bool(v):
    table = Table("F", {"x": Key("float")})
    ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
    if ok:
        assert table.check({"x": v}).x == float(v)
    else:
        with pytest.raises(TableErrors):
            table.check({"x": v})


def test_a_key_needs_a_known_kind_and_its_parts():
    with pytest.raises(ValueError):
        Key("integer")
    with pytest.raises(ValueError):
        Key("list")
    with pytest.raises(ValueError):
        Key("table")
