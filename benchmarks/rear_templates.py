"""Does the decision gain from matching the template families where the rear axle meets them? Out of fold, on a trainer's cache.

The front-axle bank's templates end before the rear axle meets the feature (``front_only``): a window
that held the rear axle's hit too fitted only at the template's exact speed.  A *rear-axle* bank
(``v2c2v sim train-detector --rear-bank``) matches the same families again where the rear axle meets
them, one wheelbase past the candidate on the odometer, so the rear hit is matched in its own
alignment at any speed.  The signals hold more at speed with it: the best test's detectability of a
small pothole against a sunk manhole at 20 m/s is d' = 3.9 on the front window alone and 4.5 with the
rear hit (class B; 2.2 and 2.8 on class C), the rear window alone 3.4 (2.5).

This reads the candidate cache of a ``--rear-bank`` run and refits the decision with the trainer's
own 5-fold out-of-fold procedure with and without the rear bank's scores (those columns dropped),
printing recall at the lowest threshold whose out-of-fold precision reaches ``--precision``, overall
and for the drives of each road class and plant (the trainer's drive k has road class "ABC"[k mod 3],
the plant off on odd k) at that threshold.

Run: python benchmarks/rear_templates.py CACHE [--precision 0.97]
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from onboard.detection.window import CONTEXT_FEATURES
from replay.sim.train_detector import choose_threshold, load_cache, out_of_fold, score

sys.path.insert(0, str(Path(__file__).resolve().parent))
from template_groups import drop_columns  # noqa: E402

log = logging.getLogger("bench.rear_templates")

#: (name, which of the trainer's drives k): by road class and plant, as the trainer draws them
PARTS = [(f"class {c}, {p}", (lambda k, c=c, p=p: "ABC"[k % 3] == c and (k % 2 == 1) == (p == "off")))
         for c in "ABC" for p in ("nominal", "off")] + [
         ("plant off", lambda k: k % 2 == 1), ("plant nominal", lambda k: k % 2 == 0)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cache", help="a candidate cache of v2c2v sim train-detector --rear-bank ... --cache FILE")
    ap.add_argument("--precision", type=float, default=0.97, help="target out-of-fold precision (default 0.97)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    if not 0.5 <= args.precision < 1.0:
        ap.error(f"--precision: in [0.5, 1), got {args.precision}")
    try:
        layout, drives = load_cache(args.cache)
    except ValueError as e:
        ap.error(str(e))
    if not layout.rear_templates:
        ap.error(f"{args.cache}: its layout has no rear-axle template scores (train with --rear-bank)")
    if len(drives) < 10:
        ap.error(f"{args.cache}: {len(drives)} drives; need at least 10")
    r0 = (2 + len(layout.channels)) * len(layout.grid) + CONTEXT_FEATURES + layout.templates
    rear = list(range(r0, r0 + layout.rear_templates))
    print(f"{args.cache}: {len(drives)} drives; out of fold at precision {args.precision}")
    for name, cols in (("front and rear banks", []), ("front bank only", rear)):
        ds = drop_columns(drives, cols)
        probs = out_of_fold(ds, layout)
        try:
            thr, rec, prec = choose_threshold(ds, probs, layout, args.precision)
        except RuntimeError:
            print(f"{name}: precision {args.precision} not reached")
            continue
        parts = []
        for part, sel in PARTS:
            idx = [k for k in range(len(ds)) if sel(k)]
            tp, fp, n = score([ds[k] for k in idx], [probs[k] for k in idx], thr, layout)
            parts.append(f"{part} {tp / max(n, 1):.3f} / {tp / max(tp + fp, 1):.3f}")
        print(f"{name}: threshold {thr:.2f} recall {rec:.4f} precision {prec:.4f} | " + " | ".join(parts), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
