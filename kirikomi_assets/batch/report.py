"""``OUT/batch.html``: one self-contained page, a table of every asset that sorts by any column.

Each row carries the asset's contact sheet (downscaled, embedded as a data URI, so the page opens
anywhere on its own), its status and message, its validation findings, seconds and worker; the
roll-up itself is embedded as JSON (``<script id="batch" type="application/json">``) for scripts.
Sorting is a few lines of inline JavaScript: no network, no libraries.
"""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path

#: longest side of an embedded contact sheet, px (a thousand assets stay a page of tens of MB)
THUMB = 640

_STYLE = """body{font-family:sans-serif;margin:1.5em;background:#fafafa;color:#222}
table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:4px 8px;font-size:13px;vertical-align:top}
th{background:#eee;cursor:pointer;user-select:none}th:after{content:" \\2195";color:#999}
.ok,.cached{color:#070}.findings{color:#a60}.error{color:#b00}img{border:1px solid #ddd;max-width:480px}
ul{margin:0;padding-left:1.2em}.msg{max-width:28em}td.findings{min-width:22em}"""

_SORT = """document.querySelectorAll('th').forEach((th, col) => th.addEventListener('click', () => {
  const body = th.closest('table').tBodies[0], rows = Array.from(body.rows);
  const dir = th.dataset.dir = th.dataset.dir === 'asc' ? 'desc' : 'asc';
  const key = r => r.cells[col].dataset.sort ?? r.cells[col].textContent.trim();
  rows.sort((a, b) => { const x = key(a), y = key(b), nx = parseFloat(x), ny = parseFloat(y);
    const c = (!isNaN(nx) && !isNaN(ny)) ? nx - ny : x.localeCompare(y);
    return dir === 'asc' ? c : -c; });
  rows.forEach(r => body.appendChild(r));
}));"""


def _thumbnail(path: Path) -> str:
    from PIL import Image

    try:
        with Image.open(path) as img:
            img = img.convert("RGB")
            img.thumbnail((THUMB, THUMB), Image.Resampling.LANCZOS)
            buf = io.BytesIO()
            img.save(buf, format="JPEG", quality=82)
    except OSError:
        return ""
    return "data:image/jpeg;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def batch_html(report: dict, out: Path) -> str:
    """The page for ``report`` (``batch.json``), reading contact sheets from ``out/<name>/``."""
    from ..report import generator_meta, json_script

    s = report["summary"]
    esc = html.escape
    parts = ["<!doctype html><html><head><meta charset='utf-8'>", generator_meta(), "<title>kirikomi batch</title>",
             f"<style>{_STYLE}</style></head><body><h1>kirikomi batch</h1>",
             f"<p>{s['assets']} assets: {s['ok']} ok, {s['cached']} cached, {s['findings']} with findings, "
             f"{s['error']} errors; {s['units_run']} of {s['units']} units run in {report['seconds']:.1f} s on "
             f"{esc(report['scheduler'])}; steps {', '.join(report['steps'])}. Click a column to sort.</p>",
             "<table id='assets'><thead><tr><th>asset</th><th>status</th><th>contact sheet</th><th>findings</th>"
             "<th>errors</th><th>warnings</th><th>seconds</th><th>worker</th></tr></thead><tbody>"]
    for e in report["assets"]:
        folder = out / e["name"]
        sheet = _thumbnail(folder / "contact_sheet.png") if (folder / "contact_sheet.png").is_file() else ""
        v = e.get("validation") or {}
        findings = "".join(f"<li class='{'error' if f['severity'] == 'error' else 'findings'}'>{esc(f['rule'])}: "
                           f"{esc(f['message'])}</li>" for f in v.get("findings", []))
        if v:
            findings = (f"<ul>{findings}</ul>" if findings else "none") + \
                f" <a href='{esc(e['name'])}/validation.html'>report</a>"
        message = f"<div class='msg {e['status']}'>{esc(e['message'])}</div>" if e["message"] else ""
        parts.append(
            f"<tr><td data-sort='{esc(e['name'])}'><b>{esc(e['name'])}</b><br><small>{esc(e['asset'])}</small></td>"
            f"<td class='{e['status']}'>{e['status']}{message}</td>"
            f"<td data-sort='{esc(e['name'])}'>" + (f"<img alt='contact sheet of {esc(e['name'])}' src='{sheet}'>"
                                                     if sheet else "") + "</td>"
            f"<td class='findings'>{findings}</td><td>{v.get('errors', '')}</td><td>{v.get('warnings', '')}</td>"
            f"<td>{e['seconds']:.2f}</td><td>{esc(e['worker'])}</td></tr>")
    parts.append("</tbody></table>")
    parts.append(json_script(report, "batch"))
    parts.append(f"<script>{_SORT}</script></body></html>")
    return "\n".join(parts)
