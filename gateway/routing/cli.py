"""``v2c2v route``: plan on a generic graph file or on an OpenStreetMap extract."""
from __future__ import annotations

import json
import logging

from gateway.routing.planner import RouteError, Sigmoid, Weights

log = logging.getLogger(__name__)

WEIGHT_KEYS = ("time", "risk", "anomaly", "turn")


def parse_weights(text: str | None, sigmoid: str | None) -> Weights:
    """``time=1,risk=0.2,anomaly=0.1,turn=1`` and ``a,b,x0,k`` → :class:`Weights` (unknown keys refused)."""
    vals = {"time": 1.0, "risk": 0.0, "anomaly": 0.0, "turn": 0.0}
    if text:
        for part in text.split(","):
            if "=" not in part:
                raise ValueError(f"--weights: {part!r} is not key=value")
            k, v = (x.strip() for x in part.split("=", 1))
            if k not in vals:
                raise ValueError(f"--weights: unknown key {k!r} (one of {', '.join(WEIGHT_KEYS)})")
            try:
                vals[k] = float(v)
            except ValueError:
                raise ValueError(f"--weights: {k}={v!r} is not a number") from None
    sg = Sigmoid()
    if sigmoid:
        try:
            a, b, x0, kk = (float(x) for x in sigmoid.split(","))
        except ValueError:
            raise ValueError(f"--sigmoid: want a,b,x0,k, got {sigmoid!r}") from None
        sg = Sigmoid(a, b, x0, kk)
    return Weights(vals["time"], vals["risk"], vals["anomaly"], vals["turn"], sg)


def _latlon(text: str, flag: str) -> tuple[float, float]:
    try:
        lat, lon = (float(x) for x in text.split(","))
    except ValueError:
        raise ValueError(f"{flag}: want LAT,LON, got {text!r}") from None
    if abs(lat) > 90 or abs(lon) > 180:
        raise ValueError(f"{flag}: {text} is not a position")
    return lat, lon


def cmd_route(args) -> int:
    if bool(args.graph) == bool(args.map):
        raise ValueError("give --graph G.graphml or --map FILE.osm.pbf")
    if args.graph:
        from gateway.routing.generic import load_generic
        planner, names = load_generic(args.graph, args.turn_costs)
        index = {n: i for i, n in enumerate(names)}
        for flag, n in (("--from", args.from_), ("--to", args.to)):
            if n not in index:
                raise RouteError(f"{flag}: unknown node {n!r}")
        w = parse_weights(args.weights, args.sigmoid)
        r = planner.route(index[args.from_], index[args.to], w)
        print(json.dumps({"nodes": [names[i] for i in r.nodes], "cost": r.cost,
                          "totals": {k: r.totals[k] for k in ("time", "risk", "anomaly", "turn", "rwt")}}))
        return 0
    from gateway.routing.network import PROFILES, RoadNetwork
    net = RoadNetwork.from_osm(args.map, conditions=_conditions(args))
    a, b = _latlon(args.from_, "--from"), _latlon(args.to, "--to")
    if args.weights or args.sigmoid:
        w = parse_weights(args.weights, args.sigmoid)
        routes = {"custom": net.route(a, b, w)}
    else:
        names = list(PROFILES) if args.profile == "all" else [args.profile]
        routes = {p: net.route(a, b, PROFILES[p]) for p in names}
    out = {name: net.geojson(r, name) for name, r in routes.items()}
    print(json.dumps(out if len(out) > 1 else next(iter(out.values()))))
    if args.plot:
        from gateway.routing.plot import plot_routes
        log.info("plot written to %s", plot_routes(args.plot, net, routes))
    return 0


def _conditions(args):
    from gateway.routing.risk import Conditions
    return Conditions(weather=args.weather, hour=args.hour, weekday=args.weekday,
                      aggressive_driver=args.aggressive, poor_vehicle=args.poor_vehicle)


def add_parser(sub) -> None:
    r = sub.add_parser("route", help="safety- and comfort-based route planning (thesis ch. 6–7)")
    r.add_argument("--graph", help="GraphML with edge time (s), risk, anomaly, optional roughness")
    r.add_argument("--turn-costs", help="CSV from,via,to,cost of transition costs (IIC), with --graph")
    r.add_argument("--map", help="an OpenStreetMap extract (.osm.pbf)")
    r.add_argument("--from", dest="from_", required=True, help="node id (--graph) or LAT,LON (--map)")
    r.add_argument("--to", required=True)
    r.add_argument("--weights", help="time=1,risk=0.2,anomaly=0.1,turn=1")
    r.add_argument("--sigmoid", help="a,b,x0,k of the roughness weighting (7.3); default 1,1,0,1: plain time")
    r.add_argument("--profile", default="balanced", help="fastest, balanced, safe, comfortable or all (--map)")
    r.add_argument("--weather", default="clear", help="clear, rain, snow, fog (Table 6.3)")
    r.add_argument("--hour", type=int, help="hour of day 0–23 (§6.4.2)")
    r.add_argument("--weekday", type=int, help="0 = Monday … 6 = Sunday (§6.4.2)")
    r.add_argument("--aggressive", action="store_true", help="aggressive driver (×1.2, §6.4.3)")
    r.add_argument("--poor-vehicle", action="store_true", help="poorly maintained vehicle (×1.1, §6.4.3)")
    r.add_argument("--plot", help="PNG of the network with the routes")
    r.set_defaults(func=cmd_route)
