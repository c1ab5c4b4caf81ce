"""Quarter-car model of thesis (5.1)–(5.5), and the pothole reset.

States ``x = [x1, x2, x3, x4]``: tyre deflection, unsprung velocity,
suspension deflection, sprung velocity::

    ẋ1 = x2 − w − ṙ_o
    M_us ẋ2 = −k_us x1 + k_s x3 + c_s (x4 − x2)
    ẋ3 = x4 − x2
    M_s ẋ4 = −k_s x3 − c_s (x4 − x2)                                   (5.1)

``ẋ = A x + B_r ṙ_o + B_w w`` with ``B_r = [−1, 0, 0, 0]ᵀ`` for the known road
velocity and ``B_w = B_r·b₀·v_car/v_car,0`` for the unit-intensity white-noise
road (5.4)–(5.5): the noise intensity scales with speed, the deterministic
preview enters with the physical ``B_r``.  Built from a vehicle file (a quarter
of the body, one corner's spring, unsprung mass and tyre) or given directly.

Pothole reset (replacing the non-physical (5.9)–(5.10), errata chapter 5):
(5.10) takes ``ω l₂`` — the contact point's rotational velocity, ≈ 10 m/s for
the §5.5 pothole — as a change of the hub's vertical velocity.  Physically, while
crossing a pothole of length ``l`` at speed ``v`` the unloaded wheel falls under
``a = g (1 + M_s/M_us)`` (gravity and the static suspension force) for at most
``l/v`` and at most the geometric drop ``r`` of (5.7)–(5.8): ``r_eff =
min(r, ½ a (l/v)²)``, arriving at ``v_down = √(2 a r_eff)``.  It then meets the
rear edge, which stops the fall and compresses the tyre by the drop plus the
edge's height difference ``d``.  In the linear state this is the reset::

    x1 −= r_eff + d,   x2 −= v_down,   x3 += r_eff,   x4 unchanged

(the wheel is ``r_eff`` lower and falling at ``v_down`` relative to where the
linear model has it, the suspension correspondingly extended, the tyre
compressed against the edge); the tyre force then throws the wheel back up.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from onboard.vehicle import Vehicle

G = 9.81


@dataclass(frozen=True)
class QuarterCar:
    sprung_kg: float
    unsprung_kg: float
    k_s: float
    k_us: float
    radius_m: float
    damping: tuple[float, ...]       # c_s per mode

    @classmethod
    def from_vehicle(cls, v: Vehicle) -> "QuarterCar":
        """A quarter of the body on one corner (the vehicle file keeps one corner's k_s, k_t, m_us)."""
        return cls(v.sprung_mass_kg / 4.0, v.unsprung_mass_kg, v.spring_rate_n_per_m, v.tire_stiffness_n_per_m,
                   v.effective_radius_m, tuple(v.damping_modes_ns_per_m))

    def A(self, mode: int) -> np.ndarray:
        cs = self.damping[mode]
        ms, mu, ks, kus = self.sprung_kg, self.unsprung_kg, self.k_s, self.k_us
        return np.array([[0.0, 1.0, 0.0, 0.0],
                         [-kus / mu, -cs / mu, ks / mu, cs / mu],
                         [0.0, -1.0, 0.0, 1.0],
                         [0.0, cs / ms, -ks / ms, -cs / ms]])

    def C_accel(self, mode: int) -> np.ndarray:
        """``ẋ4 = C x`` (body acceleration), the comfort term of the cost."""
        cs = self.damping[mode]
        return np.array([0.0, cs / self.sprung_kg, -self.k_s / self.sprung_kg, -cs / self.sprung_kg])

    def Q(self, mode: int, q1: float, q2: float) -> np.ndarray:
        """``Q = Q1 + CᵀC``, ``Q1 = diag(q1, 0, q2, 0)`` of (5.11)."""
        c = self.C_accel(mode)
        return np.diag([q1, 0.0, q2, 0.0]) + np.outer(c, c)


B_ROAD = np.array([-1.0, 0.0, 0.0, 0.0])


def pothole_geometry(length_m: float, edge_diff_m: float, radius_m: float) -> tuple[float, float, float]:
    """``(l1, l2, r)`` of (5.7)–(5.8) for a pothole of length ``l`` whose rear edge is ``d`` higher."""
    l, d, R = length_m, edge_diff_m, radius_m
    if not (l > 0 and R > 0):
        raise ValueError("pothole length and wheel radius must be > 0")
    if l >= 2 * R:
        # the wheel does not touch both edges at once: it reaches the bottom (large pothole)
        return l / 2, l / 2, R
    if d == 0:
        l1 = l / 2
    else:
        f = lambda l1: math.sqrt(R * R - l1 * l1) - math.sqrt(R * R - (l - l1) ** 2) - d
        lo, hi = max(0.0, l - R) + 1e-12, min(l, R) - 1e-12
        if f(lo) * f(hi) > 0:
            raise ValueError(f"no wheel position touches both edges for l={l}, d={d}, R={R}")
        l1 = brentq(f, lo, hi)
    l2 = l - l1
    r = R - math.sqrt(R * R - l1 * l1)
    return l1, l2, r


def pothole_reset(qc: QuarterCar, length_m: float, edge_diff_m: float, speed_mps: float,
                  depth_m: float | None = None) -> np.ndarray:
    """The state jump ``x(t_p⁺) − x(t_p⁻)`` of the reset derived in the module docstring."""
    _, _, r = pothole_geometry(length_m, edge_diff_m, qc.radius_m)
    if depth_m is not None:
        r = min(r, depth_m)
    a = G * (1.0 + qc.sprung_kg / qc.unsprung_kg)
    t = length_m / max(speed_mps, 1e-6)
    r_eff = min(r, 0.5 * a * t * t)
    v_down = math.sqrt(2.0 * a * r_eff)
    return np.array([-(r_eff + edge_diff_m), -v_down, r_eff, 0.0])


def multiphase_pothole_reset(v: Vehicle, length_m: float, edge_diff_m: float, speed_mps: float,
                             depth_m: float) -> np.ndarray:
    """The reset calibrated on the chapter 2 multi-phase model (:mod:`onboard.pothole.reset`) for a corner
    of vehicle ``v``: the state difference at the rear-edge impact against rolling on."""
    from onboard.pothole.multiphase import WheelParams
    from onboard.pothole.reset import multiphase_reset
    return multiphase_reset(length_m, edge_diff_m, speed_mps, depth_m, WheelParams.from_vehicle(v))


def thesis_reset_5_10(qc: QuarterCar, length_m: float, edge_diff_m: float, speed_mps: float) -> float:
    """Δ of (5.10) as printed (for comparison only: not physical, see the module docstring)."""
    _, l2, r = pothole_geometry(length_m, edge_diff_m, qc.radius_m)
    omega = speed_mps / qc.radius_m
    return math.sqrt(2 * r * G) + omega * l2
