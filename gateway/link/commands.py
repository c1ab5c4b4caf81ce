"""Cloud → vehicle mode commands: applied only while fresh (thesis §5.4, Fig. 5.1).

:class:`CommandGate` is pure: a decoded command, the vehicle's clock and
odometer in, a :class:`~onboard.runtime.damping.ModeRequest` or a refusal reason
out.  A command is refused when it is malformed, for another vehicle, for a mode
the car does not have, stale (past ``valid_until``, or for a stretch of road the
car has left: ``road_to_m`` behind its odometer), longer than ``max_validity_s``,
or from the future beyond ``skew_s`` (clocks disagree).  :class:`CloudModeSource`
is the onboard runtime's mode source: each tick it takes what the network thread
received, keeps the newest accepted command and offers it only while it is still
valid; otherwise it offers nothing and the damping arbiter falls back to the
vehicle's ``default_mode`` at that tick — so the fallback bound after a lost link
is the command's validity (≤ ``max_validity_s``) plus one tick.
"""
from __future__ import annotations

import json
import math
import queue
from collections import Counter
from dataclasses import dataclass, field

from onboard.runtime.damping import ModeRequest


@dataclass
class GateStats:
    accepted: int = 0
    refused: Counter = field(default_factory=Counter)
    rtt_s: list = field(default_factory=list)


class CommandGate:
    def __init__(self, vehicle_id: str, n_modes: int, skew_s: float = 2.0, max_validity_s: float = 5.0) -> None:
        self.vehicle_id = vehicle_id
        self.n_modes = n_modes
        self.skew_s = skew_s
        self.max_validity_s = max_validity_s
        self.stats = GateStats()
        self.sent_requests: dict[str, float] = {}   # request_id -> t_v2c (for round-trip latency)

    def _refuse(self, reason: str) -> tuple[None, str]:
        self.stats.refused[reason.split(":")[0]] += 1
        return None, reason

    def check(self, cmd: object, now: float, odometer_m: float) -> tuple[ModeRequest | None, str]:
        if not isinstance(cmd, dict):
            return self._refuse("malformed: not an object")
        need = {"schema": int, "vehicle_id": str, "mode": int, "t_c2v": float, "valid_from": float,
                "valid_until": float}
        for k, kind in need.items():
            v = cmd.get(k)
            ok = (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)) if kind is float \
                else (isinstance(v, kind) and not isinstance(v, bool))
            if not ok:
                return self._refuse(f"malformed: field {k!r}")
        if cmd["schema"] != 1:
            return self._refuse(f"malformed: schema {cmd['schema']}")
        if cmd["vehicle_id"] != self.vehicle_id:
            return self._refuse(f"other vehicle: {cmd['vehicle_id']!r}")
        if not 0 <= cmd["mode"] < self.n_modes:
            return self._refuse(f"unknown mode: {cmd['mode']}")
        if cmd["t_c2v"] > now + self.skew_s or cmd["valid_from"] > now + self.skew_s:
            return self._refuse("from the future: beyond the clock-skew bound")
        if cmd["valid_until"] - cmd["valid_from"] > self.max_validity_s:
            return self._refuse("malformed: validity longer than the bound")
        if cmd["valid_until"] <= now:
            return self._refuse("stale: past its validity")
        road_to = cmd.get("road_to_m")
        if road_to is not None and isinstance(road_to, (int, float)) and odometer_m > road_to:
            return self._refuse("stale: for a stretch of road the car has left")
        rid = cmd.get("request_id")
        if isinstance(rid, str) and rid in self.sent_requests:
            self.stats.rtt_s.append(now - self.sent_requests.pop(rid))
        self.stats.accepted += 1
        return ModeRequest(cmd["mode"], float(cmd["valid_until"]), source="cloud"), "accepted"


class CloudModeSource:
    """Mode source for the damping arbiter, fed by the link's mailbox (thread-safe queue)."""

    def __init__(self, gate: CommandGate, mailbox: "queue.Queue", odometer=lambda: 0.0) -> None:
        self.gate = gate
        self.mailbox = mailbox
        self.odometer = odometer
        self._current: ModeRequest | None = None
        self._road_to: float | None = None

    def request(self, t: float) -> ModeRequest | None:
        odo = self.odometer()
        while True:
            try:
                payload = self.mailbox.get_nowait()
            except queue.Empty:
                break
            try:
                cmd = json.loads(payload)
            except (ValueError, UnicodeDecodeError):
                self.gate._refuse("malformed: not JSON")
                continue
            req, _ = self.gate.check(cmd, t, odo)
            if req is not None:
                self._current = req
                self._road_to = cmd.get("road_to_m") if isinstance(cmd.get("road_to_m"), (int, float)) else None
        cur = self._current
        if cur is None or cur.valid_until <= t or (self._road_to is not None and odo > self._road_to):
            self._current = None
            return None
        return cur
