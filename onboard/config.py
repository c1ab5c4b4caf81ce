"""Pipeline configuration: one TOML file, every key checked.

Sections ``[runtime]``, ``[estimator]``, ``[observer]``, ``[detector]``,
``[roughness]``; any key not listed in the dataclasses is refused with its
dotted name.  ``onboard/defaults/pipeline.toml`` documents every key.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from onboard.detection.algorithm31 import DetectorConfig
from onboard.errors import ConfigError
from onboard.estimation.base import EstimatorConfig
from onboard.tomlschema import load_toml


@dataclass(frozen=True)
class RuntimeConfig:
    vehicle_id: str = "veh-0001"
    period_s: float = 0.01               # loop period (100 Hz)
    stale_periods: float = 3.0           # a message is stale after this many cycle times without a frame
    warmup_s: float = 2.0                # detection waits this long after a (re)start of the estimator
    coast_s: float = 0.5                 # after a pause this short, estimator and detector go on from their state (0: always restart)
    gps_wait_s: float = 60.0             # a report waits this long for the fixes after a GPS outage before dead reckoning
    phase_probe_s: float = 1.0           # the loop watches the frames this long to tick where none comes (0: half a period after the first)
    yaw_bridge: bool = True              # across a GPS outage and after the last fix, follow the car's turns by the rear wheel speeds (where it has them)

    def __post_init__(self) -> None:
        for name in ("period_s", "stale_periods"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("warmup_s", "gps_wait_s", "phase_probe_s", "coast_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not self.vehicle_id:
            raise ValueError("vehicle_id must not be empty")


@dataclass(frozen=True)
class ObserverConfig:
    gamma: float = 200.0                 # γ of (3.5); bandwidth (γ+1)/2 rad/s for P = I (calibrated, see docs)


@dataclass(frozen=True)
class RoughnessConfig:
    segment_m: float = 100.0


@dataclass(frozen=True)
class PipelineConfig:
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    observer: ObserverConfig = field(default_factory=ObserverConfig)
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    roughness: RoughnessConfig = field(default_factory=RoughnessConfig)

    def __post_init__(self) -> None:
        if self.estimator.kind == "jdp" and self.estimator.settle_s > self.runtime.warmup_s:
            raise ConfigError(f"estimator.settle_s ({self.estimator.settle_s} s) must not exceed runtime.warmup_s "
                              f"({self.runtime.warmup_s} s): the JDP restarts from its settled state at the end of "
                              f"the window, and detection would see the jump")

    def with_estimator(self, kind: str) -> "PipelineConfig":
        return dataclasses.replace(self, estimator=dataclasses.replace(self.estimator, kind=kind))


def build_section(cls: type, data: Any, where: str) -> Any:
    """Build dataclass ``cls`` from a TOML table, refusing unknown keys and wrong types."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a table")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if key not in fields:
            gone = getattr(cls, "REPLACED_KEYS", {}).get(key)
            raise ConfigError(f"{where}.{key}: unknown key" + (f" ({gone})" if gone else ""))
        default = getattr(cls(), key)
        kwargs[key] = _coerce(value, default, f"{where}.{key}")
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _coerce(value: Any, default: Any, where: str) -> Any:
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, list) or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
            raise ConfigError(f"{where}: expected a list of numbers, got {value!r}")
        return tuple(float(v) for v in value)
    if isinstance(default, dict):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table, got {value!r}")
        return {k: _coerce(v, 0.0, f"{where}.{k}") for k, v in value.items()}
    raise ConfigError(f"{where}: unsupported value {value!r}")


SECTIONS = {"runtime": RuntimeConfig, "estimator": EstimatorConfig, "observer": ObserverConfig,
            "detector": DetectorConfig, "roughness": RoughnessConfig}


def parse_config(data: dict[str, Any], source: str = "config") -> PipelineConfig:
    parts: dict[str, Any] = {}
    for key, value in data.items():
        if key not in SECTIONS:
            raise ConfigError(f"{source}: [{key}]: unknown section (one of {', '.join(SECTIONS)})")
        parts[key] = build_section(SECTIONS[key], value, f"{source}: {key}")
    return PipelineConfig(**parts)


def load_config(path: str | Path | None) -> PipelineConfig:
    """Load a pipeline config; ``None`` gives the built-in defaults."""
    if path is None:
        return PipelineConfig()
    return parse_config(load_toml(path), str(path))


_NOTES = {"runtime": "loop and bookkeeping",
          "estimator": "JDP estimator (3.8), Theorem 3.1; Table 3.1 defaults with errata; KF baseline W, V of §3.3.2",
          "observer": "input observer (3.5), corrected", "detector":
          "Algorithm 3.1; thresholds in m/s of estimated road velocity, by speed (calibrated, docs/estimation.md); "
          "decision: auto | thresholds | learned (a tree model on a window of the signals, thesis §8.3)",
          "roughness": "RI (7.1) and IRI per segment"}


def defaults_toml() -> str:
    """The text of ``onboard/defaults/pipeline.toml``: every key with its built-in default."""
    cfg = PipelineConfig()

    def val(v: Any) -> str:
        if isinstance(v, bool):
            return str(v).lower()
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, tuple):
            return "[" + ", ".join(repr(float(x)) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {float(x)!r}" for k, x in v.items()) + " }"
        return repr(v)
    out = ["# Pipeline configuration: every key with its built-in default (generated by",
           "# onboard.config.defaults_toml; a test keeps it in step). Pass a file with any subset",
           "# of these keys via --config; unknown keys are refused.", ""]
    for name in SECTIONS:
        out.append(f"[{name}]  # {_NOTES[name]}")
        sec = getattr(cfg, name)
        for f in dataclasses.fields(sec):
            out.append(f"{f.name} = {val(getattr(sec, f.name))}")
        out.append("")
    return "\n".join(out)
