"""The batch report: ``OUT/report.html``, one row per file with a picture of its panels.

The page is a single self-contained file: every picture is an SVG embedded as a ``data:`` URI, the
style sheet is inline, nothing is fetched (it opens offline in any browser, from any folder, and
survives being mailed).  Links to the outputs are relative to the report.

``panels_svg(results)`` draws the results of one file (a list of (name, Result)): each face
filled with its class colour (one-off panels grey), shaded by its normal so the shape reads, seen
along the surface's smallest principal axis tilted by 30 degrees.  It runs where the file was
computed (a worker process or a cluster worker) and returns a string.  A resumed batch takes the
pictures of the files it skips from the previous report (:func:`previous_pictures`).
"""
from __future__ import annotations

import base64
import html
import re
import time
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence
from urllib.parse import quote

import numpy as np

from .meshfile import write_text

__all__ = ["panels_svg", "class_colors", "report_html", "write_report", "previous_pictures"]

CUSTOM_COLOR = (0.62, 0.62, 0.62)
_TILT = np.radians(30.0)


def class_colors(n: int) -> np.ndarray:
    """(n, 3) float RGB in [0, 1]: the class colours of the .3dm output's layers
    (:func:`equiclass.io.rhino.class_colors`), so the picture matches the model."""
    from .rhino import class_colors as rgba
    return np.array([c[:3] for c in rgba(n)], float).reshape(-1, 3) / 255.0


def _view(V: np.ndarray, F: np.ndarray) -> tuple:
    """(right, up, toward_viewer) unit vectors: principal axes of the vertices, looking at the
    side most faces point to, tilted about the longest axis."""
    c = V.mean(axis=0)
    _, _, vt = np.linalg.svd(V - c, full_matrices=False)
    e1, e2 = vt[0], vt[1]
    e3 = np.cross(e1, e2)
    if len(F):
        n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]).sum(axis=0)
        if float(n @ e3) < 0:
            e2, e3 = -e2, -e3
    toward = np.cos(_TILT) * e3 - np.sin(_TILT) * e2
    up = np.cos(_TILT) * e2 + np.sin(_TILT) * e3
    return e1, up, toward


def panels_svg(results: Sequence, size: int = 240) -> str:
    """SVG picture of the panels of one file.

    results : list of (name, Result); every result is drawn in one view, its faces coloured by
              class as in the .3dm output (each object's classes from the first colour on),
              one-off panels grey
    size    : the longer side of the picture in px
    Returns the SVG document as a string ("" when there is nothing to draw).
    """
    Vs, Fs, cols = [], [], []
    offset = 0
    for _, r in results:
        V = np.asarray(r.vertices, float)
        F = np.asarray(r.faces, np.int64)
        if not len(F):
            continue
        lab = np.asarray(r.labels, np.int64)
        k = max(len(r.classes), int(lab.max()) + 1 if len(lab) else 0)
        custom = np.array([bool(getattr(c, "custom", False)) for c in r.classes] +
                          [False] * (k - len(r.classes)), bool)
        pal = class_colors(k)
        col = pal[lab]
        col[custom[lab]] = CUSTOM_COLOR
        Vs.append(V)
        Fs.append(F + offset)
        cols.append(col)
        offset += len(V)
    if not Fs:
        return ""
    V, F, col = np.concatenate(Vs), np.concatenate(Fs), np.concatenate(cols)
    right, up, toward = _view(V, F)
    x, y, depth = V @ right, -(V @ up), V @ toward
    x0, x1, y0, y1 = x.min(), x.max(), y.min(), y.max()
    span = max(x1 - x0, y1 - y0) or 1.0
    s = (size - 8) / span
    w, h = int(np.ceil((x1 - x0) * s)) + 8, int(np.ceil((y1 - y0) * s)) + 8
    px, py = (x - x0) * s + 4, (y - y0) * s + 4
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    shade = 0.55 + 0.45 * np.abs(n @ toward)
    rgb = np.clip(np.rint(col * shade[:, None] * 255), 0, 255).astype(int)
    order = np.argsort(depth[F].mean(axis=1), kind="stable")  # far faces first (painter)
    edge = np.linalg.norm(np.column_stack([px[F[:, 1]] - px[F[:, 0]],
                                           py[F[:, 1]] - py[F[:, 0]]]), axis=1)
    mean_edge = float(edge.mean()) if len(edge) else 0.0
    stroke = (f' stroke="#ffffff" stroke-width="{min(0.6, 0.08 * mean_edge):.2f}" '
              'stroke-linejoin="round"') if mean_edge > 3 else ""
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" '
             f'viewBox="0 0 {w} {h}"><g{stroke}>']
    for i in order:
        a, b, c = F[i]
        r_, g_, b_ = rgb[i]
        parts.append(f'<path d="M{px[a]:.1f} {py[a]:.1f}L{px[b]:.1f} {py[b]:.1f}L{px[c]:.1f} '
                     f'{py[c]:.1f}Z" fill="#{r_:02x}{g_:02x}{b_:02x}"/>')
    parts.append("</g></svg>")
    return "".join(parts)


_IMG_RE = re.compile(r'<img data-output="([^"]*)" alt="[^"]*" src="data:image/svg\+xml;base64,'
                     r'([A-Za-z0-9+/=]*)">')


def previous_pictures(outdir: Any) -> dict:
    """The pictures of an existing ``outdir/report.html``: {output (relative path): SVG text}
    ({} when there is no readable report)."""
    try:
        text = (Path(outdir) / "report.html").read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return {}
    out = {}
    for m in _IMG_RE.finditer(text):
        try:
            out[html.unescape(m.group(1))] = base64.b64decode(m.group(2)).decode("utf-8")
        except (ValueError, UnicodeDecodeError):
            pass
    return out


