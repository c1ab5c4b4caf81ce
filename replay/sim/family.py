"""A family of cars around one vehicle file, for training a learned decision that spans cars. Pure.

Every shipped detector model was trained on one car, the default sedan: its drives, its plant off
by about 20 % in half of them, its vehicle file in the runtime. An outside producer's car is not
that car (docs/estimation.md, "A car that is not the training car"). :func:`draw_car` draws a car
around a base vehicle file: body mass, body frequency and damping ratio, wheel mass, tyre
stiffness, wheelbase, track, wheel radius, weight distribution and centre-of-gravity height, each
independently within :class:`FamilySpread`. The trainer's ``--family`` gives each drive its own
drawn car, as its vehicle file *and* (or 20 % off it, for odd drives) as its plant, so the trees
learn what an anomaly looks like on a family of cars rather than on one.

The spread's defaults span the benchmark cars that are not the sedan (``benchmarks/vehicles``:
the mid-size SUV, 2150 kg on a 3.02 m wheelbase; the compact hatch, 1050 kg on 2.60 m) without
drawing either; of their parameters only the hatch's weight distribution (its CG 0.40 of the
wheelbase behind the front axle) lies outside. Measured on 400 drives, a family model finds 0.009–0.029 less than the sedan's own
model on the sedan, the SUV and the hatch alike (docs/estimation.md, "A family of cars in training
does not help either"), so no shipped model is trained so.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from onboard.vehicle import Vehicle


@dataclass(frozen=True)
class FamilySpread:
    """Ranges of a drawn car. Factors of the base car's values are drawn log-uniformly in
    (lo, hi); lengths in metres and the front axle's share of the wheelbase uniformly."""

    body_mass: tuple[float, float] = (0.6, 1.3)          # sprung mass (roll and pitch inertia follow it)
    body_stiffness: tuple[float, float] = (0.8, 1.25)     # spring rate over body mass: the body mode's frequency²
    damping: tuple[float, float] = (0.8, 1.25)            # every mode's c_s over √(k_s m_s): the damping ratio
    unsprung_mass: tuple[float, float] = (0.72, 1.38)     # wheel mass (tyre damping follows it)
    tire_stiffness: tuple[float, float] = (0.82, 1.22)
    track: tuple[float, float] = (0.92, 1.07)             # CG to the left and right wheels
    wheel_radius: tuple[float, float] = (0.9, 1.12)
    wheelbase_m: tuple[float, float] = (2.55, 3.15)
    front_share: tuple[float, float] = (0.42, 0.55)       # CG to the front axle over the wheelbase
    cg_height_m: tuple[float, float] = (0.45, 0.70)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            lo, hi = getattr(self, f.name)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= hi):
                raise ValueError(f"family spread {f.name}: (lo, hi) with 0 < lo <= hi, got {(lo, hi)}")
        if self.front_share[1] >= 1.0:
            raise ValueError(f"family spread front_share: below 1, got {self.front_share}")

    def describe(self) -> str:
        """The spread as one line (a model file records it)."""
        return " ".join(f"{f.name}={getattr(self, f.name)[0]:g}..{getattr(self, f.name)[1]:g}"
                        for f in dataclasses.fields(self))


def draw_car(base: Vehicle, rng: np.random.Generator, spread: FamilySpread = FamilySpread(),
             name: str | None = None) -> Vehicle:
    """A car drawn around ``base`` within ``spread``: its sensors, damping-mode count and default mode
    are ``base``'s; everything the half-car (3.1) and the simulator's richer plant read is drawn."""
    def lu(r: tuple[float, float]) -> float:
        return float(math.exp(rng.uniform(math.log(r[0]), math.log(r[1]))))
    m = lu(spread.body_mass)
    k = m * lu(spread.body_stiffness)
    c = math.sqrt(k * m) * lu(spread.damping)
    mu = lu(spread.unsprung_mass)
    kt = lu(spread.tire_stiffness)
    track = lu(spread.track)
    radius = lu(spread.wheel_radius)
    wb = float(rng.uniform(*spread.wheelbase_m))
    front = float(rng.uniform(*spread.front_share))
    cg_h = float(rng.uniform(*spread.cg_height_m))
    car = base.scaled(sprung_mass_kg=m, roll_inertia_kgm2=m * track ** 2,
                      spring_rate_n_per_m=k, damping_modes_ns_per_m=c, unsprung_mass_kg=mu,
                      tire_stiffness_n_per_m=kt, cg_to_left_m=track, cg_to_right_m=track,
                      effective_radius_m=radius, tire_damping_ns_per_m=mu)
    pitch = base.pitch_inertia * m * (wb / base.wheelbase_m) ** 2
    return dataclasses.replace(car, name=name or f"{base.name}-family", wheelbase_m=wb,
                               cg_to_front_axle_m=front * wb, cg_height_m=cg_h, pitch_inertia_kgm2=pitch)
