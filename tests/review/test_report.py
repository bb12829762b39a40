"""The HTML report: contents, escaping, the SVG plots, and a real browser loading it after convert."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from hahoi_batch.review import svg
from hahoi_batch.review.report import REPORT_HTML, build_report, write_report

from ..runner.helpers import make_corpus, make_job


class _Dom(HTMLParser):
    """Element ids, tables (id -> rows of cell texts) and images of an HTML document."""

    def __init__(self):
        super().__init__()
        self.ids, self.images, self.tables = set(), [], {}
        self._table = self._row = self._cell = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids.add(a["id"])
        if tag == "img":
            self.images.append(a)
        elif tag == "table":
            self._table = self.tables.setdefault(a.get("id", f"table{len(self.tables)}"), [])
        elif tag == "tr" and self._table is not None:
            self._row = []
            self._table.append(self._row)
        elif tag in ("td", "th") and self._row is not None:
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self._row.append("".join(self._cell).strip())
            self._cell = None
        elif tag == "table":
            self._table = self._row = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def _dom(text: str) -> _Dom:
    d = _Dom()
    d.feed(text)
    return d


def test_histogram_svg():
    out = svg.histogram([0.1, 0.2, 0.2, None, 0.9, float("nan")], "pen", "cm", bins=4)
    heights = [float(h) for h in re.findall(r'<rect [^>]*height="([0-9.]+)"', out)]
    assert len(heights) == 4 and heights[1:3] == [0.0, 0.0] and heights[0] == pytest.approx(3 * heights[3], rel=1e-2)
    assert "n = 4, median 0.20 cm" in out and out.startswith("<svg") and out.endswith("</svg>")
    booleans = svg.histogram([True, False, True], "physics success")
    assert "false (1)" in booleans and "true (2)" in booleans
    assert "no values" in svg.histogram([None], "x") and "&lt;b&gt;" in svg.histogram([], "<b>")


def test_report_of_a_dataset_without_a_job_report(tmp_path, synth_sequences, anny):
    from hahoi_batch.export.shard import DatasetWriter, ShardWriter

    root = tmp_path / "ds"
    DatasetWriter.open(root, anny, 4)
    w = ShardWriter(root, 0, anny)
    for s in synth_sequences:
        w.add(s)
    w.finalize()
    DatasetWriter.open(root, anny, 4).finalize()
    dom = _dom(build_report(root))
    assert dom.tables["status-table"][1][:3] == ["3", "3", "0"]
    assert [row[1] for row in dom.tables["sequence-table"][1:]] == sorted(s.sequence_id for s in synth_sequences)
    assert "timing-table" not in dom.tables and not dom.images  # no job report, no previews
    with pytest.raises(FileNotFoundError, match="neither a dataset"):
        write_report(tmp_path / "empty")


def test_failure_messages_are_escaped(tmp_path):
    (tmp_path / "job_report.json").write_text(json.dumps({
        "job": "j", "status": "finished", "counts": {"total": 1, "ok": 0, "failed": 1, "from_previous_run": 0},
        "stages": {"ingest": {"executed": 1, "cached": 0, "seconds": 0.5, "attempts": 1}},
        "failures": [{"sequence_id": "bad", "stage": "ingest", "error": "InputError", "message": "<script>alert(1)</script>"}],
        "failures_by_reason": [{"stage": "ingest", "error": "InputError", "count": 1, "example": "<script>alert(1)</script>", "sequences": ["bad"]}],
    }))
    write_report(tmp_path)
    text = (tmp_path / "report.html").read_text()
    assert "<script>" not in text and "&lt;script&gt;" in text
    dom = _dom(text)
    assert dom.tables["failures-table"][1][:3] == ["ingest", "InputError", "1"]
    assert dom.tables["sequence-table"][1][1:3] == ["bad", "failed in ingest"]
    (tmp_path / "job_report.json").write_text("[1, 2")
    with pytest.raises(ValueError, match="job_report.json: not a readable job report"):
        build_report(tmp_path)


def _chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.fail("headless Chromium is not installed (tools/test.sh installs Debian's chromium)")
    return exe


def _browser(exe: str, *args, timeout=120) -> subprocess.CompletedProcess:
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--hide-scrollbars",
             "--no-first-run", "--allow-file-access-from-files", "--virtual-time-budget=3000"]
    return subprocess.run([exe, *flags, *args], capture_output=True, text=True, timeout=timeout)


@pytest.mark.browser
def test_convert_writes_previews_and_a_report_chromium_renders(tmp_path):
    import cv2

    corpus = make_corpus(tmp_path, n=3, frames=8)
    (corpus / "broken.mp4").write_text("not a video\n")
    job_path, job = make_job(tmp_path, corpus, shard_size=2,
                             previews={"synthetic": True, "max_frames": 4, "height": 96, "device": "cpu"})
    r = subprocess.run([sys.executable, "-m", "hahoi_batch.cli", "convert", str(job_path)],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout + r.stderr
    assert re.search(r"running \d+ \((ingest|synth|kinematic|contact|preview)[a-z ]* \d+", r.stderr), r.stderr
    out = Path(job.output)
    report = json.loads((out / "job_report.json").read_text())
    assert report["previews"]["written"] == 3 and report["previews"]["failed"] == []
    assert "previews: 3 written" in r.stdout and "report.html" in r.stdout
    page = out / REPORT_HTML
    dom = _dom(page.read_text())
    assert dom.tables["status-table"][1][:3] == ["4", "3", "1"]
    thumbs = [im for im in dom.images if im.get("src", "").endswith(".thumb.jpg")]
    assert len(thumbs) >= 3 and all((out / im["src"]).is_file() for im in thumbs)

    exe = _chromium()
    # the DOM after Chromium parsed and laid out the page
    dumped = _browser(exe, "--dump-dom", page.as_uri())
    assert dumped.returncode == 0, dumped.stderr
    live = _dom(dumped.stdout)
    assert {"status-table", "sequence-table", "previews"} <= live.ids
    assert live.tables["status-table"][1][:3] == ["4", "3", "1"]
    assert any(im.get("src", "").endswith(".thumb.jpg") for im in live.images)
    # the screenshot: the table's header shading and a thumbnail drawn inside its frame
    shot = tmp_path / "report.png"
    s = _browser(exe, f"--screenshot={shot}", "--window-size=1280,1400", page.as_uri())
    assert s.returncode == 0 and shot.is_file(), s.stderr
    img = cv2.imread(str(shot))[..., ::-1]
    assert (np.all(img == (0xF3, 0xF3, 0xF3), axis=-1)).sum() > 2000  # table headers (th background)
    frame = np.all(img == (0xAA, 0x66, 0xCC), axis=-1)  # the thumbnails' frame (not simulated: purple)
    ys, xs = np.nonzero(frame)
    assert len(ys) > 500, "no thumbnail frame in the screenshot"
    # the first thumbnail: its frame's box, and inside it the image itself
    x0 = xs.min()
    first = frame[:, x0:x0 + 400]
    cols = np.nonzero(first.any(axis=0))[0]
    x1 = x0 + cols[np.argmax(np.diff(cols) > 1)] if np.any(np.diff(cols) > 1) else x0 + cols.max()
    rows = np.nonzero(frame[:, x0])[0]
    y0, y1 = rows.min(), rows.max()
    inner = img[y0 + 3:y1 - 2, x0 + 3:x1 - 2]
    thumb = cv2.imread(str(out / thumbs[0]["src"]))[..., ::-1]
    expect = cv2.resize(thumb, (inner.shape[1], inner.shape[0]), interpolation=cv2.INTER_AREA)
    assert inner.shape[0] > 100 and np.abs(inner.astype(int) - expect.astype(int)).mean() < 12
    # on demand, again
    page.unlink()
    from hahoi_batch.cli import main

    assert main(["report", str(out)]) == 0 and page.is_file()


def test_readme_shows_a_preview_frame_and_a_report_screenshot():
    import cv2

    root = Path(__file__).resolve().parents[2]
    readme = (root / "README.md").read_text()
    for name in ("docs/img/preview.png", "docs/img/report.png"):
        assert f"]({name})" in readme, name
        path = root / name
        assert path.stat().st_size < 300_000 and cv2.imread(str(path)) is not None, name
