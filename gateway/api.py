"""HTTP API of the anomaly map (FastAPI; OpenAPI docs at /docs).

    GET  /health                         liveness and counts
    GET  /metrics                        Prometheus text format
    GET  /clusters?bbox=&kind=           main clusters (or outliers, or all) as a GeoJSON FeatureCollection
    GET  /clusters/{cluster_id}          one cluster as a GeoJSON Feature
    POST /clusters/{cluster_id}/repaired road agencies: mark repaired (Authorization: Bearer TOKEN)
    GET  /route?from=LAT,LON&to=LAT,LON&profile=&weather=&hour=&weekday=
                                         planned routes (with --map): a GeoJSON FeatureCollection, one
                                         LineString per profile with its per-metric totals
    GET  /                               a map page (SVG, no tiles, no internet needed)

Bad requests get a 4xx with a reason, never a 5xx.
"""
from __future__ import annotations

import hmac
import time
from typing import TYPE_CHECKING, Any, Callable

from fastapi import FastAPI, Header, HTTPException, Query
from fastapi.responses import HTMLResponse, PlainTextResponse

from gateway.clustering.service import ClusterService

if TYPE_CHECKING:
    from gateway.clustering.pgview import PgMapView


def parse_bbox(text: str) -> tuple[float, float, float, float]:
    parts = text.split(",")
    if len(parts) != 4:
        raise HTTPException(422, "bbox must be min_lon,min_lat,max_lon,max_lat")
    try:
        lo0, la0, lo1, la1 = (float(p) for p in parts)
    except ValueError:
        raise HTTPException(422, "bbox values must be numbers") from None
    if not (-180 <= lo0 <= lo1 <= 180 and -90 <= la0 <= la1 <= 90):
        raise HTTPException(422, "bbox must satisfy -180 <= min_lon <= max_lon <= 180 and -90 <= min_lat <= max_lat <= 90")
    return lo0, la0, lo1, la1


def _latlon(text: str, name: str) -> tuple[float, float]:
    try:
        lat, lon = (float(x) for x in text.split(","))
    except ValueError:
        raise HTTPException(422, f"{name} must be LAT,LON") from None
    if not (abs(lat) <= 90 and abs(lon) <= 180):
        raise HTTPException(422, f"{name} is not a position")
    return lat, lon


def create_app(service: "ClusterService | PgMapView", token: str | None = None, ingest_stats=None,
               network=None) -> FastAPI:
    """The API over ``service``: the one-process map, or the shared PostgreSQL map's view."""
    app = FastAPI(title="v2c2v anomaly map", version="1",
                  description="Road anomaly clusters (ARSCA, thesis chapter 4) from crowdsourced vehicle reports.")
    started = time.time()

    @app.get("/route")
    def route(from_: str = Query(..., alias="from"), to: str = Query(...), profile: str = "all",
              weather: str = "clear", hour: int | None = None, weekday: int | None = None) -> dict:
        if network is None:
            raise HTTPException(404, "no road map loaded (serve --map FILE.osm.pbf)")
        net = network.get(time.time()) if hasattr(network, "get") else network     # a NetworkSource: its latest
        from gateway.routing.network import PROFILES
        from gateway.routing.planner import RouteError
        from gateway.routing.risk import Conditions
        a, b = _latlon(from_, "from"), _latlon(to, "to")
        names = list(PROFILES) if profile == "all" else [profile]
        if any(n not in PROFILES for n in names):
            raise HTTPException(422, f"profile must be all or one of {', '.join(PROFILES)}")
        try:
            cond = Conditions(weather=weather, hour=hour, weekday=weekday)
            feats = [net.geojson(net.route(a, b, PROFILES[n], cond), n) for n in names]
        except RouteError as exc:
            raise HTTPException(404, str(exc)) from None
        except ValueError as exc:
            raise HTTPException(422, str(exc)) from None
        return {"type": "FeatureCollection", "features": feats}

    @app.get("/health")
    def health() -> dict:
        return {"status": "ok", "uptime_s": round(time.time() - started, 1), "reports": service.stats.reports,
                "clusters": service.counts()}

    @app.get("/metrics", response_class=PlainTextResponse)
    def metrics() -> str:
        c = service.counts()
        ev = service.event_counts()
        lines = ["# TYPE v2c2v_reports_total counter", f"v2c2v_reports_total {service.stats.reports}",
                 "# HELP v2c2v_assisted_reports_total reports a car made because the map held a cluster there",
                 "# TYPE v2c2v_assisted_reports_total counter", f"v2c2v_assisted_reports_total {ev['assisted']}",
                 "# TYPE v2c2v_clusters gauge", f'v2c2v_clusters{{kind="main"}} {c["main"]}',
                 f'v2c2v_clusters{{kind="outlier"}} {c["outlier"]}',
                 "# TYPE v2c2v_cluster_events_total counter"]
        for k in ("promoted", "demoted", "pruned", "merged"):
            if k in ev:
                lines.append(f'v2c2v_cluster_events_total{{event="{k}"}} {ev[k]}')
        lines.append(f"v2c2v_repaired_total {service.stats.repaired}")
        if ingest_stats is not None:
            st = ingest_stats()
            lines += ["# TYPE v2c2v_ingest_messages_total counter",
                      f'v2c2v_ingest_messages_total{{result="stored"}} {st.stored}',
                      f'v2c2v_ingest_messages_total{{result="duplicate"}} {st.duplicates}']
            for reason, n in st.refused.items():
                lines.append(f'v2c2v_ingest_messages_total{{result="refused",reason="{reason}"}} {n}')
        return "\n".join(lines) + "\n"

    @app.get("/clusters")
    def clusters(bbox: str | None = Query(None, description="min_lon,min_lat,max_lon,max_lat"),
                 kind: str = Query("main", pattern="^(main|outlier|all)$")) -> dict:
        box = parse_bbox(bbox) if bbox is not None else None
        return {"type": "FeatureCollection", "features": service.features(box, None if kind == "all" else kind)}

    @app.get("/clusters/{cluster_id}")
    def cluster(cluster_id: str) -> dict:
        f = service.feature(cluster_id)
        if f is None:
            raise HTTPException(404, f"no cluster {cluster_id!r}")
        return f

    @app.post("/clusters/{cluster_id}/repaired")
    def repaired(cluster_id: str, authorization: str | None = Header(None)) -> dict:
        if token is None:
            raise HTTPException(403, "maintenance is disabled (no token configured)")
        if not authorization or not authorization.startswith("Bearer ") or \
                not hmac.compare_digest(authorization[7:], token):
            raise HTTPException(401, "a valid Bearer token is required")
        if not service.mark_repaired(cluster_id):
            raise HTTPException(404, f"no cluster {cluster_id!r}")
        return {"cluster_id": cluster_id, "kind": "outlier", "status": "marked repaired"}

    @app.get("/", response_class=HTMLResponse)
    def page() -> str:
        return MAP_PAGE

    return app


