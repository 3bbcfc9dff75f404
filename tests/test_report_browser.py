"""The report in a real browser: headless Chromium loads pages from file://, runs their scripts, and
takes screenshots. Skipped, saying why, where no Chromium can be had (``.ci/run`` installs Debian's)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from navida_data.reports.site import ReportConfig, build_report
from navida_data.reports.site.build import slug

CHROMIUM = next((c for c in (os.environ.get("NAVIDA_CHROMIUM"), shutil.which("chromium"),
                             shutil.which("chromium-browser"), shutil.which("google-chrome")) if c), None)
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="no Chromium on this machine (Debian: apt-get install "
                                "chromium; .ci/run installs it before the tests); the browser tests need it")
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run", "--hide-scrollbars",
         "--virtual-time-budget=5000")


def chromium(tmp: Path, *args: str) -> str:
    profile = tmp / f"profile-{len(list(tmp.glob('profile-*')))}"  # a fresh profile per run
    assert CHROMIUM is not None
    res = subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={profile}", *args], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    return res.stdout


def dom(tmp: Path, page: Path) -> str:
    return chromium(tmp, "--dump-dom", page.resolve().as_uri())


def screenshot(tmp: Path, page: Path, png: Path, size: str = "1280,1600") -> np.ndarray:
    chromium(tmp, f"--window-size={size}", f"--screenshot={png}", page.resolve().as_uri())
    img = cv2.imread(str(png), cv2.IMREAD_COLOR)
    assert img is not None, f"{png} was not written"
    return img


def not_blank(img: np.ndarray) -> None:
    assert img.std() > 20, "the screenshot is (nearly) one colour"
    colours = np.unique(img.reshape(-1, 3)[::7], axis=0)
    assert len(colours) > 200, f"only {len(colours)} colours: nothing much was drawn"


@pytest.fixture(scope="module")
def report(synth_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("browser") / "r"
    build_report(synth_dataset, out, ReportConfig(episodes=3, seed=0))
    return out


def test_index_runs_its_script_shows_the_counts_and_loads_every_image(report: Path, tmp_path: Path) -> None:
    html = (report / "index.html").read_text()
    d = dom(tmp_path, report / "index.html")
    assert "3 of 3 episodes shown" in d  # written by the page's script
    n_img = html.count("<img ")
    assert f"all {n_img} images loaded" in d and n_img >= 1
    for key, val in re.findall(r'data-count-key="([^"]+)">([^<]+)<', html):
        assert f'data-count-key="{key}">{val}<' in d
    not_blank(screenshot(tmp_path, report / "index.html", tmp_path / "index.png"))


def test_episode_page_loads_its_frames_and_draws_the_path(report: Path, tmp_path: Path) -> None:
    page = next((report / "episodes").glob("*.html"))
    html = page.read_text()
    d = dom(tmp_path, page)
    n_img = html.count("<img ")
    assert n_img > 10 and f"all {n_img} images loaded" in d
    assert '<svg class="path"' in d and "IDS triplets" in d and "VLN samples of record synth-" in d
    not_blank(screenshot(tmp_path, page, tmp_path / "episode.png", "1280,1000"))


def test_a_missing_thumbnail_is_reported_by_the_page(report: Path, tmp_path: Path) -> None:
    copy = tmp_path / "copy"
    shutil.copytree(report, copy)
    page = next((copy / "episodes").glob("*.html"))
    eid = re.search(r"<h1>([^<]+)</h1>", page.read_text()).group(1)  # type: ignore[union-attr]
    victim = sorted((copy / "thumbs" / slug(eid)).glob("*.jpg"))[0]
    victim.unlink()
    d = dom(tmp_path, page)
    assert "images failed to load" in d and victim.name in d


def test_pages_fit_a_700_px_window(report: Path, tmp_path: Path) -> None:
    """Each page in a 700 px wide frame: its document is no wider than the frame (no page scroll)."""
    page = next((report / "episodes").glob("*.html"))
    for target in (report / "index.html", page):
        probe = tmp_path / f"probe-{target.stem}.html"
        probe.write_text(f'<html><body style="margin:0"><iframe id="f" src="{target.resolve().as_uri()}" '
                         'style="width:700px;height:900px;border:0"></iframe><script>'
                         'document.getElementById("f").onload = function () {'
                         ' var d = this.contentDocument.documentElement;'
                         ' document.title = "W=" + d.scrollWidth + "/" + d.clientWidth; };</script></body></html>')
        out = chromium(tmp_path, "--allow-file-access-from-files", "--dump-dom", probe.resolve().as_uri())
        m = re.search(r"<title>W=(\d+)/(\d+)</title>", out)
        assert m, out[:500]
        assert int(m.group(1)) <= int(m.group(2)), f"{target.name}: {m.group(1)} px wide in a {m.group(2)} px frame"
