"""Safety, round two (issue 20): nothing outside the dataset is ever touched, and hostile files or
tampered state end in one-line errors. Each test is one item of the issue; they run the commands
through the CLI entry point in this process (``navida_data.cli.main.main``), so an exception that
escapes is a traceback, and a one-line error is what a user sees."""

from __future__ import annotations

import contextlib
import json
import os
import resource
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from navida_data.storage import layout
from tests.fixtures import navida_line, write_navida


def run_cli(capsys: pytest.CaptureFixture[str], *args: object) -> tuple[int, str]:
    """Run ``navida-data ARGS`` in this process as the console script does; (exit code, stderr)."""
    from navida_data.cli import main as cli_main

    capsys.readouterr()
    old = sys.argv
    sys.argv = ["navida-data", *(str(a) for a in args)]
    code: int = 0
    try:
        cli_main.main()
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    finally:
        sys.argv = old
    return code, capsys.readouterr().err


def one_line_error(code: int, err: str) -> str:
    """The one error line of a failed command (fails the test unless there is exactly one, and no traceback)."""
    assert code == 1, err
    assert "Traceback" not in err and "Unhandled error" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("navida-data: error: "), err
    return lines[0]


def snapshot(d: Path) -> dict[str, bytes | str]:
    """Every entry under ``d`` (links as their target text): to check nothing there changed."""
    out: dict[str, bytes | str] = {}
    for p in sorted(d.rglob("*")):
        rel = str(p.relative_to(d))
        out[rel] = ("-> " + os.readlink(p)) if p.is_symlink() else (p.read_bytes() if p.is_file() else "dir")
    return out


@pytest.fixture
def ds(tmp_path: Path, synth_dataset: Path) -> Path:
    """A private copy of the complete synthetic dataset."""
    d = tmp_path / "ds"
    shutil.copytree(synth_dataset, d, symlinks=True)
    return d


@pytest.fixture
def victim(tmp_path: Path) -> Path:
    """A directory of a user's files outside the dataset, named like files the dataset cleans up."""
    v = tmp_path / "victim"
    v.mkdir()
    (v / "shard-00000-000.parquet.bak").write_bytes(b"user data")
    (v / "data.tmp-123").write_bytes(b"user data")
    (v / "shard-00001-000.parquet").write_bytes(b"user parquet")
    (v / "notes.txt").write_bytes(b"user notes")
    return v


def _edit_manifest(ds: Path, edit) -> None:  # type: ignore[no-untyped-def]
    p = ds / layout.MANIFEST
    m = json.loads(p.read_text())
    m = edit(m)
    p.write_text(json.dumps(m))


# --- items 1 and 2: never follow a link when deleting, truncating or renaming -------------------------

@pytest.mark.parametrize("entry,args", [
    ("chunks", ["chunk", "{ds}", "--seed", "1", "-j", "1"]),
    ("_progress", ["chunk", "{ds}", "--seed", "1", "-j", "1"]),
    ("vln", ["build-vln", "{ds}", "--history", "4", "-j", "1"]),
    ("trajectories", ["ingest", "synthetic", "--episodes", "2", "--out", "{ds}", "--overwrite", "-j", "1"]),
])
def test_a_table_dir_linked_outside_the_dataset_is_refused_and_the_target_untouched(
        capsys, ds, victim, entry, args):
    shutil.rmtree(ds / entry)
    (ds / entry).symlink_to(victim, target_is_directory=True)
    before = snapshot(victim)
    line = one_line_error(*run_cli(capsys, *(a.format(ds=ds) for a in args)))
    assert str(ds / entry) in line and "symbolic link" in line
    assert snapshot(victim) == before


def test_a_progress_stage_dir_linked_outside_is_refused(capsys, ds, victim):
    shutil.rmtree(ds / layout.PROGRESS_DIR / "chunk")
    (ds / layout.PROGRESS_DIR / "chunk").symlink_to(victim, target_is_directory=True)
    before = snapshot(victim)
    line = one_line_error(*run_cli(capsys, "chunk", ds, "--seed", 3, "-j", 1))
    assert "_progress/chunk" in line and "symbolic link" in line
    assert snapshot(victim) == before


@pytest.mark.parametrize("name", [layout.LOCK, layout.MANIFEST, layout.CARD, layout.REJECTS])
def test_an_owned_file_linked_to_a_user_file_is_refused_and_the_file_kept(capsys, ds, tmp_path, name):
    user = tmp_path / "user.txt"
    user.write_bytes(b"the user's own file\n")
    (ds / name).unlink()
    (ds / name).symlink_to(user)
    line = one_line_error(*run_cli(capsys, "chunk", ds, "--seed", 2, "-j", 1))
    assert str(ds / name) in line and "symbolic link" in line
    assert user.read_bytes() == b"the user's own file\n" and (ds / name).is_symlink()


def test_a_shard_file_linked_outside_is_refused(capsys, ds, victim):
    p = ds / "chunks" / "shard-00000-000.parquet"
    p.unlink()
    p.symlink_to(victim / "shard-00001-000.parquet")
    before = snapshot(victim)
    line = one_line_error(*run_cli(capsys, "chunk", ds, "--seed", 5, "-j", 1))
    assert str(p) in line and "symbolic link" in line
    assert snapshot(victim) == before


# --- item 13 (second half): a dangling --out link ---------------------------------------------------

