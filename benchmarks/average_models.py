"""Average detector models of one car into one model file (a variance-reduction experiment).

``python3 benchmarks/average_models.py A.npz B.npz [...] --out M.npz [--threshold T]`` puts the
``decide`` trees of every model into one ensemble with each leaf value divided by the number of
models and the baselines averaged, so the averaged model's score is the mean of the models' log-odds
(``onboard/detection/trees.py``: a binary score is baseline plus leaf values).  The label ensemble,
the template banks and the metadata are the last model's; the threshold is the last model's unless
``--threshold`` is given (the averaged model has no out-of-fold threshold of its own).  Models must
share their feature layout and banks: trained on the same car by the same recipe with ``--bank-from``.

Score the result with ``python3 benchmarks/detection_accuracy.py --model M.npz ...``.  The
four-corner car's 400- and 600-drive models averaged so scored 0.899 / 0.853 (suite, nominal / plant
off) and 0.841 / 0.807 (second set): docs/estimation.md, the training section.
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from onboard.detection.trees import TreeEnsemble, load_models, read_arrays, save_models  # noqa: E402
from onboard.detection.window import WindowLayout  # noqa: E402

log = logging.getLogger("average_models")

_PAD = {"feature": 0, "threshold": 0.0, "left": 0, "right": 0, "missing_left": False, "is_leaf": True, "value": 0.0}


def average(ensembles: list[TreeEnsemble], meta: dict[str, str]) -> TreeEnsemble:
    """One binary ensemble whose score is the mean of ``ensembles``' scores (trees padded to one node
    count with unreachable leaves)."""
    if not ensembles or any(len(e.baseline) != 1 for e in ensembles):
        raise ValueError("average: needs one or more binary ensembles")
    if len({e.n_features for e in ensembles}) != 1:
        raise ValueError(f"average: the models read different feature counts {sorted({e.n_features for e in ensembles})}")
    n = max(e.feature.shape[1] for e in ensembles)
    w = 1.0 / len(ensembles)
    arrays = {}
    for k, fill in _PAD.items():
        parts = []
        for e in ensembles:
            a = getattr(e, k)
            p = np.full((a.shape[0], n), fill, dtype=a.dtype)
            p[:, :a.shape[1]] = a * w if k == "value" else a
            parts.append(p)
        arrays[k] = np.concatenate(parts)
    return dataclasses.replace(ensembles[-1], **arrays, baseline=np.mean([e.baseline for e in ensembles], axis=0),
                               tree_class=np.concatenate([e.tree_class for e in ensembles]),
                               depth=max(e.depth for e in ensembles), meta=meta)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("models", nargs="+", help="model files (.npz) of one car and feature layout")
    ap.add_argument("--out", required=True, help="the averaged model file to write")
    ap.add_argument("--threshold", type=float, help="decision threshold (default: the last model's)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if len(args.models) < 2:
        ap.error("give two or more model files")
    if args.threshold is not None and not 0.0 < args.threshold < 1.0:
        ap.error(f"--threshold: in (0, 1), got {args.threshold}")
    arrs = [read_arrays(p) for p in args.models]
    models = [load_models(p, a) for p, a in zip(args.models, arrs)]
    banks = [{k: v for k, v in a.items() if k.split(".")[0] not in ("decide", "label", "names")} for a in arrs]
    layout = [WindowLayout.from_meta(m["decide"].meta) for m in models]   # older files lack newer keys' defaults
    for p, b, lay in zip(args.models, banks, layout):
        if lay != layout[-1]:
            raise SystemExit(f"{p}: its feature layout is not {args.models[-1]}'s")
        shared = set(b) & set(banks[-1])
        if any(not np.array_equal(b[k], banks[-1][k]) for k in shared):
            raise SystemExit(f"{p}: its template bank is not {args.models[-1]}'s (train with --bank-from)")
    meta = dict(models[-1]["decide"].meta)
    if args.threshold is not None:
        meta["threshold"] = str(args.threshold)
    meta["averaged_from"] = ",".join(Path(p).name for p in args.models)
    out = {"decide": average([m["decide"] for m in models], meta), "label": models[-1]["label"]}
    save_models(args.out, out, banks[-1])
    log.info("wrote %s: %d trees from %d models, threshold %s", args.out, len(out["decide"].tree_class),
             len(models), meta["threshold"])


if __name__ == "__main__":
    main()
