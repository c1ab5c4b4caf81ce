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


#: (name, which of the trainer's drives k): by road class and plant, as the trainer draws them
PARTS = [(f"class {c}, {p}", (lambda k, c=c, p=p: "ABC"[k % 3] == c and (k % 2 == 1) == (p == "off")))
         for c in "ABC" for p in ("nominal", "off")] + [
         ("plant off", lambda k: k % 2 == 1), ("plant nominal", lambda k: k % 2 == 0)]


def read_cache_args(description: str, what: str, argv: list[str] | None, refuse=lambda layout: None):
    """Parse ``CACHE [--precision P]`` and read the trainer's cache: (args, layout, drives).  A cache
    whose layout ``refuse`` finds a reason against (a message), or of fewer than 10 drives, exits 2."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("cache", help=f"a candidate cache of v2c2v sim train-detector {what} --cache FILE")
    ap.add_argument("--precision", type=float, default=0.97, help="target out-of-fold precision (default 0.97)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    if not 0.5 <= args.precision < 1.0:
        ap.error(f"--precision: in [0.5, 1), got {args.precision}")
    try:
        layout, drives = load_cache(args.cache)
    except ValueError as e:
        ap.error(str(e))
    why = refuse(layout)
    if why:
        ap.error(f"{args.cache}: {why}")
    if len(drives) < 10:
        ap.error(f"{args.cache}: {len(drives)} drives; need at least 10")
    return args, layout, drives


def refit_line(name: str, ds, layout, precision: float) -> str:
    """Refit out of fold on ``ds``; one line: threshold, recall and precision, then each of PARTS."""
    probs = out_of_fold(ds, layout)
    try:
        thr, rec, prec = choose_threshold(ds, probs, layout, precision)
    except RuntimeError:
        return f"{name}: precision {precision} not reached"
    parts = []
    for part, sel in PARTS:
        idx = [k for k in range(len(ds)) if sel(k)]
        tp, fp, n = score([ds[k] for k in idx], [probs[k] for k in idx], thr, layout)
        parts.append(f"{part} {tp / max(n, 1):.3f} / {tp / max(tp + fp, 1):.3f}")
    return f"{name}: threshold {thr:.2f} recall {rec:.4f} precision {prec:.4f} | " + " | ".join(parts)


def main(argv: list[str] | None = None) -> int:
    def refuse(lay):
        if lay.templates // len(FAMILIES) < 2 or lay.templates % len(FAMILIES):
            return (f"its layout has {lay.templates} template scores, not two groups or more "
                    "(train with --noise-classes B,C)")
        return None
    args, layout, drives = read_cache_args(__doc__.splitlines()[0], "--noise-classes ...", argv, refuse)
    n_groups = layout.templates // len(FAMILIES)
    g0 = (2 + len(layout.channels)) * len(layout.grid) + CONTEXT_FEATURES
    print(f"{args.cache}: {len(drives)} drives, {n_groups} groups of template scores; out of fold at "
          f"precision {args.precision}")
    subsets = [c for r in range(n_groups, 0, -1) for c in itertools.combinations(range(n_groups), r)]
    for keep in subsets:
        cols = [g0 + g * len(FAMILIES) + j for g in range(n_groups) if g not in keep for j in range(len(FAMILIES))]
        print(refit_line(f"groups {keep}", drop_columns(drives, cols), layout, args.precision), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
