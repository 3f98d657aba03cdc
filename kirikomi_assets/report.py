"""Self-contained HTML validation report: per asset the sweep's contact sheet (failing views marked),
band length against yaw, band position against pitch, and the findings table.

Images are embedded as data URIs; each plot's ``<img>`` carries the series it shows in
``data-series`` (JSON), so a test or a script can check a plot against the numbers without OCR.
"""

from __future__ import annotations

import base64
import html
import io
import json

import numpy as np
from PIL import Image, ImageDraw

from .render.images import contact_sheet


def _png_data_uri(rgb8: np.ndarray) -> str:
    buf = io.BytesIO()
    Image.fromarray(rgb8).save(buf, format="PNG", optimize=True)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _sheet(result: dict, tile: int = 128) -> np.ndarray:
    failing = {v for f in result["findings"] if f["severity"] == "error" for v in f["views"]}
    warned = {v for f in result["findings"] if f["severity"] == "warning" for v in f["views"]}
    images = result.get("_images") or {}
    items = [(v["name"], images[v["name"]]) for v in result["views"] if v["name"] in images]
    if not items:
        return np.zeros((8, 8, 3), np.uint8)
    cols = min(9, len(items))
    sheet = Image.fromarray(contact_sheet(items, columns=cols, tile=tile))
    draw = ImageDraw.Draw(sheet)
    label_h, pad = max(18, tile // 14), 6
    for k, (name, _) in enumerate(items):
        colour = (230, 40, 40) if name in failing else (240, 170, 0) if name in warned else None
        if colour:
            r, c = divmod(k, cols)
            x, y = pad + c * (tile + pad), pad + r * (tile + label_h + pad) + label_h
            draw.rectangle([x - 3, y - 3, x + tile + 2, y + tile + 2], outline=colour, width=3)
    return np.asarray(sheet)


def plot_series(result: dict) -> dict:
    """The two plotted series: band length vs yaw (pitch 0), band position vs pitch (yaw 0)."""
    length = sorted((v["yaw"], v["length"]) for v in result["views"] if v["pitch"] == 0.0)
    position = sorted((v["pitch"], v["position"]) for v in result["views"]
                      if v["yaw"] == 0.0 and v["position"] is not None)
    return {"length_vs_yaw": [[a, b] for a, b in length], "position_vs_pitch": [[a, b] for a, b in position]}


def _plot(series: list, xlabel: str, ylabel: str, title: str, limits: tuple | None = None) -> np.ndarray:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.6, 3.0), dpi=100)
    if series:
        xs, ys = zip(*series, strict=True)
        ax.plot(xs, ys, "o-", color="#3366cc")
    if limits:
        for y, name in zip(limits, ("lower limit", "upper limit"), strict=True):
            ax.axhline(y, color="#cc3333", lw=1, ls="--")
            ax.text(ax.get_xlim()[0], y, f" {name}", color="#cc3333", fontsize=7, va="bottom")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    buf.seek(0)
    return np.asarray(Image.open(buf).convert("RGB"))


def json_script(data, element_id: str) -> str:
    """``data`` as a ``<script type='application/json'>`` element that a page's script reads with
    ``JSON.parse(element.textContent)``. A script element's text is not HTML-decoded, so the JSON goes in as it
    is (entities would stay ``&quot;`` and break the parse), with ``<``, ``>`` and ``&`` as JSON escapes so that
    no ``</script>`` in a message can end the element early."""
    text = json.dumps(data).replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")
    return f"<script type='application/json' id='{element_id}'>{text}</script>"


def generator_meta() -> str:
    """The ``<meta name='generator'>`` of every page kirikomi writes: its mark, which lets a re-run replace the
    page (:func:`kirikomi_assets.files.written_by_kirikomi`)."""
    from . import __version__
    from .files import WRITTEN_BY

    return f"<meta name='generator' content='{WRITTEN_BY} {__version__}'>"