MAP_PAGE = """<!doctype html><html><head><meta charset="utf-8"><title>v2c2v anomaly map</title>
<style>body{font-family:sans-serif;margin:1em}svg{border:1px solid #ccc;background:#fafafa}</style></head>
<body><h1>v2c2v anomaly map</h1><p id="info">loading…</p><svg id="map" width="900" height="650"></svg>
<script>
async function draw(){
  const r = await fetch('clusters?kind=all'); const fc = await r.json();
  const f = fc.features; const svg = document.getElementById('map');
  document.getElementById('info').textContent = f.filter(x=>x.properties.kind==='main').length + ' main clusters (red), ' +
     f.filter(x=>x.properties.kind!=='main').length + ' outliers (black); ellipses at the chi-square bound';
  if(!f.length) return;
  const lons=f.map(x=>x.geometry.coordinates[0]), lats=f.map(x=>x.geometry.coordinates[1]);
  const lat0=(Math.min(...lats)+Math.max(...lats))/2, kx=111320*Math.cos(lat0*Math.PI/180), ky=110540;
  const xs=lons.map(v=>v*kx), ys=lats.map(v=>v*ky);
  const x0=Math.min(...xs)-50, x1=Math.max(...xs)+50, y0=Math.min(...ys)-50, y1=Math.max(...ys)+50;
  const s=Math.min(900/(x1-x0), 650/(y1-y0));
  for(const c of f){
    const [lon,lat]=c.geometry.coordinates, C=c.properties.cov_deg2;
    const a=C[0][0]*kx*kx, b=C[0][1]*kx*ky, d=C[1][1]*ky*ky, tr=a+d, det=a*d-b*b;
    const l1=tr/2+Math.sqrt(Math.max(tr*tr/4-det,0)), l2=tr/2-Math.sqrt(Math.max(tr*tr/4-det,0));
    const ang=Math.atan2(l1-a,b||1e-12)*180/Math.PI, k=Math.sqrt(11.83);
    const e=document.createElementNS('http://www.w3.org/2000/svg','ellipse');
    e.setAttribute('cx',(lon*kx-x0)*s); e.setAttribute('cy',650-(lat*ky-y0)*s);
    e.setAttribute('rx',Math.max(k*Math.sqrt(Math.max(l1,0))*s,1.5)); e.setAttribute('ry',Math.max(k*Math.sqrt(Math.max(l2,0))*s,1.5));
    e.setAttribute('transform','rotate('+(-ang)+' '+((lon*kx-x0)*s)+' '+(650-(lat*ky-y0)*s)+')');
    e.setAttribute('fill','none'); e.setAttribute('stroke', c.properties.kind==='main'?'red':'black');
    const t=document.createElementNS('http://www.w3.org/2000/svg','title');
    t.textContent=c.properties.cluster_id+' '+c.properties.label+' weight '+c.properties.weight.toFixed(1)+', '+c.properties.report_count+' reports';
    e.appendChild(t); svg.appendChild(e);
  }
}
draw();
</script></body></html>"""


