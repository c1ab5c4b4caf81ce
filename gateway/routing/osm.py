"""Load an OpenStreetMap extract (``.osm.pbf``, pyosmium) into a :class:`~gateway.routing.graph.RoadGraph`.

Drivable ways: ``highway`` of the classes in :data:`DEFAULT_SPEED_KMH` (motorway … service,
links, living streets); footways, paths, steps, tracks, cycleways, construction and
raceways are left out, as is ``access=no|private`` and ``area=yes``.  Direction:
``oneway=yes|true|1`` forward, ``-1|reverse`` backward, motorways and roundabouts
one-way by default.  Speed: ``maxspeed`` (km/h, ``mph``, or a ``XX:urban`` style
zone → the class default), else the class default below.  Lanes: ``lanes``
(per direction: half of a two-way total, at least 1), else 1.  Junction controls:
nodes tagged ``highway=traffic_signals`` / ``highway=stop``.  Ways are split at shared
nodes, then chains through nodes that are no junction (two ways meeting end to end) are
merged (:func:`~gateway.routing.graph.contract`).
"""
from __future__ import annotations

import logging
import re
from pathlib import Path

from gateway.routing.graph import RoadGraph, contract, graph_from_ways

log = logging.getLogger(__name__)

#: km/h where ``maxspeed`` is missing (urban defaults; Monaco is all urban)
DEFAULT_SPEED_KMH = {
    "motorway": 90, "motorway_link": 50, "trunk": 70, "trunk_link": 40, "primary": 50, "primary_link": 40,
    "secondary": 50, "secondary_link": 40, "tertiary": 40, "tertiary_link": 30, "unclassified": 30,
    "residential": 30, "living_street": 10, "service": 20,
}


class MapError(ValueError):
    """An OSM file that cannot be read or has no drivable road."""


def parse_maxspeed(value: str | None, highway: str) -> float:
    """Speed limit in m/s from an OSM ``maxspeed`` value (class default when absent or symbolic)."""
    default = DEFAULT_SPEED_KMH.get(highway, 30) / 3.6
    if not value:
        return default
    m = re.match(r"^\s*(\d+(?:\.\d+)?)\s*(mph|km/h|kmh)?\s*$", value)
    if not m:
        return default
    v = float(m.group(1))
    if v <= 0:
        return default
    return v * 0.44704 if m.group(2) == "mph" else v / 3.6


def load_osm(path: str | Path) -> RoadGraph:
    import osmium
    p = Path(path)
    if not p.is_file():
        raise MapError(f"{p}: no such file")
    ways, node_tags = [], {}
    try:
        fp = osmium.FileProcessor(str(p)).with_locations().with_filter(osmium.filter.KeyFilter("highway"))
        for o in fp:
            if isinstance(o, osmium.osm.Node):
                node_tags[o.id] = {"highway": o.tags.get("highway", ""), "crossing": o.tags.get("crossing", "")}
                continue
            if not isinstance(o, osmium.osm.Way):
                continue
            hw = o.tags.get("highway", "")
            if hw not in DEFAULT_SPEED_KMH or o.tags.get("access") in ("no", "private") or o.tags.get("area") == "yes":
                continue
            ow = o.tags.get("oneway", "")
            oneway = 1 if ow in ("yes", "true", "1") else -1 if ow in ("-1", "reverse") else 0
            if ow == "" and (hw == "motorway" or o.tags.get("junction") in ("roundabout", "circular")):
                oneway = 1
            try:
                nodes = [(n.ref, n.location.lat, n.location.lon) for n in o.nodes if n.location.valid()]
            except osmium.InvalidLocationError:
                continue
            lanes_tag = o.tags.get("lanes") or ""
            lanes = float(lanes_tag) if lanes_tag.replace(".", "", 1).isdigit() else 1.0
            if oneway == 0 and lanes_tag:
                lanes = max(1.0, lanes / 2.0)
            ways.append({"id": o.id, "nodes": nodes, "oneway": oneway, "highway": hw,
                         "speed_mps": parse_maxspeed(o.tags.get("maxspeed"), hw), "lanes": max(lanes, 1.0),
                         "surface": o.tags.get("surface", ""), "name": o.tags.get("name", "")})
    except RuntimeError as exc:
        raise MapError(f"{p}: not a readable OSM file: {exc}") from None
    if not ways:
        raise MapError(f"{p}: no drivable ways")
    g = contract(graph_from_ways(ways, node_tags))
    log.info("%s: %d ways → %d junctions, %d directed edges", p.name, len(ways), g.n_nodes, g.n_edges)
    return g
