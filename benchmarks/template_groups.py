"""Does the decision gain from template scores whitened against more than one road? Out of fold, on a trainer's cache.

A template bank may hold the same responses whitened against several ISO 8608 road classes, one
group of eight family scores each (``v2c2v sim train-detector --noise-classes B,C``;
``onboard/detection/templates.py``).  This reads the candidate cache of such a run and refits the
decision with the trainer's own 5-fold out-of-fold procedure on every subset of the groups (the
other groups' columns dropped), printing recall at the lowest threshold whose out-of-fold precision
reaches ``--precision``, overall and for the drives of each road class and plant (the trainer's drive
k has road class "ABC"[k mod 3], the plant off on odd k) at that threshold.

Figures (the default car's 200-drive recipe with --noise-classes B,C) are in ``docs/estimation.md``
("Whitened against the wrong road on class C").  About 2 min of fitting per subset and 100 drives on
two cores.

Run: python benchmarks/template_groups.py CACHE [--precision 0.97]
"""
from __future__ import annotations

import argparse
import dataclasses
import itertools
import logging

import numpy as np

from onboard.detection.templates import FAMILIES
from onboard.detection.window import CONTEXT_FEATURES
from replay.sim.train_detector import choose_threshold, load_cache, out_of_fold, score

log = logging.getLogger("bench.template_groups")


def drop_columns(drives, cols: list[int]):
    """The drives with feature columns ``cols`` left out."""
    if not cols:
        return drives
    keep = np.ones(drives[0].X.shape[1], bool)
    keep[cols] = False
    return [dataclasses.replace(d, X=d.X[:, keep]) for d in drives]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cache", help="a candidate cache of v2c2v sim train-detector --noise-classes ... --cache FILE")
    ap.add_argument("--precision", type=float, default=0.97, help="target out-of-fold precision (default 0.97)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    if not 0.5 <= args.precision < 1.0:
        ap.error(f"--precision: in [0.5, 1), got {args.precision}")
    try:
        layout, drives = load_cache(args.cache)
    except ValueError as e:
        ap.error(str(e))
    n_groups = layout.templates // len(FAMILIES)
    if n_groups < 2 or layout.templates % len(FAMILIES):
        ap.error(f"{args.cache}: its layout has {layout.templates} template scores, not two groups or more "
                 "(train with --noise-classes B,C)")
    if len(drives) < 10:
        ap.error(f"{args.cache}: {len(drives)} drives; need at least 10")
    g0 = (2 + len(layout.channels)) * len(layout.grid) + CONTEXT_FEATURES
    print(f"{args.cache}: {len(drives)} drives, {n_groups} groups of template scores; out of fold at "
          f"precision {args.precision}")
    subsets = [c for r in range(n_groups, 0, -1) for c in itertools.combinations(range(n_groups), r)]
    for keep in subsets:
        cols = [g0 + g * len(FAMILIES) + j for g in range(n_groups) if g not in keep for j in range(len(FAMILIES))]
        ds = drop_columns(drives, cols)
        probs = out_of_fold(ds, layout)
        try:
            thr, rec, prec = choose_threshold(ds, probs, layout, args.precision)
        except RuntimeError:
            print(f"groups {keep}: precision {args.precision} not reached")
            continue
        parts = []
        for name, sel in [(f"class {c}, {p}", (lambda k, c=c, p=p: "ABC"[k % 3] == c and (k % 2 == 1) == (p == "off")))
                          for c in "ABC" for p in ("nominal", "off")] + [
                          ("plant off", lambda k: k % 2 == 1), ("plant nominal", lambda k: k % 2 == 0)]:
            idx = [k for k in range(len(ds)) if sel(k)]
            tp, fp, n = score([ds[k] for k in idx], [probs[k] for k in idx], thr, layout)
            parts.append(f"{name} {tp / max(n, 1):.3f} / {tp / max(tp + fp, 1):.3f}")
        print(f"groups {keep}: threshold {thr:.2f} recall {rec:.4f} precision {prec:.4f} | " + " | ".join(parts),
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
