"""How many of the true anomalies the learned decision is ever asked about: candidate coverage of a trainer's cache.

The learned decision (``onboard/detection/window.py``) judges only candidates: peaks of
max(|v̂₁|, |v̂₂|) at or above ``c0``·th₂(v), the largest within ±``peak_m``.  An anomaly with no
candidate where the trainer would call one positive (its front-axle odometer 2.5 m before to 1 m
after the candidate) is lost whatever the decision does.  This reads a ``v2c2v sim train-detector
--cache FILE`` run (nothing is simulated again) and prints that coverage by kind of anomaly and by
road class and plant (the trainer's drive k has road class "ABC"[k mod 3], the plant off on odd k),
with the candidates per drive.

Figures (the default car's 200-drive recipe, c0 0.45 and 0.3) are in ``docs/estimation.md``
("Candidates").

Run: python benchmarks/candidate_coverage.py CACHE [CACHE ...]
"""
from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np

from replay.sim.train_detector import load_cache


def coverage(layout, drives) -> dict[str, tuple[int, int]]:
    """(covered, anomalies) by kind, by (road class, plant) and over all."""
    out: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for k, d in enumerate(drives):
        group = f"class {'ABC'[k % 3]}, plant {'off' if k % 2 else 'nominal'}"
        for s, kind in zip(d.truth_s, d.truth_kind):
            hit = bool(np.any((d.s >= s - layout.positive_to_m) & (d.s <= s - layout.positive_from_m)))
            for key in ("all", kind, group):
                out[key][0] += hit
                out[key][1] += 1
    return {k: (v[0], v[1]) for k, v in out.items()}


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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