def test_a_dangling_out_link_says_where_it_points(capsys, tmp_path):
    out = tmp_path / "out"
    out.symlink_to(tmp_path / "nowhere")
    line = one_line_error(*run_cli(capsys, "ingest", "synthetic", "--episodes", 1, "--out", out, "-j", 1))
    assert str(out) in line and "nowhere" in line and "does not exist" in line and "Errno" not in line
    assert not (tmp_path / "nowhere").exists()


# --- item 3: wrong types in the manifest, empty input ----------------------------------------------

READ_COMMANDS = [
    ["stats", "{ds}"],
    ["validate", "{ds}", "--no-hashes"],
    ["report", "{ds}", "--out", "{tmp}/report", "--episodes", "1"],
    ["export", "navida-jsonl", "{ds}", "--out", "{tmp}/export"],
    ["build-ids", "{ds}", "-j", "1"],
    ["chunk", "{ds}", "-j", "1"],
]


@pytest.mark.parametrize("field,value", [("counts", []), ("files", "x"), ("counts", {"ingested": "4"}),
                                         ("files", {"trajectories": [{"path": 3}]})])
@pytest.mark.parametrize("args", READ_COMMANDS, ids=lambda a: a[0] if a[0] != "export" else "export")
def test_a_manifest_field_of_the_wrong_type_is_a_one_line_error(capsys, ds, tmp_path, field, value, args):
    def edit(m):  # type: ignore[no-untyped-def]
        m["stages"]["ingest"][field] = value
        return m

    _edit_manifest(ds, edit)
    line = one_line_error(*run_cli(capsys, *(a.format(ds=ds, tmp=tmp_path) for a in args)))
    assert "manifest.json" in line and f"stages.ingest.{field}" in line
    assert not (tmp_path / "report" / "index.html").exists() and not (tmp_path / "export").exists()


def test_the_reader_refuses_a_manifest_of_the_wrong_type(ds):
    from navida_data.errors import DatasetError
    from navida_data.reader import Reader

    _edit_manifest(ds, lambda m: {**m, "stages": {**m["stages"], "vln": {**m["stages"]["vln"], "files": "x"}}})
    with pytest.raises(DatasetError, match=r"stages\.vln\.files"):
        Reader(ds).num_samples("vln")


def test_an_empty_annotations_file_fails_with_nothing_to_ingest(capsys, tmp_path):
    ann, images = write_navida(tmp_path / "in", [], {})
    line = one_line_error(*run_cli(capsys, "ingest", "navida", "--annotations", ann, "--images", images,
                                   "--out", tmp_path / "o", "-j", 1))
    assert "nothing to ingest" in line and str(ann) in line


# --- item 4: counts that do not match the files (num_shards = 1e9) ---------------------------------

def _capped(script: str, mem_bytes: int = 3 * 2**30, timeout: float = 120,
            env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """Run ``script`` in a Python subprocess with its address space capped (``RLIMIT_AS``)."""
    def cap() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (mem_bytes, mem_bytes))

    full = {**os.environ, "NAVIDA_NO_PROGRESS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
            "PYTHONPATH": str(Path(__file__).resolve().parents[1]), **(env or {})}
    return subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=timeout,
                          preexec_fn=cap, env=full)


CLI_IN_PROCESS = """
import sys
from navida_data.cli.main import main
for args in {commands!r}:
    sys.argv = ["navida-data", *args]
    try:
        main()
    except SystemExit as e:
        print("EXIT", args[0], e.code, flush=True)
"""


@pytest.mark.parametrize("num_shards", [3, 0, -1, True, 2.0, "2"])
def test_num_shards_of_the_wrong_value_or_type_is_refused(capsys, ds, num_shards):
    def edit(m):  # type: ignore[no-untyped-def]
        m["stages"]["ingest"]["num_shards"] = num_shards
        return m

    _edit_manifest(ds, edit)
    for args in (["chunk", ds, "-j", 1], ["stats", ds], ["validate", ds, "--no-hashes"]):
        line = one_line_error(*run_cli(capsys, *args))
        assert "stages.ingest.num_shards" in line


@pytest.mark.parametrize("num_shards", [1e9, 10**9])
def test_num_shards_that_does_not_match_the_files_is_refused_in_bounded_memory(ds, num_shards):
    def edit(m):  # type: ignore[no-untyped-def]
        m["stages"]["ingest"]["num_shards"] = num_shards
        return m

    _edit_manifest(ds, edit)
    commands = [["chunk", str(ds), "-j", "1"], ["stats", str(ds)], ["validate", str(ds), "--no-hashes"]]
    res = _capped(CLI_IN_PROCESS.format(commands=commands))
    assert "Traceback" not in res.stderr and "MemoryError" not in res.stderr, res.stderr[-3000:]
    assert res.stdout.count("EXIT") == 3 and all(f"EXIT {c[0]} 1" in res.stdout for c in commands), res.stdout
    errors = [ln for ln in res.stderr.splitlines() if ln.startswith("navida-data: error: ")]
    assert len(errors) == 3 and all("num_shards" in ln and "manifest.json" in ln for ln in errors), res.stderr


def test_rows_that_do_not_add_up_to_the_counts_are_refused(capsys, ds):
    def edit(m):  # type: ignore[no-untyped-def]
        m["stages"]["ingest"]["counts"]["trajectories"] = 10**12
        return m

    _edit_manifest(ds, edit)
    line = one_line_error(*run_cli(capsys, "stats", ds))
    assert "stages.ingest.counts.trajectories" in line


