"""What more training drives of one kind buy the learned decision: out of fold on a fixed set of base drives.

The first ``--base`` drives of BASE (a ``v2c2v sim train-detector --cache`` file) are scored out of
fold (5 folds grouped by drive, as the trainer); every fold's fit also gets the extra drives: the
rest of BASE's drives and all drives of each EXTRA cache.  So two recipes of extra drives are compared
on the same scored drives and the same folds, which the trainer's own out-of-fold figure (over all
its drives, whatever their mix) cannot do.  Prints the recall at the lowest threshold whose precision
on the base drives reaches ``--precision``, and recall / precision at other thresholds by road class
and plant of the base drives (the trainer's drive k has its plant off for odd k; the road class is
the cache's, or for caches written before it was kept, "ABC"[k mod 3]).

Figures (the default car, 200 base drives; 200 more of the shipped recipe against 200 class C
drives) are in ``docs/estimation.md`` ("More drives of class C roads").

Run:
  v2c2v sim train-detector --drives 400 … --cache c400.pkl            (base + 200 of the recipe)
  v2c2v sim train-detector --drives 200 … --road-classes C --seed0 3000 --cache c3000.pkl
  python benchmarks/extra_drives.py c400.pkl --base 200               (extra: drives 200-399)
  python benchmarks/extra_drives.py c400.pkl --base 200 --drop-rest c3000.pkl
  python benchmarks/extra_drives.py c400.pkl --base 200 --drop-rest   (no extra: the baseline)
"""
from __future__ import annotations

import argparse
import logging
import sys

import numpy as np

from replay.sim.train_detector import choose_threshold, labels, load_cache, make_classifier, score

log = logging.getLogger("bench.extra_drives")

GROUPS = {"all": lambda k, c: True, "plant nominal": lambda k, c: k % 2 == 0, "plant off": lambda k, c: k % 2 == 1,
          "class A": lambda k, c: c == "A", "class B": lambda k, c: c == "B", "class C": lambda k, c: c == "C",
          "class C, plant off": lambda k, c: c == "C" and k % 2 == 1}


def oof_on_base(base, extra, layout, folds: int = 5) -> list[np.ndarray]:
    """Per base drive, the decision's probabilities from the fold that left it out; each fold is
    fitted on the other base drives and all of ``extra``."""
    Xb = np.concatenate([d.X for d in base])
    yb = np.concatenate([labels(d, layout) for d in base])
    g = np.concatenate([np.full(len(d.s), i) for i, d in enumerate(base)])
    Xe = np.concatenate([d.X for d in extra]) if extra else np.zeros((0, Xb.shape[1]))
    ye = np.concatenate([labels(d, layout) for d in extra]) if extra else np.zeros(0, bool)
    oof = np.zeros(len(yb))
    for f in range(folds):
        test = g % folds == f
        clf = make_classifier(f).fit(np.concatenate([Xb[~test], Xe]), np.concatenate([yb[~test], ye]))
        oof[test] = clf.predict_proba(Xb[test])[:, 1]
        log.info("fold %d/%d fitted", f + 1, folds)
    out, k = [], 0
    for d in base:
        out.append(oof[k:k + len(d.s)])
        k += len(d.s)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("base", metavar="BASE", help="candidate cache whose first --base drives are scored")
    ap.add_argument("extra", nargs="*", metavar="EXTRA", help="caches whose drives are added to every fold's fit")
    ap.add_argument("--base", type=int, dest="n_base", default=200, help="drives of BASE scored (default 200)")
    ap.add_argument("--drop-rest", action="store_true", help="leave BASE's drives past --base out of the fit")
    ap.add_argument("--precision", type=float, default=0.97)
    ap.add_argument("--thresholds", default="0.5,0.4", help="also score at these thresholds")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    try:
        thresholds = [float(x) for x in args.thresholds.split(",") if x.strip()]
    except ValueError:
        ap.error(f"--thresholds: a comma list of probabilities, got {args.thresholds!r}")
    if not all(0 < t < 1 for t in thresholds) or not 0.5 <= args.precision < 1:
        ap.error("--thresholds in (0, 1), --precision in [0.5, 1)")
    try:
        layout, drives = load_cache(args.base)
        extra = [] if args.drop_rest else drives[args.n_base:]
        for path in args.extra:
            lay, more = load_cache(path)
            if lay != layout:
                ap.error(f"{path}: another layout than {args.base}'s")
            extra += more
    except ValueError as e:
        ap.error(str(e))
    if not 10 <= args.n_base <= len(drives):
        ap.error(f"--base: 10 to {len(drives)} drives of {args.base}, got {args.n_base}")
    base = drives[:args.n_base]
    if {d.seed for d in base} & {d.seed for d in extra}:
        log.warning("some extra drives have the seeds of base drives: not held out")
    probs = oof_on_base(base, extra, layout)
    thr, rec, prec = choose_threshold(base, probs, layout, args.precision)
    print(f"{len(base)} base drives, {len(extra)} extra: recall {rec:.4f} at precision {prec:.4f} "
          f"(threshold {thr:.2f}, the lowest reaching {args.precision})")
    for t in [thr] + thresholds:
        for name, sel in GROUPS.items():
            ids = [i for i, d in enumerate(base) if sel(i, d.road_class_of(i))]
            if not ids:
                continue
            tp, fp, n = score([base[i] for i in ids], [probs[i] for i in ids], t, layout)
            print(f"  threshold {t:.2f}  {name:20s} recall {tp / max(n, 1):.3f}  precision "
                  f"{tp / max(tp + fp, 1):.3f}  ({tp}/{n}, {fp} false)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
