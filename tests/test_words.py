from navida_data.errors import TooManyRejects
from navida_data.words import plural


def test_counts_are_plural_unless_one():
    assert [plural(n, "episode") for n in (0, 1, 2, 1500)] == ["0 episodes", "1 episode", "2 episodes",
                                                                "1,500 episodes"]
    assert plural(3, "entry", "entries") == "3 entries"
    assert str(TooManyRejects(1, 1, 0.0, "r.jsonl")).startswith("1 of 1 input episode rejected (100.0%")
