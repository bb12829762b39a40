"""The job's HTML report: one static, offline page (``<output>/report.html``).

It holds the status counts and a table of the sequences, the per-stage timing, QC histograms
(inline SVG), the failures grouped by reason with their messages, and thumbnails linking to each
sequence's preview (``previews/<id>.mp4`` and contact sheet). No scripts, no server, no network:
everything is in the page or beside it under the output root.

Sources: ``job_report.json`` (counts, stage timing, failures; absent for a dataset that was not
written by ``convert``) and the dataset itself (``sequences.parquet`` rows: QC and simulation status).
"""

from __future__ import annotations

import html
import json
from pathlib import Path

from hahoi_batch import layout
from hahoi_batch.review import svg
from hahoi_batch.review.preview import PREVIEW_DIR
from hahoi_batch.storage import Root

REPORT_HTML = "report.html"
JOB_REPORT = "job_report.json"
MAX_ROWS = 1000
"""Sequence rows in the table (failures first); the rest are counted, and all are in the dataset."""
MAX_THUMBNAILS = 200

HISTOGRAMS = (
    ("qc_penetration_cm", "penetration", "cm"),
    ("qc_contact_persistence", "contact persistence", ""),
    ("qc_physics_success", "physics success", ""),
    ("qc_mean_health", "tracker health (mean)", ""),
    ("qc_physics_body_error", "physics body error", "m"),
    ("qc_contact_distance_cm", "contact distance", "cm"),
)
"""(column of sequences.parquet, title, unit) of each QC histogram."""

TABLE_QC = (("qc_penetration_cm", "Pen [cm]"), ("qc_contact_persistence", "contact pers."),
            ("qc_mean_health", "health"), ("qc_physics_body_error", "body err. [m]"))

_CSS = """
body{font-family:system-ui,sans-serif;margin:24px;color:#222;max-width:1400px}
h1{margin:0 0 4px}h2{margin-top:28px;border-bottom:1px solid #ddd}
table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #ddd;padding:3px 8px;text-align:left}
th{background:#f3f3f3}tr.failed td{background:#fff0f0}tr.notready td{background:#fffbe8}
.num{text-align:right;font-variant-numeric:tabular-nums}.muted{color:#777}
.hists{display:flex;flex-wrap:wrap;gap:12px}.hist{border:1px solid #eee;background:#fafafa}
.thumbs{display:flex;flex-wrap:wrap;gap:10px}.thumb{font-size:12px;text-align:center}
.thumb img{display:block;height:120px;border:3px solid #a6c}.thumb.ready img{border-color:#3c9}
.thumb.failed img{border-color:#e33}td img{height:40px;vertical-align:middle}
code{background:#f5f5f5;padding:0 3px}pre{white-space:pre-wrap;font-size:12px;margin:2px 0}
"""


def _e(x) -> str:
    return html.escape("" if x is None else str(x))


def _num(x, digits: int = 3) -> str:
    if x is None:
        return '<td class="num muted">-</td>'
    if isinstance(x, bool):
        return f'<td class="num">{"yes" if x else "no"}</td>'
    return f'<td class="num">{x:.{digits}g}</td>' if isinstance(x, float) else f'<td class="num">{_e(x)}</td>'


def _read_job_report(root: Root) -> dict | None:
    path = root.display(JOB_REPORT)
    if not root.is_file(JOB_REPORT):
        return None
    try:
        doc = json.loads(root.read_text(JOB_REPORT))
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not a readable job report ({e})") from e
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: not a job report (expected a JSON object)")
    return doc


def _sequence_rows(root: Root) -> list[dict]:
    from hahoi_batch.dataset import open_dataset

    try:
        ds = open_dataset(root)
    except FileNotFoundError:
        return []
    return ds.sequences.to_pylist()


def _preview(present: set[str], sid: str) -> dict | None:
    """The preview files of ``sid`` among the names ``present`` in the previews directory."""
    files = {"video": f"{sid}.mp4", "sheet": f"{sid}.png", "thumb": f"{sid}.thumb.jpg"}
    if files["thumb"] not in present:
        return None
    return {k: f"{PREVIEW_DIR}/{name}" for k, name in files.items() if name in present}


