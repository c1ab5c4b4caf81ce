"""Estimator traces as PNG (like thesis Figs. 3.4–3.9 and 3.13): matplotlib, no display needed."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_traces(path: str | Path, traces: dict[str, np.ndarray], reports: list, truth: dict | None = None,
                title: str = "", warmup_s: float = 0.0) -> Path:
    """Estimated road velocity inputs v̂₁/v̂₂ and states over time, with detections marked.  With
    ``warmup_s`` (``runtime.warmup_s``) the start's warm-up is shaded: the estimator settles there
    (``estimator.settle_s``) and detection does not run, so its traces are stand-ins."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = traces["t"]
    t0 = t[0]
    w = traces["w"]
    x = traces["x"]
    fig, axes = plt.subplots(3, 1, figsize=(12, 8), sharex=True)
    ax = axes[0]
    ax.plot(t - t0, w[:, 0], lw=0.8, label="v̂₁ (left)")
    if truth is not None:
        tt = truth["t"] - t0
        ax.plot(tt, truth["v1"], lw=0.6, alpha=0.7, label="v₁ true (hub)")
    ax.set_ylabel("left road velocity (m/s)")
    ax.legend(loc="upper right", fontsize=8)
    ax = axes[1]
    ax.plot(t - t0, w[:, 1], lw=0.8, color="C1", label="v̂₂ (right)")
    if truth is not None:
        ax.plot(truth["t"] - t0, truth["v2"], lw=0.6, alpha=0.7, color="C3", label="v₂ true (hub)")
    ax.set_ylabel("right road velocity (m/s)")
    ax.legend(loc="upper right", fontsize=8)
    for r in reports:
        for a in axes[:2]:
            a.axvline(r.time - t0, color="k", lw=0.5, alpha=0.5)
        axes[0].annotate(r.label.replace("_pothole", ""), (r.time - t0, axes[0].get_ylim()[1] * 0.85),
                         fontsize=6, rotation=90)
    ax = axes[2]
    ax.plot(t - t0, x[:, 0] * 100, lw=0.8, label="q̂₁ (cm)")
    ax.plot(t - t0, x[:, 1] * 100, lw=0.8, label="q̂₂ (cm)")
    ax.plot(t - t0, x[:, 2] * 10, lw=0.8, label="ż̂ (dm/s)")
    ax.plot(t - t0, x[:, 3] * 10, lw=0.8, label="θ̇̂ (×10 rad/s)")
    if truth is not None:
        ax.plot(truth["t"] - t0, truth["q1"] * 100, lw=0.5, ls="--", color="C0", alpha=0.6)
        ax.plot(truth["t"] - t0, truth["q2"] * 100, lw=0.5, ls="--", color="C1", alpha=0.6)
    ax.set_ylabel("states")
    ax.set_xlabel("time (s)")
    active = np.flatnonzero(np.isfinite(w[:, 0]))
    if warmup_s > 0 and len(active):
        start = t[active[0]] - t0
        for a in axes:
            a.axvspan(start, start + warmup_s, color="0.85", alpha=0.6, lw=0, zorder=0)
        axes[2].annotate("warm-up: the estimator settles", (start, axes[2].get_ylim()[0]), fontsize=6,
                         va="bottom")
    ax.legend(loc="upper right", fontsize=8, ncol=4)
    fig.suptitle(title or "JDP estimator and input observer")
    fig.tight_layout()
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def plot_recall_by_speed(path: str | Path, matched: list[tuple[str, float, bool]],
                         edges: tuple[float, ...] = (0.0, 8.0, 12.0, 16.0, 20.0, 30.0), title: str = "") -> None:
    """Recall of each anomaly kind by speed band, from ``(kind, speed, found)`` triples."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = sorted({k for k, _, _ in matched})
    fig, ax = plt.subplots(figsize=(8, 4.5))
    mids = [0.5 * (a + b) for a, b in zip(edges, edges[1:])]
    for kind in kinds:
        rec, xs, ns = [], [], []
        for (a, b), m in zip(zip(edges, edges[1:]), mids):
            hits = [f for k, v, f in matched if k == kind and a <= v < b]
            if hits:
                rec.append(sum(hits) / len(hits)); xs.append(m); ns.append(len(hits))
        ax.plot(xs, rec, marker="o", label=kind)
        for x, r, n in zip(xs, rec, ns):
            ax.annotate(str(n), (x, r), textcoords="offset points", xytext=(0, 4), fontsize=6, ha="center")
    ax.set_xlabel("speed at the anomaly (m/s)")
    ax.set_ylabel("recall (labels on points: anomalies in the band)")
    ax.set_ylim(-0.05, 1.1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
    ax.set_title(title or "Detection recall by anomaly kind and speed")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
