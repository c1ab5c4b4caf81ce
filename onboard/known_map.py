"""Read the cloud's anomaly map (a cluster snapshot) for the car: ``--known-clusters FILE|URL``.

The format is the cluster contract (``../shared/contracts/reports.md``, "Cluster snapshots"): a
GeoJSON FeatureCollection, one Point feature per cluster, as ``GET /clusters`` and
``v2c2v gateway cluster --out`` write it. An ``http://`` or ``https://`` source is fetched once
(``GET``, ``timeout_s``), e.g. ``http://CLOUD:8080/clusters?bbox=…`` from ``v2c2v gateway serve``. The car keeps the ``main`` clusters (the ones the
cloud shares with vehicles) and skips outliers. A feature that breaks the contract is skipped with
its reason logged (the others are kept); a file or URL that cannot be read, is not JSON or not a
FeatureCollection is refused with a :class:`~onboard.errors.ConfigError` naming it.
"""
from __future__ import annotations

import http.client
import json
import logging
import math
import os
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from onboard.detection.known import KnownAnomalies, KnownAnomaly
from onboard.errors import ConfigError

log = logging.getLogger(__name__)


@dataclass
class MapLoad:
    """What a cluster snapshot gave: the main clusters, and how many features were left out."""

    known: KnownAnomalies
    outliers: int = 0
    broken: int = 0
    body: bytes = b""         # the snapshot as read (what a cache keeps)


def _anomaly(feat: Any) -> KnownAnomaly | str:
    """The feature's main cluster, or the reason it is not one ("outlier" for an o-cluster)."""
    if not isinstance(feat, dict) or feat.get("type") != "Feature":
        return "not a GeoJSON Feature"
    geom, props = feat.get("geometry"), feat.get("properties")
    if not isinstance(geom, dict) or geom.get("type") != "Point":
        return "geometry: not a Point"
    if not isinstance(props, dict):
        return "properties: missing"
    coords = geom.get("coordinates")
    if not (isinstance(coords, list) and len(coords) >= 2
            and all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in coords[:2])):
        return "coordinates: must be [lon, lat] numbers"
    lon, lat = float(coords[0]), float(coords[1])
    if not (math.isfinite(lon) and math.isfinite(lat) and abs(lon) <= 180 and abs(lat) <= 90):
        return f"coordinates: [{lon}, {lat}] out of range"
    kind = props.get("kind")
    if kind == "outlier":
        return "outlier"
    if kind != "main":
        return f"kind: must be 'main' or 'outlier', got {kind!r}"
    cid = props.get("cluster_id")
    if not isinstance(cid, str) or not cid:
        return "cluster_id: must be a non-empty string"
    label = props.get("label", "")
    return KnownAnomaly(cid, lat, lon, label if isinstance(label, str) else "")


def parse_cluster_map(obj: Any, source: str = "cluster map") -> MapLoad:
    """The main clusters of a decoded cluster snapshot (see the module docstring)."""
    if not isinstance(obj, dict) or obj.get("type") != "FeatureCollection" or not isinstance(obj.get("features"), list):
        raise ConfigError(f"{source}: not a GeoJSON FeatureCollection with a features list")
    keep: list[KnownAnomaly] = []
    outliers = broken = 0
    for k, feat in enumerate(obj["features"]):
        got = _anomaly(feat)
        if isinstance(got, KnownAnomaly):
            keep.append(got)
        elif got == "outlier":
            outliers += 1
        else:
            broken += 1
            log.warning("%s: feature %d skipped: %s", source, k, got)
    return MapLoad(KnownAnomalies(keep), outliers, broken)


MAX_MAP_BYTES = 64 << 20      # a fetched map larger than this is refused (a city's clusters are a few MB)


def _fetch(url: str, timeout_s: float) -> bytes:
    """The body of ``GET url``; :class:`ConfigError` on any failure (HTTP status, network, too large)."""
    req = urllib.request.Request(url, headers={"Accept": "application/geo+json, application/json"})
    try:
        with urllib.request.urlopen(req, timeout=timeout_s) as resp:     # noqa: S310 (http/https checked)
            body = resp.read(MAX_MAP_BYTES + 1)
            declared = resp.headers.get("Content-Length")
    except urllib.error.HTTPError as exc:
        raise ConfigError(f"{url}: cannot fetch the cluster map: HTTP {exc.code} {exc.reason}") from None
    except (urllib.error.URLError, OSError, ValueError, http.client.HTTPException) as exc:   # e.g. IncompleteRead
        reason = getattr(exc, "reason", None) or exc
        raise ConfigError(f"{url}: cannot fetch the cluster map: {reason}") from None
    if declared is not None and declared.isdigit() and len(body) < int(declared) <= MAX_MAP_BYTES:
        raise ConfigError(f"{url}: cannot fetch the cluster map: cut off after {len(body)} of {declared} bytes")
    if len(body) > MAX_MAP_BYTES:
        raise ConfigError(f"{url}: the cluster map is larger than {MAX_MAP_BYTES >> 20} MB")
    return body


def is_url(source: str | Path) -> bool:
    return str(source).startswith(("http://", "https://"))


def write_map_cache(path: str | Path, body: bytes) -> None:
    """Keep a fetched snapshot on disk for the next start: written beside ``path`` and renamed over
    it (fsynced first), so a power cut leaves the old cache or the new one, never half of one."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write(body)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def load_cluster_map(source: str | Path, timeout_s: float = 10.0) -> MapLoad:
    """Read a cluster snapshot (GeoJSON) from a file or an ``http(s)://`` URL; :class:`ConfigError` if
    it cannot be read or is not one."""
    name = str(source)
    try:
        if is_url(name):
            raw = _fetch(name, timeout_s)
        else:
            raw = Path(source).read_bytes()
        obj = json.loads(raw.decode("utf-8"))
    except OSError as exc:
        raise ConfigError(f"{name}: cannot read the cluster map: {exc.strerror or exc}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{name}: the cluster map is not JSON: {exc}") from None
    got = parse_cluster_map(obj, name)
    got.body = raw
    log.info("%s: %d main clusters (%d outliers, %d broken features skipped)", name, len(got.known), got.outliers,
             got.broken)
    return got
