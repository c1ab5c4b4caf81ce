"""The DBC implements shared/contracts/can-signals.md: names, units, ranges, resolutions, counters, cycles."""
from __future__ import annotations

import pytest

CONTRACT = {  # name: (unit, lo, hi, resolution, cycle_ms)
    "VehicleSpeed": ("m/s", 0, 80, 0.01, 10),
    "BodyAccelZ": ("m/s^2", -40, 40, 0.005, 10),
    "RollRate": ("rad/s", -4, 4, 0.0005, 10),
    **{f"SuspDefl{c}": ("m", -0.15, 0.15, 0.0001, 10) for c in ("FL", "FR", "RL", "RR")},
    **{f"WheelSpeed{c}": ("rad/s", 0, 300, 0.01, 10) for c in ("FL", "FR", "RL", "RR")},
    "GpsLatitude": ("deg", -90, 90, 1e-7, 100),
    "GpsLongitude": ("deg", -180, 180, 1e-7, 100),
    "GpsFixValid": ("", 0, 1, 1, 100),
    "DampingModeCmd": ("", 0, 4, 1, 100),
    "DampingModeActual": ("", 0, 4, 1, 100),
}


def _find(db, name):
    for m in db.messages:
        for s in m.signals:
            if s.name == name:
                return m, s
    raise AssertionError(f"{name} not in the DBC")


@pytest.mark.parametrize("name", sorted(CONTRACT))
def test_signal_meets_contract(db, name):
    unit, lo, hi, res, cycle = CONTRACT[name]
    m, s = _find(db, name)
    assert (s.unit or "") == unit
    assert s.minimum <= lo and s.maximum >= hi
    assert s.scale <= res * (1 + 1e-9)
    assert m.cycle_time == cycle
    assert m.length == 8 and not m.is_extended_frame and m.frame_id < 0x800


@pytest.mark.parametrize("name", sorted(CONTRACT))
def test_round_trip_range_ends_and_one_step(db, name):
    unit, lo, hi, res, _ = CONTRACT[name]
    m, s = _find(db, name)
    base = {sig.name: (sig.minimum if sig.minimum is not None and sig.minimum > 0 else 0) for sig in m.signals}
    for value in (lo, hi, lo + s.scale, hi - s.scale):
        frame = m.encode({**base, name: value})
        assert len(frame) == 8
        back = m.decode(frame)[name]
        assert back == pytest.approx(value, abs=s.scale * 0.5 + 1e-12)
    # one resolution step is distinguishable
    a = m.decode(m.encode({**base, name: lo}))[name]
    b = m.decode(m.encode({**base, name: lo + s.scale}))[name]
    assert b - a == pytest.approx(s.scale, rel=1e-6)
    assert s.scale <= res * (1 + 1e-9)


def test_rolling_counters(db):
    periodic = [m for m in db.messages if m.name != "GpsPosition"]
    for m in periodic:
        counters = [s for s in m.signals if s.name.endswith("Counter")]
        assert len(counters) == 1, m.name
        c = counters[0]
        assert c.length == 4 and not c.is_signed
        for k in (0, 15):
            assert m.decode(m.encode({s.name: (k if s is c else 0) for s in m.signals}))[c.name] == k
    # GpsLatitude and GpsLongitude fill one frame between them
    gp = db.get_message_by_name("GpsPosition")
    assert sum(s.length for s in gp.signals) == 64


def test_out_of_range_refused_by_encoder(db):
    m, _ = _find(db, "VehicleSpeed")
    with pytest.raises(Exception):
        m.encode({"VehicleSpeed": 81.0, "VehicleMotionCounter": 0})
