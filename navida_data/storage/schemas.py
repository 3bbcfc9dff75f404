"""Versioned Arrow schemas of every table: the single source of truth.

``schemas/*.json`` is exported from here (``navida-data schemas --out schemas``) and a test fails
when the two differ. Writers cast to these schemas (:func:`to_table`); readers validate
(:func:`check_schema`). The ``frames``, ``ids`` and ``vln`` schemas carry Hugging Face feature
metadata so ``datasets`` decodes them without a loading script: ``frames.image`` is a
``datasets.Image`` struct, and the ``*_embedded`` variants of the samples add an ``images`` column
of them.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa

from navida_data.errors import SchemaError

SCHEMA_VERSION = 3
"""v2: records (one instruction of one input episode) in instructions, chunks and samples; v3:
``frames.image`` is a ``datasets`` ``Image`` struct ``{bytes, path}`` (v2: plain ``binary``) and
``frames`` carries the ``huggingface`` feature metadata, so ``datasets`` and the Hub's viewer decode
it; action fields name their classes."""

ACTION_NAMES = ("STOP", "FORWARD", "TURN_LEFT", "TURN_RIGHT")
"""The class of each action id, in id order (:class:`navida_data.core.actions.Action`)."""
ACTION_META = {b"names": json.dumps(list(ACTION_NAMES)).encode()}
"""Arrow field metadata of every action field: ``names`` is the JSON list of class names, by id;
the card declares those fields as ``datasets.ClassLabel``."""

POSE = pa.struct([("x", pa.float64()), ("y", pa.float64()), ("z", pa.float64()), ("yaw", pa.float64())])
INSTRUCTION = pa.struct([("text", pa.string()), ("language", pa.string()), ("instruction_id", pa.string()),
                         ("source_episode_id", pa.string()), ("instruction_index", pa.int32())])
"""One instruction = one annotation record: ``instruction_index`` of input episode ``source_episode_id``."""
SUB_ACTION = pa.struct([pa.field("action", pa.int8(), metadata=ACTION_META), ("count", pa.int8())])
FRAME_REF = pa.struct([("episode_id", pa.string()), ("step", pa.int32())])
HF_IMAGE = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
CHUNK = pa.struct([("start_step", pa.int32()), ("num_atomic", pa.int32()),
                   ("sub_actions", pa.list_(SUB_ACTION))])


def _f(name: str, type_: pa.DataType, nullable: bool = False, doc: str = "",
       meta: dict[bytes, bytes] | None = None) -> pa.Field:
    md = {**({b"doc": doc.encode()} if doc else {}), **(meta or {})}
    return pa.field(name, type_, nullable=nullable, metadata=md or None)


TRAJECTORIES = pa.schema([
    _f("episode_id", pa.string(), doc="unique id of the episode in the dataset"),
    _f("source", pa.string(), doc="synthetic, navida, streamvln, vlnce, mcap"),
    _f("split", pa.string(), doc="split as named by the source"),
    _f("scene_id", pa.string()),
    _f("trajectory_id", pa.string(), True, "episodes with the same trajectory share frames and actions"),
    _f("source_episode_ids", pa.list_(pa.string()),
       doc="the input episodes (annotation records) this row stands for, in input order"),
    _f("instructions", pa.list_(INSTRUCTION), doc="one or more instructions (may be empty for robot logs)"),
    _f("actions", pa.list_(pa.int8()), doc="atomic action ids, 0 STOP 1 FORWARD 2 TURN_LEFT 3 TURN_RIGHT",
       meta=ACTION_META),
    _f("poses", pa.list_(POSE), True, "one pose per frame (len(actions) + 1), Habitat convention: y up, yaw "
       "about +y; mcap: the recorded pose in the log's odometry (or TF root) frame, ROS z-up rotated "
       "to y-up (x = -y_ros, y = z_ros, z = -x_ros)"),
    _f("timestamps_ns", pa.list_(pa.int64()), True, "one timestamp per frame, integer nanoseconds"),
    _f("forward_m", pa.float64(), doc="metres per FORWARD"),
    _f("turn_deg", pa.float64(), doc="degrees per TURN"),
    _f("num_frames", pa.int32(), doc="frames stored for the episode (0 when the source has none)"),
    _f("info", pa.string(), True, "source-specific JSON (e.g. geodesic distance, gt locations)"),
])

FRAMES = pa.schema([
    _f("episode_id", pa.string()),
    _f("step", pa.int32(), doc="frame k is the view before action k"),
    _f("image", HF_IMAGE, doc="a datasets Image: bytes as stored by the source (JPEG or PNG), path null"),
    _f("format", pa.string(), doc="jpeg or png"),
    _f("width", pa.int32()),
    _f("height", pa.int32()),
])

CHUNKS = pa.schema([
    _f("episode_id", pa.string(), doc="the trajectory row"),
    _f("task", pa.string(), doc="vln or ids"),
    _f("source_episode_id", pa.string(), doc="the record chunked: its input episode id..."),
    _f("instruction_index", pa.int32(), doc="...and the index of its instruction in that input episode"),
    _f("num_actions", pa.int32()),
    _f("chunks", pa.list_(CHUNK), doc="HPAC chunks in order; they concatenate to the episode's actions"),
])

_SAMPLE_COMMON = [
    _f("sample_id", pa.string()),
    _f("episode_id", pa.string()),
    _f("source", pa.string()),
    _f("split", pa.string()),
    _f("chunk_index", pa.int32()),
    _f("start_step", pa.int32(), doc="step of the current frame (the chunk's first action)"),
    _f("num_atomic", pa.int32(), doc="atomic actions in the target chunk"),
    _f("system_prompt", pa.string()),
    _f("prompt", pa.string()),
    _f("target_text", pa.string(), doc="the chunk in the action grammar"),
    _f("target", pa.list_(SUB_ACTION), doc="the chunk as structured sub-actions"),
    _f("forward_m", pa.float64()),
    _f("turn_deg", pa.float64()),
    _f("frames", pa.list_(FRAME_REF), doc="the images of the sample, in prompt order"),
]

_RECORD = [
    _f("source_episode_id", pa.string(), doc="the record (input episode id and instruction index) whose "
       "chunking made the sample"),
    _f("instruction_index", pa.int32(), doc="index of the record's instruction in its input episode"),
]

IDS = pa.schema(_SAMPLE_COMMON[:6] + _RECORD + [
    _f("goal_step", pa.int32(), doc="step of the goal frame: start_step + num_atomic"),
] + _SAMPLE_COMMON[6:])

VLN = pa.schema(_SAMPLE_COMMON[:6] + _RECORD + [
    _f("instruction", pa.string()),
    _f("language", pa.string()),
    _f("history_steps", pa.list_(pa.int32()), doc="history frames, ascending, all before start_step"),
] + _SAMPLE_COMMON[6:])


def _hf_feature(t: pa.DataType) -> Any:
    if pa.types.is_list(t):
        return {"feature": _hf_feature(t.value_type), "_type": "List"}
    if pa.types.is_struct(t):
        if t.equals(HF_IMAGE):
            return {"_type": "Image"}
        return {t.field(i).name: _hf_feature(t.field(i).type) for i in range(t.num_fields)}
    dtype = {"binary": "binary", "string": "string"}.get(str(t), str(t))
    return {"dtype": dtype, "_type": "Value"}


_DTYPES = {"double": "float64", "float": "float32", "halffloat": "float16"}
"""pyarrow type names that ``datasets`` spells otherwise (``datasets.Value`` normalises them)."""


def _arrow_feature(t: pa.DataType) -> Any:
    """``datasets``' feature (in its ``to_dict`` form) for an Arrow type without feature metadata,
    as ``datasets.features.generate_from_arrow_type`` makes it."""
    if pa.types.is_list(t):
        return {"feature": _arrow_feature(t.value_type), "_type": "List"}
    if pa.types.is_struct(t):
        return {t.field(i).name: _arrow_feature(t.field(i).type) for i in range(t.num_fields)}
    return {"dtype": str(t), "_type": "Value"}


def _yaml_feature(feature: Any) -> Any:
    """One feature (``to_dict`` form) in the card's YAML form: ``datasets.Features._to_yaml_list``'s
    rules for the features navida-data writes (Value, List, Image, struct)."""
    _type = feature.get("_type")
    if _type == "List":
        inner = _yaml_feature(feature["feature"])
        if list(inner) == ["dtype"]:
            return {"list": inner["dtype"]}
        if list(inner) == ["struct"]:
            return {"list": inner["struct"]}
        return {"list": inner}
    if _type == "Value":
        return {"dtype": _DTYPES.get(feature["dtype"], feature["dtype"])}
    if _type == "Image":
        return {"dtype": "image"}
    if _type == "ClassLabel":
        return {"dtype": {"class_label": {"names": {str(i): n for i, n in enumerate(feature["names"])}}}}
    if _type is not None:
        raise SchemaError(str(_type), "no card YAML for this feature type")
    return {"struct": [{"name": k, **_yaml_feature(v)} for k, v in feature.items()]}


def _class_labels(feature: Any, field: pa.Field) -> Any:
    """``feature`` with every ``Value`` whose Arrow field names its classes (``names`` metadata,
    :data:`ACTION_META`) turned into a ``ClassLabel`` of those names."""
    if field.metadata and b"names" in field.metadata and feature.get("_type") == "Value":
        return {"names": json.loads(field.metadata[b"names"]), "_type": "ClassLabel"}
    t = field.type
    if pa.types.is_list(t) and feature.get("_type") == "List":
        inner = t.value_field
        if field.metadata and b"names" in field.metadata:  # a list field naming its items' classes
            inner = inner.with_metadata({**(inner.metadata or {}), b"names": field.metadata[b"names"]})
        return {**feature, "feature": _class_labels(feature["feature"], inner)}
    if pa.types.is_struct(t) and "_type" not in feature:
        return {t.field(i).name: _class_labels(feature[t.field(i).name], t.field(i)) for i in range(t.num_fields)}
    return feature


def card_features(schema: pa.Schema) -> list[dict[str, Any]]:
    """The ``features`` list of a dataset card for ``schema``, equal to what
    ``datasets.Features.from_arrow_schema(schema)._to_yaml_list()`` gives with the action fields as
    ``ClassLabel`` (a test checks it for every schema), without importing ``datasets``: fields
    described by the schema's ``huggingface`` metadata take that feature, the others the one their
    Arrow type implies; fields naming their classes (:data:`ACTION_META`) become ``ClassLabel``.

    ``ClassLabel`` is ``int64`` in ``datasets``: the Parquet files keep ``int8`` actions (so their
    own feature metadata says ``Value("int8")``, the only feature ``datasets`` trusts for them), and
    ``datasets.load_dataset`` casts them to the card's ``ClassLabel`` when it loads."""
    meta: dict[str, Any] = {}
    if schema.metadata and b"huggingface" in schema.metadata:
        meta = json.loads(schema.metadata[b"huggingface"])["info"]["features"]
    feats = {f.name: _class_labels(meta.get(f.name) or _arrow_feature(f.type), f) for f in schema}
    out: list[dict[str, Any]] = _yaml_feature(feats)["struct"]
    return out


