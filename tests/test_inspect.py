import pytest

from navida_data.errors import DatasetError
from navida_data.reports.inspect import contact_sheet


def test_contact_sheets_for_ids_and_vln(synth_dataset, tmp_path):
    for sid in ("synth-s0-000000:ids:00:001", "synth-s0-000004:vln:00:003"):
        out = tmp_path / f"{sid.replace(':', '_')}.png"
        row = contact_sheet(synth_dataset, sid, out)
        assert row["sample_id"] == sid
        assert out.read_bytes()[:4] == b"\x89PNG" and out.stat().st_size > 20_000


def test_unknown_sample(synth_dataset, tmp_path):
    with pytest.raises(DatasetError, match="no sample with id 'nope:ids:00:000'"):
        contact_sheet(synth_dataset, "nope:ids:00:000", tmp_path / "x.png")
