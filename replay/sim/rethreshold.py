"""Move a learned-decision model's threshold along its own out-of-fold curve.

The trainer (:mod:`replay.sim.train_detector`) picks the decision threshold as the lowest one whose
out-of-fold precision on the training drives reaches ``--precision``, and stores the out-of-fold
operating curve in the model file (``oof_curve``: ``threshold:recall:precision`` every 0.05).  This
picks a threshold for another target precision from that stored curve, without the training drives,
and rewrites the model file's threshold with a record of where it came from
(``v2c2v sim set-threshold MODEL --precision P``).  The trees, the label model and the template banks
are kept as they are.

``--mode M --threshold P`` instead records a threshold for damping mode M alone
(``threshold.mode{M}``, :mod:`onboard.detection.modebanks`): the trees were trained in one mode, and in
another their probabilities sit elsewhere, so its threshold is chosen on calibration drives in that
mode (``benchmarks/detection_accuracy.py --seed0 500 --damping-mode M --operating-points …``).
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


def set_mode_threshold(path: str | Path, mode: int, value: float, out: str | Path | None = None,
                       name: str = "decide", note: str = "set by hand") -> None:
    """Record ``value`` as ensemble ``name``'s threshold in damping mode ``mode`` (``threshold.mode{M}``),
    and ``note``, where it came from, as ``threshold.mode{M}_from``."""
    if not 0.0 < value < 1.0:
        raise ConfigError(f"--threshold must be in (0, 1), got {value}")
    if mode < 0:
        raise ConfigError(f"--mode must be a damping mode (0, 1, …), got {mode}")
    meta = read_meta(path, name)
    was = meta.get(f"threshold.mode{mode}", "none")
    update_meta(path, {f"threshold.mode{mode}": f"{value:g}",
                       f"threshold.mode{mode}_from": f"{note} (was {was})"}, out, name)


def add_parser(sub) -> None:
    t = sub.add_parser("set-threshold", help="move a learned-decision model's threshold along its stored "
                                             "out-of-fold curve to a target precision")
    t.add_argument("model", help="model file (.npz, as v2c2v sim train-detector writes it)")
    t.add_argument("--precision", type=float,
                   help="target out-of-fold precision: the lowest threshold of the stored curve reaching it")
    t.add_argument("--mode", type=int, help="with --threshold: the damping mode whose own threshold this is")
    t.add_argument("--threshold", type=float, help="with --mode: that mode's threshold, in (0, 1)")
    t.add_argument("--note", default="set by hand", help="with --mode: where the threshold came from, for the record")
    t.add_argument("--out", help="write the result here instead of rewriting MODEL")
    t.set_defaults(func=cmd_set_threshold)


def cmd_set_threshold(args: argparse.Namespace) -> int:
    if (args.mode is None) != (args.threshold is None) or (args.mode is None) == (args.precision is None):
        raise ConfigError("set-threshold: give --precision P, or --mode M with --threshold P")
    if args.mode is not None:
        set_mode_threshold(args.model, args.mode, args.threshold, args.out, note=args.note)
        log.info("%s: threshold %.2f in damping mode %d", args.out or args.model, args.threshold, args.mode)
        return 0
    if not 0.0 < args.precision < 1.0:
        raise ConfigError(f"--precision must be in (0, 1), got {args.precision}")
    pt = set_threshold(args.model, args.precision, args.out)
    log.info("%s: threshold %.2f (out of fold recall %.3f, precision %.3f)", args.out or args.model,
             pt.threshold, pt.recall, pt.precision)
    return 0
