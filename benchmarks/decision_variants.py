"""Variants of the learned decision's fit, compared on one held-out fold of a trainer's candidate cache.

Reads the candidates a ``v2c2v sim train-detector ... --cache FILE`` run kept (so
nothing is simulated again), fits each variant on the drives outside fold
``--fold`` (drive i is in fold i mod 5, as the trainer's folds) and scores the
fold's drives with the trainer's streaming score: recall and precision at the
lowest threshold whose precision on the fold reaches each target, overall and
split by the drives whose plant is nominal (even) and off the file (odd).

Variants (``--variants``, a comma list; all by default):

* ``shipped`` — the trainer's classifier (``make_classifier``: 400 trees of 31 leaves);
* ``trees800`` — 800 trees; ``leaves63`` — 63 leaves: is the model short of capacity?
* ``offweight3`` — the plant-off drives weighted 3× in the fit;
* ``ratio`` — features a tree cannot form from single cells appended: each template
  score less twice the log of the context's ŵ quantiles (0.5, 0.9: a plant that scales
  the response scales its background too) and the candidate's log ŵ over the log of
  each of the three quantiles.

Figures (800-drive cache of the default car, fold 0, 160 drives) are in
``docs/estimation.md`` ("Nor a bigger model").

Run: python benchmarks/decision_variants.py CACHE [--variants shipped,ratio] [--fold 0]
"""
from __future__ import annotations

import argparse
import logging
import time

import numpy as np

from onboard.detection.window import CONTEXT_FEATURES, WindowLayout
from replay.sim.train_detector import choose_threshold, labels, load_cache, make_classifier, score

log = logging.getLogger("bench.decision_variants")

VARIANTS = ("shipped", "trees800", "leaves63", "offweight3", "ratio")
FOLDS = 5


def ratio_features(X: np.ndarray, layout: WindowLayout) -> np.ndarray:
    """``X`` with the ``ratio`` variant's columns appended (see the module's docstring)."""
    g0 = (2 + len(layout.channels)) * len(layout.grid)
    ctx = X[:, g0:g0 + CONTEXT_FEATURES]          # v, a_i, q50, q90, q98, a_i/q90, kept fraction
    T = X[:, g0 + CONTEXT_FEATURES:g0 + CONTEXT_FEATURES + layout.templates]
    lq = [np.log(ctx[:, k:k + 1] + 1e-3) for k in (2, 3, 4)]
    extra = [T - 2 * q for q in lq[:2]] + [np.log(ctx[:, 1:2] + 1e-3) - q for q in lq]
    return np.hstack([X] + extra)


def fit_and_score(name: str, drives, layout: WindowLayout, fold: int, precisions: list[float]) -> str:
    train = [i for i in range(len(drives)) if i % FOLDS != fold]
    test = [i for i in range(len(drives)) if i % FOLDS == fold]
    feats = (lambda X: ratio_features(X, layout)) if name == "ratio" else (lambda X: X)
    X = np.concatenate([feats(drives[i].X) for i in train])
    y = np.concatenate([labels(drives[i], layout) for i in train])
    w = None
    if name == "offweight3":
        w = np.concatenate([np.full(len(drives[i].s), 3.0 if i % 2 else 1.0) for i in train])
    clf = make_classifier()
    if name == "trees800":
        clf.set_params(max_iter=800)
    elif name == "leaves63":
        clf.set_params(max_leaf_nodes=63)
    t0 = time.process_time()
    clf.fit(X, y, sample_weight=w)
    ds = [drives[i] for i in test]
    probs = [clf.predict_proba(feats(d.X))[:, 1] for d in ds]
    out = [f"{name:10s} fit {time.process_time() - t0:4.0f} s CPU, {X.shape[1]} features"]
    for prec in precisions:
        try:
            thr, rec, p = choose_threshold(ds, probs, layout, prec)
        except RuntimeError:
            out.append(f"precision {prec}: not reached")
            continue
        parts = []
        for parity in (0, 1):
            sel = [k for k, i in enumerate(test) if i % 2 == parity]
            tp, fp, n = score([ds[k] for k in sel], [probs[k] for k in sel], thr, layout)
            parts.append(f"{tp / max(n, 1):.3f} / {tp / max(tp + fp, 1):.3f}")
        out.append(f"at precision {prec}: threshold {thr:.2f} recall {rec:.4f} precision {p:.4f} "
                   f"(nominal {parts[0]}, off {parts[1]})")
    return " | ".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cache", help="a candidate cache written by v2c2v sim train-detector --cache")
    ap.add_argument("--variants", default=",".join(VARIANTS), help=f"comma list of {', '.join(VARIANTS)}")
    ap.add_argument("--fold", type=int, default=0, help=f"the held-out fold, 0..{FOLDS - 1} (drive i is in fold i mod {FOLDS})")
    ap.add_argument("--precision", default="0.97,0.96", help="comma list of target precisions on the fold")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    names = [v.strip() for v in args.variants.split(",") if v.strip()]
    if not names or set(names) - set(VARIANTS):
        ap.error(f"--variants: a comma list of {', '.join(VARIANTS)}, got {args.variants!r}")
    if not 0 <= args.fold < FOLDS:
        ap.error(f"--fold: 0..{FOLDS - 1}, got {args.fold}")
    try:
        precisions = [float(x) for x in args.precision.split(",")]
    except ValueError:
        precisions = []
    if not precisions or not all(0.5 <= p < 1.0 for p in precisions):
        ap.error(f"--precision: a comma list of numbers in [0.5, 1), got {args.precision!r}")
    try:
        layout, drives = load_cache(args.cache)
    except ValueError as e:
        ap.error(str(e))
    if len(drives) < 2 * FOLDS:
        ap.error(f"{args.cache}: {len(drives)} drives; need at least {2 * FOLDS}")
    print(f"{args.cache}: {len(drives)} drives; fit on the drives outside fold {args.fold}, "
          f"scored on its {sum(1 for i in range(len(drives)) if i % FOLDS == args.fold)}")
    for name in names:
        print(fit_and_score(name, drives, layout, args.fold, precisions), flush=True)


if __name__ == "__main__":
    main()
