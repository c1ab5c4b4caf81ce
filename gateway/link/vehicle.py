"""Wiring the link into the onboard runtime (``v2c2v onboard run --broker … --outbox …``).

* reports and roughness segments go into the durable outbox (:mod:`gateway.link.outbox`);
* with ``cloud_modes``, a mode request (Fig. 5.1: x̂, its covariance, speed, wheel speed,
  position, heading, ``t_v2c``) goes out every ``request_period_s`` as an ephemeral
  message, and fresh mode commands become the damping arbiter's mode source
  (:class:`~gateway.link.commands.CloudModeSource`); without fresh commands the
  arbiter falls back to the vehicle's ``default_mode``;
* with ``cloud_map``, the car subscribes to the cloud's map tiles around its GPS position
  (:mod:`gateway.link.map_tiles`: retained, so each arrives at once) and moves the subscription as
  it drives; in the loop thread, at most every ``map_check_s`` of loop time, it gives the pipeline
  the merged map when a tile changed. Without the link the map in use is kept; a car that never
  got one detects as without the cloud.
"""
from __future__ import annotations

import math
import queue
import time
import uuid

import numpy as np

from gateway.link import contract
from gateway.link.commands import CloudModeSource, CommandGate
from gateway.link.map_tiles import TileCollector, tiles_around
from gateway.link.outbox import Outbox
from gateway.link.uploader import BrokerConfig, Uploader, enqueue_report


class VehicleLink:
    def __init__(self, vehicle_id: str, n_modes: int, broker: BrokerConfig, outbox_path: str,
                 cloud_modes: bool = False, request_period_s: float = 1.0, cloud_map: bool = False,
                 map_check_s: float = 0.5, map_cache=None) -> None:
        """``map_cache``: a :class:`~onboard.known_refresh.MapCacheWriter` given each new map (optional)."""
        self.vehicle_id = vehicle_id
        self.outbox = Outbox(outbox_path)
        self.mailbox: queue.Queue = queue.Queue(maxsize=1000)
        self.uploader = Uploader(vehicle_id, outbox_path, broker, commands=self.mailbox if cloud_modes else None,
                                 cloud_map=cloud_map)
        self.cloud_map = cloud_map
        self.map_check_s = map_check_s
        self.tiles = TileCollector()
        self.map_tiles: set = set()
        self.maps_applied = 0
        self.map_cache = map_cache
        self._next_map_check = -math.inf
        self.gate = CommandGate(vehicle_id, n_modes)
        self.cloud_modes = cloud_modes
        self.request_period_s = request_period_s
        self._next_request = 0.0
        self.requests_sent = 0

    def start(self) -> "VehicleLink":
        self.uploader.start()
        if self.map_cache is not None:
            self.map_cache.start()
        return self

    def stop(self) -> None:
        self.uploader.stop()
        if self.map_cache is not None:
            self.map_cache.stop()

    def mode_source(self, runtime) -> CloudModeSource:
        return CloudModeSource(self.gate, self.mailbox, odometer=lambda: runtime.pipeline.odometer.now)

    def update_map(self, pipe) -> bool:
        """Follow the car with the tile subscription; hand the pipeline the map if it changed."""
        pos = pipe.gps.position(pipe.odometer.now)
        changed = False
        if pos is not None and math.isfinite(pos.lat) and math.isfinite(pos.lon):
            want = tiles_around(pos.lat, pos.lon)
            if want != self.map_tiles:
                self.map_tiles = want
                self.uploader.set_map_tiles(want)
                changed |= self.tiles.keep_only(want)
        for tile, payload in self.uploader.take_map_messages().items():
            if tile in self.map_tiles:
                changed |= self.tiles.offer(tile, payload)
        if changed:
            pipe.set_known_anomalies(self.tiles.known())
            self.maps_applied += 1
            if self.map_cache is not None and self.tiles.tiles:
                self.map_cache.offer(self.tiles.snapshot())      # written off the loop thread
        return changed

    def on_report(self, report) -> None:
        enqueue_report(self.outbox, report.to_dict(), time.time())

    def on_segment(self, seg) -> None:
        payload = seg.to_dict(self.vehicle_id)
        key = payload["segment_id"]
        self.outbox.put(key, contract.up(self.vehicle_id, "roughness"), payload, time.time())

    def on_tick(self, out, runtime) -> None:
        if self.cloud_map and out.t >= self._next_map_check:
            self._next_map_check = out.t + self.map_check_s
            self.update_map(runtime.pipeline)
        if not self.cloud_modes or out.t < self._next_request or out.x_hat is None:
            return
        self._next_request = out.t + self.request_period_s
        pipe = runtime.pipeline
        pos = pipe.gps.position(pipe.odometer.now)
        snap_speed = pipe.odometer._last_v or 0.0
        rid = str(uuid.uuid4())
        t_v2c = time.time()
        payload = {"schema": 1, "request_id": rid, "vehicle_id": self.vehicle_id, "t_v2c": t_v2c,
                   "x_hat": [float(v) for v in out.x_hat], "sigma": np.asarray(pipe.estimator.covariance).tolist(),
                   "speed_mps": float(snap_speed), "wheel_speed_rps": float(snap_speed / pipe.vehicle.effective_radius_m),
                   "lat": pos.lat if pos else None, "lon": pos.lon if pos else None,
                   "heading_deg": pos.heading_deg if pos else None,
                   "odometer_m": pipe.odometer.now, "mode_now": int(out.mode),
                   "w_hat": None if out.w_hat is None else [float(v) for v in out.w_hat]}
        if self.uploader.send_ephemeral(contract.up(self.vehicle_id, "mode_request"), payload):
            self.gate.sent_requests[rid] = t_v2c
            self.requests_sent += 1
            if len(self.gate.sent_requests) > 100:
                self.gate.sent_requests.pop(next(iter(self.gate.sent_requests)))
