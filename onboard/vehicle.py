"""The vehicle parameter file (``shared/contracts/vehicle.md``).

A TOML file gives a vehicle's physical parameters; every model of the project
(the front half-car of eq. 3.1, the quarter-car of eq. 5.1, the simulator's full
car) takes its constants from a :class:`Vehicle`, none keeps its own copy.
A missing key, an unknown key, a wrong type or a non-physical value raises
:class:`~onboard.errors.ConfigError` naming the key.
"""
from __future__ import annotations

import dataclasses
from typing import Any
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from onboard.errors import ConfigError
from onboard.tomlschema import Table, load_toml

CORNERS = ("FL", "FR", "RL", "RR")


@dataclass(frozen=True)
class Sensors:
    """Which contract signals the car has (``[sensors]``)."""

    susp_defl: tuple[str, ...] = ("FL", "RL")
    body_accel_z: bool = True
    roll_rate: bool = True
    wheel_speeds: bool = True


@dataclass(frozen=True)
class Vehicle:
    """Physical parameters of one vehicle (contract ``vehicle.md``)."""

    name: str
    sprung_mass_kg: float
    roll_inertia_kgm2: float
    wheelbase_m: float
    cg_to_left_m: float
    cg_to_right_m: float
    spring_rate_n_per_m: float
    damping_modes_ns_per_m: tuple[float, ...]
    default_mode: int
    unsprung_mass_kg: float
    tire_stiffness_n_per_m: float
    effective_radius_m: float
    sensors: Sensors = field(default_factory=Sensors)
    cg_to_front_axle_m: float | None = None
    pitch_inertia_kgm2: float | None = None
    cg_height_m: float | None = None
    tire_damping_ns_per_m: float = 0.0

    @property
    def n_modes(self) -> int:
        return len(self.damping_modes_ns_per_m)

    @property
    def front_axle_m(self) -> float:
        """CG to front axle; half the wheelbase where the file does not say."""
        return self.cg_to_front_axle_m if self.cg_to_front_axle_m is not None else self.wheelbase_m / 2

    @property
    def pitch_inertia(self) -> float:
        """Pitch inertia; where the file gives none, a uniform-slab estimate m·(wb²)/12·1.25."""
        if self.pitch_inertia_kgm2 is not None:
            return self.pitch_inertia_kgm2
        return 1.25 * self.sprung_mass_kg * self.wheelbase_m**2 / 12.0

    @property
    def cg_height(self) -> float:
        """CG height above the ground; 0.50 m where the file gives none (the vehicle contract's
        example): the load transfer's lever (simulator and onboard load-transfer input)."""
        return self.cg_height_m if self.cg_height_m is not None else 0.50

    def damping(self, mode: int) -> float:
        """c_s of damping mode ``mode`` (``DampingModeActual``); an unknown mode is an error."""
        if not 0 <= mode < self.n_modes:
            raise ValueError(f"damping mode {mode} not in 0..{self.n_modes - 1} for vehicle {self.name!r}")
        return self.damping_modes_ns_per_m[mode]

    def scaled(self, **factors: float) -> "Vehicle":
        """A copy with parameters multiplied by factors, e.g. ``scaled(sprung_mass_kg=1.2)``.

        Used to build plants that are off the file (robustness tests).  Damping
        modes scale together under the key ``damping_modes_ns_per_m``.
        """
        changes: dict[str, Any] = {}
        for key, f in factors.items():
            value = getattr(self, key)
            if key == "damping_modes_ns_per_m":
                changes[key] = tuple(c * f for c in value)
            else:
                changes[key] = value * f
        return dataclasses.replace(self, **changes)


def default_vehicle_path() -> Path:
    """Path of the shipped default vehicle file."""
    return Path(str(resources.files("onboard") / "vehicles" / "midsize-sedan.toml"))


def load_vehicle(path: str | Path | None = None) -> Vehicle:
    """Load and validate a vehicle file; ``None`` loads the shipped default."""
    p = Path(path) if path is not None else default_vehicle_path()
    return parse_vehicle(load_toml(p), source=f"{p}: ")


