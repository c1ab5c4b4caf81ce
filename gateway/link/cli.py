"""CLIs of the link: ``gateway upload``, ``gateway ingest``, ``gateway publish-map``, ``gateway reports``,
``gateway modes``, ``gateway routes``."""
from __future__ import annotations

import json
import logging
import signal
import sys
import threading
import time
from pathlib import Path

from gateway.link.outbox import Outbox
from gateway.link.uploader import Uploader, enqueue_report, parse_broker_url
from onboard.errors import V2C2VError
from onboard.reports import ReportError, validate_report

log = logging.getLogger(__name__)


def cmd_upload(args) -> int:
    """Put the reports of a file through the outbox; exit 0 once the broker acknowledged every one."""
    broker = parse_broker_url(args.broker)
    path = Path(args.reports)
    if not path.exists():
        raise V2C2VError(f"{path}: report file not found")
    outbox = Outbox(args.outbox)
    queued = refused = repeats = 0
    with path.open(errors="replace") as fh:
        for lineno, line in enumerate(fh, 1):
            if not line.strip():
                continue
            try:
                rep = validate_report(json.loads(line))
            except (json.JSONDecodeError, ReportError) as exc:
                refused += 1
                print(f"line {lineno}: refused: {exc}", file=sys.stderr)
                continue
            if rep["vehicle_id"] != args.vehicle_id:
                refused += 1
                print(f"line {lineno}: refused: vehicle_id {rep['vehicle_id']!r} is not {args.vehicle_id!r}",
                      file=sys.stderr)
                continue
            if enqueue_report(outbox, rep, time.time()):
                queued += 1
            else:
                repeats += 1
    up = Uploader(args.vehicle_id, args.outbox, broker).start()
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *a: stop.set())
    signal.signal(signal.SIGINT, lambda *a: stop.set())
    t_end = None if args.timeout is None else time.monotonic() + args.timeout
    rc = 0
    while outbox.count() > 0:
        if stop.is_set() or (t_end is not None and time.monotonic() > t_end):
            rc = 3
            break
        time.sleep(0.05)
    up.stop()
    left = outbox.count()
    print(json.dumps({"queued": queued, "already_sent_or_queued": repeats, "refused": refused, "left_in_outbox": left,
                      "published": up.stats.published, "acked": up.stats.acked, "reconnects": up.stats.disconnects,
                      "outbox": outbox.stats()}))
    return rc if left else 0


def cmd_ingest(args) -> int:
    from gateway.link.ingest import IngestWorker
    from gateway.store import ReportSink, open_store
    broker = parse_broker_url(args.broker)
    store = open_store(args.store)
    sink: ReportSink = store
    if args.map:
        from gateway.clustering.pgmap import PgClusterMap, PgMapSink
        sink = PgMapSink(store, PgClusterMap(args.map))
    worker = IngestWorker(broker, sink, group=args.group, worker_id=args.worker_id, segment_sink=store)
    _run_until_signal(worker)
    print(json.dumps({**worker.stats.as_dict(), "stored_total": store.count()}))
    return 0


def cmd_publish_map(args) -> int:
    """Publish the shared PostgreSQL map (``gateway ingest --map``) per tile, retained, until SIGTERM."""
    from dataclasses import asdict

    import psycopg

    from gateway.clustering.pgmap import PgClusterMap
    from gateway.link.map_publisher import MapPublisher
    broker = parse_broker_url(args.broker)
    cmap = PgClusterMap(args.map)            # an unreachable database is refused here, before the link

    def read() -> list[dict] | None:
        try:
            return cmap.features()          # through the day before the latest report's, as gateway serve's
        except (psycopg.OperationalError, ValueError) as exc:    # ValueError: it could not connect again
            log.warning("the map could not be read (%s); the tiles keep what they had, the next round tries "
                        "again", str(exc).strip())
            return None
    try:
        publisher = MapPublisher(broker, read, args.period)
    except ValueError as exc:
        raise V2C2VError(f"--period: {exc}") from None
    _run_until_signal(publisher)
    print(json.dumps(asdict(publisher.stats)))
    return 0


