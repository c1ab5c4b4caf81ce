"""Case study (thesis §6.6, §7.4) on the Monaco OpenStreetMap extract: how the planned route changes
with the risk weight α, the time of day and the weather, and with potholes on the fastest route
(a simulated anomaly map: large potholes put on the middle third of the fastest route, since
there are no crowd reports for Monaco). Prints a table and writes the figure
(docs/figures/monaco-routes.png by default).

Run: python benchmarks/route_case_study.py [--out docs/figures/monaco-routes.png]
"""
from __future__ import annotations

import argparse
import logging
from pathlib import Path

from gateway.routing.network import PROFILES, RoadNetwork
from gateway.routing.plot import plot_routes
from gateway.routing.risk import Conditions

MAP = Path(__file__).resolve().parents[2] / "shared" / "data" / "osm" / "monaco.osm.pbf"
A, B = (43.7275, 7.4150), (43.7480, 7.4330)     # Fontvieille → Larvotto


def row(name, r, base=None):
    t, k = r.totals["time"], r.totals["risk"]
    same = "" if base is None else ("same as fastest" if r.edges == base.edges else "different")
    return f"{name:<34}{t / 60:>8.2f} min{k:>9.3f}{r.totals['anomaly']:>8.1f}{r.totals['turn']:>7.0f}  {same}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--map", default=str(MAP))
    ap.add_argument("--out", default="docs/figures/monaco-routes.png")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if not Path(args.map).is_file():
        raise SystemExit(f"map not found at {args.map}")
    net = RoadNetwork.from_osm(args.map)
    fast = net.route(A, B, PROFILES["fastest"])
    print(f"{'':<34}{'time':>12}{'RRI':>9}{'RAC':>8}{'IIC':>7}")
    print("α sweep (time + α·RRI, (6.10)), Pareto-different alternatives:")
    for al, r in net.alternatives(A, B):
        print(row(f"  α = {al:g} s per RRI unit", r, fast))
    print("balanced profile by conditions (§6.4):")
    for label, c in [("clear, 10:00 Wednesday", Conditions(hour=10, weekday=2)),
                     ("clear, 23:00 Saturday", Conditions(hour=23, weekday=5)),
                     ("snow, 10:00 Wednesday", Conditions(weather="snow", hour=10, weekday=2)),
                     ("snow, 23:00 Saturday, aggressive", Conditions(weather="snow", hour=23, weekday=5, aggressive_driver=True))]:
        print(row(f"  {label}", net.route(A, B, PROFILES["balanced"], c), fast))
    g = net.graph
    mid = fast.edges[len(fast.edges) // 3: 2 * len(fast.edges) // 3]
    clusters = [{"type": "Feature", "geometry": {"type": "Point", "coordinates": [float(g.geometry[e][len(g.geometry[e]) // 2][1]),
                                                                                  float(g.geometry[e][len(g.geometry[e]) // 2][0])]},
                 "properties": {"cluster_id": f"sim-{e}", "kind": "main", "label": "large_pothole_right"}} for e in mid]
    bumpy = RoadNetwork(g, clusters=clusters)
    print(f"with {len(clusters)} simulated large potholes on the fastest route's middle third:")
    routes = {}
    for name in PROFILES:
        routes[name] = bumpy.route(A, B, PROFILES[name])
        print(row(f"  {name}", routes[name], fast))
    out = plot_routes(args.out, bumpy, routes, title="Monaco, Fontvieille → Larvotto: routes by profile "
                                                      "(simulated potholes on the fastest route); © OpenStreetMap")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
