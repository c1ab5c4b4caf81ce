"""The cloud's map over the link, cut into tiles (docs/link.md, "The map over the link").

The cloud publishes its main clusters per Web-Mercator tile (the slippy-map scheme, zoom
:data:`MAP_ZOOM`) as *retained* MQTT messages, one per tile, on ``v2c2v/v1/map/{z}/{x}/{y}``. A car
subscribes to the 3×3 tiles around it and moves the subscription as it drives: the broker hands it
each tile's latest snapshot at once, with no request and no second channel. A payload is the
cluster contract's FeatureCollection (``../shared/contracts/reports.md``), main clusters only, with
three foreign members GeoJSON allows: ``schema`` (1), ``tile`` ([z, x, y]) and ``generated`` (epoch s).
A tile that has lost its last cluster is published as an empty collection, so a car learns that
too. The tile arithmetic and the payloads are pure (positions and features in, tiles and bytes
out); :class:`TileCollector` is the car's side, which checks what arrives and logs what it refuses.
"""
from __future__ import annotations

import json
import logging
import math
from typing import Iterable

from onboard.detection.known import KnownAnomalies, KnownAnomaly
from onboard.errors import ConfigError
from onboard.known_map import parse_cluster_map

log = logging.getLogger(__name__)

MAP_PREFIX = "v2c2v/v1/map"
MAP_ZOOM = 14                 # tiles of 2.4 km × cos(lat): 1.8 km at 42° N; 3×3 of them reach ≥ 1.8 km ahead
MAX_TILE_BYTES = 4 << 20      # a car refuses a tile payload larger than this
Tile = tuple[int, int, int]   # (z, x, y)


def tile_of(lat: float, lon: float, zoom: int = MAP_ZOOM) -> Tile:
    """The slippy-map tile holding (lat, lon) (latitudes clamped to Web Mercator's ±85.0511°)."""
    if not (math.isfinite(lat) and math.isfinite(lon)):
        raise ValueError(f"tile_of: ({lat}, {lon}) is not a place")
    n = 1 << zoom
    lat = max(min(lat, 85.05112878), -85.05112878)
    x = int(math.floor((lon + 180.0) / 360.0 * n)) % n
    y = int(math.floor((1.0 - math.asinh(math.tan(math.radians(lat))) / math.pi) / 2.0 * n))
    return zoom, x, min(max(y, 0), n - 1)


def tiles_around(lat: float, lon: float, zoom: int = MAP_ZOOM) -> set[Tile]:
    """The tile holding (lat, lon) and its eight neighbours (x wraps at the antimeridian)."""
    z, x, y = tile_of(lat, lon, zoom)
    n = 1 << z
    return {(z, (x + i) % n, y + j) for i in (-1, 0, 1) for j in (-1, 0, 1) if 0 <= y + j < n}


def topic(tile: Tile) -> str:
    z, x, y = tile
    return f"{MAP_PREFIX}/{z}/{x}/{y}"


def tile_of_topic(name: str) -> Tile | None:
    """The tile a map topic names, or None for any other topic."""
    if not name.startswith(MAP_PREFIX + "/"):
        return None
    parts = name[len(MAP_PREFIX) + 1:].split("/")
    if len(parts) != 3 or not all(p.isascii() and p.isdigit() for p in parts):
        return None
    z, x, y = (int(p) for p in parts)
    return (z, x, y) if 0 <= z <= 24 and x < (1 << z) and y < (1 << z) else None


def split_by_tile(features: Iterable[dict], zoom: int = MAP_ZOOM) -> dict[Tile, list[dict]]:
    """The main-cluster features by the tile their point lies in (others, and features without a
    usable point, are left out: the car skips them anyway)."""
    out: dict[Tile, list[dict]] = {}
    for f in features:
        try:
            lon, lat = f["geometry"]["coordinates"][:2]
            if f["properties"]["kind"] != "main":
                continue
            t = tile_of(float(lat), float(lon), zoom)
        except (KeyError, TypeError, ValueError):
            continue
        out.setdefault(t, []).append(f)
    return out


def tile_payload(tile: Tile, features: list[dict], generated: float) -> bytes:
    """The retained message for one tile: the cluster contract's FeatureCollection plus foreign members."""
    return json.dumps({"type": "FeatureCollection", "schema": 1, "tile": list(tile), "generated": generated,
                       "features": sorted(features, key=lambda f: f["properties"]["cluster_id"])},
                      separators=(",", ":")).encode()


class TileCollector:
    """Vehicle side: the tiles' latest snapshots, merged into the map the car uses.

    Each tile payload is checked (size, JSON, the cluster contract through
    :func:`onboard.known_map.parse_cluster_map`, the ``tile`` it claims against its topic's); a broken
    one is refused, counted and logged, and the tile keeps what it had."""

    def __init__(self) -> None:
        self.tiles: dict[Tile, list[KnownAnomaly]] = {}
        self.features: dict[Tile, list[dict]] = {}     # each tile's main-cluster features, as they came
        self.received = 0
        self.refused = 0

    def offer(self, tile: Tile, payload: bytes) -> bool:
        """Take one tile's snapshot; True if the map changed."""
        self.received += 1
        name = topic(tile)
        reason = None
        if len(payload) > MAX_TILE_BYTES:
            reason = f"{len(payload)} bytes > {MAX_TILE_BYTES}"
        else:
            try:
                obj = json.loads(payload)
                if not isinstance(obj, dict):
                    raise ValueError("not a JSON object")
                if obj.get("schema") != 1 or obj.get("tile") != list(tile):
                    raise ValueError(f"needs schema 1 and tile {list(tile)}, got schema {obj.get('schema')!r} "
                                     f"and tile {obj.get('tile')!r}")
                got = parse_cluster_map(obj, name).known.anomalies
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                reason = f"not JSON: {exc}"
            except (ConfigError, ValueError) as exc:
                reason = str(exc)
        if reason is not None:
            self.refused += 1
            if self.refused <= 100:
                log.warning("map tile %s refused (the tile keeps what it had): %s", name, reason)
            return False
        if self.tiles.get(tile) == got:
            return False
        self.tiles[tile] = got
        self.features[tile] = [f for f in obj["features"] if isinstance(f, dict)
                               and isinstance(f.get("properties"), dict) and f["properties"].get("kind") == "main"]
        return True

    def keep_only(self, tiles: set[Tile]) -> bool:
        """Forget the tiles the car has left; True if the map changed."""
        gone = [t for t in self.tiles if t not in tiles]
        for t in gone:
            del self.tiles[t]
            self.features.pop(t, None)
        return bool(gone)

    def snapshot(self) -> bytes:
        """The tiles' clusters as one cluster snapshot (what ``--known-cache`` keeps for the next start)."""
        return json.dumps({"type": "FeatureCollection",
                           "features": [f for t in sorted(self.features) for f in self.features[t]]},
                          separators=(",", ":")).encode()

    def known(self) -> KnownAnomalies:
        """The merged map of the tiles held (a tile's clusters lie in it, so no cluster comes twice)."""
        return KnownAnomalies([a for t in sorted(self.tiles) for a in self.tiles[t]])
