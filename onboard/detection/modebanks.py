"""Template banks per damping mode: the learned decision's filters for the c_s in force.

A semi-active car's damper changes the car's response (thesis (3.1): c_s multiplies the deflection
rate in both equations), and with it the shape of a pothole's or a manhole's response in the
deflections, the heave and the roll.  A model's template bank (:mod:`onboard.detection.templates`)
holds whitened matched filters of the responses in the damping mode its drives were made in (the
car's ``default_mode``); in the softest or stiffest mode they no longer fit.  On the default car and
model, 24 suite drives (``benchmarks/detection_accuracy.py --damping-mode M``): in mode 4 the
mode-2 bank lets 49 false reports through (precision 0.914), its own bank 15 (0.972); in mode 0 the
mode-2 bank finds 0.754 of the anomalies.  docs/estimation.md, "Damping modes", has the figures.

A model file may therefore hold, besides its bank (``bank.``, built in the mode its metadata records
as ``bank.damping_mode``) and rear-axle bank (``rear_bank.``), one pair per other mode under
``mode{M}.bank.`` and ``mode{M}.rear_bank.`` (``v2c2v sim fit-bank MODEL --vehicle FILE --modes
all``).  Every bank of a file has the same channels, families, windows and axle offset, so the trees
read the same family scores, each whitened for the mode it was made in.

A mode may also carry its own decision threshold, ``threshold.mode{M}`` in the model's metadata:
chosen out of fold on that mode's training drives where the trees were trained over the modes
(``v2c2v sim train-detector --damping-modes``: every shipped model), or set on
calibration drives in that mode for trees trained in one (``v2c2v sim set-threshold MODEL --mode M
--threshold P``); a threshold given in the detector's config overrides them all.

A model records the c_s of each mode of the car its banks were built for (``bank.cs_ns_per_m``).  On
a car whose modes are other dampers (another vehicle file), each of its modes is judged with the
bank, and the threshold, of the mode whose c_s is nearest its own (:func:`bank_modes_for`).
"""
from __future__ import annotations

import math
import re
from typing import Iterable, Mapping, Sequence

import numpy as np

from onboard.detection.templates import TemplateBank
from onboard.errors import ConfigError

_KEY = re.compile(r"^mode(\d+)\.bank\.filters$")
_THRESHOLD_KEY = re.compile(r"^threshold\.mode(\d+)$")

#: a model file's banks for one damping mode: (front-axle bank, rear-axle bank or None)
ModeBanks = tuple[TemplateBank, TemplateBank | None]


def mode_prefix(mode: int, rear: bool = False) -> str:
    """Where a model file keeps the bank of damping mode ``mode`` (its rear-axle one with ``rear``)."""
    return f"mode{int(mode)}.{'rear_bank.' if rear else 'bank.'}"


def bank_mode(meta: Mapping[str, str], where: str = "detector model") -> int | None:
    """The damping mode a model's own bank was built in (``bank.damping_mode``), None where unrecorded."""
    text = meta.get("bank.damping_mode")
    if text is None:
        return None
    try:
        mode = int(text)
    except ValueError:
        raise ConfigError(f"{where}: bad bank.damping_mode {text!r}") from None
    if mode < 0:
        raise ConfigError(f"{where}: bad bank.damping_mode {text!r}")
    return mode


def mode_thresholds(meta: Mapping[str, str], where: str = "detector model") -> dict[int, float]:
    """The decision thresholds a model records per damping mode (``threshold.mode{M}``), by mode."""
    out: dict[int, float] = {}
    for key, text in meta.items():
        m = _THRESHOLD_KEY.match(key)
        if m is None:
            continue
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not 0.0 < value < 1.0:
            raise ConfigError(f"{where}: {key} must be in (0, 1), got {text!r}")
        out[int(m.group(1))] = value
    return dict(sorted(out.items()))


def bank_cs(meta: Mapping[str, str], where: str = "detector model") -> dict[int, float] | None:
    """The c_s (N·s/m) of each damping mode of the car a model's banks were built for
    (``bank.cs_ns_per_m``, by mode), None where the model does not record them."""
    text = meta.get("bank.cs_ns_per_m")
    if text is None:
        return None
    try:
        values = [float(x) for x in text.split(",")]
    except ValueError:
        values = []
    if not values or not all(math.isfinite(v) and v > 0 for v in values):
        raise ConfigError(f"{where}: bad bank.cs_ns_per_m {text!r} (want c_s per mode, N·s/m, comma-separated)")
    return dict(enumerate(values))


def bank_modes_for(car_cs: Sequence[float], held: Iterable[int], cs: Mapping[int, float] | None) -> dict[int, int]:
    """For each damping mode of a car whose modes have the dampers ``car_cs``, the mode of the banks
    (among ``held``) that judges it: the one whose c_s ``cs`` is nearest, as a ratio; where the model
    records no c_s, each held mode judges itself (and a mode not held is left out)."""
    held = sorted(set(held))
    if cs is None:
        return {m: m for m in range(len(car_cs)) if m in held}
    known = [b for b in held if b in cs]
    if not known:
        return {}
    return {m: min(known, key=lambda b: abs(math.log(c / cs[b]))) for m, c in enumerate(car_cs)}


def read_mode_banks(arrs: Mapping[str, np.ndarray], where: str = "detector model") -> dict[int, ModeBanks]:
    """The per-mode banks a model file holds (``mode{M}.bank.``, ``mode{M}.rear_bank.``), by mode."""
    out: dict[int, ModeBanks] = {}
    for key in arrs:
        m = _KEY.match(key)
        if m is None:
            continue
        mode = int(m.group(1))
        front = TemplateBank.from_arrays(dict(arrs), prefix=mode_prefix(mode), where=where)
        assert front is not None                     # its filters are there: the key matched
        out[mode] = (front, TemplateBank.from_arrays(dict(arrs), prefix=mode_prefix(mode, rear=True), where=where))
    return dict(sorted(out.items()))


def mode_bank_arrays(mode: int, front: TemplateBank, rear: TemplateBank | None) -> dict[str, np.ndarray]:
    """The arrays that store damping mode ``mode``'s banks in a model file."""
    out = front.to_arrays(mode_prefix(mode))
    if rear is not None:
        out |= rear.to_arrays(mode_prefix(mode, rear=True))
    return out


def check_like(primary: TemplateBank | None, other: TemplateBank | None, what: str) -> None:
    """Refuse, with the reason, a mode's bank that the trees could not read as the model's own: it must
    exist where the model's does, with the same channels, families, window, shifts and axle offset."""
    if primary is None or other is None:
        if primary is not other:
            raise ConfigError(f"{what}: the model has {'no' if primary is None else 'a'} bank here, the mode "
                              f"{'has one' if other is not None else 'none'}")
        return
    same = (other.channels == primary.channels and other.families == primary.families
            and other.groups == primary.groups and (other.pre, other.post, other.lag_lo, other.lag_hi)
            == (primary.pre, primary.post, primary.lag_lo, primary.lag_hi)
            and other.axle_offset_m == primary.axle_offset_m and other.n_features == primary.n_features)
    if not same:
        raise ConfigError(f"{what}: its channels, families, window or axle offset are not the model's bank's")