def _run_until_signal(worker) -> None:
    """Run a network worker until SIGTERM or SIGINT, then stop it cleanly."""
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *a: stop.set())
    signal.signal(signal.SIGINT, lambda *a: stop.set())
    worker.start()
    while not stop.is_set():
        stop.wait(0.2)
    worker.stop()


def _cluster_source(store, shared_map: str | None):
    """The main clusters a service reads at each refresh, maintained through its clock: the shared
    PostgreSQL map the ingest workers update (``--shared-map``), or the store's reports followed into
    a map of the service's own."""
    if shared_map:
        from gateway.clustering.pgmap import PgClusterMap
        cmap = PgClusterMap(shared_map)         # read by the refresher's thread only
        return lambda now: cmap.features(now=now)
    from gateway.store_follow import MapFollower
    return MapFollower(store).features


def cmd_modes(args) -> int:
    """Answer mode requests from the road preview (roughness segments + main clusters in the store)."""
    from gateway.link.modes_responder import ModeResponder, PreviewSource
    from gateway.modes.quartercar import QuarterCar
    from gateway.modes.service import ModeServiceConfig
    from gateway.store import open_store
    from onboard.vehicle import load_vehicle
    broker = parse_broker_url(args.broker)
    store = open_store(args.store)
    vehicle = load_vehicle(args.vehicle)
    from gateway.store_follow import SegmentFollower
    cfg = ModeServiceConfig(horizon_s=args.horizon, validity_s=args.validity)
    table = None
    if args.reset_table:
        from onboard.pothole.reset import ResetTable
        try:
            table = ResetTable.from_json(json.loads(Path(args.reset_table).read_text()))
        except (OSError, ValueError, KeyError) as exc:
            raise ValueError(f"--reset-table {args.reset_table}: {exc}") from None
    if not args.refresh > 0:
        raise V2C2VError(f"--refresh: must be > 0 s, got {args.refresh}")
    log.info("reading the store (the road preview and the anomaly map)...")
    source = PreviewSource(SegmentFollower(store).segments, _cluster_source(store, args.shared_map),
                           refresh_s=args.refresh).start()      # then refreshed in its own thread
    worker = ModeResponder(broker, source, QuarterCar.from_vehicle(vehicle), vehicle.cg_to_left_m, cfg,
                           group=args.group, worker_id=args.worker_id, reset_table=table)
    try:
        _run_until_signal(worker)
    finally:
        source.stop()
    print(json.dumps(worker.stats.as_dict()))
    return 0


def cmd_routes(args) -> int:
    """Answer route requests on the road map until SIGTERM."""
    from gateway.link.route_responder import NetworkSource, RouteResponder
    from gateway.routing.network import RoadNetwork
    broker = parse_broker_url(args.broker)
    if not args.refresh > 0:
        raise V2C2VError(f"--refresh: must be > 0 s, got {args.refresh}")
    if args.shared_map and not args.store:
        raise V2C2VError("--shared-map needs --store (the roughness segments come from the store)")
    network = RoadNetwork.from_osm(args.map)
    source = None
    if args.store:
        from gateway.store import open_store
        from gateway.store_follow import SegmentFollower
        store = open_store(args.store)
        log.info("reading the store (roughness segments and the anomaly map)...")
        source = NetworkSource(network, SegmentFollower(store).segments, _cluster_source(store, args.shared_map),
                               refresh_s=args.refresh).start()      # then refreshed in its own thread
    worker = RouteResponder(broker, source or network, group=args.group, worker_id=args.worker_id)
    try:
        _run_until_signal(worker)
    finally:
        if source is not None:
            source.stop()
    print(json.dumps(worker.stats.as_dict()))
    return 0


