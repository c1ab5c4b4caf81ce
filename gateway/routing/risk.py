"""The road risk index (thesis chapter 6) of map edges, with the real-time corrections of §6.4.

``RRI(i) = (1/10) Σ_j n_ij S_j / AADT_i`` (6.2), ``S = ($4,113,956, $144,291, $6,783)`` for
fatal, injury and property-damage-only crashes; ``n_ij = n_i · share_j``: the predicted
crashes per year on the edge (a count model fitted on the HSIS Washington data, see
:mod:`gateway.routing.crashmodels` and ``benchmarks/crash_models.py``) split by the
observed severity shares.  An edge is one homogeneous segment; a route's RRI is the sum
over its edges (6.9, Remark 6.1).

OSM has no traffic counts, so each edge takes the AADT of its class
(:data:`DEFAULT_AADT`, typical urban values); ``speed50`` is a limit ≥ 50 mph and
``ShouldWidth04`` a shoulder ≥ 4 ft, assumed on motorways and trunks only.  The model was
fitted on rural Washington primary roads (AADT 400–20,000, 0.01–1 mi): on short urban
edges it extrapolates, which the log-link count model does smoothly (that is why the
map uses it; the comparison table reports every model).

Corrections (multiplicative, §6.4): weather as Table 6.3 (daily crashes in the
condition over the all-condition mean 396.77); time of day and day of week
(:data:`HOUR_FACTOR`, :data:`WEEKDAY_FACTOR`: the shape §6.4.2 describes from NHTSA —
late weekend hours and weekday late afternoons riskiest, Fridays a little above and
Sundays below average; replace with local data where there is some); an aggressive
driver ×1.2, a poorly maintained vehicle ×1.1 (§6.4.3).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gateway.routing.hsis import features

COSTS_USD = np.array([4_113_956.0, 144_291.0, 6_783.0])      # S1 fatal, S2 injury, S3 PDO (BTS, §6.2)

DEFAULT_AADT = {
    "motorway": 40000, "motorway_link": 8000, "trunk": 25000, "trunk_link": 6000, "primary": 15000,
    "primary_link": 5000, "secondary": 8000, "secondary_link": 3000, "tertiary": 4000, "tertiary_link": 2000,
    "unclassified": 1500, "residential": 800, "living_street": 200, "service": 300,
}
WIDE_SHOULDER = {"motorway", "trunk"}

#: Table 6.3, Ohio 2006: average daily accidents by weather over the overall 396.77
WEATHER = {"clear": 367.89 / 396.77, "snow": 452.68 / 396.77, "rain": 415.32 / 396.77, "fog": 409.58 / 396.77}
HOUR_FACTOR = np.array([1.30, 1.35, 1.40, 1.35, 1.20, 1.05, 0.95, 0.95, 0.95, 0.90, 0.90, 0.95,
                        0.95, 0.95, 1.00, 1.10, 1.15, 1.15, 1.10, 1.05, 1.05, 1.10, 1.15, 1.25])
WEEKDAY_FACTOR = np.array([0.98, 0.98, 0.99, 1.00, 1.06, 1.04, 0.95])        # Monday … Sunday
WEEKEND_NIGHT = 1.15                                                          # Fri/Sat night hours 22–4, on top

SPF_PATH = Path(__file__).with_name("defaults") / "spf.json"


@dataclass(frozen=True)
class Conditions:
    weather: str = "clear"
    hour: int | None = None
    weekday: int | None = None
    aggressive_driver: bool = False
    poor_vehicle: bool = False

    def __post_init__(self) -> None:
        if self.weather not in WEATHER:
            raise ValueError(f"weather must be one of {', '.join(WEATHER)}, got {self.weather!r}")
        if self.hour is not None and not 0 <= self.hour <= 23:
            raise ValueError(f"hour must be 0–23, got {self.hour}")
        if self.weekday is not None and not 0 <= self.weekday <= 6:
            raise ValueError(f"weekday must be 0 (Monday) … 6 (Sunday), got {self.weekday}")

    def factor(self) -> float:
        f = WEATHER[self.weather]
        if self.hour is not None:
            f *= HOUR_FACTOR[self.hour]
        if self.weekday is not None:
            f *= WEEKDAY_FACTOR[self.weekday]
            if self.hour is not None and (self.hour >= 22 and self.weekday in (4, 5) or
                                          self.hour <= 4 and self.weekday in (5, 6)):
                f *= WEEKEND_NIGHT
        if self.aggressive_driver:
            f *= 1.2
        if self.poor_vehicle:
            f *= 1.1
        return float(f)


@dataclass(frozen=True)
class SafetyModel:
    """A log-link count model ``E[crashes/yr] = exp([1, x]·β)`` and the severity shares."""

    beta: np.ndarray
    shares: np.ndarray
    source: str = ""

    @classmethod
    def shipped(cls) -> "SafetyModel":
        d = json.loads(SPF_PATH.read_text())
        return cls(np.asarray(d["beta"], float), np.asarray(d["severity_shares"], float), d.get("source", ""))

    def crashes_per_year(self, X: np.ndarray) -> np.ndarray:
        return np.exp(np.column_stack([np.ones(len(X)), X]) @ self.beta)

    def rri(self, aadt: np.ndarray, length_m: np.ndarray, speed_mps: np.ndarray, wide_shoulder: np.ndarray,
            conditions: Conditions | None = None) -> np.ndarray:
        """(6.2) per edge, times the §6.4 correction."""
        X = features(np.asarray(aadt, float), np.asarray(length_m) / 1609.344, np.asarray(speed_mps) / 0.44704,
                     np.where(wide_shoulder, 6.0, 0.0))
        n = self.crashes_per_year(X)[:, None] * self.shares[None, :]
        r = 0.1 * (n @ COSTS_USD) / np.maximum(np.asarray(aadt, float), 1.0)
        return r * (conditions or Conditions()).factor()


def edge_risk(highway: list[str], length_m: np.ndarray, speed_mps: np.ndarray, model: SafetyModel,
              conditions: Conditions | None = None, edge: np.ndarray | None = None,
              n_edges: int | None = None) -> np.ndarray:
    """RRI (6.2) of homogeneous pieces; with ``edge`` (the edge of each piece), summed per edge (6.9)."""
    aadt = np.array([DEFAULT_AADT.get(h, 500) for h in highway], float)
    wide = np.array([h in WIDE_SHOULDER for h in highway])
    r = model.rri(aadt, length_m, speed_mps, wide, conditions)
    if edge is None:
        return r
    return np.bincount(np.asarray(edge), weights=r, minlength=n_edges or int(np.max(edge)) + 1)
