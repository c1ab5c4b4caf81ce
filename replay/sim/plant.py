"""A 7-DOF full-car plant, richer than the estimator's front half-car (3.1).

Body heave z, pitch φ (nose up positive), roll θ (left up positive, ISO 8855)
and four unsprung masses; linear suspension (k_s, c_s of the damping mode in
force) and tyres (k_t, c_t) that lift off: a tyre pulls no load, so when the
linear tyre force would fall below minus the static load a correction force
cancels it.  Inputs are the enveloped road heights (see
:func:`replay.sim.road.envelope`) under each wheel.  The linear part is
discretised exactly (zero-order hold) at the simulation step; the lift-off
correction is applied per step.

Where the car speeds up, brakes or turns (``accel_xy``: its longitudinal and lateral acceleration)
the tyres' ground forces, acting a CG height below the body's CG, pitch and roll it: the body takes
the moments m_s·h·a_x (nose up) and m_s·h·a_y (left up, a_y positive to the left), the sprung
mass's load transfer with the pitch and roll centres on the ground (no anti-dive or anti-roll
geometry, no anti-roll bar).  The body-fixed accelerometer then also reads the tilted share of
those accelerations, −a_x·φ − a_y·θ.  Pure numerics.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from onboard.estimation.discretize import zoh
from onboard.vehicle import Vehicle

G = 9.81
CORNERS = ("FL", "FR", "RL", "RR")


@dataclass(frozen=True)
class PlantOutputs:
    """Sampled plant signals, one row per simulation step."""

    defl: np.ndarray        # (N, 4) suspension deflection, extension positive
    accel_z: np.ndarray     # (N,) body vertical acceleration at the front-axle centre line
    roll_rate: np.ndarray   # (N,)
    pitch_rate: np.ndarray  # (N,)
    hub_vel: np.ndarray     # (N, 4) unsprung vertical velocity
    tyre_force: np.ndarray  # (N, 4) dynamic tyre force (total − static)


class FullCarPlant:
    """Linear 7-DOF full car with tyre lift-off; one discretisation per damping mode."""

    def __init__(self, vehicle: Vehicle, dt: float) -> None:
        self.vehicle = vehicle
        self.dt = dt
        v = vehicle
        a = v.front_axle_m
        b = v.wheelbase_m - a
        self.xi = np.array([a, a, -b, -b])
        self.yi = np.array([v.cg_to_left_m, -v.cg_to_right_m, v.cg_to_left_m, -v.cg_to_right_m])
        self.T = np.column_stack([np.ones(4), self.xi, self.yi])      # corner heights from (z, φ, θ)
        self.Mb = np.diag([v.sprung_mass_kg, v.pitch_inertia, v.roll_inertia_kgm2])
        body_load = v.sprung_mass_kg * G * np.array([b, b, a, a]) / v.wheelbase_m / 2.0
        self.static_load = body_load + v.unsprung_mass_kg * G
        self.cg_height_m = v.cg_height
        self._mats = [self._build(v.damping(m)) for m in range(v.n_modes)]
        # the load-transfer moments [M_pitch, M_roll] on the body (module docstring): their input
        # matrix apart, so that a drive without them runs exactly as before
        self.Bm = np.zeros((14, 2))
        self.Bm[8, 0] = 1.0 / v.pitch_inertia
        self.Bm[9, 1] = 1.0 / v.roll_inertia_kgm2
        self._gm = [zoh(A, self.Bm, dt)[1] for A, _, _, _ in self._mats]

    def _build(self, cs: float):
        v = self.vehicle
        ks, kt, ct, mu = v.spring_rate_n_per_m, v.tire_stiffness_n_per_m, v.tire_damping_ns_per_m, v.unsprung_mass_kg
        T, Mbi = self.T, np.linalg.inv(self.Mb)
        n = 14
        A = np.zeros((n, n))
        A[:7, 7:] = np.eye(7)
        # suspension force on body per corner: -ks q - cs q̇, q = T zb - zu
        Kq = np.hstack([T, -np.eye(4)])            # q = Kq @ pos
        Fs_pos = -ks * Kq
        Fs_vel = -cs * Kq
        A[7:10, :7] = Mbi @ T.T @ Fs_pos
        A[7:10, 7:] = Mbi @ T.T @ Fs_vel
        A[10:14, :7] = (-Fs_pos - kt * np.hstack([np.zeros((4, 3)), np.eye(4)])) / mu
        A[10:14, 7:] = (-Fs_vel - ct * np.hstack([np.zeros((4, 3)), np.eye(4)])) / mu
        B = np.zeros((n, 12))                      # inputs [r(4), ṙ(4), F_corr(4)]
        B[10:14, 0:4] = kt / mu * np.eye(4)
        B[10:14, 4:8] = ct / mu * np.eye(4)
        B[10:14, 8:12] = np.eye(4) / mu
        Phi, Gd = zoh(A, B, self.dt)
        return A, B, Phi, Gd

    def moments(self, accel_xy: np.ndarray) -> np.ndarray:
        """(N, 2) load-transfer moments on the body, nose up and left up (N·m), for the car's
        longitudinal and lateral accelerations ``accel_xy`` (N × 2, m/s², a_y positive left)."""
        return self.vehicle.sprung_mass_kg * self.cg_height_m * np.asarray(accel_xy, float)

    def simulate(self, r: np.ndarray, rdot: np.ndarray, modes: np.ndarray | int,
                 accel_xy: np.ndarray | None = None) -> PlantOutputs:
        """Simulate from rest with road heights ``r`` and rates ``rdot`` (N × 4, FL FR RL RR).

        ``modes`` is the damping mode in force per step (or one for all); ``accel_xy`` (N × 2,
        longitudinal and lateral acceleration, m/s²; None: a steady straight drive) pitches and
        rolls the body (module docstring).
        """
        N = len(r)
        modes = np.broadcast_to(np.asarray(modes, int), (N,))
        loaded = accel_xy is not None
        axy = np.zeros((N, 2)) if accel_xy is None else np.asarray(accel_xy, float)
        if axy.shape != (N, 2):
            raise ValueError(f"accel_xy must be ({N}, 2), got {axy.shape}")
        Mxy = self.moments(axy)
        X = np.empty((N, 14))
        x = np.zeros(14)
        # start on the road: unsprung and body at their static positions over r[0]
        x[3:7] = r[0]
        x[0] = float(np.mean(r[0]))
        v = self.vehicle
        kt, ct = v.tire_stiffness_n_per_m, v.tire_damping_ns_per_m
        U = np.hstack([r, rdot])
        Fc = np.zeros(4)
        lift = np.zeros(N, bool)
        Fcorr_all = np.zeros((N, 4))
        cur = -1
        for k in range(N):
            m = modes[k]
            if m != cur:
                A, B, Phi, Gd = self._mats[m]
                Gu = Gd[:, :8]
                Gf = Gd[:, 8:]
                Gm = self._gm[m]
                cur = m
            X[k] = x
            ft = kt * (r[k] - x[3:7]) + ct * (rdot[k] - x[10:14]) + self.static_load
            if ft.min() < 0.0:
                Fc = np.where(ft < 0.0, -ft, 0.0)
                lift[k] = True
                Fcorr_all[k] = Fc
                x = Phi @ x + Gu @ U[k] + Gf @ Fc
            else:
                x = Phi @ x + Gu @ U[k]
            if loaded:
                x = x + Gm @ Mxy[k]
        # outputs
        zb = X[:, :3]
        zu = X[:, 3:7]
        zbd = X[:, 7:10]
        zud = X[:, 10:14]
        defl = zb @ self.T.T - zu
        # body accelerations from the continuous dynamics
        acc = np.empty((N, 3))
        for m in np.unique(modes):
            A, B, _, _ = self._mats[m]
            sel = modes == m
            Xd = X[sel] @ A[7:10].T + np.hstack([U[sel], Fcorr_all[sel]]) @ B[7:10].T
            if loaded:
                Xd = Xd + Mxy[sel] @ self.Bm[7:10].T
            acc[sel] = Xd
        off = (v.cg_to_left_m - v.cg_to_right_m) / 2.0
        accel_z = acc[:, 0] + v.front_axle_m * acc[:, 1] + off * acc[:, 2]
        if loaded:                               # the body-fixed sensor tilts with the body
            accel_z = accel_z - axy[:, 0] * zb[:, 1] - axy[:, 1] * zb[:, 2]
        tyre = kt * (r - zu) + ct * (rdot - zud) + Fcorr_all
        return PlantOutputs(defl=defl, accel_z=accel_z, roll_rate=zbd[:, 2], pitch_rate=zbd[:, 1],
                            hub_vel=zud, tyre_force=tyre)


class PlantStepper:
    """Step a :class:`FullCarPlant` incrementally (the real-time simulated ECU).

    ``advance(r, rdot, mode[, accel_xy])`` integrates one block of substeps (road
    heights per substep, FL FR RL RR; the car's accelerations per substep, for its
    load transfer) under damping ``mode`` and returns the sensor values at the
    block's end (accelerometers averaged over the block).
    """

    def __init__(self, plant: FullCarPlant, r0: np.ndarray) -> None:
        self.plant = plant
        self.x = np.zeros(14)
        self.x[3:7] = r0
        self.x[0] = float(np.mean(r0))

    def advance(self, r: np.ndarray, rdot: np.ndarray, mode: int,
                accel_xy: np.ndarray | None = None) -> dict[str, np.ndarray | float]:
        p = self.plant
        A, B, Phi, Gd = p._mats[mode]
        Gu, Gf = Gd[:, :8], Gd[:, 8:]
        Gm, Bm = p._gm[mode], p.Bm
        axy = None if accel_xy is None else np.asarray(accel_xy, float)
        M = None if axy is None else p.moments(axy)
        v = p.vehicle
        kt, ct = v.tire_stiffness_n_per_m, v.tire_damping_ns_per_m
        x = self.x
        acc_sum = np.zeros(3)
        tilt = 0.0
        for k in range(len(r)):
            u = np.concatenate([r[k], rdot[k]])
            ft = kt * (r[k] - x[3:7]) + ct * (rdot[k] - x[10:14]) + p.static_load
            fc = np.where(ft < 0.0, -ft, 0.0)
            acc_sum += A[7:10] @ x + B[7:10] @ np.concatenate([u, fc])
            if M is not None and axy is not None:
                acc_sum += Bm[7:10] @ M[k]
                tilt -= axy[k, 0] * x[1] + axy[k, 1] * x[2]
            x = Phi @ x + Gu @ u + Gf @ fc
            if M is not None:
                x = x + Gm @ M[k]
        self.x = x
        acc = acc_sum / max(len(r), 1)
        off = (v.cg_to_left_m - v.cg_to_right_m) / 2.0
        defl = p.T @ x[:3] - x[3:7]
        tilt /= max(len(r), 1)
        return {"defl": defl, "accel_z": float(acc[0] + v.front_axle_m * acc[1] + off * acc[2] + tilt),
                "accel_corners": p.T @ acc,             # body vertical acceleration above FL FR RL RR
                "roll_rate": float(x[9]), "hub_vel": x[10:14].copy()}