def cmd_reports(args) -> int:
    from gateway.store import open_store
    store = open_store(args.store)
    if args.count:
        print(store.count())
    return 0


def add_parsers(gw) -> None:
    u = gw.add_parser("upload", help="vehicle side: send a report file through the outbox to the broker")
    u.add_argument("reports")
    u.add_argument("--broker", required=True, help="mqtt://HOST:PORT (user:pass@ for authentication)")
    u.add_argument("--vehicle-id", required=True)
    u.add_argument("--outbox", required=True, help="the outbox SQLite file (kept across restarts)")
    u.add_argument("--timeout", type=float, help="give up after this many seconds (exit 3)")
    u.set_defaults(func=cmd_upload)
    i = gw.add_parser("ingest", help="cloud side: ingest reports from the broker into a store until SIGTERM")
    i.add_argument("--broker", required=True)
    i.add_argument("--store", required=True, help="sqlite:///FILE")
    i.add_argument("--group", default="ingest", help="shared-subscription group")
    i.add_argument("--worker-id", default="w1")
    i.add_argument("--map", help="postgresql://… : also update the shared cluster map (several workers may)")
    i.set_defaults(func=cmd_ingest)
    pm = gw.add_parser("publish-map", help="cloud side: publish the shared PostgreSQL map to the cars, per tile "
                                           "(retained), until SIGTERM")
    pm.add_argument("--broker", required=True)
    pm.add_argument("--map", required=True, help="postgresql://… : the map the ingest workers update (ingest --map)")
    pm.add_argument("--period", type=float, default=60.0, help="read the map and publish changed tiles every … s")
    pm.set_defaults(func=cmd_publish_map)
    m = gw.add_parser("modes", help="cloud side: answer damping-mode requests (thesis ch. 5) until SIGTERM")
    m.add_argument("--broker", required=True)
    m.add_argument("--store", required=True, help="sqlite:///FILE or postgresql://… (reports and roughness segments)")
    m.add_argument("--vehicle", default=str(__import__("onboard.vehicle", fromlist=["x"]).default_vehicle_path()),
                   help="vehicle file of the fleet (quarter-car of ch. 5)")
    m.add_argument("--horizon", type=float, default=10.0, help="look-ahead horizon T (s)")
    m.add_argument("--validity", type=float, default=2.0, help="how long a command holds (s, ≤ 5)")
    m.add_argument("--refresh", type=float, default=10.0, help="take what the store got since into the preview every … s")
    m.add_argument("--shared-map", metavar="postgresql://…",
                   help="the anomaly map the ingest workers share (ingest --map), instead of one from the store's reports")
    m.add_argument("--reset-table", help="multi-phase pothole resets (v2c2v pothole reset-table); default: free fall")
    m.add_argument("--group", default="modes", help="shared-subscription group")
    m.add_argument("--worker-id", default="m1")
    m.set_defaults(func=cmd_modes)
    ro = gw.add_parser("routes", help="cloud side: answer route requests (thesis ch. 6–7) until SIGTERM")
    ro.add_argument("--broker", required=True)
    ro.add_argument("--map", required=True, help="OpenStreetMap extract (.osm.pbf)")
    ro.add_argument("--store", help="sqlite:///FILE or postgresql://…: potholes and roughness for comfort")
    ro.add_argument("--shared-map", metavar="postgresql://…",
                    help="with --store: the anomaly map the ingest workers share, instead of one from the store's reports")
    ro.add_argument("--refresh", type=float, default=60.0,
                    help="take the segments and reports the store got since into the network every … s")
    ro.add_argument("--group", default="routes")
    ro.add_argument("--worker-id", default="r1")
    ro.set_defaults(func=cmd_routes)
    r = gw.add_parser("reports", help="query the report store")
    r.add_argument("--store", required=True)
    r.add_argument("--count", action="store_true", help="print the number of distinct reports stored")
    r.set_defaults(func=cmd_reports)
