"""The cloud's map of confirmed anomalies, as the car uses it: is a candidate near one?

The cloud clusters the reports of many cars (ARSCA, thesis chapter 4) and shares its main
clusters (m-clusters) with vehicles (docs/link.md). A car that knows a confirmed anomaly lies
where one of its candidates is can accept that candidate on weaker evidence: the learned decision
(:class:`~onboard.detection.window.WindowDetector`) judges such a candidate against
``DetectorConfig.known_threshold`` instead of the model's own threshold (measured in
``benchmarks/cloud_map.py``; docs/estimation.md). The map changes no report elsewhere, and a car
without it detects as before: a lost or stale map is never less safe than no map.

Pure: cluster positions in, distances out. Positions go to a local east/north plane around the
map's first cluster (equirectangular, as :mod:`onboard.positioning` does): metres are right to
well under 1 % over a region of a few hundred kilometres.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

EARTH_R = 6_378_137.0


@dataclass(frozen=True)
class KnownAnomaly:
    """One main cluster of the cloud's map (cluster contract, ``../shared/contracts/reports.md``)."""

    cluster_id: str
    lat: float
    lon: float
    label: str = ""


class KnownAnomalies:
    """A set of confirmed anomaly positions, queried by distance (brute force over a few thousand
    is a few microseconds; queries come only for candidates near the decision threshold)."""

    def __init__(self, anomalies: list[KnownAnomaly]) -> None:
        for a in anomalies:
            if not (math.isfinite(a.lat) and math.isfinite(a.lon) and abs(a.lat) <= 90 and abs(a.lon) <= 180):
                raise ValueError(f"known anomaly {a.cluster_id!r}: position ({a.lat}, {a.lon}) is not a place")
        self.anomalies = list(anomalies)
        self._lat0 = anomalies[0].lat if anomalies else 0.0
        self._lon0 = anomalies[0].lon if anomalies else 0.0
        self._k = math.cos(math.radians(self._lat0))
        self._en = np.array([self._local(a.lat, a.lon) for a in anomalies], float).reshape(-1, 2)

    def __len__(self) -> int:
        return len(self.anomalies)

    def _local(self, lat: float, lon: float) -> tuple[float, float]:
        dlon = (lon - self._lon0 + 180.0) % 360.0 - 180.0
        return (math.radians(dlon) * EARTH_R * self._k, math.radians(lat - self._lat0) * EARTH_R)

    def nearest(self, lat: float, lon: float) -> tuple[KnownAnomaly, float] | None:
        """The closest known anomaly to (lat, lon) and its distance in metres; None for an empty map."""
        if not self.anomalies:
            return None
        e, n = self._local(lat, lon)
        d2 = (self._en[:, 0] - e) ** 2 + (self._en[:, 1] - n) ** 2
        k = int(np.argmin(d2))
        return self.anomalies[k], float(math.sqrt(d2[k]))

    def within(self, lat: float, lon: float, radius_m: float) -> KnownAnomaly | None:
        """The closest known anomaly no further than ``radius_m`` from (lat, lon), or None."""
        hit = self.nearest(lat, lon)
        return hit[0] if hit is not None and hit[1] <= radius_m else None