@pytest.mark.parametrize("path", ["../outside.parquet", "/etc/passwd", "chunks/../../x.parquet",
                                  "trajectories/shard-00000-000.parquet"])
def test_a_file_path_outside_its_table_is_refused(capsys, ds, path):
    def edit(m):  # type: ignore[no-untyped-def]
        m["stages"]["chunk"]["files"]["chunks"][0]["path"] = path
        return m

    _edit_manifest(ds, edit)
    line = one_line_error(*run_cli(capsys, "validate", ds, "--no-hashes"))
    assert "stages.chunk.files.chunks" in line


# --- items 10 and 12: a manifest of the wrong JSON type, an invalid manifest -------------------------

@pytest.mark.parametrize("doc", ["[]", '"x"', "null", "3", '{"format_version": 1, "stages": "x"}',
                                 '{"format_version": 1, "stages": {"ingest": []}}', "{", ""])
@pytest.mark.parametrize("args", READ_COMMANDS, ids=lambda a: a[0] if a[0] != "export" else "export")
def test_a_manifest_of_the_wrong_json_type_is_a_one_line_error(capsys, ds, tmp_path, doc, args):
    (ds / layout.MANIFEST).write_text(doc)
    line = one_line_error(*run_cli(capsys, *(a.format(ds=ds, tmp=tmp_path) for a in args)))
    assert "manifest.json" in line and "no manifest.json" not in line


def test_an_invalid_manifest_says_what_is_wrong_and_overwrite_rebuilds(capsys, ds, tmp_path):
    pipeline = tmp_path / "p.toml"
    pipeline.write_text('[ingest]\nsource = "synthetic"\nepisodes = 2\nepisodes_per_scene = 2\n'
                        "[chunk]\n[vln]\n[engine]\nworkers = 1\n")
    (ds / layout.MANIFEST).write_text('{"format_version": 1, "stages": "x"}')
    line = one_line_error(*run_cli(capsys, "build", pipeline, "--out", ds))
    assert "no manifest.json" not in line and "stages" in line and "--overwrite" in line
    (ds / layout.MANIFEST).write_text("{not json")
    line = one_line_error(*run_cli(capsys, "build", pipeline, "--out", ds))
    assert "invalid JSON" in line and "--overwrite" in line
    code, err = run_cli(capsys, "build", pipeline, "--out", ds, "--overwrite")
    assert code == 0, err
    assert json.loads((ds / layout.MANIFEST).read_text())["stages"]["vln"]["complete"]


