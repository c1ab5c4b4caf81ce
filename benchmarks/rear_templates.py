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

import sys
from pathlib import Path

from onboard.detection.window import CONTEXT_FEATURES

sys.path.insert(0, str(Path(__file__).resolve().parent))
from template_groups import drop_columns, read_cache_args, refit_line  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    args, layout, drives = read_cache_args(
        __doc__.splitlines()[0], "--rear-bank ...", argv,
        lambda lay: None if lay.rear_templates else "its layout has no rear-axle template scores (train with --rear-bank)")
    r0 = (2 + len(layout.channels)) * len(layout.grid) + CONTEXT_FEATURES + layout.templates
    rear = list(range(r0, r0 + layout.rear_templates))
    print(f"{args.cache}: {len(drives)} drives; out of fold at precision {args.precision}")
    for name, cols in (("front and rear banks", []), ("front bank only", rear)):
        print(refit_line(name, drop_columns(drives, cols), layout, args.precision), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
