"""Structure of the HTML report: pages parse, every reference resolves inside the report, counts equal
the manifest's, rejects are listed with their reason, only the chosen episodes' row groups are read."""

from __future__ import annotations

import json
import re
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlparse

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from navida_data.cli.main import app
from navida_data.core.hpac import HPACConfig
from navida_data.errors import ConfigError, DatasetError
from navida_data.reports.site import ReportConfig, build_report
from navida_data.reports.site.build import MARKER, slug
from navida_data.reports.site.data import EpisodeRef, choose_episodes
from navida_data.sources.navida import NavidaConfig, NavidaSource
from navida_data.sources.synthetic import SyntheticConfig, SyntheticSource
from navida_data.stages.chunk import run_chunk
from navida_data.stages.ingest import IngestConfig, run_ingest
from navida_data.storage.manifest import load_manifest
from navida_data.storage.shards import WriterConfig
from tests.fixtures import navida_line, write_navida

VOID = {"area", "base", "br", "col", "embed", "hr", "img", "input", "link", "meta", "source", "track", "wbr"}
SVG_LEAVES = {"line", "circle", "rect", "polyline", "path"}  # may be written with children (title) or not


class Page(HTMLParser):
    """Collects references and checks that elements nest and close."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.stack: list[str] = []
        self.refs: list[str] = []
        self.text: list[str] = []
        self.errors: list[str] = []
        self.attrs: list[dict[str, str | None]] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        self.attrs.append({"tag": tag, **a})
        for k in ("src", "href"):
            if a.get(k):
                self.refs.append(a[k] or "")
        if tag not in VOID:
            self.stack.append(tag)

    def handle_startendtag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.attrs.append({"tag": tag, **dict(attrs)})

    def handle_endtag(self, tag: str) -> None:
        if tag in VOID:
            return
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes <{self.stack[-1] if self.stack else None}>")
            return
        self.stack.pop()

    def handle_data(self, data: str) -> None:
        self.text.append(data)


def parse(path: Path) -> Page:
    p = Page()
    p.feed(path.read_text(encoding="utf-8"))
    p.close()
    assert not p.errors, (path, p.errors[:3])
    assert p.stack == [], (path, p.stack)
    return p


def check_site(out: Path) -> dict[Path, Page]:
    """Every page parses; every src/href is a relative file inside ``out`` that exists; no network."""
    pages = {p: parse(p) for p in sorted(out.rglob("*.html"))}
    assert out / "index.html" in pages
    for path, page in pages.items():
        for ref in page.refs:
            u = urlparse(ref)
            assert not u.scheme and not u.netloc, f"{path}: external reference {ref}"
            if not u.path:
                continue  # an anchor in the same page
            target = (path.parent / unquote(u.path)).resolve()
            assert out.resolve() in target.parents, f"{path}: {ref} points outside the report"
            assert target.is_file(), f"{path}: {ref} does not exist"
    for css_js in (out / "assets").iterdir():
        assert not re.search(r"https?://|@import|url\(", css_js.read_text()), css_js
    return pages


@pytest.fixture(scope="module")
def report(synth_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("report") / "r"
    build_report(synth_dataset, out, ReportConfig(episodes=4, seed=1))
    return out


def test_every_page_parses_and_every_reference_resolves(report: Path) -> None:
    pages = check_site(report)
    assert len([p for p in pages if p.parent.name == "episodes"]) == 4
    assert (report / MARKER).exists()


def test_counts_shown_equal_the_manifest(report: Path, synth_dataset: Path) -> None:
    m = load_manifest(synth_dataset)
    page = parse(report / "index.html")
    shown = {}
    text = (report / "index.html").read_text()
    for key, val in re.findall(r'data-count-key="([^"]+)">([^<]+)<', text):
        shown[key] = int(val.replace(",", ""))
    st = m["stages"]
    want = {"input episodes": st["ingest"]["counts"]["input_episodes"], "ingested": st["ingest"]["counts"]["ingested"],
            "rejected": st["ingest"]["counts"]["rejected"], "trajectories": st["ingest"]["counts"]["trajectories"],
            "frames": st["ingest"]["counts"]["frames"], "VLN chunks": st["chunk"]["counts"]["vln_chunks"],
            "IDS chunks": st["chunk"]["counts"]["ids_chunks"], "IDS samples": st["ids"]["counts"]["samples"],
            "VLN samples": st["vln"]["counts"]["samples"]}
    assert shown == want
    # the per-split table adds up to the same totals
    per: dict[str, int] = {}
    for a in page.attrs:
        if a.get("data-col"):
            per.setdefault(str(a["data-col"]), 0)
    for col, val in re.findall(r'data-col="([^"]+)">([^<]+)<', text):
        per[col] += int(val.replace(",", ""))
    for col in ("trajectories", "frames", "VLN chunks", "IDS chunks", "IDS samples", "VLN samples"):
        assert per[col] == want[col], col
    assert per["input episodes"] == want["input episodes"]
    assert json.loads((report / "report.json").read_text())["counts"] == want


def test_episode_page_shows_instructions_actions_chunks_path_and_samples(report: Path, synth_dataset: Path) -> None:
    eid = json.loads((report / "report.json").read_text())["episodes"][0]
    traj = pq.read_table(synth_dataset / "trajectories", filters=[("episode_id", "=", eid)]).to_pylist()[0]
    html = (report / "episodes" / f"{slug(eid)}.html").read_text()
    assert traj["instructions"][0]["text"].replace("'", "&#x27;") in html
    # one filmstrip cell per frame, each with its action
    cells = re.findall(r'class="cell" style="grid-column:(\d+);grid-row:1" data-step="(\d+)"', html)
    assert [int(s) for _, s in cells] == list(range(traj["num_frames"]))
    assert html.count('class="act a1"') == traj["actions"].count(1)
    chunks = pq.read_table(synth_dataset / "chunks", filters=[("episode_id", "=", eid)]).to_pylist()
    for task in ("vln", "ids"):  # every chunking of the episode (one per record when chunked per record)
        spans = re.findall(rf'class="chunk {task} c\d[^"]*" style="grid-column:(\d+) / span (\d+);', html)
        want = [(c["start_step"], c["num_atomic"]) for r in chunks if r["task"] == task for c in r["chunks"]]
        assert sorted((int(a) - 2, int(b)) for a, b in spans) == sorted(want)
    assert html.count('<line class="head"') == len(traj["poses"])
    ids = pq.read_table(synth_dataset / "ids", filters=[("episode_id", "=", eid)])
    vln = pq.read_table(synth_dataset / "vln", filters=[("episode_id", "=", eid)])
    for sid in ids.column("sample_id").to_pylist() + vln.column("sample_id").to_pylist():
        assert sid in html
    for t in ids.column("target_text").to_pylist():
        assert t in html


def test_thumbnails_are_downscaled_once(report: Path) -> None:
    thumbs = sorted((report / "thumbs").rglob("*.jpg"))
    assert thumbs
    img = cv2.imdecode(np.frombuffer(thumbs[0].read_bytes(), np.uint8), cv2.IMREAD_COLOR)
    assert img.shape[1] == 160 and img.shape[0] == 120  # from 320x240
    sizes = [p.stat().st_size for p in thumbs]
    assert max(sizes) < 12_000


def test_rejected_episode_is_listed_with_its_reason(tmp_path: Path) -> None:
    actions = [1, 1, 2, 1, 0]
    lines = [navida_line(1, "v1", actions, "go to the sofa"), navida_line(2, "v2", actions, "walk on"),
             navida_line(3, "v3", [1, 1, 5, 0], "bad action")]
    ann, images = write_navida(tmp_path / "in", lines, {"v1": 6, "v2": 6, "v3": 5})
    d = tmp_path / "d"
    run_ingest(NavidaSource(NavidaConfig(ann, images, "r2r")), d, IngestConfig(max_reject_fraction=1.0), engine=1)
    rejects = [json.loads(x) for x in (d / "rejects.jsonl").read_text().splitlines()]
    assert len(rejects) == 1
    out = tmp_path / "r"
    build_report(d, out, ReportConfig(rejects_listed=5))
    pages = check_site(out)
    html = (out / "index.html").read_text()
    assert f'data-kind="{rejects[0]["kind"]}"' in html
    row = re.search(r'<table class="rejects">.*?</table>', html, re.S).group(0)
    assert "<td>3</td>" in row and rejects[0]["reason"] in row and "annotations.jsonl" in row
    assert 'id="rejects-total" data-count="1"' in html
    # not chunked: the report says so instead of failing, and episode pages have no samples
    assert "has not been chunked" in html
    assert len(pages) == 3


def test_only_the_row_groups_of_chosen_episodes_are_read(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    d = tmp_path / "d"
    # small row groups: the writer flushes after each episode
    run_ingest(SyntheticSource(SyntheticConfig(episodes=4, seed=2, episodes_per_scene=4)), d,
               IngestConfig(max_episodes=4, writer=WriterConfig(row_group_bytes=20_000)), engine=1)
    run_chunk(d, HPACConfig(seed=2), 1)
    frames_file = next((d / "frames").glob("*.parquet"))
    pf = pq.ParquetFile(frames_file)
    assert pf.metadata.num_row_groups >= 4  # one per episode at least
    eid = "synth-s2-000002"
    ep_groups = [g for g in range(pf.metadata.num_row_groups)
                 if eid in pf.read_row_group(g, columns=["episode_id"]).column(0).to_pylist()]
    assert len(ep_groups) < pf.metadata.num_row_groups
    read: list[int] = []
    orig, orig_one = pq.ParquetFile.read_row_groups, pq.ParquetFile.read_row_group

    def spy(self, row_groups, *a, **kw):  # type: ignore[no-untyped-def]
        if self.schema_arrow.get_field_index("image") >= 0:
            read.extend(row_groups)
        return orig(self, row_groups, *a, **kw)

    def spy_one(self, i, *a, **kw):  # type: ignore[no-untyped-def]
        if self.schema_arrow.get_field_index("image") >= 0:
            read.append(i)
        return orig_one(self, i, *a, **kw)

    monkeypatch.setattr(pq.ParquetFile, "read_row_groups", spy)
    monkeypatch.setattr(pq.ParquetFile, "read_row_group", spy_one)
    out = tmp_path / "r"
    build_report(d, out, ReportConfig(episode_ids=(eid,)))
    assert sorted(read) == ep_groups
    n = pq.read_table(d / "trajectories", filters=[("episode_id", "=", eid)]).column("num_frames")[0].as_py()
    assert len(list((out / "thumbs").rglob("*.jpg"))) == n
    check_site(out)


def refs(spec: list[tuple[str, int]]) -> list[EpisodeRef]:
    return [EpisodeRef(0, f"{split}-{i:03d}", "s", split) for split, n in spec for i in range(n)]


@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(1, 30), min_size=1, max_size=4), st.integers(0, 60), st.integers(0, 5))
def test_episode_choice_is_seeded_complete_and_covers_splits(sizes: list[int], n: int, seed: int) -> None:
    index = refs([(f"sp{j}", k) for j, k in enumerate(sizes)])
    a = choose_episodes(index, n, seed)
    assert a == choose_episodes(list(reversed(index)), n, seed)  # independent of shard order
    assert len(a) == min(n, len(index)) and len({r.episode_id for r in a}) == len(a)
    if n >= len(sizes):
        assert {r.split for r in a} == {f"sp{j}" for j in range(len(sizes))}


def test_seed_changes_the_choice_and_ids_pick_episodes() -> None:
    index = refs([("train", 40), ("val", 10)])
    assert choose_episodes(index, 5, 0) != choose_episodes(index, 5, 1)
    big = choose_episodes(refs([("train", 220), ("val", 20)]), 50, 0)  # proportional, every split shown
    assert sum(r.split == "val" for r in big) == 4
    assert [r.episode_id for r in choose_episodes(index, 5, 0, ["val-003", "train-001"])] == ["train-001", "val-003"]
    with pytest.raises(DatasetError, match="no trajectory with id 'nope'"):
        choose_episodes(index, 5, 0, ["nope"])


def test_never_writes_over_a_directory_that_is_not_a_report(synth_dataset: Path, tmp_path: Path) -> None:
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    with pytest.raises(ConfigError, match="not a navida-data report"):
        build_report(synth_dataset, mine, ReportConfig(episodes=1))
    assert (mine / "notes.txt").read_text() == "keep me"
    with pytest.raises(ConfigError, match="inside the dataset"):
        build_report(synth_dataset, synth_dataset / "report", ReportConfig(episodes=1))
    out = tmp_path / "r"
    build_report(synth_dataset, out, ReportConfig(episodes=2, seed=0))
    first = (out / "index.html").read_bytes()
    build_report(synth_dataset, out, ReportConfig(episodes=2, seed=0))  # an earlier report is replaced
    assert (out / "index.html").read_bytes() == first  # deterministic
    assert not list(tmp_path.glob("r.tmp-*")) and not list(tmp_path.glob("r.old-*"))


def test_cli_report_and_one_line_errors(synth_dataset: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    out = tmp_path / "r"
    res = runner.invoke(app, ["report", str(synth_dataset), "--out", str(out), "--episodes", "2"],
                        catch_exceptions=False)
    assert res.exit_code == 0, res.output
    assert "episode pages" in res.output and (out / "index.html").exists()
    res = runner.invoke(app, ["report", str(synth_dataset), "--out", str(out), "--episode", "nope"])
    assert res.exit_code != 0 and "no trajectory with id 'nope'" in str(res.exception)


def test_episode_without_frames_poses_or_instructions_still_renders() -> None:
    """A frameless robot log (no language, no poses): the page shows its actions and chunks and says what is missing."""
    from navida_data.reports.site.data import EpisodeData
    from navida_data.reports.site.html import episode_page

    row = {"episode_id": "robot/run 1", "source": "mcap", "split": "train", "scene_id": "lab", "trajectory_id": None,
           "source_episode_ids": ["robot/run 1"], "instructions": [], "actions": [1, 1, 2, 0], "poses": None,
           "forward_m": 0.25, "turn_deg": 15.0, "num_frames": 0, "info": None}
    chunks = [{"episode_id": "robot/run 1", "task": "ids", "num_actions": 4,
               "chunks": [{"start_step": 0, "num_atomic": 3, "sub_actions": [{"action": 1, "count": 2},
                                                                              {"action": 2, "count": 1}]},
                          {"start_step": 3, "num_atomic": 1, "sub_actions": [{"action": 0, "count": 1}]}]}]
    ep = EpisodeData(EpisodeRef(0, "robot/run 1", "mcap", "train"), row, chunks, [], [], {})
    html = episode_page(ep, {}, None, None, None)
    p = Page()
    p.feed(html)
    assert not p.errors and p.stack == []
    assert "no poses" in html and "none (no language" in html and "has no frames" in html
    assert "forward 50 cm, turn left 15 degree" in html and "no IDS triplet" in html
    assert slug("robot/run 1") != "robot/run 1" and "/" not in slug("robot/run 1")


def test_synthetic_episode_path_shows_its_floor_plans_walls(report: Path) -> None:
    eid = json.loads((report / "report.json").read_text())["episodes"][0]
    html = (report / "episodes" / f"{slug(eid)}.html").read_text()
    svg = re.search(r'<svg class="path".*?</svg>', html, re.S).group(0)
    assert svg.count('<rect class="wall"') > 4 and "walls and" in html
    assert svg.index('class="wall"') < svg.index('class="traj"')  # under the path


def test_reject_times_are_readable() -> None:
    from navida_data.reports.site.html import readable_times

    reason = "no image within 50.0 ms of the pose before action 3 (t = 1700000000123456789 ns, log clock)"
    assert readable_times(reason) == ("no image within 50.0 ms of the pose before action 3 (t = 2023-11-14 "
                                      "22:13:20.123 UTC (1700000000123456789 ns), log clock)")
    assert readable_times("(t = 12500000000 ns, header clock)") == "(t = 12.500 s (12500000000 ns), header clock)"


def test_the_layout_fits_700_px() -> None:
    """Below 760 px the stylesheet stacks the columns, lets wide tables scroll inside themselves and
    caps every fixed width, so a 700 px window shows no horizontal page scroll (the browser test
    measures it where Chromium is installed)."""
    from importlib import resources

    css = resources.files("navida_data.reports.site").joinpath("static", "style.css").read_text()
    small = css[css.index("@media (max-width: 760px)"):]
    for rule in ("table {", ".cols > div {", "input[type=search] {", "table.episodes .instr {", "nav {"):
        assert rule in small, rule
    wide = [int(w) for w in re.findall(r"(?<![-\w])(?:max-)?width:\s*(\d+)px", css[:css.index("@media")])]
    assert max(wide) > 700  # the wide layout has them: the media query is what makes 700 px work