def parse_vehicle(data: dict, source: str = "") -> Vehicle:
    """Validate a parsed vehicle table (see module docstring)."""
    top = Table(data, "", source)
    name = top.get("name", str)
    if not name.strip():
        raise top.error("name", "must not be empty")

    body = top.table("body")
    susp = top.table("suspension")
    wheel = top.table("wheel")
    sens = top.table("sensors")

    sprung = body.positive("sprung_mass_kg")
    roll_i = body.positive("roll_inertia_kgm2")
    wb = body.positive("wheelbase_m")
    l1 = body.positive("cg_to_left_m")
    l2 = body.positive("cg_to_right_m")
    cg_front = body.positive("cg_to_front_axle_m", None)
    if cg_front is not None and not cg_front < wb:
        raise body.error("cg_to_front_axle_m", f"must be < wheelbase_m ({wb}), got {cg_front}")
    pitch_i = body.positive("pitch_inertia_kgm2", None)
    cg_h = body.positive("cg_height_m", None)
    body.finish()

    ks = susp.positive("spring_rate_n_per_m")
    modes = susp.float_list("damping_modes_ns_per_m", positive=True)
    if not modes:
        raise susp.error("damping_modes_ns_per_m", "must list at least one mode")
    if len(modes) > 8:
        raise susp.error("damping_modes_ns_per_m", f"at most 8 modes fit DampingModeCmd, got {len(modes)}")
    default_mode = susp.get("default_mode", int)
    if not 0 <= default_mode < len(modes):
        raise susp.error("default_mode", f"must be in 0..{len(modes) - 1}, got {default_mode}")
    susp.finish()

    mu = wheel.positive("unsprung_mass_kg")
    kt = wheel.positive("tire_stiffness_n_per_m")
    radius = wheel.positive("effective_radius_m")
    ct = wheel.non_negative("tire_damping_ns_per_m", 0.0)
    wheel.finish()

    defl = sens.get("susp_defl", list)
    for i, c in enumerate(defl):
        if c not in CORNERS:
            raise sens.error("susp_defl", f"[{i}] = {c!r} is not one of {', '.join(CORNERS)}")
    if len(set(defl)) != len(defl):
        raise sens.error("susp_defl", "lists a corner twice")
    sensors = Sensors(
        susp_defl=tuple(c for c in CORNERS if c in defl),
        body_accel_z=sens.get("body_accel_z", bool),
        roll_rate=sens.get("roll_rate", bool),
        wheel_speeds=sens.get("wheel_speeds", bool),
    )
    sens.finish()
    top.finish()

    if sprung / 2 <= 0 or mu >= sprung / 4:
        raise ConfigError(f"{source}wheel.unsprung_mass_kg: {mu} kg is not small against a quarter of the body ({sprung / 4} kg)")

    return Vehicle(
        name=name, sprung_mass_kg=sprung, roll_inertia_kgm2=roll_i, wheelbase_m=wb,
        cg_to_left_m=l1, cg_to_right_m=l2, spring_rate_n_per_m=ks,
        damping_modes_ns_per_m=tuple(modes), default_mode=default_mode,
        unsprung_mass_kg=mu, tire_stiffness_n_per_m=kt, effective_radius_m=radius,
        sensors=sensors, cg_to_front_axle_m=cg_front, pitch_inertia_kgm2=pitch_i,
        cg_height_m=cg_h, tire_damping_ns_per_m=ct,
    )


def vehicle_to_toml(v: Vehicle) -> str:
    """Serialise a vehicle back to the file format (used by the simulator for ground truth)."""
    def f(x: float) -> str:
        return repr(float(x))
    lines = [f'name = "{v.name}"', "", "[body]",
             f"sprung_mass_kg = {f(v.sprung_mass_kg)}", f"roll_inertia_kgm2 = {f(v.roll_inertia_kgm2)}",
             f"wheelbase_m = {f(v.wheelbase_m)}", f"cg_to_left_m = {f(v.cg_to_left_m)}",
             f"cg_to_right_m = {f(v.cg_to_right_m)}"]
    if v.cg_to_front_axle_m is not None:
        lines.append(f"cg_to_front_axle_m = {f(v.cg_to_front_axle_m)}")
    if v.pitch_inertia_kgm2 is not None:
        lines.append(f"pitch_inertia_kgm2 = {f(v.pitch_inertia_kgm2)}")
    if v.cg_height_m is not None:
        lines.append(f"cg_height_m = {f(v.cg_height_m)}")
    lines += ["", "[suspension]", f"spring_rate_n_per_m = {f(v.spring_rate_n_per_m)}",
              "damping_modes_ns_per_m = [" + ", ".join(f(c) for c in v.damping_modes_ns_per_m) + "]",
              f"default_mode = {v.default_mode}", "", "[wheel]",
              f"unsprung_mass_kg = {f(v.unsprung_mass_kg)}",
              f"tire_stiffness_n_per_m = {f(v.tire_stiffness_n_per_m)}",
              f"effective_radius_m = {f(v.effective_radius_m)}",
              f"tire_damping_ns_per_m = {f(v.tire_damping_ns_per_m)}", "", "[sensors]",
              "susp_defl = [" + ", ".join(f'"{c}"' for c in v.sensors.susp_defl) + "]",
              f"body_accel_z = {str(v.sensors.body_accel_z).lower()}",
              f"roll_rate = {str(v.sensors.roll_rate).lower()}",
              f"wheel_speeds = {str(v.sensors.wheel_speeds).lower()}", ""]
    return "\n".join(lines)
