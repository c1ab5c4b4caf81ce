"""Vehicle file (contracts/vehicle.md) and pipeline config: bad files refused with the key named."""
from __future__ import annotations

import tomllib

import pytest

from onboard.config import load_config, parse_config
from onboard.errors import ConfigError
from onboard.vehicle import default_vehicle_path, load_vehicle, parse_vehicle, vehicle_to_toml

BASE = tomllib.loads(default_vehicle_path().read_text())


def _edit(path: str, value=None, delete=False):
    import copy
    d = copy.deepcopy(BASE)
    *parents, key = path.split(".")
    t = d
    for p in parents:
        t = t[p]
    if delete:
        del t[key]
    else:
        t[key] = value
    return d


def test_default_vehicle_loads(vehicle):
    assert vehicle.name == "midsize-sedan"
    assert vehicle.n_modes == 5 and vehicle.default_mode == 2
    assert vehicle.sensors.susp_defl == ("FL", "RL")
    assert parse_vehicle(tomllib.loads(vehicle_to_toml(vehicle))) == vehicle


@pytest.mark.parametrize("path,value,delete,needle", [
    ("body.sprung_mass_kg", None, True, "body.sprung_mass_kg: missing"),
    ("body.sprung_mas_kg", 1.0, False, "body.sprung_mas_kg: unknown key"),
    ("body.sprung_mass_kg", "heavy", False, "body.sprung_mass_kg: expected float"),
    ("body.sprung_mass_kg", -1750.0, False, "body.sprung_mass_kg: must be > 0"),
    ("suspension.damping_modes_ns_per_m", [], False, "damping_modes_ns_per_m: must list at least one"),
    ("suspension.default_mode", 7, False, "suspension.default_mode: must be in 0..4"),
    ("suspension.damping_modes_ns_per_m", [1.0, -2.0], False, "damping_modes_ns_per_m[1]: must be > 0"),
    ("sensors.susp_defl", ["FL", "XX"], False, "sensors.susp_defl"),
    ("sensors.roll_rate", 1, False, "sensors.roll_rate: expected bool"),
    ("colour", "red", False, "colour: unknown key"),
    ("wheel.effective_radius_m", 0.0, False, "wheel.effective_radius_m: must be > 0"),
])
def test_bad_vehicle_files_are_refused_naming_the_key(path, value, delete, needle):
    with pytest.raises(ConfigError) as exc:
        parse_vehicle(_edit(path, value, delete))
    assert needle in str(exc.value)


def test_broken_files(tmp_path):
    bad = tmp_path / "v.toml"
    bad.write_text("name = [unclosed")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_vehicle(bad)
    with pytest.raises(ConfigError, match="not found"):
        load_vehicle(tmp_path / "missing.toml")


def test_config_defaults_and_bad_keys(tmp_path):
    assert load_config(None).runtime.period_s == 0.01
    cfg = parse_config({"detector": {"th_perc": 0.4}, "estimator": {"kind": "kf"}})
    assert cfg.detector.th_perc == 0.4 and cfg.estimator.kind == "kf"
    with pytest.raises(ConfigError, match="detector.th_prec: unknown key"):
        parse_config({"detector": {"th_prec": 0.4}})
    with pytest.raises(ConfigError, match="unknown section"):
        parse_config({"detectr": {}})
    with pytest.raises(ConfigError, match="estimator.kind"):
        parse_config({"estimator": {"kind": "ukf"}})
    with pytest.raises(ConfigError, match="th2 < th1"):
        parse_config({"detector": {"th1_mps": [0.1, 0.1, 0.1, 0.1, 0.1]}})
    with pytest.raises(ConfigError, match="expected a number"):
        parse_config({"observer": {"gamma": "fast"}})
    with pytest.raises(ConfigError, match="detector.roughness_quantile"):
        parse_config({"detector": {"roughness_quantile": 1.0}})


@pytest.mark.parametrize("key,value,needle", [
    ("period_s", 0.0, "period_s must be > 0"),
    ("period_s", -0.01, "period_s must be > 0"),
    ("stale_periods", 0.0, "stale_periods must be > 0"),
    ("warmup_s", -1.0, "warmup_s must be >= 0"),
    ("gps_wait_s", float("nan"), "gps_wait_s must be >= 0"),
    ("phase_probe_s", -0.5, "phase_probe_s must be >= 0"),
    ("vehicle_id", "", "vehicle_id must not be empty"),
])
def test_runtime_values_out_of_range_are_refused_naming_the_key(key, value, needle):
    with pytest.raises(ConfigError, match=needle):
        parse_config({"runtime": {key: value}}, "my.toml")


def test_shipped_default_config_is_valid():
    from pathlib import Path
    p = Path(__file__).resolve().parent.parent / "onboard" / "defaults" / "pipeline.toml"
    cfg = load_config(p)
    assert cfg == parse_config({})   # the file documents the built-in defaults
    from onboard.config import defaults_toml
    assert p.read_text() == defaults_toml()
