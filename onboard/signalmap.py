"""Signal maps: run the pipeline on a car whose DBC is not ours.

A small TOML file names, for each contract signal the car has, the message and
signal of the foreign DBC and a linear conversion (plus gravity removal for
accelerometers that report it)::

    [signals.BodyAccelZ]
    message = "Accel_Data_FD1"
    signal = "VehVert2_A_Actl"
    scale = 1.0            # contract value = source · scale + offset
    offset = 0.0
    remove_gravity = true  # the source reads +g at rest
    cycle_ms = 10          # where the foreign DBC has no GenMsgCycleTime

Unknown keys and contract names are refused.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from onboard.errors import ConfigError
from onboard.signals import Conversion
from onboard.tomlschema import Table, load_toml

CONTRACT_SIGNALS = (
    "VehicleSpeed", "BodyAccelZ", "RollRate", "SuspDeflFL", "SuspDeflFR", "SuspDeflRL", "SuspDeflRR",
    "WheelSpeedFL", "WheelSpeedFR", "WheelSpeedRL", "WheelSpeedRR", "GpsLatitude", "GpsLongitude",
    "GpsFixValid", "DampingModeCmd", "DampingModeActual",
)


@dataclass(frozen=True)
class SignalMap:
    name: str
    conversions: dict[str, Conversion]
    cycle_ms: dict[str, float]           # message name -> cycle time


def load_signal_map(path: str | Path) -> SignalMap:
    p = Path(path)
    top = Table(load_toml(p), "", f"{p}: ")
    name = top.get("name", str, p.stem)
    top.get("dbc", str, "")
    sigs = top.table("signals")
    conv: dict[str, Conversion] = {}
    cycles: dict[str, float] = {}
    for key in list(sigs._data):   # noqa: SLF001 - iterating the table's own keys
        if key not in CONTRACT_SIGNALS:
            raise ConfigError(f"{p}: signals.{key}: not a contract signal (see can-signals.md)")
        t = sigs.table(key)
        c = Conversion(t.get("message", str), t.get("signal", str), t.get("scale", float, 1.0),
                       t.get("offset", float, 0.0), t.get("remove_gravity", bool, False))
        cyc = t.get("cycle_ms", float, None)
        if cyc is not None:
            if not cyc > 0:
                raise t.error("cycle_ms", f"must be > 0, got {cyc}")
            cycles[c.source_message] = cyc
        t.finish()
        conv[key] = c
    sigs.finish()
    top.finish()
    if not conv:
        raise ConfigError(f"{p}: [signals] maps no signal")
    return SignalMap(name, conv, cycles)
