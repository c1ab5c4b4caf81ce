"""Read the HSIS Washington segment-years (``../shared/data/hsis-washington/washington_roads.csv``)."""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gateway.routing.crashmodels import FEATURES


@dataclass(frozen=True)
class CrashData:
    segment: np.ndarray     # segment ids (a segment has up to 3 years)
    X: np.ndarray           # FEATURES
    total: np.ndarray
    fatal: np.ndarray
    injury: np.ndarray
    aadt: np.ndarray
    length_mi: np.ndarray

    def split(self, test_fraction: float = 0.3, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Train / test masks, by segment (its years stay together: no leakage between the parts)."""
        ids = np.unique(self.segment)
        rng = np.random.default_rng(seed)
        test_ids = rng.choice(ids, int(round(test_fraction * len(ids))), replace=False)
        test = np.isin(self.segment, test_ids)
        return ~test, test

    def severity_shares(self) -> np.ndarray:
        """Shares of fatal, injury and property-damage-only crashes (for the split of (6.1))."""
        t = self.total.sum()
        f, i = self.fatal.sum() / t, self.injury.sum() / t
        return np.array([f, i, 1.0 - f - i])


def load_hsis(path: str | Path) -> CrashData:
    p = Path(path)
    with p.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    need = ("ID", "AADT", "Length", "Total_crashes", "Fatal_crashes", "Injury_crashes") + FEATURES
    if not rows or any(k not in rows[0] for k in need):
        raise ValueError(f"{p}: want columns {', '.join(need)}")
    try:
        num = {k: np.array([float(r[k]) for r in rows]) for k in need}
    except ValueError as exc:
        raise ValueError(f"{p}: {exc}") from None
    X = np.column_stack([num[k] for k in FEATURES])
    if not np.all(np.isfinite(X)):
        raise ValueError(f"{p}: non-finite feature values")
    return CrashData(num["ID"].astype(int), X, num["Total_crashes"], num["Fatal_crashes"], num["Injury_crashes"],
                     num["AADT"], num["Length"])


def features(aadt: np.ndarray, length_mi: np.ndarray, speed_limit_mph: np.ndarray,
             shoulder_ft: np.ndarray) -> np.ndarray:
    """The model inputs for map edges."""
    return np.column_stack([np.log(np.maximum(aadt, 1.0)), np.log(np.maximum(length_mi, 1e-3)),
                            (np.asarray(speed_limit_mph) >= 50).astype(float),
                            (np.asarray(shoulder_ft) >= 4).astype(float)])


__all__ = ["CrashData", "load_hsis", "features", "math"]
