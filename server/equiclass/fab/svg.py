"""An SVG preview of each sheet: border, parts coloured by class, labels and the "A" marks."""
from __future__ import annotations

import colorsys
from xml.sax.saxutils import escape

from .labels import text_spots
from .layout import Layout


def class_colour(class_id: int, mirrored: bool = False) -> str:
    h = (class_id * 0.61803398875) % 1.0
    r, g, b = colorsys.hls_to_rgb(h, 0.78 if not mirrored else 0.68, 0.55)
    return f"#{int(r * 255):02x}{int(g * 255):02x}{int(b * 255):02x}"


def sheet_svg(layout: Layout, index: int, max_px: int = 1000) -> str:
    s = layout.sheets[index]
    W, H = s.width, s.height
    scale = max_px / max(W, H)
    line = max(W, H) / 1500.0

    def pt(x, y):
        return f"{x:.4f},{H - y:.4f}"        # SVG's y axis points down

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{W * scale:.0f}" height="{H * scale:.0f}" '
           f'viewBox="0 0 {W:.6g} {H:.6g}">',
           f'<title>{escape(s.name)}: {len(s.parts)} parts, yield {100 * s.yield_:.1f}% '
           f'({escape(layout.units)})</title>',
           f'<rect x="0" y="0" width="{W:.6g}" height="{H:.6g}" fill="#f4f4f0" stroke="#555" '
           f'stroke-width="{2 * line:.4g}"/>']
    if layout.margin > 0:
        out.append(f'<rect x="{layout.margin:.6g}" y="{layout.margin:.6g}" width="{W - 2 * layout.margin:.6g}" '
                   f'height="{H - 2 * layout.margin:.6g}" fill="none" stroke="#aaa" '
                   f'stroke-dasharray="{8 * line:.4g}" stroke-width="{line:.4g}"/>')
    parts = [layout.parts[i] for i in s.parts]
    for p in parts:
        pts = " ".join(pt(x, y) for x, y in p.outline.tolist())
        out.append(f'<polygon points="{pts}" fill="{class_colour(p.class_id, p.mirrored)}" stroke="#c00" '
                   f'stroke-width="{line:.4g}"><title>{escape(p.label)} (face {p.face}'
                   f'{", mirrored" if p.mirrored else ""})</title></polygon>')
    for p, (height, cx, cy, mark_height, mx, my) in zip(parts, text_spots(parts)):
        out.append(f'<text x="{cx:.4f}" y="{H - cy:.4f}" font-size="{height:.4g}" '
                   f'font-family="sans-serif" text-anchor="middle" dominant-baseline="middle">'
                   f'{escape(p.label)}</text>')
        out.append(f'<text x="{mx:.4f}" y="{H - my:.4f}" font-size="{mark_height:.4g}" '
                   f'font-family="sans-serif" font-weight="bold" fill="#00c" text-anchor="middle" '
                   f'dominant-baseline="middle">A</text>')
    out.append("</svg>")
    return "\n".join(out) + "\n"