def html_report(results: list[dict], report: dict) -> str:
    parts = ["<!doctype html><html><head><meta charset='utf-8'>", generator_meta(),
             "<title>kirikomi validation</title><style>",
             "body{font-family:sans-serif;margin:1.5em;background:#fafafa}table{border-collapse:collapse}",
             "td,th{border:1px solid #ccc;padding:3px 8px;font-size:13px}th{background:#eee}",
             ".error{color:#b00}.warning{color:#a60}.info{color:#666}.passed{color:#070}.failed{color:#b00}",
             "img{max-width:100%;border:1px solid #ddd;margin:4px 0}</style></head><body>",
             "<h1>kirikomi validation</h1>"]
    s = report["summary"]
    parts.append(f"<p>{s['assets']} assets: {s['passed']} passed, {s['warnings']} with warnings, "
                 f"{s['failed']} failed, {s['errors']} could not be checked.</p>")
    parts.append("<table><tr><th>asset</th><th>status</th><th>errors</th><th>warnings</th></tr>")
    for r in results:
        n_err = sum(f["severity"] == "error" for f in r["findings"])
        n_warn = sum(f["severity"] == "warning" for f in r["findings"])
        parts.append(f"<tr><td><a href='#a{results.index(r)}'>{html.escape(r['path'])}</a></td>"
                     f"<td class='{r['status']}'>{r['status']}</td><td>{n_err}</td><td>{n_warn}</td></tr>")
    parts.append("</table>")
    if report.get("skipped"):
        parts.append("<p>Not checked on their own (parts of a kirikomi layer's stage):</p><ul>")
        parts += [f"<li>{html.escape(item['path'])}: {html.escape(item['reason'])}</li>" for item in report["skipped"]]
        parts.append("</ul>")
    for k, r in enumerate(results):
        parts.append(f"<h2 id='a{k}'>{html.escape(r['path'])} — <span class='{r['status']}'>{r['status']}</span></h2>")
        if r["status"] == "error":
            parts.append(f"<p class='error'>could not be checked: {html.escape(r['error'])}</p>")
            continue
        parts.append(f"<img alt='sweep contact sheet' class='sheet' src='{_png_data_uri(_sheet(r))}'>")
        series = plot_series(r)
        p = r.get("parameters") or {}
        limits = (p["lower_limit"], p["upper_limit"]) if "lower_limit" in p else None
        length_png = _plot(series["length_vs_yaw"], "yaw (deg), pitch 0", "band length / sphere diameter",
                           "band length against yaw")
        position_png = _plot(series["position_vs_pitch"], "pitch (deg), yaw 0", "band centre A.N",
                             "band position against pitch", limits)
        for alt, key, png in (("band length vs yaw", "length_vs_yaw", length_png),
                              ("band position vs pitch", "position_vs_pitch", position_png)):
            parts.append(f"<img alt='{alt}' class='plot' data-series='{json.dumps(series[key])}' "
                         f"src='{_png_data_uri(png)}'>")
        parts.append("<table><tr><th>rule</th><th>severity</th><th>views</th><th>prim</th><th>value</th>"
                     "<th>threshold</th><th>message</th></tr>")
        for f in r["findings"]:
            value = "" if f["value"] is None else f"{f['value']:.4g}"
            threshold = "" if f["threshold"] is None else f"{f['threshold']:.4g}"
            parts.append(f"<tr class='{f['severity']}'><td>{f['rule']}</td><td>{f['severity']}</td>"
                         f"<td>{html.escape(', '.join(f['views']))}</td><td>{html.escape(f['prim'])}</td>"
                         f"<td>{value}</td><td>{threshold}</td><td>{html.escape(f['message'])}</td></tr>")
        parts.append("</table>")
    parts.append(json_script(report, "report"))
    parts.append("</body></html>")
    return "\n".join(parts)


def write_html_report(path: str, results: list[dict], report: dict) -> None:
    from .files import write_text_atomic

    write_text_atomic(path, html_report(results, report))
