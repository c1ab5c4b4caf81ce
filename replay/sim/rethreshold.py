"""Move a learned-decision model's threshold along its own out-of-fold curve.

The trainer (:mod:`replay.sim.train_detector`) picks the decision threshold as the lowest one whose
out-of-fold precision on the training drives reaches ``--precision``, and stores the out-of-fold
operating curve in the model file (``oof_curve``: ``threshold:recall:precision`` every 0.05).  This
picks a threshold for another target precision from that stored curve, without the training drives,
and rewrites the model file's threshold with a record of where it came from
(``v2c2v sim set-threshold MODEL --precision P``).  The trees, the label model and the template banks
are kept as they are.
"""
from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import NamedTuple

from onboard.detection.trees import read_meta, update_meta
from onboard.errors import ConfigError

log = logging.getLogger(__name__)


class CurvePoint(NamedTuple):
    threshold: float
    recall: float
    precision: float


def parse_curve(text: str) -> list[CurvePoint]:
    """An ``oof_curve`` meta value (``"0.30:0.867:0.935 0.35:…"``) as points, by threshold."""
    pts = []
    for item in text.split():
        try:
            t, r, p = (float(x) for x in item.split(":"))
        except ValueError:
            raise ConfigError(f"oof_curve: bad point {item!r} (want threshold:recall:precision)") from None
        if not (0.0 < t < 1.0 and 0.0 <= r <= 1.0 and 0.0 <= p <= 1.0):
            raise ConfigError(f"oof_curve: point {item!r} out of range")
        pts.append(CurvePoint(t, r, p))
    if not pts:
        raise ConfigError("oof_curve: empty")
    return sorted(pts)


def threshold_for(curve: list[CurvePoint], target_precision: float) -> CurvePoint:
    """The lowest-threshold point of ``curve`` whose precision reaches ``target_precision``."""
    for pt in curve:
        if pt.precision >= target_precision:
            return pt
    raise ConfigError(f"no point of the out-of-fold curve reaches precision {target_precision} "
                      f"(best {max(p.precision for p in curve):.3f})")


def set_threshold(path: str | Path, target_precision: float, out: str | Path | None = None,
                  name: str = "decide") -> CurvePoint:
    """Rewrite ensemble ``name``'s threshold in the model file ``path`` (or write the result to ``out``)
    to the point of its stored curve that :func:`threshold_for` picks; returns that point."""
    meta = read_meta(path, name)
    if "oof_curve" not in meta:
        raise ConfigError(f"detector model {path}: no out-of-fold curve recorded (oof_curve)")
    pt = threshold_for(parse_curve(meta["oof_curve"]), target_precision)
    was = meta.get("threshold", "?"), meta.get("target_precision", "?")
    update_meta(path, {"threshold": f"{pt.threshold:g}", "target_precision": f"{target_precision:g}",
                       "oof_recall": f"{pt.recall:g}", "oof_precision": f"{pt.precision:g}",
                       "threshold_from": f"oof_curve (was {was[0]} at target precision {was[1]})"}, out, name)
    return pt


def add_parser(sub) -> None:
    t = sub.add_parser("set-threshold", help="move a learned-decision model's threshold along its stored "
                                             "out-of-fold curve to a target precision")
    t.add_argument("model", help="model file (.npz, as v2c2v sim train-detector writes it)")
    t.add_argument("--precision", type=float, required=True,
                   help="target out-of-fold precision: the lowest threshold of the stored curve reaching it")
    t.add_argument("--out", help="write the result here instead of rewriting MODEL")
    t.set_defaults(func=cmd_set_threshold)


def cmd_set_threshold(args: argparse.Namespace) -> int:
    if not 0.0 < args.precision < 1.0:
        raise ConfigError(f"--precision must be in (0, 1), got {args.precision}")
    pt = set_threshold(args.model, args.precision, args.out)
    log.info("%s: threshold %.2f (out of fold recall %.3f, precision %.3f)", args.out or args.model,
             pt.threshold, pt.recall, pt.precision)
    return 0
