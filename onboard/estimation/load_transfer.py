"""The front axle's share of the load transfer, from the speed and the wheel speeds on the bus.

When the car brakes, pulls away or turns, the tyres' ground forces act a CG height ``h`` below the
body's CG and pitch and roll it: the body takes the moments ``m_s·h·a_x`` (nose up) and
``m_s·h·a_y`` (left up).  The half-car of eq. (3.1) has no such input, so a braking car's steady
dive (the front deflections a centimetre short for as long as it brakes) is, to the estimator
(3.8) and the observer (3.5), a body accelerating against its accelerometer's bias state: ŵ runs
away by metres per second and the detector sees nothing else.  This module gives the known input
``u = [F, M]`` of :func:`onboard.halfcar.known_inputs` instead:

* ``F = m_s·h·a_x / wheelbase`` on the front half-body (what the pitch moment takes off the front
  springs: braking, a_x < 0, pushes the front down);
* ``M = ½·m_s·h·a_y`` (the front axle's half of the roll moment, with equal springs front and rear).

``a_x`` is the derivative of ``VehicleSpeed``; ``a_y = v·ψ̇`` with the yaw rate from the rear wheel
speeds, ``ψ̇ = R·(ω_RR − ω_RL)/(L1 + L2)`` (the rear wheels do not steer; the vehicle file's L1 + L2
stands for the track).  Both are smoothed by first-order low-passes of ``tau_s`` (the speed is
differentiated after its own low-pass).  Without wheel speeds (``[sensors].wheel_speeds = false``,
or none valid this tick) only the pitch share is given.  ``h`` is the vehicle file's
``cg_height_m`` (:attr:`onboard.vehicle.Vehicle.cg_height`: 0.50 m where it gives none).

Pure numerics at a fixed period: values in, ``u`` out; no clock.
"""
from __future__ import annotations

import math

import numpy as np

from onboard.vehicle import Vehicle


class LoadTransfer:
    """``u = [F, M]`` on the front half-car per tick, from the speed and the rear wheel speeds."""

    def __init__(self, vehicle: Vehicle, period_s: float, tau_s: float = 0.1) -> None:
        if not period_s > 0 or not tau_s > 0:
            raise ValueError(f"load transfer: period and tau must be > 0, got {period_s}, {tau_s}")
        self._mh = vehicle.sprung_mass_kg * vehicle.cg_height
        self._wb = vehicle.wheelbase_m
        self._r_track = vehicle.effective_radius_m / (vehicle.cg_to_left_m + vehicle.cg_to_right_m)
        self.period_s = period_s
        self._a = math.exp(-period_s / tau_s)        # the low-passes' pole
        self.reset()

    def reset(self) -> None:
        """Forget the past: the next tick starts the filters on its own values (a_x = 0)."""
        self._v: float | None = None
        self._ax = 0.0
        self._yaw = 0.0
        self._ax_out = 0.0
        self._ay_out = 0.0

    @property
    def accel_xy(self) -> tuple[float, float]:
        """The smoothed longitudinal and lateral acceleration (m/s², lateral positive left)."""
        return self._ax_out, self._ay_out

    def step(self, speed_mps: float, wheel_rl: float | None = None, wheel_rr: float | None = None) -> np.ndarray:
        """This tick's ``u = [F, M]`` from ``VehicleSpeed`` and the rear wheel speeds (rad/s; None
        where the car has none or they are not valid): the pitch share alone without them."""
        a = self._a
        v = float(speed_mps)
        if self._v is None:
            self._v = v
        v_prev = self._v
        self._v = a * self._v + (1.0 - a) * v
        self._ax = a * self._ax + (1.0 - a) * (self._v - v_prev) / self.period_s
        if wheel_rl is not None and wheel_rr is not None:
            self._yaw = a * self._yaw + (1.0 - a) * self._r_track * (float(wheel_rr) - float(wheel_rl))
        else:
            self._yaw = 0.0
        self._ax_out = self._ax
        self._ay_out = self._v * self._yaw
        return np.array([self._mh * self._ax / self._wb, 0.5 * self._mh * self._ay_out])
