"""The vehicle simulator as an ECU on a CAN bus, in real time (HIL-style bench).

Each 10 ms tick it advances the full-car plant by ten 1 ms substeps over the
road, sends the sensor frames of that tick (and GPS and ``DampingModeActual``
at 10 Hz), and reads ``DampingModeCmd``: a new command takes effect in the
plant after ``actuator_delay_s`` (a semi-active damper's valve settles in
tens of milliseconds), after which ``DampingModeActual`` reports it.
"""
from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from onboard.runtime.bus import CanPort
from onboard.runtime.ratekeeper import Ratekeeper
from onboard.vehicle import Vehicle
from replay.logs import PHASE, FrameEncoder
from replay.sim.drive import DriveSpec, enu_to_latlon, road_inputs, route, wheel_ground_speeds
from replay.sim.plant import FullCarPlant, PlantStepper

log = logging.getLogger(__name__)


@dataclass
class EcuStats:
    ticks: int = 0
    frames_sent: int = 0
    commands_seen: int = 0
    mode_changes: int = 0
    mode_history: list[tuple[float, int]] = field(default_factory=list)   # (t, mode) when the plant's damping changed


class SimEcu:
    """Real-time plant + sensors on a bus.  ``run`` blocks; ``start`` runs it on a thread."""

    def __init__(self, vehicle: Vehicle, port: CanPort, spec: DriveSpec | None = None,
                 actuator_delay_s: float = 0.05, period_s: float = 0.01, silent: set[str] | None = None) -> None:
        self.vehicle = vehicle
        self.port = port
        self.spec = spec or DriveSpec(duration_s=120.0, speed_mps=12.0, road_class="B", seed=1)
        self.delay = actuator_delay_s
        self.period = period_s
        self.enc = FrameEncoder(channel=str(getattr(port.bus, "channel_info", "vcan")))
        self.stats = EcuStats()
        self.mode = vehicle.default_mode
        self.silent = silent if silent is not None else set()   # message names to stop sending (fault tests)
        self._pending: list[tuple[float, int]] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        rng = np.random.default_rng(self.spec.seed)
        self.inputs = road_inputs(self.spec, vehicle, rng)
        self.plant = FullCarPlant(vehicle, self.spec.sim_dt)
        self.stepper = PlantStepper(self.plant, self.inputs.r[0])
        self._rng = rng
        self.accel_bias = 0.1
        self._east, self._north = route(self.spec, self.inputs.s)
        self._wheel_v = wheel_ground_speeds(self.spec, vehicle, self.inputs.v, self.inputs.s)

    def start(self) -> "SimEcu":
        self._thread = threading.Thread(target=self.run, name="sim-ecu", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _commands(self, now: float) -> None:
        for m in self.port.drain():
            if m.arbitration_id != 0x200 or m.is_error_frame:
                continue
            try:
                decoded = self.enc.db.decode_message(m.arbitration_id, bytes(m.data), decode_choices=False)
                value = decoded.get("DampingModeCmd") if isinstance(decoded, dict) else None
                if not isinstance(value, (int, float)):
                    continue
                mode = int(value)
            except Exception:
                continue
            self.stats.commands_seen += 1
            if 0 <= mode < self.vehicle.n_modes:
                target = self._pending[-1][1] if self._pending else self.mode
                if mode != target:
                    self._pending.append((now + self.delay, mode))
        while self._pending and self._pending[0][0] <= now:
            _, mode = self._pending.pop(0)
            if mode != self.mode:
                self.mode = mode
                self.stats.mode_changes += 1
                self.stats.mode_history.append((now, mode))
                log.info("sim ECU: damping now mode %d", mode)

    def run(self, duration_s: float | None = None) -> EcuStats:
        from onboard.runtime.realtime import thread_priority
        with thread_priority(40):          # below the runtime's loop (50); restored on return
            return self._run(duration_s)

    def _run(self, duration_s: float | None) -> EcuStats:
        rk = Ratekeeper(1.0 / self.period)
        sub = int(round(self.period / self.spec.sim_dt))
        n_ticks = len(self.inputs.v) // sub
        offset = time.time() - time.monotonic()
        v = self.vehicle
        R = v.effective_radius_m
        k = 0
        t_end = None if duration_s is None else time.monotonic() + duration_s
        while not self._stop.is_set() and k < n_ticks and (t_end is None or time.monotonic() < t_end):
            deadline = rk.wait()
            now = deadline + offset
            self._commands(now)
            sl = slice(k * sub, (k + 1) * sub)
            axy = None if self.inputs.accel_xy is None else self.inputs.accel_xy[sl]
            out = self.stepper.advance(self.inputs.r[sl], self.inputs.rdot[sl], self.mode, axy)
            speed = float(self.inputs.v[sl][-1])
            rng = self._rng
            defl = out["defl"] + rng.normal(0, 3e-4, 4)
            values = {
                "BodyMotion": {"BodyAccelZ": float(np.clip(out["accel_z"] + self.accel_bias + rng.normal(0, 0.03), -40, 40)),
                               "RollRate": float(np.clip(out["roll_rate"] + rng.normal(0, 0.002), -4, 4))},
                "VehicleMotion": {"VehicleSpeed": float(np.clip(speed, 0, 80))},
                "SuspensionDeflection": {f"SuspDefl{c}": float(np.clip(defl[i], -0.15, 0.15)) if c in v.sensors.susp_defl else 0.0
                                         for i, c in enumerate(("FL", "FR", "RL", "RR"))},
                "WheelSpeeds": {f"WheelSpeed{c}": float(np.clip(self._wheel_v[c][sl][-1] / R, 0, 300))
                                for c in ("FL", "FR", "RL", "RR")},
            }
            for name, vals in values.items():
                if name not in self.silent:
                    self._send(name, now + PHASE[name], vals)
            if k % 10 == 0:
                if "DampingModeStatus" not in self.silent:
                    self._send("DampingModeStatus", now + PHASE["DampingModeStatus"], {"DampingModeActual": self.mode})
                i = (k + 1) * sub - 1
                lat, lon = enu_to_latlon(self._east[i:i + 1], self._north[i:i + 1], self.spec.origin_latlon)
                if "GpsPosition" not in self.silent:
                    self._send("GpsPosition", now + 0.0003, {"GpsLatitude": float(lat[0]), "GpsLongitude": float(lon[0])})
                    self._send("GpsStatus", now + 0.0004, {"GpsFixValid": 1})
            self.stats.ticks += 1
            k += 1
        return self.stats

    def _send(self, name: str, t: float, values: dict) -> None:
        msg = self.enc.encode(name, t, values)
        if self.port.send(msg):
            self.stats.frames_sent += 1
