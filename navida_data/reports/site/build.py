"""``navida-data report``: a static HTML site of a dataset that opens from the file system.

The site is written into a temporary sibling directory and renamed into place when complete, so an
interrupted build leaves the previous report (or nothing). A directory that is not a navida-data
report is never replaced.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from navida_data.core.replay import replay_episode
from navida_data.engine import console
from navida_data.errors import ConfigError, DatasetError
from navida_data.reports.site import html
from navida_data.reports.site.data import (
    EpisodeData,
    choose_episodes,
    complete,
    episode_index,
    iter_episode_data,
    reject_groups,
    split_counts,
)
from navida_data.reports.site.figures import split_stats, write_figures
from navida_data.storage.manifest import load_manifest
from navida_data.storage.model import Manifest

MARKER = ".navida-report"
ASSETS = ("style.css", "report.js")


@dataclass(frozen=True)
class ReportConfig:
    """What the report shows.

    ``episodes``: how many episodes to sample (with ``seed``) when ``episode_ids`` is empty;
    ``rejects_listed``: rejects listed per reason (counts are always exact);
    ``thumb_width`` (px) and ``thumb_quality`` (JPEG 1-100): each frame shown is downscaled and
    re-encoded once to this size.
    """

    episodes: int = 50
    episode_ids: tuple[str, ...] = ()
    seed: int = 0
    rejects_listed: int = 20
    thumb_width: int = 160
    thumb_quality: int = 70

    def __post_init__(self) -> None:
        if self.episodes < 0:
            raise ConfigError(f"--episodes must be >= 0, got {self.episodes}")
        if self.rejects_listed < 0:
            raise ConfigError(f"rejects_listed must be >= 0, got {self.rejects_listed}")
        if not 16 <= self.thumb_width <= 1024:
            raise ConfigError(f"--thumb-width must be in 16..1024, got {self.thumb_width}")
        if not 1 <= self.thumb_quality <= 100:
            raise ConfigError(f"--thumb-quality must be in 1..100, got {self.thumb_quality}")


@dataclass
class ReportResult:
    out: Path
    episodes: int
    thumbnails: int
    files: int
    bytes: int
    pages: list[str] = field(default_factory=list)


def slug(text: str) -> str:
    """A file name for ``text``: safe characters kept, a short hash added when anything was changed."""
    s = re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("._") or "x"
    if s != text:
        s = f"{s[:80]}-{hashlib.sha1(text.encode()).hexdigest()[:8]}"
    return s


def thumbnail(data: bytes, width: int, quality: int) -> bytes | None:
    """``data`` (an encoded image) downscaled to ``width`` px and re-encoded as JPEG; None if undecodable."""
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        return None
    h, w = img.shape[:2]
    if w > width:
        img = cv2.resize(img, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return buf.tobytes() if ok else None


def _check_out(out: Path, dataset: Path) -> None:
    if out.resolve() == dataset.resolve() or dataset.resolve() in out.resolve().parents:
        raise ConfigError(f"--out {out} is inside the dataset {dataset}; write the report elsewhere")
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not (out / MARKER).exists())):
        raise ConfigError(f"{out} exists and is not a navida-data report; choose another --out "
                          "(a report is only ever written over an earlier report)")


def _write(path: Path, data: bytes | str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data.encode() if isinstance(data, str) else data)


def _replay(ep: EpisodeData) -> dict[str, Any] | None:
    gt = ep.gt_locations
    if not gt or not ep.row["poses"]:
        return None
    try:
        return replay_episode(ep.row, {"gt_locations": gt})
    except (ValueError, KeyError, IndexError):
        return None


def build_report(dataset: Path, out: Path, cfg: ReportConfig = ReportConfig()) -> ReportResult:
    """Write the report of ``dataset`` to ``out`` (``out/index.html`` and one page per episode)."""
    m = load_manifest(dataset)
    if not complete(m, "ingest"):
        raise DatasetError(f"{dataset}: the ingest stage is not complete; finish it before a report")
    _check_out(out, dataset)
    shards = list(range(int(m["stages"]["ingest"]["num_shards"])))
    tmp = out.with_name(f"{out.name}.tmp-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        result = _build(dataset, tmp, m, shards, cfg)
        _write(tmp / MARKER, "written by navida-data report; the whole directory is replaced on the next build\n")
        old = out.with_name(f"{out.name}.old-{os.getpid()}")
        if out.exists():
            os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    result.out = out
    result.files = sum(1 for p in out.rglob("*") if p.is_file())
    result.bytes = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    return result


def _build(dataset: Path, out: Path, m: Manifest, shards: list[int], cfg: ReportConfig) -> ReportResult:
    for a in ASSETS:
        _write(out / "assets" / a, resources.files("navida_data.reports.site").joinpath("static", a).read_bytes())
    with Progress(TextColumn("[bold]report[/bold] {task.description:<10}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=console, disable=os.environ.get("NAVIDA_NO_PROGRESS") == "1") as bar:
        t_stats = bar.add_task("statistics", total=len(shards) * 2)
        index = episode_index(dataset, m, shards)
        chosen = choose_episodes(index, cfg.episodes, cfg.seed, cfg.episode_ids)
        splits = split_counts(dataset, m, shards)
        bar.advance(t_stats, len(shards))
        summaries = split_stats(dataset, m, shards, lambda: bar.advance(t_stats))
        figures = write_figures(summaries, out, slug)
        groups, total = reject_groups(dataset, cfg.rejects_listed)
        t_eps = bar.add_task("episodes", total=len(chosen))
        hrefs = {r.episode_id: f"episodes/{slug(r.episode_id)}.html" for r in chosen}
        order = [r.episode_id for r in chosen]
        listed: dict[str, tuple[Any, dict[str, Any], str]] = {}
        n_thumbs = 0
        for ep in iter_episode_data(dataset, m, chosen):
            eid = ep.ref.episode_id
            thumbs: dict[int, str] = {}
            for step, data in sorted(ep.frames.items()):
                t = thumbnail(data, cfg.thumb_width, cfg.thumb_quality)
                if t is None:
                    continue
                rel = f"thumbs/{slug(eid)}/{step:05d}.jpg"
                _write(out / rel, t)
                thumbs[step] = rel
            n_thumbs += len(thumbs)
            i = order.index(eid)
            prev_href = hrefs[order[i - 1]].removeprefix("episodes/") if i > 0 else None
            next_href = hrefs[order[i + 1]].removeprefix("episodes/") if i + 1 < len(order) else None
            _write(out / hrefs[eid], html.episode_page(ep, thumbs, _replay(ep), prev_href, next_href))
            light = {k: v for k, v in ep.row.items() if k in ("actions", "num_frames", "instructions")}
            listed[eid] = (ep.ref, light, hrefs[eid])
            bar.advance(t_eps)
        _write(out / "index.html", html.index_page(
            dataset.resolve().name, m, splits, groups, total, cfg.rejects_listed, figures, summaries,
            [listed[i] for i in order], len(index), cfg.seed, bool(cfg.episode_ids)))
        _write(out / "report.json", json.dumps({"dataset": str(dataset), "episodes": order, "seed": cfg.seed,
                                                "counts": html.overview_counts(m), "splits": splits},
                                               indent=2, sort_keys=True) + "\n")
    return ReportResult(out, len(chosen), n_thumbs, 0, 0, ["index.html", *hrefs.values()])
