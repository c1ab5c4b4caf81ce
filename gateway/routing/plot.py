"""PNG of a road network with planned routes (like thesis Figs. 6.13, 7.10–7.12)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

COLOURS = {"fastest": "#1f77b4", "balanced": "#9467bd", "safe": "#2ca02c", "comfortable": "#ff7f0e",
           "custom": "#d62728"}


def plot_routes(path: str | Path, net, routes: dict, title: str = "", colour_by_risk: bool = True) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    g = net.graph
    lines = [np.column_stack([geo[:, 1], geo[:, 0]]) for geo in g.geometry]
    fig, ax = plt.subplots(figsize=(10, 8), dpi=120)
    if colour_by_risk:
        rpm = net.risk / np.maximum(g.length_m, 1.0) * 1000.0          # RRI per km
        lc = LineCollection(lines, array=np.log10(np.maximum(rpm, 1e-3)), cmap="Greys", linewidths=0.6, alpha=0.7)
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, shrink=0.6, label="log10 RRI per km (6.2)")
    else:
        ax.add_collection(LineCollection(lines, colors="#bbbbbb", linewidths=0.6))
    lat0 = float(np.mean(g.lat))
    for k, (name, r) in enumerate(routes.items()):
        pts = np.vstack([g.geometry[e] for e in r.edges]) if r.edges else np.zeros((0, 2))
        off = (k - (len(routes) - 1) / 2) * 2.5e-5
        ax.plot(pts[:, 1] + off, pts[:, 0] + off, color=COLOURS.get(name, f"C{k}"), lw=2.4, alpha=0.9,
                label=f"{name}: {r.totals['time'] / 60:.1f} min, RRI {r.totals['risk']:.2f}, "
                      f"RAC {r.totals['anomaly']:.0f}, IIC {r.totals['turn']:.0f}")
    if routes:
        r0 = next(iter(routes.values()))
        s, d = r0.nodes[0], r0.nodes[-1]
        ax.plot(g.lon[s], g.lat[s], "k^", ms=9, label="start")
        ax.plot(g.lon[d], g.lat[d], "ks", ms=8, label="destination")
    ax.set_aspect(1.0 / np.cos(np.radians(lat0)))
    ax.autoscale()
    allpts = [g.geometry[e] for r in routes.values() for e in r.edges]
    if allpts:
        P = np.vstack(allpts)
        (la0, lo0), (la1, lo1) = P.min(axis=0), P.max(axis=0)
        m = 0.25 * max(la1 - la0, (lo1 - lo0) * np.cos(np.radians(lat0)), 0.002)
        ax.set_xlim(lo0 - m / np.cos(np.radians(lat0)), lo1 + m / np.cos(np.radians(lat0)))
        ax.set_ylim(la0 - m, la1 + m)
    ax.set_xlabel("longitude"); ax.set_ylabel("latitude")
    ax.set_title(title or "routes by profile (Remark 6.2); map © OpenStreetMap contributors")
    ax.legend(loc="lower left", fontsize=7)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out
