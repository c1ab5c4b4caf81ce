"""A 7-DOF full-car plant, richer than the estimator's front half-car (3.1).

Body heave z, pitch φ (nose up positive), roll θ (left up positive, ISO 8855)
and four unsprung masses; linear suspension (k_s, c_s of the damping mode in
force) and tyres (k_t, c_t) that lift off: a tyre pulls no load, so when the
linear tyre force would fall below minus the static load a correction force
cancels it.  Inputs are the enveloped road heights (see
:func:`replay.sim.road.envelope`) under each wheel.  The linear part is
discretised exactly (zero-order hold) at the simulation step; the lift-off
correction is applied per step.  Where the tyres hold (nearly every step) the
recursion is linear and time-invariant and is taken in closed form, one
first-order recursion per eigenvalue of Φ; the steps around a lift-off are taken
one at a time (:meth:`FullCarPlant.simulate`; ``benchmarks/plant_speed.py``).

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
from scipy.signal import lfilter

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
        # Φ's eigenbasis per mode, for the closed form of the steps where the tyres hold (_linear_run)
        self._eig = [self._eigen(Phi) for _, _, Phi, _ in self._mats]

    @staticmethod
    def _eigen(Phi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Eigenvalues, eigenvectors and their inverse of ``Φ`` (distinct for a damped car; a basis
        too ill-conditioned to trust is refused)."""
        lam, V = np.linalg.eig(Phi)
        if np.linalg.cond(V) > 1e8:
            raise ValueError("the plant's transition matrix has no well-conditioned eigenbasis")
        return lam, V, np.linalg.inv(V)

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
        Fcorr_all = np.zeros((N, 4))
        # runs of one damping mode; within each, linear stretches in closed form and the steps
        # around a lift-off one at a time (:meth:`_linear_run`, :meth:`_stepwise`)
        cuts = np.flatnonzero(np.diff(modes)) + 1
        for k0, k1 in zip(np.r_[0, cuts], np.r_[cuts, N]):
            x = self._mode_run(int(modes[k0]), x, int(k0), int(k1), r, rdot, U, Mxy if loaded else None,
                               X, Fcorr_all)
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

    #: steps taken one at a time after a lift-off before the closed form resumes
    STEPWISE_STEPS = 64
    #: the longest stretch taken in closed form at once (a lift-off wastes at most the rest of one)
    LINEAR_CHUNK = 4096

    def _forced(self, m: int, U: np.ndarray, M: np.ndarray | None) -> np.ndarray:
        """The state increments of the road and load-transfer inputs, ``Gu·u_k (+ Gm·M_k)``, per step."""
        Gu = self._mats[m][3][:, :8]
        W = U @ Gu.T
        return W if M is None else W + M @ self._gm[m].T

    def _tyre_force(self, Xs: np.ndarray, r: np.ndarray, rdot: np.ndarray) -> np.ndarray:
        """Total tyre loads of the states ``Xs`` (rows) over road ``r``, ``ṙ``; negative: it would pull."""
        v = self.vehicle
        return (v.tire_stiffness_n_per_m * (r - Xs[:, 3:7]) + v.tire_damping_ns_per_m * (rdot - Xs[:, 10:14])
                + self.static_load)

    def _mode_run(self, m: int, x: np.ndarray, k0: int, k1: int, r: np.ndarray, rdot: np.ndarray,
                  U: np.ndarray, M: np.ndarray | None, X: np.ndarray, Fcorr: np.ndarray) -> np.ndarray:
        """Steps ``k0`` … ``k1 - 1`` in mode ``m`` from state ``x``: rows of ``X`` (state at each step)
        and ``Fcorr`` (lift-off correction) filled in; the state after the last step returned.

        The tyres hold (no correction) on nearly every step, and there the plant is linear and
        time-invariant: :meth:`_linear_run` takes it in closed form, ``LINEAR_CHUNK`` steps at a
        time, until the first step whose tyre would pull; from there :meth:`_stepwise` takes
        ``STEPWISE_STEPS`` steps one at a time (the correction of the module docstring), then the
        closed form resumes.  The same sums as one step at a time, in another order (rounding apart)."""
        k = k0
        while k < k1:
            chunk = min(k + self.LINEAR_CHUNK, k1)
            end, x = self._linear_run(m, x, k, chunk, r, rdot, U, M, X) if chunk - k >= 2 else (k, x)
            if end < chunk:
                end_step = min(end + self.STEPWISE_STEPS, k1)
                x = self._stepwise(m, x, end, end_step, r, rdot, U, M, X, Fcorr)
                end = end_step
            k = end
        return x

    def _linear_run(self, m: int, x: np.ndarray, k0: int, k1: int, r: np.ndarray, rdot: np.ndarray,
                    U: np.ndarray, M: np.ndarray | None, X: np.ndarray) -> tuple[int, np.ndarray]:
        """The tyres-holding recursion x_{k+1} = Φ x_k + w_k from ``k0``, in the eigenbasis of Φ, where
        it is one first-order recursion per eigenvalue (:func:`scipy.signal.lfilter`).  Fills ``X``
        up to the first step whose tyre would pull (or ``k1``) and returns that step and its state."""
        lam, V, Vinv = self._eig[m]
        C = self._forced(m, U[k0:k1 - 1], None if M is None else M[k0:k1 - 1]) @ Vinv.T
        z0 = Vinv @ x
        Z = np.empty((k1 - k0, 14), complex)
        Z[0] = z0
        for i in range(14):
            Z[1:, i] = lfilter([1.0], [1.0, -lam[i]], C[:, i], zi=[lam[i] * z0[i]])[0]
        Xs = (Z @ V.T).real
        pull = np.flatnonzero((self._tyre_force(Xs, r[k0:k1], rdot[k0:k1]) < 0.0).any(axis=1))
        n = int(pull[0]) if len(pull) else k1 - k0
        X[k0:k0 + n] = Xs[:n]
        if n < k1 - k0:
            return k0 + n, Xs[n].copy()
        w = self._forced(m, U[k1 - 1:k1], None if M is None else M[k1 - 1:k1])[0]
        return k1, self._mats[m][2] @ Xs[-1] + w

    def _stepwise(self, m: int, x: np.ndarray, k0: int, k1: int, r: np.ndarray, rdot: np.ndarray,
                  U: np.ndarray, M: np.ndarray | None, X: np.ndarray, Fcorr: np.ndarray) -> np.ndarray:
        """Steps ``k0`` … ``k1 - 1`` one at a time, a tyre that would pull given the force that cancels it
        (module docstring)."""
        Phi, Gf = self._mats[m][2], self._mats[m][3][:, 8:]
        W = self._forced(m, U[k0:k1], None if M is None else M[k0:k1])
        v = self.vehicle
        kt, ct = v.tire_stiffness_n_per_m, v.tire_damping_ns_per_m
        for j, k in enumerate(range(k0, k1)):
            X[k] = x
            ft = kt * (r[k] - x[3:7]) + ct * (rdot[k] - x[10:14]) + self.static_load
            if ft.min() < 0.0:
                Fc = np.where(ft < 0.0, -ft, 0.0)
                Fcorr[k] = Fc
                x = Phi @ x + W[j] + Gf @ Fc
            else:
                x = Phi @ x + W[j]
        return x

    def simulate_stepwise(self, r: np.ndarray, rdot: np.ndarray, modes: np.ndarray | int,
                          accel_xy: np.ndarray | None = None) -> np.ndarray:
        """The states of :meth:`simulate` (N × 14) taken one step at a time throughout: the reference
        the closed form is checked against (tests/test_plant_speed.py)."""
        N = len(r)
        modes = np.broadcast_to(np.asarray(modes, int), (N,))
        M = None if accel_xy is None else self.moments(np.asarray(accel_xy, float))
        X = np.empty((N, 14))
        x = np.zeros(14)
        x[3:7] = r[0]
        x[0] = float(np.mean(r[0]))
        U = np.hstack([r, rdot])
        Fcorr = np.zeros((N, 4))
        cuts = np.flatnonzero(np.diff(modes)) + 1
        for k0, k1 in zip(np.r_[0, cuts], np.r_[cuts, N]):
            x = self._stepwise(int(modes[k0]), x, int(k0), int(k1), r, rdot, U, M, X, Fcorr)
        return X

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