def _with_hf(schema: pa.Schema, name: str) -> pa.Schema:
    # datasets only trusts the feature metadata of fields that equal its own, which are nullable;
    # non-null is checked by navida-data's validator instead.
    schema = pa.schema([f.with_nullable(True) for f in schema])
    feats = {f.name: _hf_feature(f.type) for f in schema}
    md = {b"huggingface": json.dumps({"info": {"features": feats}}).encode(),
          b"navida_data": json.dumps({"table": name, "schema_version": SCHEMA_VERSION}).encode()}
    return schema.with_metadata(md)


def _versioned(schema: pa.Schema, name: str) -> pa.Schema:
    return schema.with_metadata(
        {b"navida_data": json.dumps({"table": name, "schema_version": SCHEMA_VERSION}).encode()})


SCHEMAS: dict[str, pa.Schema] = {
    "trajectories": _versioned(TRAJECTORIES, "trajectories"),
    "frames": _with_hf(FRAMES, "frames"),
    "chunks": _versioned(CHUNKS, "chunks"),
    "ids": _with_hf(IDS, "ids"),
    "vln": _with_hf(VLN, "vln"),
    "ids_embedded": _with_hf(IDS.append(_f("images", pa.list_(HF_IMAGE))), "ids_embedded"),
    "vln_embedded": _with_hf(VLN.append(_f("images", pa.list_(HF_IMAGE))), "vln_embedded"),
}


