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
import struct
import time
import zlib
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence
from urllib.parse import quote

import numpy as np

from ..files import write_text

__all__ = ["panels_svg", "class_colors", "report_html", "write_report", "previous_pictures"]

CUSTOM_COLOR = (0.62, 0.62, 0.62)
_TILT = np.radians(30.0)


def class_colors(n: int) -> np.ndarray:
    """(n, 3) float RGB in [0, 1]: the class colours of the .3dm output's layers
    (:func:`equiclass.io.rhino.class_colors`), so the picture matches the model."""
    from ..io.rhino import class_colors as rgba  # rhino3dm: loaded when a picture is drawn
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


def panels_svg(results: Sequence, size: int = 240, max_vector_faces: int = 12000) -> str:
    """SVG picture of the panels of one file.

    results : list of (name, Result); every result is drawn in one view, its faces coloured by
              class as in the .3dm output (each object's classes from the first colour on),
              one-off panels grey; triangles and polygon panels (faces padded with -1)
    size    : the longer side of the picture in px
    max_vector_faces : above this many faces the panels are drawn as a PNG inside the SVG (the
              picture stays a few tens of kB however large the mesh)
    Returns the SVG document as a string ("" when there is nothing to draw).
    """
    Vs, Fs, cols = [], [], []
    offset = 0
    for _, r in results:
        V = np.asarray(r.vertices, float)
        F = np.asarray(r.faces, np.int64)
        if F.ndim != 2 or not len(F):
            continue
        lab = np.asarray(r.labels, np.int64)
        k = max(len(r.classes), int(lab.max()) + 1 if len(lab) else 0)
        custom = np.array([bool(getattr(c, "custom", False)) for c in r.classes] +
                          [False] * (k - len(r.classes)), bool)
        col = class_colors(k)[lab]
        col[custom[lab]] = CUSTOM_COLOR
        Vs.append(V)
        Fs.append(np.where(F >= 0, F + offset, -1))
        cols.append(col)
        offset += len(V)
    if not Fs:
        return ""
    width = max(f.shape[1] for f in Fs)
    F = np.concatenate([np.pad(f, ((0, 0), (0, width - f.shape[1])), constant_values=-1)
                        for f in Fs])
    V, col = np.concatenate(Vs), np.concatenate(cols)
    valid = F >= 0
    Fz = np.where(valid, F, F[:, :1])          # padding repeats the first corner
    tri = Fz[:, :3]
    right, up, toward = _view(V, tri)
    x, y, depth = V @ right, -(V @ up), V @ toward
    x0, x1, y0, y1 = x.min(), x.max(), y.min(), y.max()
    span = max(x1 - x0, y1 - y0) or 1.0
    s = (size - 8) / span
    w, h = int(np.ceil((x1 - x0) * s)) + 8, int(np.ceil((y1 - y0) * s)) + 8
    px, py = (x - x0) * s + 4, (y - y0) * s + 4
    n = np.cross(V[tri[:, 1]] - V[tri[:, 0]], V[tri[:, 2]] - V[tri[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    shade = 0.55 + 0.45 * np.abs(n @ toward)
    rgb = np.clip(np.rint(col * shade[:, None] * 255), 0, 255).astype(np.uint8)
    d = (depth[Fz] * valid).sum(axis=1) / valid.sum(axis=1)
    order = np.argsort(d, kind="stable")  # far faces first (painter)
    head = (f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" '
            f'viewBox="0 0 {w} {h}">')
    if len(F) > max_vector_faces:
        png = _raster_png(px, py, Fz[order], valid[order], rgb[order], w, h)
        return (head + f'<image width="{w}" height="{h}" href="data:image/png;base64,'
                f'{base64.b64encode(png).decode("ascii")}"/></svg>')
    edge = np.hypot(px[tri[:, 1]] - px[tri[:, 0]], py[tri[:, 1]] - py[tri[:, 0]])
    mean_edge = float(edge.mean())
    stroke = (f' stroke="#ffffff" stroke-width="{min(0.6, 0.08 * mean_edge):.2f}" '
              'stroke-linejoin="round"') if mean_edge > 3 else ""
    parts = [head, f"<g{stroke}>"]
    for i in order:
        corners = F[i][valid[i]]
        path = "L".join(f"{px[v]:.1f} {py[v]:.1f}" for v in corners)
        r_, g_, b_ = rgb[i]
        parts.append(f'<path d="M{path}Z" fill="#{r_:02x}{g_:02x}{b_:02x}"/>')
    parts.append("</g></svg>")
    return "".join(parts)


def _raster_png(px, py, F, valid, rgb, w: int, h: int, ss: int = 2) -> bytes:
    """Fill the polygons (painter's order: later ones cover earlier ones) into a white RGB
    image, supersampled ``ss`` x ``ss`` and averaged; returns PNG bytes."""
    W, H = w * ss, h * ss
    img = np.full((H, W, 3), 255, np.uint8)
    X, Y = px * ss, py * ss
    k = F.shape[1]
    tris, colors = [], []
    for j in range(1, k - 1):  # fan triangles (0, j, j+1) of every polygon with that corner
        keep = valid[:, j + 1]
        tris.append(np.column_stack([F[keep, 0], F[keep, j], F[keep, j + 1]]))
        colors.append((np.nonzero(keep)[0], rgb[keep]))
    # one painter's order over all fan triangles: by their polygon's rank
    rank = np.concatenate([c[0] for c in colors])
    T = np.concatenate(tris)[np.argsort(rank, kind="stable")]
    C = np.concatenate([c[1] for c in colors])[np.argsort(rank, kind="stable")]
    ax, ay = X[T[:, 0]], Y[T[:, 0]]
    bx, by = X[T[:, 1]], Y[T[:, 1]]
    cx, cy = X[T[:, 2]], Y[T[:, 2]]
    xmin = np.clip(np.floor(np.minimum(np.minimum(ax, bx), cx)), 0, W - 1).astype(int)
    xmax = np.clip(np.ceil(np.maximum(np.maximum(ax, bx), cx)), 0, W - 1).astype(int)
    ymin = np.clip(np.floor(np.minimum(np.minimum(ay, by), cy)), 0, H - 1).astype(int)
    ymax = np.clip(np.ceil(np.maximum(np.maximum(ay, by), cy)), 0, H - 1).astype(int)
    area = (bx - ax) * (cy - ay) - (cx - ax) * (by - ay)
    sign = np.sign(area)
    box = np.maximum(xmax - xmin, ymax - ymin) + 1
    lo = 0
    while lo < len(T):
        # a batch in painter's order: up to 4096 small triangles, or one big triangle alone
        if box[lo] > 16:
            hi = lo + 1
        else:
            hi = lo + 1
            while hi < len(T) and hi - lo < 4096 and box[hi] <= 16:
                hi += 1
        sl = slice(lo, hi)
        nb = int(box[sl].max())
        gx = xmin[sl, None, None] + np.arange(nb)[None, None, :]
        gy = ymin[sl, None, None] + np.arange(nb)[None, :, None]
        sx, sy = gx + 0.5, gy + 0.5
        g = sign[sl, None, None]

        def edge(px_, py_, qx, qy):
            return ((px_[sl, None, None] - sx) * (qy[sl, None, None] - sy) -
                    (qx[sl, None, None] - sx) * (py_[sl, None, None] - sy)) * g
        inside = (edge(bx, by, cx, cy) >= 0) & (edge(cx, cy, ax, ay) >= 0) & \
            (edge(ax, ay, bx, by) >= 0) & (gx <= xmax[sl, None, None]) & \
            (gy <= ymax[sl, None, None]) & (g != 0)
        t, yy, xx = np.nonzero(inside)
        # a pixel written twice keeps the last write: the nearest triangle of the batch
        img[gy[t, yy, 0], gx[t, 0, xx]] = C[lo + t]
        lo = hi
    small = img.reshape(h, ss, w, ss, 3).mean(axis=(1, 3)).astype(np.uint8)
    return _png(small)


def _png(rgb: np.ndarray) -> bytes:
    """(h, w, 3) uint8 -> PNG bytes (stdlib zlib; filter 0 on every row)."""
    h, w, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[i].tobytes() for i in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data +
                struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)) +
            chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))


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


def fmt_num(x: Any, digits: int = 4) -> str:
    """A summary cell: floats to ``digits`` significant digits, empty for none."""
    if x is None or x == "":
        return ""
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def _deg(x: Any) -> str:
    return f"{x:.2f}°" if isinstance(x, (int, float)) else ""


def _with_pct(value: Any, pct: Any) -> str:
    s = fmt_num(value)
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
            f'<td class="num">{fmt_num(r.get("classes"))}</td>',
            f'<td class="num">{fmt_num(r.get("custom"))}</td>',
            f'<td class="num">{_with_pct(r.get("max_gap"), r.get("max_gap_percent"))}</td>',
            f'<td class="num">{_with_pct(r.get("deviation"), r.get("deviation_percent"))}</td>',
            f'<td class="num">{_deg(r.get("normal_change"))}</td>',
            f'<td class="num">{fmt_num(r.get("seconds"), 3)}</td>',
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