def _start_map(store, cfg, log) -> ClusterService:
    """The one-process map at start: the last checkpoint and the reports stored since, or (without a
    usable checkpoint) every stored report replayed."""
    import time as _time

    from gateway.clustering.checkpoint import CheckpointError
    t0 = _time.perf_counter()
    saved = store.load_checkpoint() if hasattr(store, "load_checkpoint") else None
    if saved is not None:
        try:
            svc = ClusterService.restore(saved[1], cfg)
            n = svc.take_up(store)
            log.info("map restored from the checkpoint of %s and %d reports stored since (%.1f s)",
                     _time.strftime("%Y-%m-%d %H:%M:%S", _time.gmtime(saved[0])), n, _time.perf_counter() - t0)
            return svc
        except CheckpointError as exc:
            log.warning("the map checkpoint cannot be used (%s): rebuilding from the reports", exc)
    svc = ClusterService(cfg)
    n = svc.rebuild(store)
    log.info("map rebuilt from %d stored reports (%.1f s)", n, _time.perf_counter() - t0)
    return svc


def cmd_serve(args) -> int:
    """Ingest (MQTT shared subscription) + map + HTTP API in one process, until SIGTERM."""
    import json
    import logging

    import uvicorn

    from gateway.clustering.arsca import ArscaConfig
    from gateway.clustering.service import ClusterService, MapSink
    from gateway.link.ingest import IngestWorker
    from gateway.link.uploader import parse_broker_url
    from gateway.store import open_store
    from onboard.errors import V2C2VError
    log = logging.getLogger("v2c2v.serve")
    if args.checkpoint_s < 0:
        raise V2C2VError(f"--checkpoint-s: must be >= 0 (0: never), got {args.checkpoint_s}")
    store = open_store(args.store)
    cfg = ArscaConfig(mode="faithful" if args.thesis else "robust")
    service: ClusterService | PgMapView
    sink: Callable[[], Any]                     # the ingest's sink, made only with --broker
    if args.shared_map:
        # the map the ingest workers share: this process reads it (one connection) and, with --broker,
        # is one of those workers (another connection, the ingest thread's)
        from gateway.clustering.pgmap import PgClusterMap, PgMapSink
        from gateway.clustering.pgview import PgMapView
        service = PgMapView(PgClusterMap(args.shared_map, cfg))
        log.info("the shared map: %d main clusters", service.counts()["main"])

        def main_now(now: float) -> list[dict]:
            return service.features(kind="main")
        sink = (lambda: PgMapSink(store, PgClusterMap(args.shared_map, cfg)))
    else:
        mem = _start_map(store, cfg, log)
        service = mem

        def main_now(now: float) -> list[dict]:      # the map's days are its reports' (as GET /clusters)
            return mem.features(kind="main")
        sink = (lambda: MapSink(store, mem))
    worker = publisher = None
    if args.map_publish_s is not None and not args.broker:
        raise V2C2VError("--map-publish-s needs --broker")
    if args.broker:
        worker = IngestWorker(parse_broker_url(args.broker), sink(), group=args.group,
                              segment_sink=store).start()
        if args.map_publish_s is not None:
            from gateway.link.map_publisher import MapPublisher
            try:
                publisher = MapPublisher(parse_broker_url(args.broker), lambda: main_now(time.time()),
                                         args.map_publish_s)
            except ValueError as exc:
                worker.stop()
                raise V2C2VError(f"--map-publish-s: {exc}") from None
            publisher.start()
    network = None
    if args.map:
        from gateway.link.route_responder import NetworkSource
        from gateway.routing.network import RoadNetwork
        from gateway.store_follow import SegmentFollower
        # the routes see what the ingest brings: this map's clusters, the store's new segments
        network = NetworkSource(RoadNetwork.from_osm(args.map), SegmentFollower(store).segments, main_now,
                                refresh_s=60.0).start()
    saver = None
    if not args.shared_map and args.checkpoint_s > 0:
        from gateway.clustering.checkpoint import CheckpointWriter
        saver = CheckpointWriter(mem, store, args.checkpoint_s).start()
        mem.on_change = saver.save_now      # a repair is in no stored report: saved at once, it survives a restart
    app = create_app(service, token=args.token, ingest_stats=(lambda: worker.stats) if worker else None,
                     network=network)
    server = uvicorn.Server(uvicorn.Config(app, host=args.host, port=args.port, log_level="warning"))
    import signal
    stopped: list[int] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        # uvicorn restores the handlers it found and raises the signal it caught again once it has
        # shut down: with these that lands here, not in the default handler (which would end the
        # process before the clean stop below: the workers, the last checkpoint, the figures)
        signal.signal(sig, lambda signum, frame: stopped.append(signum))
    try:
        server.run()            # uvicorn handles SIGINT/SIGTERM: finishes requests, then returns
    finally:
        if network is not None:
            network.stop()
        if publisher is not None:
            publisher.stop()
        if worker is not None:
            worker.stop()
        if saver is not None:
            saver.stop()
            try:
                saver.refresh(time.time())      # the last state, for the next start
            except Exception as exc:            # noqa: BLE001 - the next start replays more, loses nothing
                log.warning("the last map checkpoint could not be saved (%s)", exc)
    print(json.dumps({"reports": service.stats.reports, "clusters": service.counts()}))
    return 0