def image_bytes(column: pa.ChunkedArray | pa.Array) -> list[bytes]:
    """The encoded bytes of a column of ``datasets.Image`` structs (``frames.image``), in row order."""
    chunks = column.chunks if isinstance(column, pa.ChunkedArray) else [column]
    return [b for c in chunks for b in c.field("bytes").to_pylist()]


def image_bytes_array(column: pa.ChunkedArray | pa.Array) -> pa.Array:
    """The ``bytes`` of a column of ``datasets.Image`` structs as one Arrow binary array (no copy to
    Python: take ``[j].as_py()`` of the rows needed)."""
    arr = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    return arr.field("bytes")


def image_structs(images: Sequence[bytes]) -> pa.StructArray:
    """``datasets.Image`` structs of encoded images: the bytes, no path."""
    return pa.StructArray.from_arrays([pa.array(images, pa.binary()), pa.nulls(len(images), pa.string())],
                                      fields=list(HF_IMAGE))


def get_schema(name: str) -> pa.Schema:
    try:
        return SCHEMAS[name]
    except KeyError:
        raise SchemaError(name, f"unknown table; known: {sorted(SCHEMAS)}") from None


def to_table(columns: Mapping[str, Sequence[Any]] | Sequence[Mapping[str, Any]], name: str) -> pa.Table:
    """Build a table of schema ``name`` from columns or rows, casting and checking as it goes."""
    schema = get_schema(name)
    try:
        if isinstance(columns, Mapping):
            return pa.Table.from_pydict(dict(columns), schema=schema)
        return pa.Table.from_pylist(list(columns), schema=schema)
    except (pa.ArrowInvalid, pa.ArrowTypeError, KeyError, TypeError) as e:
        raise SchemaError(name, f"cannot cast to schema v{SCHEMA_VERSION}: {e}") from e


