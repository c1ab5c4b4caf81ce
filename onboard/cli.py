"""The ``v2c2v`` command: subcommands parse arguments and call the runtimes.

    v2c2v demo                 simulate a drive and run the onboard pipeline over it
    v2c2v onboard replay LOG   run the pipeline over a CAN log
    v2c2v onboard run          the live runtime on a CAN bus
    v2c2v sim drive            make a simulated CAN log with ground truth
    v2c2v sim ecu              the simulator as a real-time ECU on a bus
    v2c2v replay play LOG      put a log onto a bus at its recorded timing
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from onboard.errors import V2C2VError
from onboard.runtime.realtime import one_core

log = logging.getLogger("v2c2v")


def _progress_bar(total_s: float | None, desc: str):
    from tqdm import tqdm
    bar = tqdm(total=round(total_s, 1) if total_s else None, unit="s log", desc=desc, file=sys.stderr,
               disable=not sys.stderr.isatty() and total_s is None, leave=False)
    state = {"last": 0.0}

    def update(elapsed: float) -> None:
        bar.update(round(elapsed - state["last"], 2))
        bar.n = round(bar.n, 2)          # the sum of rounded steps shows as 24.990000000000002 otherwise
        state["last"] = elapsed
    return bar, update


def _log_duration(path: Path) -> float | None:
    """Rough log duration from the first and last line of a candump file (for the progress bar)."""
    if path.suffix.lower() not in (".log", ".candump", ".txt"):
        return None
    try:
        with path.open("rb") as fh:
            first = fh.readline().decode(errors="replace")
            fh.seek(max(path.stat().st_size - 200, 0))
            last = fh.read().decode(errors="replace").strip().splitlines()[-1]
        d = float(last.split()[0].strip("()")) - float(first.split()[0].strip("()"))
    except Exception:
        return None
    # a log whose clock stepped (onboard/logclock.py) spans the step: no total to show then
    return d if 0.0 < d <= 86400.0 else None


def cmd_onboard_replay(args: argparse.Namespace) -> int:
    from onboard.config import load_config
    from onboard.replay_run import replay_file
    from onboard.signalmap import load_signal_map
    from onboard.vehicle import load_vehicle

    vehicle = load_vehicle(args.vehicle)
    cfg = load_config(args.config)
    if args.estimator:
        cfg = cfg.with_estimator(args.estimator)
    if args.vehicle_id:
        import dataclasses
        cfg = dataclasses.replace(cfg, runtime=dataclasses.replace(cfg.runtime, vehicle_id=args.vehicle_id))
    smap = load_signal_map(args.signal_map) if args.signal_map else None
    if smap is not None and not args.dbc:
        raise V2C2VError("--signal-map needs --dbc (the DBC its names refer to)")
    known = None
    if args.known_clusters:
        from onboard.known_map import load_cluster_map
        known = load_cluster_map(args.known_clusters).known
    path = Path(args.log)
    bar, update = _progress_bar(_log_duration(path), path.name)
    try:
        res = replay_file(path, vehicle, cfg, dbc_path=args.dbc, signal_map=smap, keep_traces=bool(args.plot),
                          progress=update, record=args.record, known=known)
    finally:
        bar.close()
    if args.reports_out:
        out = Path(args.reports_out)
        out.parent.mkdir(parents=True, exist_ok=True)
        with out.open("w") as fh:
            for r in res.reports:
                fh.write(r.to_json() + "\n")
    if args.roughness_out:
        out = Path(args.roughness_out)
        out.parent.mkdir(parents=True, exist_ok=True)
        with out.open("w") as fh:
            for s in res.segments:
                fh.write(json.dumps(s.to_dict(cfg.runtime.vehicle_id)) + "\n")
    if args.plot:
        from onboard.plotting import plot_traces
        p = plot_traces(args.plot, res.traces, res.reports, title=f"{path.name}: {cfg.estimator.kind.upper()} estimator",
                        warmup_s=cfg.runtime.warmup_s)
        log.info("plot written to %s", p)
    summary = res.summary()
    summary["estimator"] = cfg.estimator.kind
    print(json.dumps(summary, indent=2))
    return 0


def _non_negative_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"an integer, got {text!r}") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"0 or more, got {n}")
    return n


def seconds_range(text: str) -> tuple[float, float]:
    """A ``LO,HI`` seconds flag: 0 < LO <= HI (argparse type; the benchmarks use it too)."""
    try:
        lo, hi = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"LO,HI seconds, got {text!r}") from None
    if not 0 < lo <= hi < float("inf"):
        raise argparse.ArgumentTypeError(f"need 0 < LO <= HI, got {text!r}")
    return lo, hi


def cmd_sim_drive(args: argparse.Namespace) -> int:
    from onboard.vehicle import load_vehicle
    from replay.logs import drive_frames, write_log
    from replay.sim.drive import DriveSpec, simulate_drive
    from replay.sim.urban import UrbanSpec

    vehicle = load_vehicle(args.vehicle)
    plant = vehicle
    if args.plant_off:
        f = 1.0 + args.plant_off
        plant = vehicle.scaled(sprung_mass_kg=f, spring_rate_n_per_m=1 / f, damping_modes_ns_per_m=f)
    outages = {} if args.gps_outage_s is None else {"gps_outage_s": args.gps_outage_s}
    spec = DriveSpec(duration_s=args.duration, seed=args.seed, road_class=args.road_class,
                     speed_mps=args.speed, speed_range_mps=(args.min_speed, args.max_speed),
                     pothole_model=args.pothole_model, urban=UrbanSpec() if args.urban else None,
                     gps_outages=args.gps_outages, **outages)
    res = simulate_drive(spec, plant, vehicle)
    write_log(drive_frames(res, rng_seed=args.seed), args.out)
    truth = Path(args.truth_out) if args.truth_out else Path(args.out).with_suffix(".truth.json")
    truth.write_text(json.dumps({"vehicle": vehicle.name, "seed": args.seed, "features": res.truth_features},
                                indent=1))
    n_anom = sum(f["anomaly"] for f in res.truth_features)
    print(json.dumps({"log": str(args.out), "truth": str(truth), "duration_s": args.duration,
                      "anomalies": n_anom, "confounders": len(res.truth_features) - n_anom}))
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    """Simulate a drive, replay it through the onboard pipeline, score and plot."""
    import dataclasses

    from onboard.config import PipelineConfig
    from onboard.plotting import plot_traces
    from onboard.replay_run import replay_file
    from onboard.vehicle import load_vehicle
    from replay.logs import drive_frames, write_log
    from replay.sim.drive import DriveSpec, simulate_drive
    from replay.sim.scoring import score

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    vehicle = load_vehicle(args.vehicle)
    log.info("simulating a %.0f s drive (seed %d)...", args.duration, args.seed)
    sim = simulate_drive(DriveSpec(duration_s=args.duration, seed=args.seed), vehicle)
    log_path = out / "drive.log"
    write_log(drive_frames(sim, rng_seed=args.seed), log_path)
    cfg = PipelineConfig()
    cfg = dataclasses.replace(cfg, runtime=dataclasses.replace(cfg.runtime, vehicle_id="veh-demo"))
    log.info("replaying %s through the onboard pipeline...", log_path)
    bar, update = _progress_bar(args.duration, "replay")
    try:
        res = replay_file(log_path, vehicle, cfg, keep_traces=True, progress=update)
    finally:
        bar.close()
    with (out / "reports.jsonl").open("w") as fh:
        for r in res.reports:
            fh.write(r.to_json() + "\n")
    png = plot_traces(out / "traces.png", res.traces, res.reports, sim.truth_traces,
                      title=f"demo drive (seed {args.seed}): JDP estimator + input observer",
                      warmup_s=cfg.runtime.warmup_s)
    sc = score(sim.truth_features, [r.to_dict() for r in res.reports])
    print(f"drive: {args.duration:.0f} s, {sum(f['anomaly'] for f in sim.truth_features)} anomalies, "
          f"{sum(not f['anomaly'] for f in sim.truth_features)} confounders")
    for r in res.reports:
        print(f"  {r.time - sim.t[0]:7.2f} s  {r.label:22s} lat {r.lat:.6f} lon {r.lon:.6f}  "
              f"v̂₁ {r.peak_left_mps:.2f}  v̂₂ {r.peak_right_mps:.2f}  {r.speed_mps:.1f} m/s")
    print(f"matched {sc['tp']} of {sc['n_true']} anomalies, {sc['fp']} false alarms, "
          f"{sc['correct']} labelled right")
    print(json.dumps(res.summary()))
    print(f"wrote {log_path}, {out / 'reports.jsonl'}, {png}")
    return 0


def cmd_onboard_run(args: argparse.Namespace) -> int:
    """The live runtime on a bus until SIGINT/SIGTERM (or --duration)."""
    import numpy as np
    from onboard.config import load_config
    from onboard.runtime.bus import CanPort
    from onboard.runtime.damping import FixedModeSource
    from onboard.runtime.live import OnboardRuntime, RuntimeHooks
    from onboard.vehicle import load_vehicle

    vehicle = load_vehicle(args.vehicle)
    cfg = load_config(args.config)
    if args.estimator:
        cfg = cfg.with_estimator(args.estimator)
    mode = vehicle.default_mode if args.mode is None else args.mode
    if not 0 <= mode < vehicle.n_modes:
        raise V2C2VError(f"--mode {mode} not in 0..{vehicle.n_modes - 1}")
    known = refresher = None
    if args.cloud_map and not args.broker:
        raise V2C2VError("--cloud-map needs --broker (the map comes over the link)")
    if args.cloud_map and args.known_clusters:
        raise V2C2VError("--cloud-map and --known-clusters: give the car one source of the map")
    if args.known_refresh_s is not None and not args.known_clusters:
        raise V2C2VError("--known-refresh-s needs --known-clusters FILE|URL")
    if args.known_clusters:
        from onboard.known_map import is_url
        from onboard.known_refresh import MapRefresher, map_at_start
        if args.known_cache and not is_url(args.known_clusters):
            raise V2C2VError("--known-cache is for a --known-clusters URL (a file is its own cache)")
        if args.known_refresh_s is not None:          # refused before the first fetch: a bad period is a typo
            refresher = MapRefresher(args.known_clusters, args.known_refresh_s, cache=args.known_cache)
        # a URL never holds the start up: without a refresher it is fetched once, failing over to the
        # cache or to no map; with one the car starts on the cache and the refresher fetches at once
        known = map_at_start(args.known_clusters, args.known_cache, fetch=refresher is None)
    elif args.known_cache and not args.cloud_map:
        raise V2C2VError("--known-cache needs --known-clusters URL or --cloud-map")
    elif args.known_cache:                            # --cloud-map: the last run's tiles until the link brings them
        from onboard.known_refresh import start_on_cache
        known = start_on_cache(args.known_cache, " until the link brings the tiles")
    out = open(args.reports_out, "a") if args.reports_out else None
    link = None
    if args.broker:
        from gateway.link.uploader import parse_broker_url
        from gateway.link.vehicle import VehicleLink
        if not args.outbox:
            raise V2C2VError("--broker needs --outbox FILE (the durable outbox)")
        cache_writer = None
        if args.cloud_map and args.known_cache:
            from onboard.known_refresh import MapCacheWriter
            cache_writer = MapCacheWriter(args.known_cache)
        link = VehicleLink(cfg.runtime.vehicle_id, vehicle.n_modes, parse_broker_url(args.broker), args.outbox,
                           cloud_modes=args.cloud_modes, cloud_map=args.cloud_map, map_cache=cache_writer).start()
    elif args.cloud_modes:
        raise V2C2VError("--cloud-modes needs --broker")
    port = CanPort(args.interface, args.channel)

    def on_report(r):
        log.info("report: %s", r.to_json())
        if out is not None:
            out.write(r.to_json() + "\n")
            out.flush()
        if link is not None:
            link.on_report(r)
    def on_tick(tick, runtime):
        if refresher is not None:
            refresher.apply_pending(runtime.pipeline)
        if link is not None:
            link.on_tick(tick, runtime)
    hooks = RuntimeHooks(on_report=on_report, on_segment=link.on_segment if link else None,
                         on_tick=on_tick if (link is not None or refresher is not None) else None)
    rt = OnboardRuntime(vehicle, cfg, port, FixedModeSource(mode), hooks, record=args.record)
    if known is not None:
        rt.pipeline.set_known_anomalies(known)
    if link is not None and args.cloud_modes:
        rt.mode_source = link.mode_source(rt)
    rt.install_signal_handlers()
    if refresher is not None:
        refresher.start(fetch_now=is_url(args.known_clusters))
    try:
        summary = rt.run(args.duration)
    finally:
        if refresher is not None:
            refresher.stop()
        port.close()
        if out is not None:
            out.close()
        if link is not None:
            link.stop()
            summary["link"] = {"outbox_left": link.outbox.count(), "mode_requests": link.requests_sent,
                               "commands_accepted": link.gate.stats.accepted,
                               "commands_refused": dict(link.gate.stats.refused),
                               "rtt_ms_p50": float(np.median(link.gate.stats.rtt_s) * 1000) if link.gate.stats.rtt_s else None}
            if args.cloud_map:
                summary["link"]["map"] = {"tiles": len(link.map_tiles), "tiles_received": link.tiles.received,
                                          "tiles_refused": link.tiles.refused, "maps_applied": link.maps_applied,
                                          "known_anomalies": len(link.tiles.known())}
    if refresher is not None:
        summary["known_map"] = vars(refresher.stats)
    print(json.dumps(summary, indent=2, default=float))
    return 0


def cmd_sim_ecu(args: argparse.Namespace) -> int:
    import signal as _signal

    from onboard.runtime.bus import CanPort
    from onboard.vehicle import load_vehicle
    from replay.sim.drive import DriveSpec
    from replay.sim.ecu import SimEcu

    vehicle = load_vehicle(args.vehicle)
    port = CanPort(args.interface, args.channel)
    spec = DriveSpec(duration_s=args.duration, seed=args.seed, road_class=args.road_class, speed_mps=args.speed)
    ecu = SimEcu(vehicle, port, spec, actuator_delay_s=args.actuator_delay)
    _signal.signal(_signal.SIGTERM, lambda *a: ecu._stop.set())
    _signal.signal(_signal.SIGINT, lambda *a: ecu._stop.set())
    try:
        stats = ecu.run()
    finally:
        port.close()
    print(json.dumps({"ticks": stats.ticks, "frames_sent": stats.frames_sent, "commands_seen": stats.commands_seen,
                      "mode_changes": stats.mode_history}))
    return 0


def cmd_replay_play(args: argparse.Namespace) -> int:
    import threading

    from onboard.runtime.bus import CanPort
    from replay.player import play
    port = CanPort(args.interface, args.channel)
    stop = threading.Event()
    import signal as _signal
    _signal.signal(_signal.SIGTERM, lambda *a: stop.set())
    _signal.signal(_signal.SIGINT, lambda *a: stop.set())
    try:
        n = play(args.log, port, args.speed, stop)
    finally:
        port.close()
    print(json.dumps({"frames_sent": n, "send_errors": port.stats.send_errors}))
    return 0


KNOWN_HELP = ("the cloud's map: a cluster snapshot (GeoJSON file, or a URL such as "
              "http://CLOUD:8080/clusters?bbox=… of `gateway serve`); a candidate within detector.known_radius_m "
              "of a main cluster is judged against detector.known_threshold")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="v2c2v", description="Vehicle-to-cloud-to-vehicle stack (after Z. Li, 2016)")
    ap.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = ap.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="simulate a drive and run the onboard pipeline over it")
    d.add_argument("--out", default="out/demo", help="output folder (log, reports, plot)")
    d.add_argument("--duration", type=float, default=60.0)
    d.add_argument("--seed", type=int, default=7)
    d.add_argument("--vehicle", help="vehicle file (default: the shipped mid-size sedan)")
    d.set_defaults(func=cmd_demo, one_core=True)

    ob = sub.add_parser("onboard", help="the vehicle side").add_subparsers(dest="onboard_cmd", required=True)
    r = ob.add_parser("replay", help="run the onboard pipeline over a CAN log (.log/.candump, .asc, .blf)")
    r.add_argument("log")
    r.add_argument("--vehicle", help="vehicle file (default: the shipped mid-size sedan)")
    r.add_argument("--reports-out", help="anomaly reports, one JSON per line")
    r.add_argument("--roughness-out", help="roughness segments (RI of eq. 7.1, IRI), one JSON per line")
    r.add_argument("--estimator", choices=("jdp", "kf"))
    r.add_argument("--config", help="pipeline config TOML (see onboard/defaults/pipeline.toml)")
    r.add_argument("--dbc", help="a foreign DBC (with --signal-map)")
    r.add_argument("--signal-map", help="map from the foreign DBC's signals to the contract's")
    r.add_argument("--vehicle-id", help="vehicle_id for the reports (default from config)")
    r.add_argument("--plot", help="write estimator traces to this PNG")
    r.add_argument("--record", help="record frames, estimates and reports to this MCAP file")
    r.add_argument("--known-clusters", metavar="FILE|URL", help=KNOWN_HELP)
    r.set_defaults(func=cmd_onboard_replay, one_core=True)

    o = ob.add_parser("run", help="the live runtime on a CAN bus (SocketCAN or python-can virtual)")
    o.add_argument("--interface", choices=("socketcan", "virtual"), default="virtual")
    o.add_argument("--channel", default="vcan0")
    o.add_argument("--vehicle", help="vehicle file")
    o.add_argument("--config", help="pipeline config TOML")
    o.add_argument("--estimator", choices=("jdp", "kf"))
    o.add_argument("--mode", type=int, help="damping mode to command (default: the vehicle's default_mode)")
    o.add_argument("--reports-out", help="append reports here, one JSON per line")
    o.add_argument("--duration", type=float, help="stop after this many seconds (default: until SIGINT/SIGTERM)")
    o.add_argument("--record", help="record frames, estimates, reports and loop lag to this MCAP file")
    o.add_argument("--broker", help="mqtt://HOST:PORT: upload reports and roughness through the outbox")
    o.add_argument("--outbox", help="the durable outbox (SQLite) for --broker")
    o.add_argument("--cloud-modes", action="store_true", help="send mode requests; apply fresh cloud mode commands")
    o.add_argument("--known-clusters", metavar="FILE|URL", help=KNOWN_HELP)
    o.add_argument("--cloud-map", action="store_true",
                   help="take the cloud's map over the link (with --broker): the tiles around the car, as "
                        "`gateway serve --map-publish-s` publishes them")
    o.add_argument("--known-refresh-s", type=float, metavar="S",
                   help="fetch --known-clusters again every S seconds (a failed fetch keeps the map in use)")
    o.add_argument("--known-cache", metavar="FILE",
                   help="keep the last map fetched from the --known-clusters URL (or taken over the link with "
                        "--cloud-map) here; a start without the network uses it (without one, a map that cannot be "
                        "had at start means no map, not no start)")
    o.set_defaults(func=cmd_onboard_run, one_core=True)

    rp = sub.add_parser("replay", help="logs onto a bus").add_subparsers(dest="replay_cmd", required=True)
    pl = rp.add_parser("play", help="put a log onto a bus at its recorded timing")
    pl.add_argument("log")
    pl.add_argument("--interface", choices=("socketcan", "virtual"), default="virtual")
    pl.add_argument("--channel", default="vcan0")
    pl.add_argument("--speed", type=float, default=1.0, help="playback speed factor")
    pl.set_defaults(func=cmd_replay_play)

    gw = sub.add_parser("gateway", help="the cloud side").add_subparsers(dest="gateway_cmd", required=True)
    g = gw.add_parser("cluster", help="ARSCA clustering of a report file (thesis chapter 4)")
    g.add_argument("reports", help="reports, one JSON per line (shared/contracts/reports.md)")
    g.add_argument("--out", required=True, help="cluster snapshot GeoJSON after the last day")
    g.add_argument("--snapshot-dir", help="write day-N.geojson after each day's maintenance")
    g.add_argument("--config", help="TOML with an [arsca] table (see gateway/defaults/arsca.toml)")
    g.add_argument("--thesis", action="store_true", help="Algorithm 4.1 exactly as printed (faithful mode)")
    g.add_argument("--plot", help="draw the clusters with their ellipses to this PNG")
    g.add_argument("--aadt", help="CSV lon,lat,aadt: per-road thresholds h_o, h_m scaled by AADT (§4.3.4)")
    g.add_argument("--base-aadt", type=float, default=10_000.0, help="AADT at which h_o, h_m are the config's")
    g.set_defaults(func=lambda a: __import__("gateway.cluster_cli", fromlist=["x"]).cmd_gateway_cluster(a))
    from gateway.link.cli import add_parsers as _link_parsers
    _link_parsers(gw)
    sv = gw.add_parser("serve", help="ingest + anomaly map + HTTP API (FastAPI) until SIGTERM")
    sv.add_argument("--store", required=True, help="sqlite:///FILE or postgresql://…")
    sv.add_argument("--broker", help="mqtt://HOST:PORT to ingest reports from (omit: API over the stored reports)")
    sv.add_argument("--host", default="127.0.0.1")
    sv.add_argument("--port", type=int, default=8080)
    sv.add_argument("--token", help="Bearer token for the maintenance call (omit: maintenance disabled)")
    sv.add_argument("--group", default="ingest")
    sv.add_argument("--thesis", action="store_true", help="faithful Algorithm 4.1")
    sv.add_argument("--checkpoint-s", type=float, default=300.0, metavar="S",
                    help="save this process's map into the store every S seconds (and at the end), so a restart "
                         "replays only the reports stored since; 0: never, replay them all")
    sv.add_argument("--shared-map", metavar="postgresql://…",
                    help="serve the map the ingest workers share in PostgreSQL (gateway ingest --map) instead of "
                         "one of this process's own; with --broker this process is one of those workers")
    sv.add_argument("--map", help="OpenStreetMap extract (.osm.pbf): also serve /route")
    sv.add_argument("--map-publish-s", type=float, metavar="S",
                    help="with --broker: publish the main clusters per map tile (retained) every S seconds, "
                         "for cars that run with --cloud-map")
    sv.set_defaults(func=lambda a: __import__("gateway.api", fromlist=["x"]).cmd_serve(a))

    md = sub.add_parser("modes", help="damping-mode selection (thesis chapter 5)").add_subparsers(
        dest="modes_cmd", required=True)
    me = md.add_parser("evaluate", help="expected cost of each damping mode; JSON with costs and best_mode")
    me.add_argument("scenario", nargs="?", help="scenario TOML (see gateway/modes/scenario.py)")
    me.add_argument("--scenario", dest="scenario_name", help="built in: thesis-5.5, thesis-5.5-pothole")
    me.add_argument("--check", action="store_true", help="also evaluate with RK4 and print the largest difference")
    me.set_defaults(func=lambda a: __import__("gateway.modes.scenario", fromlist=["x"]).cmd_modes_evaluate(a))

    from gateway.routing.cli import add_parser as _route_parser
    _route_parser(sub)
    from onboard.pothole.cli import add_parser as _pothole_parser
    _pothole_parser(sub)

    sm = sub.add_parser("sim", help="the vehicle-and-road simulator").add_subparsers(dest="sim_cmd", required=True)
    e = sm.add_parser("ecu", help="run the simulator as a real-time ECU on a bus (HIL-style bench)")
    e.add_argument("--interface", choices=("socketcan", "virtual"), default="virtual")
    e.add_argument("--channel", default="vcan0")
    e.add_argument("--vehicle", help="vehicle file")
    e.add_argument("--duration", type=float, default=600.0)
    e.add_argument("--seed", type=int, default=1)
    e.add_argument("--road-class", default="B", choices=list("ABCDE"))
    e.add_argument("--speed", type=float, default=12.0)
    e.add_argument("--actuator-delay", type=float, default=0.05, help="damper valve delay (s)")
    e.set_defaults(func=cmd_sim_ecu, one_core=True)
    s = sm.add_parser("drive", help="simulate a drive and write it as a CAN log with ground truth")
    s.add_argument("--out", required=True, help="log file (.log candump, .asc, .blf)")
    s.add_argument("--truth-out", help="ground truth JSON (default: LOG.truth.json)")
    s.add_argument("--duration", type=float, default=120.0)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--road-class", default="B", choices=list("ABCDE"))
    s.add_argument("--speed", type=float, help="constant speed (m/s) instead of a random profile")
    s.add_argument("--min-speed", type=float, default=6.0)
    s.add_argument("--max-speed", type=float, default=20.0)
    s.add_argument("--vehicle", help="vehicle file")
    s.add_argument("--plant-off", type=float, default=0.0, help="plant parameters off the file by this fraction")
    s.add_argument("--pothole-model", choices=("envelope", "multiphase"), default="envelope",
                   help="how pothole crossings are rendered: tyre enveloping, or the chapter 2 multi-phase model")
    s.add_argument("--urban", action="store_true",
                   help="drive in town: stops, braking, pulling away and right-angle turns (a speed range, not --speed)")
    s.add_argument("--gps-outages", type=_non_negative_int, default=None, metavar="N",
                   help="GPS outages in the drive (default: 0-2 at random)")
    s.add_argument("--gps-outage-s", type=seconds_range, default=None, metavar="LO,HI",
                   help="each GPS outage lasts between LO and HI seconds (default 3,12; 30,60: a tunnel)")
    s.set_defaults(func=cmd_sim_drive)
    from replay.sim.train_detector import add_parser as _train_parser
    _train_parser(sm)
    from replay.sim.rethreshold import add_parser as _threshold_parser
    _threshold_parser(sm)
    from replay.sim.fit_bank import add_parser as _fit_bank_parser
    _fit_bank_parser(sm)
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        if getattr(args, "one_core", False):       # the vehicle side: one core, no BLAS helper threads
            with one_core():
                return int(args.func(args) or 0)
        return int(args.func(args) or 0)
    except V2C2VError as exc:
        log.error("%s", exc)
        return 2
    except RuntimeError as exc:   # e.g. BusUnavailable: a missing interface is a clear error, not a trace
        log.error("%s", exc)
        return 2
    except ValueError as exc:
        log.error("%s", exc)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
