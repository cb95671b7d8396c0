"""``--preview PNG``: the faces coloured by class, and the convergence plot (matplotlib, optional)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..files import atomic_write


def draw_preview(result, path: Path, title: str = "") -> Path:
    """Write a PNG: left, the optimized mesh with one colour per class; right, max gap per
    iteration against the tolerance, with the class count."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    V, F, lab = np.asarray(result.vertices), np.asarray(result.faces), np.asarray(result.labels)
    k = max(1, len(result.classes))
    cmap = plt.get_cmap("tab20" if k <= 20 else "hsv")
    colors = cmap((lab % 20) / 20.0 if k <= 20 else lab / k)
    fig = plt.figure(figsize=(12, 5.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    polys = [V[f[:n]] for f, n in zip(F, result.sides)] if result.is_polygonal \
        else V[F]   # polygon panels: faces of variable length
    ax.add_collection3d(Poly3DCollection(polys, facecolors=colors, edgecolors=(0, 0, 0, 0.25),
                                         linewidths=0.2))
    flipped = getattr(result, "flipped", None)
    if flipped is not None and len(flipped):   # the edges added by flips, in red
        from mpl_toolkits.mplot3d.art3d import Line3DCollection
        added = np.asarray(flipped, np.int64).reshape(-1, 2, 2)[:, 1]
        ax.computed_zorder = False   # drawn over the faces, not sorted among them
        ax.add_collection3d(Line3DCollection(V[added], colors="red", linewidths=1.6, zorder=10))
    lo, hi = V.min(0), V.max(0)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_axis_off()
    s = result.stats
    ax.set_title(f"{title}  {s['faces']} faces -> {s['classes']} classes"
                 + (f", {s['flips']} edges flipped (red)" if s.get("flips") else ""))
    ax2 = fig.add_subplot(1, 2, 2)
    h = np.asarray(s.get("history") or [[0, k, s["max_gap"]]], float)
    pct = 100.0 / s["bbox_diagonal"]
    # the passes of the schedule (climb, restart, merge...) as shaded spans, and the kept state:
    # the history concatenates every pass, the result is the marked point
    shades = ("#dde8f5", "#f5e8dd", "#e2f2dd", "#eeeeee")
    for i, p in enumerate(s.get("passes") or []):
        if p.get("iterations", 0) <= 0:
            continue
        x0, x1 = p["first_iteration"] - 0.5, p["last_iteration"] + 0.5
        ax2.axvspan(x0, x1, color=shades[i % len(shades)], alpha=0.8, lw=0)
        ax2.text((x0 + x1) / 2, 0.98, p["pass"], transform=ax2.get_xaxis_transform(),
                 ha="center", va="top", fontsize=8, color="0.3")
    ax2.semilogy(h[:, 0], h[:, 2] * pct, label="max panel gap")
    kept = s.get("kept") or {}
    rows = h[h[:, 0] == kept.get("iteration", -1)] if len(h) else h
    if len(rows):
        ax2.plot(rows[-1, 0], rows[-1, 2] * pct, marker="*", ms=14, color="tab:red", ls="none",
                 label=f"kept ({kept.get('pass', '?')}, {int(rows[-1, 1])} classes)")
    ax2.axhline(s["tolerance"] * pct, color="k", ls="--", lw=1, label="tolerance")
    ax2.set_xlabel("iteration")
    ax2.set_ylabel("% of bounding-box diagonal")
    ax3 = ax2.twinx()
    ax3.step(h[:, 0], h[:, 1], where="post", color="tab:orange", alpha=0.6, label="classes")
    ax3.set_ylabel("classes")
    ax2.legend(loc="lower left", fontsize=8)
    ax2.set_title(f"certified max gap {s['max_gap_percent']:.4f}%  "
                  f"({'converged' if s['converged'] else 'NOT converged'})")
    fig.tight_layout()

    def write(tmp):
        fig.savefig(tmp, format="png", dpi=110)
    try:
        return atomic_write(Path(path), write)
    finally:
        plt.close(fig)