def check_schema(table_schema: pa.Schema, name: str, where: str) -> None:
    """Raise :class:`SchemaError` naming ``where`` if ``table_schema`` differs from ``name``'s."""
    want = get_schema(name)
    if table_schema.equals(want, check_metadata=False):
        return
    have = {f.name: f for f in table_schema}
    problems = []
    for f in want:
        g = have.pop(f.name, None)
        if g is None:
            problems.append(f"missing column {f.name!r}")
        elif not g.type.equals(f.type):
            problems.append(f"column {f.name!r} is {g.type}, expected {f.type}")
        elif g.nullable != f.nullable:
            problems.append(f"column {f.name!r} nullable={g.nullable}, expected {f.nullable}")
    problems += [f"unexpected column {n!r}" for n in have]
    if not problems:
        problems.append("column order differs")
    raise SchemaError(where, f"does not match the {name} schema v{SCHEMA_VERSION}: " + "; ".join(problems))


def _type_json(t: pa.DataType) -> Any:
    if pa.types.is_list(t):
        return {"list": _type_json(t.value_type)}
    if pa.types.is_struct(t):
        return {"struct": [_field_json(t.field(i)) for i in range(t.num_fields)]}
    return str(t)


def _field_json(f: pa.Field) -> dict[str, Any]:
    out: dict[str, Any] = {"name": f.name, "type": _type_json(f.type), "nullable": f.nullable}
    if f.metadata and b"doc" in f.metadata:
        out["doc"] = f.metadata[b"doc"].decode()
    if f.metadata and b"names" in f.metadata:
        out["names"] = json.loads(f.metadata[b"names"])
    return out


def schema_json(name: str) -> str:
    """The JSON export of schema ``name`` (what ``schemas/<name>.json`` holds)."""
    s = get_schema(name)
    doc = {"table": name, "schema_version": SCHEMA_VERSION, "fields": [_field_json(f) for f in s]}
    return json.dumps(doc, indent=2) + "\n"


def export_schemas(out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in SCHEMAS:
        p = out_dir / f"{name}.json"
        p.write_text(schema_json(name))
        paths.append(p)
    return paths
