"""How many of the true anomalies the learned decision is ever asked about: candidate coverage of a trainer's cache.

The learned decision (``onboard/detection/window.py``) judges only candidates: peaks of
max(|v̂₁|, |v̂₂|) at or above ``c0``·th₂(v), the largest within ±``peak_m``.  An anomaly with no
candidate where the trainer would call one positive (its front-axle odometer 2.5 m before to 1 m
after the candidate) is lost whatever the decision does.  This reads a ``v2c2v sim train-detector
--cache FILE`` run (nothing is simulated again) and prints that coverage by kind of anomaly and by
road class and plant (the trainer's drive k has the plant off for odd k; its road class is the
cache's, or "ABC"[k mod 3] for caches written before it was kept),
with the candidates per drive.

Figures (the default car's 200-drive recipe, c0 0.45 and 0.3) are in ``docs/estimation.md``
("Candidates").

Run: python benchmarks/candidate_coverage.py CACHE [CACHE ...]
"""
from __future__ import annotations

import argparse
from collections import Counter, defaultdict

import numpy as np

from replay.sim.train_detector import load_cache


def coverage(layout, drives) -> dict[str, tuple[int, int]]:
    """(covered, anomalies) by kind, by (road class, plant) and over all."""
    out: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for k, d in enumerate(drives):
        group = f"class {d.road_class_of(k)}, plant {'off' if k % 2 else 'nominal'}"
        for s, kind in zip(d.truth_s, d.truth_kind):
            hit = bool(np.any((d.s >= s - layout.positive_to_m) & (d.s <= s - layout.positive_from_m)))
            for key in ("all", kind, group):
                out[key][0] += hit
                out[key][1] += 1
    return {k: (v[0], v[1]) for k, v in out.items()}


def uncovered_offsets(layout, drives) -> dict[str, Counter]:
    """For each anomaly without a candidate in its positive span, where its nearest candidate lies
    (candidate odometer less the anomaly's, binned), by road class: on a rough road a larger peak of
    the road itself within ± peak_m of the anomaly's own is the candidate instead."""
    bins = [(-np.inf, -2.5), (-2.5, -1.0), (1.0, 2.5), (2.5, 3.5), (3.5, np.inf)]
    names = ["before by > 2.5 m", "before by 1-2.5 m", "after by 1-2.5 m", "after by 2.5-3.5 m", "after by > 3.5 m"]
    out: dict[str, Counter] = defaultdict(Counter)
    for k, d in enumerate(drives):
        if not len(d.s):
            continue
        for s, kind in zip(d.truth_s, d.truth_kind):
            if np.any((d.s >= s - layout.positive_to_m) & (d.s <= s - layout.positive_from_m)):
                continue
            off = float(d.s[np.argmin(np.abs(d.s - s))] - s)
            name = next((n for n, (lo, hi) in zip(names, bins) if lo <= off < hi), "inside")
            out[f"class {d.road_class_of(k)}"][name] += 1
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("caches", nargs="+", metavar="CACHE", help="candidate caches of v2c2v sim train-detector --cache")
    args = ap.parse_args(argv)
    for path in args.caches:
        try:
            layout, drives = load_cache(path)
        except ValueError as e:
            ap.error(str(e))
        n_c = sum(len(d.s) for d in drives)
        print(f"{path}: {len(drives)} drives, c0 {layout.c0}, peak ±{layout.peak_m} m, "
              f"{n_c / max(len(drives), 1):.0f} candidates a drive")
        cov = coverage(layout, drives)
        for key in ["all"] + sorted(k for k in cov if k != "all"):
            h, n = cov[key]
            print(f"  {key:30s} {h / max(n, 1):.3f}  ({h}/{n})")
        for cls, c in sorted(uncovered_offsets(layout, drives).items()):
            print(f"  not covered, {cls}: nearest candidate " + ", ".join(f"{n} {k}" for k, n in c.most_common()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