def test_overwrite_of_an_invalid_manifest_still_keeps_user_files(capsys, tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    (d / layout.MANIFEST).write_text('{"name": "my web app"}')
    (d / layout.CARD).write_text("my project")
    line = one_line_error(*run_cli(capsys, "ingest", "synthetic", "--episodes", 1, "--out", d, "--overwrite",
                                   "-j", 1))
    assert "not a navida-data dataset" in line
    assert (d / layout.CARD).read_text() == "my project"


# --- item 10 (second half): progress records of the wrong JSON type ----------------------------------

BAD_RECORDS = ["[]", '"x"', '{"key": 3, "files": []}', '{"files": {"chunks": "x"}}',
               '{"files": {"chunks": [{"path": "/etc/passwd", "bytes": 1, "sha256": 2}]}}', "{"]
INGEST_AGAIN = ["ingest", "synthetic", "--episodes", "6", "--seed", "0", "--episodes-per-scene", "3",
                "--shard-episodes", "3", "--out", "{ds}", "-j", "1"]


@pytest.mark.parametrize("doc,stage,args", [
    *((d, "chunk", ["chunk", "{ds}", "-j", "1"]) for d in BAD_RECORDS),
    *((d, "ingest", INGEST_AGAIN) for d in BAD_RECORDS[:3])])
def test_a_progress_record_of_the_wrong_type_is_rebuilt(capsys, ds, doc, stage, args):
    p = layout.progress_path(ds, stage, 0)
    p.write_text(doc)
    code, err = run_cli(capsys, *(a.format(ds=ds) for a in args))
    assert code == 0, err
    assert json.loads(p.read_text())["shard"] == 0


@pytest.mark.parametrize("doc", ["[]", '"x"', '{"key": []}', '{"key": "k", "identity": 3}', "{"])
def test_an_ingest_plan_of_the_wrong_type_is_a_one_line_error_or_replaced(capsys, ds, doc):
    p = ds / layout.PROGRESS_DIR / "ingest" / "plan.json"
    p.write_text(doc)
    code, err = run_cli(capsys, "ingest", "synthetic", "--episodes", 6, "--seed", 0, "--episodes-per-scene", 3,
                        "--shard-episodes", 3, "--out", ds, "-j", 1)
    if code:
        one_line_error(code, err)
    else:
        assert json.loads(p.read_text())["key"]


# --- item 7: deeply nested JSON in a JSONL line -------------------------------------------------------

def test_a_deeply_nested_jsonl_line_is_rejected_alone(capsys, tmp_path):
    deep = '{"episode_id": "e2", "video_id": "v1", "instruction": ' + "[" * 100_000 + "]" * 100_000 + "}"
    ann, images = write_navida(tmp_path / "in", [navida_line("e1", "v1", [1, 1, 0]), deep,
                                                 '{"episode_id": "e3", "x": ' + "[" * 900 + "]" * 900 + "}"],
                               {"v1": 3})
    code, err = run_cli(capsys, "ingest", "navida", "--annotations", ann, "--images", images,
                        "--out", tmp_path / "o", "-j", 1, "--max-reject-fraction", 1)
    assert code == 0, err
    rejects = [json.loads(ln) for ln in (tmp_path / "o" / layout.REJECTS).read_text().splitlines()]
    assert [(r["line"], r["kind"]) for r in rejects] == [(2, "invalid_json"), (3, "invalid_json")]
    assert "nested" in rejects[0]["reason"]


def test_a_deeply_nested_json_document_names_the_file(tmp_path):
    import gzip

    from navida_data.errors import InputError
    from navida_data.sources.records import load_json

    for name, raw in (("a.json", b"[" * 100_000 + b"]" * 100_000), ("b.json", b"[" * 900 + b"]" * 900),
                      ("val_seen.json.gz", gzip.compress(b'{"episodes": ' + b"[" * 50_000 + b"]" * 50_000 + b"}"))):
        (tmp_path / name).write_bytes(raw)
        with pytest.raises(InputError, match=r"nested") as info:
            load_json(tmp_path / name)
        assert info.value.file == str(tmp_path / name)


def test_a_deeply_nested_streamvln_file_is_a_one_line_error(capsys, tmp_path):
    ann = tmp_path / "annotations.json"
    ann.write_text('[{"id": 1, "video": "v", "instructions": ' + "[" * 50_000 + "]" * 50_000 + ', "actions": [-1]}]')
    line = one_line_error(*run_cli(capsys, "ingest", "streamvln", "--annotations", ann, "--root", tmp_path,
                                   "--out", tmp_path / "o", "-j", 1))
    assert str(ann) in line and "nested" in line


# --- item 5: a gzip bomb --------------------------------------------------------------------------

def _bomb(path: Path, payload_bytes: int) -> None:
    """A .json.gz of one JSON object whose string value decompresses to ``payload_bytes`` bytes,
    made of repeated gzip members (a few hundred KiB on disk)."""
    import gzip

    block = gzip.compress(b"a" * 2**24, compresslevel=9)
    with open(path, "wb") as f:
        f.write(gzip.compress(b'{"episodes": [], "pad": "'))
        for _ in range(payload_bytes // 2**24):
            f.write(block)
        f.write(gzip.compress(b'"}'))


def test_a_gzip_bomb_is_refused_at_the_cap_in_bounded_memory(tmp_path):
    bomb = tmp_path / "val.json.gz"
    _bomb(bomb, 2**31)  # 2 GiB decompressed, under a 1 GiB address-space cap
    script = f"""
import resource, sys
from pathlib import Path
from navida_data.errors import InputError
from navida_data.sources.records import load_json
soft, _ = resource.getrlimit(resource.RLIMIT_AS)
try:
    load_json(Path({str(bomb)!r}))
except InputError as e:
    print("ERR", e)
"""
    res = _capped(script, mem_bytes=1024 * 2**20, env={"NAVIDA_MAX_JSON_BYTES": str(64 * 2**20)})
    assert res.returncode == 0 and "MemoryError" not in res.stderr, res.stderr[-2000:]
    assert "ERR" in res.stdout and str(bomb) in res.stdout and "NAVIDA_MAX_JSON_BYTES" in res.stdout, res.stdout


def test_the_json_size_cap_can_be_raised(tmp_path, monkeypatch):
    import gzip

    from navida_data.errors import ConfigError, InputError
    from navida_data.sources.records import load_json

    p = tmp_path / "x.json.gz"
    p.write_bytes(gzip.compress(json.dumps({"episodes": ["a" * 5000]}).encode()))
    monkeypatch.setenv("NAVIDA_MAX_JSON_BYTES", "4096")
    with pytest.raises(InputError, match=r"more than 4096 bytes.*NAVIDA_MAX_JSON_BYTES") as info:
        load_json(p)
    assert info.value.file == str(p)
    monkeypatch.setenv("NAVIDA_MAX_JSON_BYTES", "8192")
    assert load_json(p) == {"episodes": ["a" * 5000]}
    monkeypatch.setenv("NAVIDA_MAX_JSON_BYTES", "lots")
    with pytest.raises(ConfigError, match="NAVIDA_MAX_JSON_BYTES"):
        load_json(p)


def test_a_jsonl_line_over_the_cap_is_rejected_alone(tmp_path, monkeypatch):
    from navida_data.errors import InputError
    from navida_data.sources.records import iter_jsonl

    p = tmp_path / "a.jsonl"
    p.write_text('{"a": 1}\n{"b": "' + "x" * 10_000 + '"}\n{"c": 3}\n')
    monkeypatch.setenv("NAVIDA_MAX_JSON_BYTES", "4096")
    got = list(iter_jsonl(p))
    assert [n for n, _ in got] == [1, 2, 3]
    assert got[0][1] == {"a": 1} and got[2][1] == {"c": 3}
    assert isinstance(got[1][1], InputError) and "NAVIDA_MAX_JSON_BYTES" in got[1][1].reason


# --- item 11: validate on garbage or zero-byte Parquet ----------------------------------------------

@pytest.mark.parametrize("content", [b"", b"garbage, not parquet", b"PAR1" + b"\0" * 64])
def test_validate_reports_a_garbage_parquet_file_as_a_problem_naming_it(capsys, ds, content):
    p = ds / "chunks" / "shard-00000-000.parquet"
    p.write_bytes(content)
    from navida_data.cli import main as cli_main

    capsys.readouterr()
    old, sys.argv = sys.argv, ["navida-data", "validate", str(ds), "--json"]
    try:
        with pytest.raises(SystemExit) as info:
            cli_main.main()
    finally:
        sys.argv = old
    out, err = capsys.readouterr()
    assert info.value.code == 1 and "Traceback" not in err, err
    problems = json.loads(out)["problems"]
    assert any(p["where"] == "chunks/shard-00000-000.parquet" for p in problems), problems


def test_validate_problem_rows_name_a_garbage_file(ds):
    from navida_data.reports.validate import validate

    (ds / "chunks" / "shard-00000-000.parquet").write_bytes(b"")
    (ds / "vln" / "shard-00001-000.parquet").write_bytes(b"not parquet at all")
    rep = validate(ds, hashes=False)
    wheres = {p.where for p in rep.problems if p.check == "schema"}
    assert {"chunks/shard-00000-000.parquet", "vln/shard-00001-000.parquet"} <= wheres


# --- items 13 and 14: a full disk -------------------------------------------------------------------

def _enospc(*a, **k):  # type: ignore[no-untyped-def]
    raise OSError(28, "Error writing bytes to file. Detail: [errno 28] No space left on device")


def test_shard_writer_abort_leaves_no_temporary_file_after_enospc(tmp_path, monkeypatch, synth_dataset):
    import pyarrow.parquet as pq

    from navida_data.errors import DatasetError
    from navida_data.storage.shards import ShardWriter, WriterConfig, read_shard

    t = read_shard(synth_dataset, "chunks", 0)
    root = tmp_path / "d"
    monkeypatch.setattr(pq.ParquetWriter, "write_table", _enospc)
    monkeypatch.setattr(pq.ParquetWriter, "close", _enospc)
    with pytest.raises(DatasetError) as info:
        with ShardWriter(root, "chunks", 0, WriterConfig(row_group_bytes=1)) as w:
            w.write(t)
    assert "chunks/shard-00000-000.parquet" in str(info.value) and "No space left" in str(info.value)
    assert list((root / "chunks").iterdir()) == []


def test_a_full_disk_names_the_file_it_was_writing(capsys, ds, monkeypatch):
    import pyarrow.parquet as pq

    monkeypatch.setattr(pq.ParquetWriter, "write_table", _enospc)
    line = one_line_error(*run_cli(capsys, "chunk", ds, "--seed", 9, "-j", 1))
    assert "chunks/shard-00000-000.parquet" in line and "No space left on device" in line
    assert "rerun" in line
    assert not [p for p in ds.rglob("*") if layout.TMP_RE.search(p.name)]


def test_a_full_disk_writing_json_names_the_file(capsys, ds, monkeypatch):
    from navida_data.storage import shards

    real = os.write

    def full(fd, data):  # type: ignore[no-untyped-def]
        if len(data) > 20:
            raise OSError(28, "No space left on device")
        return real(fd, data)

    monkeypatch.setattr(shards.os, "write", full)
    line = one_line_error(*run_cli(capsys, "chunk", ds, "--seed", 9, "-j", 1))
    assert ".json" in line and "No space left on device" in line and "rerun" in line


# --- item 15: a report page of an episode with 10,000 instructions ------------------------------------

def test_an_episode_page_of_10000_instructions_stays_small_and_counts_the_rest(synth_dataset):
    from navida_data.reports.site import html
    from navida_data.reports.site.data import episode_index, iter_episode_data
    from navida_data.storage.manifest import load_manifest, shard_ids

    m = load_manifest(synth_dataset)
    ref = episode_index(synth_dataset, m, shard_ids(m))[0]
    ep = next(iter(iter_episode_data(synth_dataset, m, [ref])))
    n = 10_000
    one = ep.row["instructions"][0]
    ep.row["instructions"] = [{**one, "text": f"{one['text']} {i}", "instruction_id": str(i)} for i in range(n)]
    ep.chunkings = [{**ep.chunkings[i % len(ep.chunkings)], "source_episode_id": f"e{i}", "instruction_index": i}
                    for i in range(n)]
    ep.vln = [{**s, "source_episode_id": f"e{i}", "instruction_index": i, "sample_id": f"{s['sample_id']}-{i}"}
              for i in range(n) for s in ep.vln[:2]]
    ep.ids = [{**s, "source_episode_id": f"e{i}", "instruction_index": i, "sample_id": f"{s['sample_id']}-{i}"}
              for i in range(n) for s in ep.ids[:2]]
    page = html.episode_page(ep, {}, None, None, None)
    assert len(page.encode()) < 2 * 2**20
    assert "and 9,900 more instructions" in page
    assert "more records" in page


# --- item 16: a frame folder whose listing cannot be read -------------------------------------------

@pytest.mark.skipif(not (Path(__file__).resolve().parents[2] / "shared").exists()
                    and not Path("/work/shared/data/r2r-ce").exists(), reason="shared R2R-CE data not present")
def test_an_unreadable_vlnce_frame_folder_is_a_reject_naming_it(tmp_path, monkeypatch):
    import gzip

    from navida_data.sources.vlnce import VLNCEConfig, VLNCESource
    from navida_data.stages.ingest import IngestConfig, run_ingest
    from tests.conftest import R2R_VAL_SEEN
    from tests.fixtures import write_frames_for, write_vlnce_subset

    ep, gt = write_vlnce_subset(R2R_VAL_SEEN, tmp_path / "in", 6)  # two trajectories of three episodes
    with gzip.open(ep) as f:
        eps = json.load(f)["episodes"]
    with gzip.open(gt) as f:
        gtd = json.load(f)
    frames = tmp_path / "frames"
    for e in (eps[1], eps[3]):
        write_frames_for(frames, str(e["episode_id"]), gtd[str(e["episode_id"])]["actions"])
    locked = frames / str(eps[1]["episode_id"])

    def denied(d: object) -> None:
        if Path(str(d)) == locked:
            raise PermissionError(13, "Permission denied", str(d))

    real_listdir, real_scandir, real_iterdir = os.listdir, os.scandir, Path.iterdir
    monkeypatch.setattr(os, "listdir", lambda d=".": (denied(d), real_listdir(d))[1])
    monkeypatch.setattr(os, "scandir", lambda d=".": (denied(d), real_scandir(d))[1])
    monkeypatch.setattr(Path, "iterdir", lambda self: (denied(self), real_iterdir(self))[1])
    res = run_ingest(VLNCESource(VLNCEConfig(ep, gt, frames)), tmp_path / "out",
                     IngestConfig(max_reject_fraction=1.0), engine=1)
    assert res.ingested + res.rejected == 6 and res.ingested == 3
    bad = [r for r in res.rejects if str(locked) in r["reason"]]
    assert bad and "cannot list" in bad[0]["reason"] and "Permission denied" in bad[0]["reason"]


# --- item 8: a SIGKILLed local pool worker ------------------------------------------------------------

from navida_data.stages import chunk as _chunk_module  # noqa: E402

_real_chunk_shard = _chunk_module.chunk_shard


def _die_on_shard_1(root, shard, cfg, table="chunks"):  # type: ignore[no-untyped-def]
    import signal

    if shard == 1:
        os.kill(os.getpid(), signal.SIGKILL)
    return _real_chunk_shard(root, shard, cfg, table)


def test_a_killed_pool_worker_is_one_line_naming_its_shard_and_rerun_resumes(capsys, ds, monkeypatch):
    monkeypatch.setattr(_chunk_module, "chunk_shard", _die_on_shard_1)
    line = one_line_error(*run_cli(capsys, "chunk", ds, "--seed", 4, "-j", 2))
    assert "shard 1" in line and "chunk" in line and "SIGKILL" in line and "resume" in line
    monkeypatch.setattr(_chunk_module, "chunk_shard", _real_chunk_shard)
    code, err = run_cli(capsys, "chunk", ds, "--seed", 4, "-j", 2)
    assert code == 0, err


# --- items 6 and 9: Ray ------------------------------------------------------------------------------

def _marked(marker: str) -> list[tuple[int, str]]:
    """(pid, name) of the live processes whose environment holds ``marker``."""
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            env = Path(f"/proc/{d}/environ").read_bytes()
            name = Path(f"/proc/{d}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if marker.encode() in env and state != "Z":
            out.append((int(d), name))
    return out


@pytest.mark.ray
@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="Linux only")
def test_ray_processes_are_gone_within_5_s_of_a_driver_killed_during_start_up(tmp_path):
    import signal
    import time
    import uuid

    pytest.importorskip("ray", reason="Ray is not installed (pip install 'navida-data[ray]')")
    marker = f"NAVIDA_TEST_RAY_MARK={uuid.uuid4().hex}"
    env = {**os.environ, marker.split("=")[0]: marker.split("=")[1], "PYTHONPATH": str(Path(__file__).parents[1])}
    script = "from navida_data.engine import EngineConfig, make_engine; make_engine(EngineConfig('ray', 1))\n" \
             "import time; time.sleep(600)"
    driver = subprocess.Popen([sys.executable, "-c", script], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # kill once a worker runs, before ray.init returns
            if any("default_worker" in name or "ray::IDLE" in name for _, name in _marked(marker)):
                break
            time.sleep(0.05)
        else:
            pytest.fail("no Ray worker started in 120 s")
        assert driver.poll() is None
        driver.send_signal(signal.SIGKILL)
        driver.wait()
        time.sleep(5)
        left = [(pid, name) for pid, name in _marked(marker) if pid != driver.pid]
        assert not left, left
    finally:
        driver.kill()
        for pid, _ in _marked(marker):
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass


def _fail_fast_but_first(i: int) -> int:
    import time

    if i == 0:
        time.sleep(2)
        return 0
    raise ValueError(f"job {i} failed")


@pytest.mark.ray
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_failed_ray_map_leaves_no_unhandled_error(monkeypatch):
    import gc
    import time

    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'navida-data[ray]')")
    from ray._private import worker

    from navida_data.engine import EngineConfig, make_engine

    unhandled: list[Exception] = []
    monkeypatch.setattr(worker, "_unhandled_error_handler", unhandled.append)
    started = not ray.is_initialized()
    eng = make_engine(EngineConfig("ray", 2))
    try:
        it = eng.map(_fail_fast_but_first, list(range(8)))
        assert next(it) == 0
        with pytest.raises(ValueError, match="job 1 failed"):
            next(it)
        del it
        gc.collect()
        time.sleep(3)  # Ray reports an unretrieved error when its reference is freed
        assert unhandled == []
    finally:
        if started:
            ray.shutdown()


def _state(pid: int) -> str:
    """A process's state letter from /proc (Z: a zombie), or "gone"."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "gone"


def _wait_gone(pid: int, seconds: float) -> None:
    """Return once ``pid`` is gone (or a zombie), or after ``seconds``."""
    import time

    deadline = time.monotonic() + seconds
    while _state(pid) not in ("gone", "Z") and time.monotonic() < deadline:
        time.sleep(0.1)


def _kill_quietly(pid: int) -> None:
    import signal

    try:
        os.kill(pid, signal.SIGKILL)
    except OSError:
        pass


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="Linux only")
def test_the_ray_reaper_stops_what_the_driver_started_before_ray_init_returned(tmp_path):
    """The mechanism behind item 6 without Ray: a process started after the reaper (as Ray's GCS,
    raylet, agents and workers are during ray.init), detached from the driver, is killed within
    5 s of the driver's SIGKILL."""
    import signal
    import time

    pidfile = tmp_path / "pid"
    script = ("import os, subprocess, sys, time\n"
              "from navida_data.engine import _start_reaper\n"
              "_start_reaper()\n"
              "p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(600)'], start_new_session=True)\n"
              f"open({str(pidfile)!r}, 'w').write(str(p.pid))\n"
              "time.sleep(600)\n")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])}
    driver = subprocess.Popen([sys.executable, "-c", script], env=env, start_new_session=True)
    child = None
    try:
        deadline = time.monotonic() + 60
        while not pidfile.exists() or not pidfile.read_text():
            assert time.monotonic() < deadline and driver.poll() is None
            time.sleep(0.05)
        child = int(pidfile.read_text())
        driver.send_signal(signal.SIGKILL)
        driver.wait()
        _wait_gone(child, 5.0)
        assert _state(child) in ("gone", "Z"), _state(child)
    finally:
        driver.kill()
        if child is not None:
            _kill_quietly(child)


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="Linux only")
def test_the_ray_reaper_stops_an_orphaned_descendant_that_does_not_show_the_marker(tmp_path):
    """Ray's dashboard and runtime-env agents are started by the raylet and overwrite what
    /proc/PID/environ shows when they set their process title, so the marker is not seen there;
    once the raylet dies they are orphans. Here: a marked process (the raylet) starts a grandchild
    with an empty environment, then dies; the driver is SIGKILLed: the grandchild is gone within 5 s
    (the first reaper, matching the environment only, left it running)."""
    import signal
    import time

    pidfile = tmp_path / "pid"
    raylet = ("import subprocess, sys, time\n"
              "p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(600)'], env={}, "
              "start_new_session=True)\n"
              f"open({str(pidfile)!r}, 'w').write(str(p.pid))\n"
              "time.sleep(600)\n")
    script = ("import subprocess, sys, time\n"
              "from navida_data.engine import _start_reaper\n"
              "_start_reaper()\n"
              f"r = subprocess.Popen([sys.executable, '-c', {raylet!r}], start_new_session=True)\n"
              "print(r.pid, flush=True)\n"
              "time.sleep(600)\n")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])}
    driver = subprocess.Popen([sys.executable, "-c", script], env=env, start_new_session=True, stdout=subprocess.PIPE)
    agent = None
    try:
        raylet_pid = int(driver.stdout.readline())
        deadline = time.monotonic() + 60
        while not pidfile.exists() or not pidfile.read_text():
            assert time.monotonic() < deadline and driver.poll() is None
            time.sleep(0.05)
        agent = int(pidfile.read_text())
        time.sleep(2.5)  # the reaper has scanned the tree at least once meanwhile
        os.kill(raylet_pid, signal.SIGKILL)  # the agent is an orphan now
        driver.send_signal(signal.SIGKILL)
        driver.wait()
        _wait_gone(agent, 5.0)
        assert _state(agent) in ("gone", "Z"), _state(agent)
    finally:
        driver.kill()
        if agent is not None:
            _kill_quietly(agent)


