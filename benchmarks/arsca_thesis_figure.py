"""Figure of the thesis §4.4 reproduction (faithful ARSCA): clusters at the end of days 1, 5, 10, 15,
main clusters red, outliers black, true anomalies as blue crosses (like Figs. 4.4, 4.6–4.8).

Run: python benchmarks/arsca_thesis_figure.py [--out docs/figures/arsca-thesis-4-4.png] [--robust]
"""
from __future__ import annotations

import argparse
import copy
import json

from gateway.cluster_cli import run_cluster
from gateway.clustering.arsca import ArscaConfig
from gateway.clustering.plot import plot_clusters
from replay.sim.report_streams import DAY, T0, thesis_4_4


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="docs/figures/arsca-thesis-4-4.png")
    ap.add_argument("--robust", action="store_true", help="the default algorithm instead of the faithful one")
    args = ap.parse_args()
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    reps, anomalies, _ = thesis_4_4(0)
    cfg = ArscaConfig(mode="robust" if args.robust else "faithful")
    fig, axes = plt.subplots(2, 2, figsize=(12, 10))
    for ax, day in zip(axes.ravel(), (1, 5, 10, 15)):
        upto = [json.dumps(r) for r in reps if r["time"] < T0 + day * DAY]
        run = run_cluster(upto, cfg)
        truth = [(a.lon, a.lat) for a in anomalies if a.first_day <= day <= a.last_day]
        plot_clusters(run.arsca, None, title=f"end of day {day}", truth=truth, ax=ax)
    fig.suptitle(f"ARSCA, thesis §4.4 scenario ({cfg.mode}): red main, black outlier, blue x true anomaly")
    fig.tight_layout()
    from pathlib import Path
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=90)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
