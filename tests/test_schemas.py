import json
from pathlib import Path

import datasets
import pyarrow as pa
import pytest

from navida_data.errors import SchemaError
from navida_data.storage.schemas import SCHEMAS, check_schema, schema_json, to_table

SCHEMA_DIR = Path(__file__).resolve().parents[1] / "schemas"


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_exported_json_matches_code(name):
    path = SCHEMA_DIR / f"{name}.json"
    assert path.exists(), f"run `navida-data schemas --out schemas` to export {name}"
    assert path.read_text() == schema_json(name), f"schemas/{name}.json is stale: run `make schemas`"


def test_no_stray_schema_files():
    assert {p.stem for p in SCHEMA_DIR.glob("*.json")} == set(SCHEMAS)


def test_to_table_casts_and_rejects():
    t = to_table({"episode_id": ["e"], "step": [0], "image": [{"bytes": b"x", "path": None}], "format": ["jpeg"],
                  "width": [1], "height": [1]}, "frames")
    assert t.schema.field("step").type == pa.int32()
    with pytest.raises(SchemaError, match="cannot cast"):
        to_table({"episode_id": ["e"], "step": ["zero"], "image": [{"bytes": b"x", "path": None}],
                  "format": ["jpeg"], "width": [1], "height": [1]}, "frames")


def test_check_schema_names_the_problem():
    bad = pa.schema([pa.field("episode_id", pa.string()), pa.field("step", pa.int64())])
    with pytest.raises(SchemaError, match="column 'step' is int64, expected int32.*missing column 'image'"):
        check_schema(bad, "frames", "x.parquet")


def test_sample_schemas_carry_huggingface_features():
    feats = datasets.Features.from_arrow_schema(SCHEMAS["vln_embedded"])
    assert isinstance(feats["images"], datasets.List) and isinstance(feats["images"].feature, datasets.Image)
    feats = datasets.Features.from_arrow_schema(SCHEMAS["ids"])
    assert feats["target_text"] == datasets.Value("string")


def test_frames_are_datasets_images_and_actions_name_their_classes():
    from navida_data.storage.schemas import ACTION_NAMES, image_bytes, image_structs

    feats = datasets.Features.from_arrow_schema(SCHEMAS["frames"])
    assert isinstance(feats["image"], datasets.Image) and feats["step"] == datasets.Value("int32")
    assert image_bytes(pa.chunked_array([image_structs([b"a", b"b"]), image_structs([b"c"])])) == [b"a", b"b", b"c"]
    assert ACTION_NAMES == ("STOP", "FORWARD", "TURN_LEFT", "TURN_RIGHT")
    named = [SCHEMAS["trajectories"].field("actions"), SCHEMAS["ids"].field("target").type.value_type.field("action"),
             SCHEMAS["chunks"].field("chunks").type.value_type.field("sub_actions").type.value_type.field("action")]
    for f in named:
        assert json.loads(f.metadata[b"names"]) == list(ACTION_NAMES)
    exported = json.loads(schema_json("trajectories"))["fields"]
    assert next(f for f in exported if f["name"] == "actions")["names"] == list(ACTION_NAMES)
