"""Learning curve of the learned decision: out-of-fold recall against the number of training drives.

Reads the candidates a ``v2c2v sim train-detector ... --cache FILE`` run kept
(so nothing is simulated again) and, for the first N drives of it for each N
asked, fits the decision's classifier in 5 folds grouped by drive
(``replay/sim/train_detector.py``: the same classifier, labels and streaming
score), picks the lowest threshold whose out-of-fold precision reaches the
target, and prints recall and precision there, overall and split by the drives
whose plant is nominal (even) and off the file (odd).  Whether more drives would
still pay shows as a curve that has not flattened.

Run: python benchmarks/learning_curve.py CACHE [--drives 50,100,200] [--precision 0.97]
"""
from __future__ import annotations

import argparse
import logging

from replay.sim.train_detector import choose_threshold, load_cache, out_of_fold, score

log = logging.getLogger("bench.learning_curve")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cache", help="a candidate cache written by v2c2v sim train-detector --cache")
    ap.add_argument("--drives", default="50,100,200", help="comma list of training-set sizes (first N drives)")
    ap.add_argument("--precision", type=float, default=0.97, help="target out-of-fold precision")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        sizes = [int(x) for x in args.drives.split(",")]
    except ValueError:
        ap.error(f"--drives: a comma list of integers, got {args.drives!r}")
    if not 0.5 <= args.precision < 1.0:
        ap.error(f"--precision: in [0.5, 1), got {args.precision}")
    try:
        layout, drives = load_cache(args.cache)     # the trainer's own file: do not point this at others'
    except ValueError as e:
        ap.error(str(e))
    bad = [n for n in sizes if not 10 <= n <= len(drives)]
    if bad:
        ap.error(f"--drives: each size in 10..{len(drives)} (the cache holds {len(drives)} drives), got {bad}")
    print(f"{args.cache}: {len(drives)} drives; out of fold (5 folds by drive), threshold for precision "
          f">= {args.precision}")
    for n in sizes:
        ds = drives[:n]
        probs = out_of_fold(ds, layout)
        thr, rec, prec = choose_threshold(ds, probs, layout, args.precision)
        parts = []
        for parity, name in ((0, "nominal"), (1, "off")):
            sel = [i for i in range(n) if i % 2 == parity]
            tp, fp, m = score([ds[i] for i in sel], [probs[i] for i in sel], thr, layout)
            parts.append(f"{name} {tp / max(m, 1):.3f} / {tp / max(tp + fp, 1):.3f}")
        print(f"{n:4d} drives (folds of {n * 4 // 5}): threshold {thr:.2f}  recall {rec:.3f}  precision {prec:.3f}"
              f"   plant {parts[0]}, {parts[1]}", flush=True)


if __name__ == "__main__":
    main()
