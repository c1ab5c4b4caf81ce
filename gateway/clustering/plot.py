"""Cluster maps as PNG: ellipses at the χ²₂(p) bound, main clusters red, outliers black (Figs. 4.4–4.8)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from gateway.clustering.arsca import Arsca


def plot_clusters(arsca: Arsca, path: str | Path, title: str = "", truth: list[tuple[float, float]] | None = None,
                  ax=None):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse

    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(7, 6))
    k = math.sqrt(arsca.cfg.bound)
    lat0 = arsca._ref_lat or 0.0
    kx = 6_378_137.0 * math.pi / 180 * math.cos(math.radians(lat0))
    ky = 6_378_137.0 * math.pi / 180
    xs, ys = [], []
    clusters = arsca.snapshot()
    lon0 = float(np.mean([c.v[0] for c in clusters])) if clusters else 0.0
    lat0m = float(np.mean([c.v[1] for c in clusters])) if clusters else 0.0
    for c in clusters:
        cov = np.array(arsca.covariance_deg2(c)) * np.array([[kx * kx, kx * ky], [kx * ky, ky * ky]])
        vals, vecs = np.linalg.eigh(cov)
        vals = np.clip(vals, 1e-12, None)
        ang = math.degrees(math.atan2(vecs[1, 1], vecs[0, 1]))
        x, y = (c.v[0] - lon0) * kx, (c.v[1] - lat0m) * ky
        xs.append(x); ys.append(y)
        color = "red" if c.kind == "m" else "black"
        ax.add_patch(Ellipse((x, y), 2 * k * math.sqrt(vals[1]), 2 * k * math.sqrt(vals[0]), angle=ang,
                             fill=False, color=color, lw=1.2))
        ax.plot(x, y, "+", color=color, ms=4)
    if truth:
        for lon, lat in truth:
            ax.plot((lon - lon0) * kx, (lat - lat0m) * ky, "x", color="C0", ms=5)
    if xs:
        ax.set_xlim(min(xs) - 60, max(xs) + 60)
        ax.set_ylim(min(ys) - 60, max(ys) + 60)
    ax.set_aspect("equal")
    ax.set_xlabel("east of the map centre (m)")
    ax.set_ylabel("north of the map centre (m)")
    ax.set_title(title or "ARSCA clusters (red: main, black: outlier)")
    if own:
        fig.tight_layout()
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(p, dpi=110)
        plt.close(fig)
        return p
    return ax