# ---------------------------------------------------------------------------------------------
# the page

_CSS = """
body{font:14px/1.4 system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:24px;color:#222}
h1{font-size:20px;margin:0 0 4px}
p.meta{color:#555;margin:0 0 16px}
table{border-collapse:collapse}
th,td{border-bottom:1px solid #ddd;padding:6px 10px;text-align:left;vertical-align:middle}
th{background:#f4f4f4;position:sticky;top:0}
td.num{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
td.pic img{display:block;max-width:240px;max-height:240px}
td.pic .none{color:#999;font-size:12px}
.ok{color:#17702d}.not-converged{color:#a35d00}.failed{color:#b3261e}.skipped{color:#555}
.reason{display:block;color:#555;font-size:12px;max-width:360px}
"""


def _num(x: Any, digits: int = 4) -> str:
    if x is None or x == "":
        return ""
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def _deg(x: Any) -> str:
    return f"{x:.2f}°" if isinstance(x, (int, float)) else ""


def _with_pct(value: Any, pct: Any) -> str:
    s = _num(value)
    if s and isinstance(pct, (int, float)):
        s += f" ({pct:.3g} %)"
    return s


def _img(svg: str, output: str, alt: str) -> str:
    uri = "data:image/svg+xml;base64," + base64.b64encode(svg.encode("utf-8")).decode("ascii")
    return f'<img data-output="{html.escape(output)}" alt="{html.escape(alt)}" src="{uri}">'


def report_html(rows: Sequence[Mapping], pictures: Mapping[str, str], *, title: str = "",
                options: Optional[Mapping] = None, complete: bool = True) -> str:
    """The report page as a string.

    rows     : the batch summary rows (``file``, ``status``, ``reason``, ``classes``, ``custom``,
               ``max_gap``, ``deviation``, ``normal_change``, ``seconds``, ``outputs``...)
    pictures : SVG text per row ``output`` (rows without one show "no picture")
    """
    counts: dict = {}
    for r in rows:
        counts[r.get("status", "")] = counts.get(r.get("status", ""), 0) + 1
    summary = ", ".join(f"{v} {k}" for k, v in sorted(counts.items()))
    opts = ", ".join(f"{k}={v}" for k, v in sorted((options or {}).items())
                     if v is not None and k in ("tolerance", "tolerance_abs", "max_classes",
                                                "time_limit", "max_deviation",
                                                "max_deviation_abs", "oriented", "max_custom"))
    head = ["picture", "file", "status", "classes", "custom panels", "max gap", "deviation",
            "normal change", "seconds", "outputs"]
    out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
           f"<title>{html.escape(title or 'equiclass batch report')}</title>",
           f"<style>{_CSS}</style></head><body>",
           f"<h1>{html.escape(title or 'equiclass batch report')}</h1>",
           f'<p class="meta">{len(rows)} files: {html.escape(summary)}'
           + ("" if complete else " (incomplete: the batch was interrupted)")
           + (f"<br>options: {html.escape(opts)}" if opts else "")
           + f"<br>written {time.strftime('%Y-%m-%d %H:%M:%S')}; gaps and deviations in model "
             "units (% of the bounding-box diagonal), normal change in degrees</p>",
           "<table><thead><tr>" + "".join(f"<th>{h}</th>" for h in head) + "</tr></thead><tbody>"]
    for r in rows:
        status = str(r.get("status", ""))
        svg = pictures.get(str(r["output"])) if r.get("output") and status != "failed" else None
        pic = _img(svg, str(r["output"]), f"panels of {r.get('file', '')} coloured by class") \
            if svg else \
            '<span class="none">no picture</span>'
        reason = r.get("reason") or ""
        links = []
        for o in r.get("outputs") or ([r["output"]] if r.get("output") and
                                      status != "failed" else []):
            links.append(f'<a href="{html.escape(quote(str(o)))}">{html.escape(str(o))}</a>')
        cells = [
            f'<td class="pic">{pic}</td>',
            f"<td>{html.escape(str(r.get('file', '')))}</td>",
            f'<td class="{html.escape(status.replace(" ", "-"))}">{html.escape(status)}'
            + (f'<span class="reason">{html.escape(str(reason))}</span>' if reason else "")
            + "</td>",
            f'<td class="num">{_num(r.get("classes"))}</td>',
            f'<td class="num">{_num(r.get("custom"))}</td>',
            f'<td class="num">{_with_pct(r.get("max_gap"), r.get("max_gap_percent"))}</td>',
            f'<td class="num">{_with_pct(r.get("deviation"), r.get("deviation_percent"))}</td>',
            f'<td class="num">{_deg(r.get("normal_change"))}</td>',
            f'<td class="num">{_num(r.get("seconds"), 3)}</td>',
            "<td>" + "<br>".join(links) + "</td>",
        ]
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</tbody></table></body></html>")
    return "\n".join(out)


def write_report(outdir: Any, rows: Sequence[Mapping], pictures: Mapping[str, str], *,
                 options: Optional[Mapping] = None, complete: bool = True,
                 title: str = "") -> Path:
    """Write ``outdir/report.html`` atomically (see :func:`report_html`).  Returns the path."""
    out = Path(outdir)
    text = report_html(rows, pictures, title=title or f"equiclass batch: {out.resolve().name}",
                       options=options, complete=complete)
    return write_text(out / "report.html", text)