def build_report(root: str | Path) -> str:
    """The report page of the dataset / job output at ``root`` (a directory or an fsspec URI),
    as HTML text."""
    root = Root.of(root)
    job = _read_job_report(root)
    rows = _sequence_rows(root)
    failures = (job or {}).get("failures", [])
    by_id = {r["sequence_id"]: r for r in rows}
    counts = (job or {}).get("counts", {})
    total = counts.get("total", len(rows) + len(failures))
    ready = sum(bool(r.get("sim_ready")) for r in rows)
    title = f"hahoi-batch report: {(job or {}).get('job', root.uri.rstrip('/').rsplit('/', 1)[-1])}"

    out = [f"<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>{_e(title)}</title>"
           f"<style>{_CSS}</style></head><body>", f"<h1>{_e(title)}</h1>"]
    if job:
        out.append(f'<p class="muted">status {_e(job.get("status"))}, {_e(job.get("started_at"))} to '
                   f'{_e(job.get("finished_at"))}, {_e(job.get("wall_seconds"))} s wall, code {_e(job.get("code_version"))}, '
                   f'output <code>{_e(job.get("output", root))}</code></p>')
    else:
        out.append(f'<p class="muted">dataset <code>{_e(root)}</code> (no {JOB_REPORT}: timings and failures unknown)</p>')

    # --- status ---
    out.append('<h2 id="status">Status</h2><table id="status-table"><tr><th>sequences</th><th>converted</th>'
               '<th>failed</th><th>simulation-ready</th><th>frames</th><th>from a previous run</th></tr>')
    frames = sum(int(r.get("frame_count") or 0) for r in rows)
    out.append(f"<tr>{_num(total)}{_num(len(rows))}{_num(len(failures))}{_num(ready)}{_num(frames)}"
               f"{_num(counts.get('from_previous_run', 0))}</tr></table>")

    # --- previews ---
    present = set(root.listdir(PREVIEW_DIR))  # listed once: on an object store each lookup is a request
    previews = {r["sequence_id"]: _preview(present, r["sequence_id"]) for r in rows}  # looked up once, used twice
    thumbs = [(r, previews[r["sequence_id"]]) for r in rows if previews[r["sequence_id"]]]
    out.append('<h2 id="previews">Previews</h2><p class="muted">frame: green simulation-ready, red physics failed, '
               'purple not simulated; click for the MP4</p>')
    if not thumbs:
        out.append(f"<p>no previews (write them with <code>hahoi-batch preview {_e(root)}</code>)</p>")
    else:
        out.append('<div class="thumbs">')
        for r, p in thumbs[:MAX_THUMBNAILS]:
            cls = "ready" if r.get("sim_ready") else "failed" if r.get("physics_failure") else ""
            sheet = f' <a href="{_e(p["sheet"])}">sheet</a>' if "sheet" in p else ""
            out.append(f'<div class="thumb {cls}"><a href="{_e(p.get("video", p["thumb"]))}">'
                       f'<img src="{_e(p["thumb"])}" alt="{_e(r["sequence_id"])}" loading="lazy"></a>'
                       f'{_e(r["sequence_id"])}{sheet}</div>')
        out.append("</div>")
        if len(thumbs) > MAX_THUMBNAILS:
            out.append(f'<p class="muted">{len(thumbs) - MAX_THUMBNAILS} more previews in <code>{PREVIEW_DIR}/</code></p>')

    # --- stage timing ---
    stages = (job or {}).get("stages", {})
    if stages:
        out.append('<h2 id="timing">Stage timing</h2><table id="timing-table"><tr><th>stage</th><th>executed</th>'
                   '<th>cached</th><th>seconds</th><th>s / frame</th><th>attempts</th></tr>')
        done_frames = max((job or {}).get("frames", frames), 1)
        for name, s in stages.items():
            out.append(f"<tr><td>{_e(name)}</td>{_num(s.get('executed'))}{_num(s.get('cached'))}"
                       f"{_num(float(s.get('seconds', 0.0)), 4)}{_num(float(s.get('seconds', 0.0)) / done_frames, 3)}"
                       f"{_num(s.get('attempts'))}</tr>")
        out.append("</table>")

    # --- QC histograms ---
    out.append('<h2 id="qc">QC</h2><div class="hists">')
    for col, name, unit in HISTOGRAMS:
        out.append(svg.histogram([r.get(col) for r in rows], name, unit))
    out.append("</div>")

    # --- failures by reason ---
    out.append('<h2 id="failures">Failures</h2>')
    groups = (job or {}).get("failures_by_reason", [])
    physics = {}
    for r in rows:
        if r.get("physics_failure"):
            physics.setdefault(r["physics_failure"].split(":")[0], []).append(r)
    if not groups and not physics:
        out.append("<p>none</p>")
    if groups:
        out.append('<table id="failures-table"><tr><th>stage</th><th>error</th><th>count</th><th>message</th><th>sequences</th></tr>')
        for g in groups:
            out.append(f"<tr><td>{_e(g.get('stage'))}</td><td>{_e(g.get('error'))}</td>{_num(g.get('count'))}"
                       f"<td><pre>{_e(g.get('example'))}</pre></td><td>{_e(', '.join(g.get('sequences', [])))}</td></tr>")
        out.append("</table>")
    if physics:
        out.append('<h3>Not simulation-ready (converted, physics failed)</h3><table id="physics-failures">'
                   '<tr><th>reason</th><th>count</th><th>example</th><th>sequences</th></tr>')
        for reason, rs in sorted(physics.items(), key=lambda kv: -len(kv[1])):
            out.append(f"<tr><td>{_e(reason)}</td>{_num(len(rs))}<td><pre>{_e(rs[0]['physics_failure'])}</pre></td>"
                       f"<td>{_e(', '.join(r['sequence_id'] for r in rs[:10]))}</td></tr>")
        out.append("</table>")

    # --- sequences table ---
    out.append('<h2 id="sequences">Sequences</h2><table id="sequence-table"><tr><th>preview</th><th>sequence</th>'
               '<th>status</th><th>frames</th><th>sim-ready</th><th>reason</th>'
               + "".join(f"<th>{_e(h)}</th>" for _, h in TABLE_QC) + "</tr>")
    failed_rows = [f for f in failures if f.get("sequence_id") not in by_id]
    ordered = sorted(rows, key=lambda r: (bool(r.get("sim_ready")), r["sequence_id"]))
    shown = 0
    for f in failed_rows:
        if shown >= MAX_ROWS:
            break
        out.append(f'<tr class="failed"><td></td><td>{_e(f.get("sequence_id"))}</td><td>failed in {_e(f.get("stage"))}</td>'
                   f'<td></td><td></td><td>{_e(f.get("error"))}: {_e(f.get("message"))}</td>'
                   + "<td></td>" * len(TABLE_QC) + "</tr>")
        shown += 1
    for r in ordered:
        if shown >= MAX_ROWS:
            break
        p = previews[r["sequence_id"]]
        img = f'<a href="{_e(p.get("video", p["thumb"]))}"><img src="{_e(p["thumb"])}" alt="" loading="lazy"></a>' if p else ""
        cls = "" if r.get("sim_ready") else ' class="notready"'
        out.append(f"<tr{cls}><td>{img}</td><td>{_e(r['sequence_id'])}</td><td>converted</td>{_num(r.get('frame_count'))}"
                   f"{_num(bool(r.get('sim_ready')))}<td>{_e(r.get('physics_failure') or '')}</td>"
                   + "".join(_num(r.get(c)) for c, _ in TABLE_QC) + "</tr>")
        shown += 1
    out.append("</table>")
    hidden = len(failed_rows) + len(rows) - shown
    if hidden > 0:
        out.append(f'<p class="muted">{hidden} more sequences: see {JOB_REPORT} and the dataset\'s sequences.parquet</p>')
    out.append("</body></html>\n")
    return "\n".join(out)


def write_report(root: str | Path | Root) -> str:
    """Write ``<root>/report.html`` atomically and return where. ``root``: a job's output (a
    dataset root with ``job_report.json``) or any dataset root, a directory or an fsspec URI."""
    root = Root.of(root)
    if not root.is_file(layout.DATASET_JSON) and not root.is_file(JOB_REPORT):
        raise FileNotFoundError(f"{root}: neither a dataset ({layout.DATASET_JSON}) nor a job output ({JOB_REPORT})")
    root.write_text(REPORT_HTML, build_report(root))
    return root.display(REPORT_HTML)