# --- also: arbitrary JSON in the manifest and every progress record, every command ------------------

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
                    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4),
                    max_leaves=12)
STATE_FILES = [layout.MANIFEST, "_progress/chunk/shard-00000.json", "_progress/vln/shard-00001.json",
               "_progress/ids/shard-00000.json"]
COMMANDS = [["stats", "{ds}"], ["validate", "{ds}", "--no-hashes"], ["chunk", "{ds}", "-j", "1"],
            ["build-vln", "{ds}", "-j", "1"], ["build-ids", "{ds}", "-j", "1"],
            ["export", "navida-jsonl", "{ds}", "--out", "{tmp}/export"],
            ["report", "{ds}", "--out", "{tmp}/report", "--episodes", "1"]]


def _paths(doc: object, prefix: tuple[object, ...] = ()) -> list[tuple[object, ...]]:
    """Every path (keys and indices) into a JSON document, the document itself first."""
    out = [prefix]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, (*prefix, i))
    return out


def _replace(doc: object, path: tuple[object, ...], value: object) -> object:
    if not path:
        return value
    doc[path[0]] = _replace(doc[path[0]], path[1:], value)  # type: ignore[index]
    return doc


@contextlib.contextmanager
def _memory_cap(extra: int = 4 * 2**30):
    """Cap this process's address space at its current size plus ``extra`` (restored after)."""
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    vm = next(int(ln.split()[1]) * 1024 for ln in Path("/proc/self/status").read_text().splitlines()
              if ln.startswith("VmSize:"))
    cap = vm + extra if hard == resource.RLIM_INFINITY else min(vm + extra, hard)
    resource.setrlimit(resource.RLIMIT_AS, (cap, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


@pytest.mark.timeout(900)
@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                  HealthCheck.too_slow])
@given(data=st.data())
def test_arbitrary_json_in_the_state_ends_in_success_or_one_line(capsys, synth_dataset, tmp_path_factory, data):
    base = tmp_path_factory.mktemp("hyp")
    ds = base / "ds"
    shutil.copytree(synth_dataset, ds, symlinks=True)
    outside = base / "outside"
    outside.mkdir()
    (outside / "keep.txt").write_bytes(b"user file")
    name = data.draw(st.sampled_from(STATE_FILES), label="file")
    doc = json.loads((ds / name).read_text())
    path = data.draw(st.sampled_from(_paths(doc)), label="path")
    value = data.draw(JSON, label="value")
    (ds / name).write_text(json.dumps(_replace(doc, path, value)))
    args = data.draw(st.sampled_from(COMMANDS), label="command")
    with _memory_cap():
        code, err = run_cli(capsys, *(a.format(ds=ds, tmp=base) for a in args))
    if code and not (args[0] == "validate" and code == 1 and not err.strip()):  # validate: problems reported
        one_line_error(code, err)
    assert snapshot(outside) == {"keep.txt": b"user file"}
    assert {p.name for p in base.iterdir()} <= {"ds", "export", "outside", "report"}


