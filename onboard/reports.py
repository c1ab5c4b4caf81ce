"""Road anomaly reports (``shared/contracts/reports.md``): build, serialise, validate."""
from __future__ import annotations

import json
import math
import uuid
from dataclasses import dataclass
from typing import Any

from onboard.detection.algorithm31 import LABELS

SCHEMA = 1
_NS = uuid.UUID("6f1c2a9e-3b7d-4c55-9a41-2d8e0f4b7c10")
EPOCH_2000 = 946_684_800.0


@dataclass(frozen=True)
class Report:
    report_id: str
    vehicle_id: str
    time: float
    lat: float
    lon: float
    label: str
    speed_mps: float
    peak_left_mps: float
    peak_right_mps: float
    position_method: str = "fit"
    #: extra field, only when set: the cloud's main cluster this report was accepted at (the model
    #: alone gave it less than its threshold), so the cloud can tell what its own map helped report
    known_cluster: str | None = None

    def to_dict(self) -> dict[str, Any]:
        out = {"schema": SCHEMA, "report_id": self.report_id, "vehicle_id": self.vehicle_id,
               "time": round(self.time, 3), "lat": round(self.lat, 7), "lon": round(self.lon, 7),
               "label": self.label, "speed_mps": round(self.speed_mps, 3),
               "peak_left_mps": round(self.peak_left_mps, 4), "peak_right_mps": round(self.peak_right_mps, 4),
               "position_method": self.position_method}
        if self.known_cluster is not None:
            out["known_cluster"] = self.known_cluster
        return out

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), separators=(",", ":"))


def make_report_id(vehicle_id: str, time: float, label: str) -> str:
    """Deterministic id: the same log replayed gives the same ids, two reports never share one."""
    return str(uuid.uuid5(_NS, f"{vehicle_id}|{time:.3f}|{label}"))


class ReportError(ValueError):
    """A report that breaks the contract; the message says which field and why."""


def validate_report(obj: Any, now: float | None = None) -> dict[str, Any]:
    """Check a decoded report against the contract; return it or raise :class:`ReportError`."""
    if not isinstance(obj, dict):
        raise ReportError(f"report must be a JSON object, got {type(obj).__name__}")
    spec = {"schema": int, "report_id": str, "vehicle_id": str, "time": float, "lat": float, "lon": float,
            "label": str, "speed_mps": float, "peak_left_mps": float, "peak_right_mps": float}
    for key, kind in spec.items():
        if key not in obj:
            raise ReportError(f"missing field {key!r}")
        v = obj[key]
        if kind is float:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ReportError(f"field {key!r} must be a finite number, got {v!r}")
        elif kind is int:
            if isinstance(v, bool) or not isinstance(v, int):
                raise ReportError(f"field {key!r} must be an integer, got {v!r}")
        elif not isinstance(v, kind) or not v:
            raise ReportError(f"field {key!r} must be a non-empty string, got {v!r}")
    if obj["schema"] != SCHEMA:
        raise ReportError(f"unsupported schema {obj['schema']} (expected {SCHEMA})")
    if abs(obj["lat"]) > 90:
        raise ReportError(f"lat {obj['lat']} out of range")
    if abs(obj["lon"]) > 180:
        raise ReportError(f"lon {obj['lon']} out of range")
    if obj["time"] < EPOCH_2000:
        raise ReportError(f"time {obj['time']} is before 2000")
    if now is not None and obj["time"] > now + 86_400:
        raise ReportError(f"time {obj['time']} is more than a day ahead")
    if obj["label"] not in LABELS:
        raise ReportError(f"unknown label {obj['label']!r}")
    for k in ("speed_mps", "peak_left_mps", "peak_right_mps"):
        if obj[k] < 0:
            raise ReportError(f"field {k!r} must be >= 0, got {obj[k]}")
    return obj
