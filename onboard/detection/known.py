"""The cloud's map of confirmed anomalies, as the car uses it: is a candidate near one?

The cloud clusters the reports of many cars (ARSCA, thesis chapter 4) and shares its main
clusters (m-clusters) with vehicles (docs/link.md). A car that knows a confirmed anomaly lies
where one of its candidates is can accept that candidate on weaker evidence: the learned decision
(:class:`~onboard.detection.window.WindowDetector`) judges such a candidate against
``DetectorConfig.known_threshold`` instead of the model's own threshold (measured in
``benchmarks/cloud_map.py``; docs/estimation.md). The map changes no report elsewhere, and a car
without it detects as before: a lost or stale map is never less safe than no map.

Pure: cluster positions in, distances out. A distance is taken on the local east/north plane
between the two points (equirectangular at their mean latitude): for the few metres a decision
needs, right to far better than a centimetre anywhere off the poles, and to well under 1 % out to
tens of kilometres.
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
        self._lat = np.radians([a.lat for a in anomalies])
        self._lon = np.radians([a.lon for a in anomalies])

    def __len__(self) -> int:
        return len(self.anomalies)

    def distances_m(self, lat: float, lon: float) -> np.ndarray:
        """Metres from (lat, lon) to every known anomaly, in the map's order."""
        la, lo = math.radians(lat), math.radians(lon)
        dlon = (self._lon - lo + math.pi) % (2 * math.pi) - math.pi
        east = dlon * np.cos(0.5 * (self._lat + la)) * EARTH_R
        north = (self._lat - la) * EARTH_R
        return np.hypot(east, north)

    def nearest(self, lat: float, lon: float) -> tuple[KnownAnomaly, float] | None:
        """The closest known anomaly to (lat, lon) and its distance in metres; None for an empty map."""
        if not self.anomalies:
            return None
        d = self.distances_m(lat, lon)
        k = int(np.argmin(d))
        return self.anomalies[k], float(d[k])

    def within(self, lat: float, lon: float, radius_m: float) -> KnownAnomaly | None:
        """The closest known anomaly no further than ``radius_m`` from (lat, lon), or None."""
        hit = self.nearest(lat, lon)
        return hit[0] if hit is not None and hit[1] <= radius_m else None