@settings(max_examples=200, deadline=None)
@given(doc=JSON, key=st.sampled_from(["key", "shard", "input_start", "files", "rejects", "episodes"]))
def test_arbitrary_ingest_records_and_plans_are_valid_or_ignored(tmp_path_factory, doc, key):
    from navida_data.storage.state import load_ingest_record, load_plan

    d = tmp_path_factory.mktemp("rec")
    good = {"key": "k", "shard": 0, "input_start": 0, "input_end": 1, "episodes": [], "loaded": [], "exclude": [],
            "frames_rows": 0, "entries": 0, "input_entries": 0, "rejects": [], "frameless": 0,
            "files": {"trajectories": [], "frames": []}}
    for text in (json.dumps(doc), json.dumps({**good, key: doc})):
        (d / "r.json").write_text(text)
        rec = load_ingest_record(d / "r.json")
        assert rec is None or (isinstance(rec["shard"], int) and isinstance(rec["files"], dict))
        plan = load_plan(d / "r.json")
        assert plan is None or (isinstance(plan["key"], str) and isinstance(plan["identity"], dict))


def test_a_record_is_checked_once_per_content_and_a_rewrite_in_place_is_checked_anew(tmp_path, monkeypatch):
    import navida_data.storage.state as state

    good = {"key": "k", "shard": 0, "files": {"ids": []}, "counts": {"samples": 1}}
    bad = {**good, "shard": "0"}                                  # a count as a string: not a record
    g, b = json.dumps(good).encode(), json.dumps(bad).encode()
    b = b.replace(b'"0"', b'"x"')
    g = g.replace(b'"k"', b'"kkk"')                             # the same size, so only the content tells them apart
    assert len(g) == len(b)
    checks = []
    real = state._record_error
    monkeypatch.setattr(state, "_record_error", lambda doc, model: checks.append(1) or real(doc, model))
    p = tmp_path / "shard-00000.json"
    p.write_bytes(g)
    assert state.load_progress(p)["shard"] == 0
    assert state.load_progress(p)["shard"] == 0 and len(checks) == 1      # unchanged: parsed, not checked again
    with open(p, "r+b") as f:                                              # rewritten in place, within the same tick
        f.write(b)
    assert state.load_progress(p) is None and len(checks) == 2
    p.write_bytes(g)
    assert state.load_progress(p)["shard"] == 0 and len(checks) == 2
    assert state.load_ingest_record(p) is None and len(checks) == 3       # checked per model


def test_a_manifest_is_checked_once_per_content_and_a_damaged_one_is_refused_at_once(tmp_path, monkeypatch):
    import navida_data.storage.state as state
    from navida_data.errors import DatasetError
    from navida_data.storage.manifest import load_manifest, new_manifest

    checks = []
    real = state.manifest_error
    monkeypatch.setattr(state, "manifest_error", lambda doc: checks.append(1) or real(doc))
    (tmp_path / "manifest.json").write_text(json.dumps(new_manifest()))
    assert load_manifest(tmp_path)["stages"] == {} and load_manifest(tmp_path)["stages"] == {}
    assert len(checks) == 1                                   # read twice unchanged: checked once
    bad = {**new_manifest(), "stages": {"chunk": {"complete": "yes"}}}
    (tmp_path / "manifest.json").write_text(json.dumps(bad))
    with pytest.raises(DatasetError, match="not a valid manifest"):
        load_manifest(tmp_path)
    assert len(checks) == 2
