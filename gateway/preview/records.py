"""The roughness-segment record vehicles upload (docs/link.md), validated like a report.

One segment per ``segment_m`` of odometer (100 m by default): RI (7.1), IRI,
the positions of its ends, and the road preview's raw material — the slope per
``slope_dx_m`` bin (deterministic part, mean grade removed) and the residual
noise intensity ``noise_b0`` at ``v0_mps`` (5.5); see
:mod:`onboard.detection.roughness`.  A consumer refuses a record with a missing or
wrongly typed field, a non-finite number, an out-of-range position, or a slope
list longer than the segment, with the reason; extra fields are kept.
"""
from __future__ import annotations

import math

from gateway.link.contract import VEHICLE_ID


class SegmentError(ValueError):
    """A roughness-segment record that breaks the contract (the message says how)."""


_NUM = (int, float)


def _num(obj: dict, key: str, optional: bool = False, lo: float | None = None, hi: float | None = None):
    if key not in obj or obj[key] is None:
        if optional:
            return None
        raise SegmentError(f"{key}: missing")
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, _NUM) or not math.isfinite(v):
        raise SegmentError(f"{key}: must be a finite number, got {v!r}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise SegmentError(f"{key}: {v} outside [{lo}, {hi}]")
    return float(v)


def validate_segment(obj: object) -> dict:
    """The record itself when it keeps the contract; :class:`SegmentError` otherwise."""
    if not isinstance(obj, dict):
        raise SegmentError("a roughness segment must be a JSON object")
    if obj.get("schema") != 1:
        raise SegmentError(f"schema: must be 1, got {obj.get('schema')!r}")
    for key in ("vehicle_id", "segment_id"):
        if not isinstance(obj.get(key), str) or not obj[key]:
            raise SegmentError(f"{key}: must be a non-empty string")
    if not VEHICLE_ID.match(obj["vehicle_id"]):
        raise SegmentError(f"vehicle_id: {obj['vehicle_id']!r} is not a valid vehicle id")
    t0, t1 = _num(obj, "t_start", lo=946_684_800.0), _num(obj, "t_end", lo=946_684_800.0)
    if t1 < t0:
        raise SegmentError("t_end before t_start")
    for a, b in (("lat", 90.0), ("lon", 180.0), ("lat_end", 90.0), ("lon_end", 180.0)):
        _num(obj, a, optional=True, lo=-b, hi=b)
    if (obj.get("lat") is None) != (obj.get("lon") is None) or (obj.get("lat_end") is None) != (obj.get("lon_end") is None):
        raise SegmentError("lat/lon and lat_end/lon_end come in pairs")
    _num(obj, "heading_deg", optional=True, lo=0.0, hi=360.0)
    _num(obj, "ri", lo=0.0)
    _num(obj, "iri_m_per_km", optional=True, lo=0.0)
    _num(obj, "mean_speed_mps", lo=0.0, hi=100.0)
    s0, s1 = _num(obj, "s_start_m", optional=True), _num(obj, "s_end_m", optional=True)
    dx = _num(obj, "slope_dx_m", optional=True, lo=1e-3)
    slope = obj.get("slope", [])
    if not isinstance(slope, list):
        raise SegmentError("slope: must be a list of numbers")
    for i, v in enumerate(slope):
        if isinstance(v, bool) or not isinstance(v, _NUM) or not math.isfinite(v) or abs(v) > 1.0:
            raise SegmentError(f"slope[{i}]: must be a finite number with |slope| <= 1, got {v!r}")
    if slope:
        if dx is None or s0 is None or s1 is None:
            raise SegmentError("slope needs slope_dx_m, s_start_m and s_end_m")
        if len(slope) * dx > (s1 - s0) + dx + 1e-6:
            raise SegmentError(f"slope: {len(slope)} bins of {dx} m do not fit in {s1 - s0:.1f} m")
    _num(obj, "noise_b0", optional=True, lo=0.0)
    _num(obj, "v0_mps", optional=True, lo=0.1)
    return obj
