"""The wire contract of the vehicle–cloud link (one module both sides import; docs/link.md).

Topics are scoped per vehicle so a broker ACL can confine each car to its own::

    v2c2v/v1/veh/{vehicle_id}/up/report          vehicle → cloud  QoS 1  anomaly report (reports.md, schema 1)
    v2c2v/v1/veh/{vehicle_id}/up/roughness       vehicle → cloud  QoS 1  roughness segment
    v2c2v/v1/veh/{vehicle_id}/up/mode_request    vehicle → cloud  QoS 1  mode request (Fig. 5.1)
    v2c2v/v1/veh/{vehicle_id}/up/route_request   vehicle → cloud  QoS 1  route request
    v2c2v/v1/veh/{vehicle_id}/status             vehicle → cloud  QoS 1, retained; "offline" as the will
    v2c2v/v1/veh/{vehicle_id}/down/mode          cloud → vehicle  QoS 1  mode command
    v2c2v/v1/veh/{vehicle_id}/down/route         cloud → vehicle  QoS 1  route

The cloud's workers take MQTT 5 shared subscriptions, so several split the load:
``$share/ingest/…/+/up/report`` and ``…/up/roughness`` (the ingest),
``$share/modes/…/+/up/mode_request`` (the mode service), ``$share/routes/…/+/up/route_request``
(the route service).
Every payload is JSON (``Content-Type: application/json``, payload format
indicator 1) carrying its own ``schema`` version.
"""
from __future__ import annotations

import re

PREFIX = "v2c2v/v1/veh"
VEHICLE_ID = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
MAX_PAYLOAD_BYTES = 4096


def check_vehicle_id(vehicle_id: str) -> str:
    if not VEHICLE_ID.match(vehicle_id or ""):
        raise ValueError(f"vehicle id {vehicle_id!r}: 1–64 characters of A–Z a–z 0–9 _ . - (no MQTT wildcards)")
    return vehicle_id


def up(vehicle_id: str, kind: str) -> str:
    return f"{PREFIX}/{check_vehicle_id(vehicle_id)}/up/{kind}"


def down(vehicle_id: str, kind: str) -> str:
    return f"{PREFIX}/{check_vehicle_id(vehicle_id)}/down/{kind}"


def status(vehicle_id: str) -> str:
    return f"{PREFIX}/{check_vehicle_id(vehicle_id)}/status"


def shared_ingest(group: str = "ingest", kind: str = "report") -> str:
    return f"$share/{group}/{PREFIX}/+/up/{kind}"


def vehicle_of(topic: str) -> str | None:
    """The vehicle id a topic is scoped to, or None for a topic outside the contract."""
    parts = topic.split("/")
    if len(parts) >= 5 and "/".join(parts[:3]) == PREFIX:
        return parts[3]
    return None
