"""Records: one instruction of one input episode, the unit that chunks and samples are made for.

A trajectory row stores its frames once but stands for one or more records (NaVIDA's release makes
one JSONL line of each); a row without instructions (a robot log) has one record per input
episode, instruction index 0.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from navida_data.core.hpac import record_key


class Record(NamedTuple):
    """One annotation record: instruction ``instruction_index`` of input episode ``source_episode_id``."""

    source_episode_id: str
    instruction_index: int

    @property
    def key(self) -> str:
        return record_key(self.source_episode_id, self.instruction_index)


def row_records(row: dict[str, Any]) -> list[Record]:
    """The records of a trajectory row, in the order of its instructions."""
    ins = row.get("instructions") or []
    if not ins:
        return [Record(str(e), 0) for e in (row.get("source_episode_ids") or [row["episode_id"]])]
    out = []
    for j, i in enumerate(ins):
        src, idx = i.get("source_episode_id"), i.get("instruction_index")
        out.append(Record(str(row["episode_id"]) if src is None else str(src), j if idx is None else int(idx)))
    return out
