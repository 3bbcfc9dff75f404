from navida_data.errors import TooManyRejects
from navida_data.words import plural


def test_counts_are_plural_unless_one():
    assert [plural(n, "episode") for n in (0, 1, 2, 1500)] == ["0 episodes", "1 episode", "2 episodes",
                                                                "1,500 episodes"]
    assert plural(3, "entry", "entries") == "3 entries"
    assert str(TooManyRejects(1, 1, 0.0, "r.jsonl")).startswith("1 of 1 input episode rejected (100.0%")


def test_the_sentences_that_count_say_one_in_the_singular():
    from navida_data.cli.ingest import frames_line

    counts = {"input_episodes": 1, "annotated_with_frames": 0, "rejects_by_kind": {"frames_not_released": 1}}
    assert frames_line(counts) == ("0 of the 1 annotated episode the filters kept were ingested with frames; "
                                   "1 has no frames in this input")
