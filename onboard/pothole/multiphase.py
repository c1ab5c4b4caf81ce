"""The multi-phase quarter-car of thesis (2.5)–(2.10): a rigid-ring tyre crossing a pothole.

States (12, as the thesis's ``x`` of (2.12)): ``[x_b, z_b, z_r, X, Z, θ, ẋ_b, ż_b, ż_r, Ẋ, Ż, ω]`` —
the horizontal position of body and rim (``x4``), the heights of body (``x5``) and rim, the
tyre ring's centre ``O = (X, Z)``, the wheel's rotation and their rates.  In the thesis's
variables ``x1 = z_b − z_r`` (suspension), ``x2 = z_r − Z`` (vertical sidewall),
``x3 = X − x_b`` (horizontal sidewall); spring lengths are measured from their free length,
so gravity appears explicitly, as in (2.8)::

    m_b z̈_b = −m_b g − k1 x1 − c1 ẋ1
    (m_b + m_r) ẍ_b = k3 x3 + c3 ẋ3 − ½ C_ad ẋ_b² − C_d ẋ_b                  (drag, 2.7)
    m_r z̈_r = −m_r g + k1 x1 + c1 ẋ1 − k2 x2 − c2 ẋ2
    m_t Z̈ = −m_t g + k2 x2 + c2 ẋ2 + F_z,    m_t Ẍ = −k3 x3 − c3 ẋ3 + F_x
    I ω̇ = τ − f (R + a)

**Contact.**  The road is a polyline (flat, the front edge ``w1``, the pothole's walls and
bottom, the rear edge ``w2``, flat).  The tread touches it through a radial spring and damper
``k4, c4`` from the contact point to ``O``: for every feature the ring touches — a segment's
interior, or one of the convex corners ``w1``, ``w2`` — with ``a = |O − Q| − R < 0``, the
normal force ``N = max(0, −k4 a − c4 ȧ)`` acts along ``n = (O − Q)/|O − Q|`` and the friction
``f = μ(κ) N`` along the tangent ``t``; ``κ = −(V·t − ω(R + a)) / |V·t|`` is the slip.  On flat
ground (``n`` vertical) this is (2.8) exactly; about a corner (``n`` tilted by the contact
angle) it is (2.9)–(2.10), whose ``cos θ`` / ``sin θ`` terms are the projections of ``N`` and
``f`` — written once, with the contact angle computed from the geometry rather than carried
as a second meaning of ``θ`` as the thesis's notation does.  The tread meets the road where
it penetrates deepest (the nearest road point to ``O``): at the instant of Fig. 2.1, when
both edges touch, the load passes from one to the other; the tread energy ``½k4·a²`` is a
continuous function of position, so the undamped, frictionless model conserves energy
(tested), and a pothole of vanishing depth leaves the flat-road response unchanged (summing
the forces of adjacent features instead would count the same compression twice).

**Friction** (2.5)–(2.6): the printed curve is not legible; ``μ(κ) = μ_p · 2κκ_p/(κ_p² + κ²)``
has the stated shape — odd in κ, its peak ``μ_p`` at ``κ_p`` (0.8 at 0.2, Fig. 2.6).

**Modes** (Fig. 2.7), switched by ``solve_ivp`` events as the thesis used MATLAB's: 1
(rolling on flat ground) until the ring's centre passes over ``w1``; 2 (rolling about the
front edge, or falling past it) until the ring touches ``w2`` or, for a large pothole, the
bottom (then 1 again, on the bottom); 3 (hitting and rolling about the rear edge) until
the centre passes over ``w2``; then 1.  Pure numerics.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
from scipy.integrate import solve_ivp

from onboard.pothole.geometry import Pothole

G = 9.81
FLAT, FRONT_EDGE, REAR_EDGE = 1, 2, 3


@dataclass(frozen=True)
class WheelParams:
    m_b: float = 437.5        # quarter body (kg)
    m_r: float = 30.0         # rim, hub, brake
    m_t: float = 10.0         # tyre ring
    inertia: float = 1.2      # wheel about its axle (kg m²)
    k1: float = 30000.0       # suspension
    c1: float = 3000.0
    k2: float = 500000.0      # sidewall, vertical
    c2: float = 240.0
    k3: float = 400000.0      # sidewall, horizontal
    c3: float = 800.0
    k4: float = 500000.0      # tread (radial contact spring)
    c4: float = 240.0
    radius: float = 0.31
    c_ad: float = 0.2         # ½ρC_dA of a quarter of the car (kg/m)
    c_d: float = 40.0         # rear half body (N s/m), (2.7)
    mu_p: float = 0.8
    kappa_p: float = 0.2

    @classmethod
    def from_vehicle(cls, v, mode: int | None = None) -> "WheelParams":
        """A corner of the vehicle file: sidewall and tread in series make its tyre stiffness."""
        kt, ct = v.tire_stiffness_n_per_m, v.tire_damping_ns_per_m
        m = v.default_mode if mode is None else mode
        return cls(m_b=v.sprung_mass_kg / 4.0, m_r=0.75 * v.unsprung_mass_kg, m_t=0.25 * v.unsprung_mass_kg,
                   k1=v.spring_rate_n_per_m, c1=v.damping(m), k2=2 * kt, c2=2 * ct, k3=1.6 * kt, k4=2 * kt,
                   c4=2 * ct, radius=v.effective_radius_m)

    def mu(self, kappa: np.ndarray | float):
        return self.mu_p * 2 * kappa * self.kappa_p / (self.kappa_p ** 2 + kappa * kappa)

    def drag(self, v: float) -> float:
        return self.c_ad * v * abs(v) + self.c_d * v


class Road:
    """The road polyline around one pothole (or none), its convex corners and their names."""

    def __init__(self, pothole: Pothole | None) -> None:
        if pothole is None or pothole.depth_m == 0 and pothole.edge_diff_m == 0:
            pts = [(-1e4, 0.0), (1e4, 0.0)]
            self.pothole = pothole
        else:
            p = pothole
            x0, x1, h, r = p.x_m, p.x_m + p.length_m, p.depth_m, p.edge_diff_m
            pts = [(-1e4, 0.0), (x0, 0.0), (x0, -h), (x1, -h), (x1, r), (1e4, r)]
            self.pothole = p
        clean = [pts[0]]
        for q in pts[1:]:
            if abs(q[0] - clean[-1][0]) + abs(q[1] - clean[-1][1]) > 1e-12:
                clean.append(q)
        self.P = np.array(clean, float)
        self.A, self.B = self.P[:-1], self.P[1:]
        d = self.B - self.A
        self.L = np.hypot(d[:, 0], d[:, 1])
        self.D = d / self.L[:, None]
        self.corners = []                  # (index of vertex, name)
        for i in range(1, len(self.P) - 1):
            din, dout = self.D[i - 1], self.D[i]
            if din[0] * dout[1] - din[1] * dout[0] < -1e-12:
                name = FRONT_EDGE if self.pothole is not None and abs(self.P[i][0] - self.pothole.x_m) < 1e-9 else REAR_EDGE
                self.corners.append((i, name))
        # the same geometry as plain floats, for :meth:`contact` (the integrator's hot path)
        self._segs = [(float(a[0]), float(a[1]), float(d[0]), float(d[1]), float(L))
                      for a, d, L in zip(self.A, self.D, self.L)]
        self._corner_geom = [(float(self.P[i][0]), float(self.P[i][1]), *map(float, self.D[i - 1]),
                              *map(float, self.D[i])) for i, _ in self.corners]

    def height(self, x: np.ndarray) -> np.ndarray:
        """Road surface height below x (the upper envelope of the polyline)."""
        x = np.asarray(x, float)
        z = np.full(x.shape, -np.inf)
        for a, b in zip(self.A, self.B):
            if abs(b[0] - a[0]) < 1e-12:
                continue
            sel = (x >= min(a[0], b[0])) & (x <= max(a[0], b[0]))
            z[sel] = np.maximum(z[sel], a[1] + (x[sel] - a[0]) * (b[1] - a[1]) / (b[0] - a[0]))
        return z

    def contacts(self, O: np.ndarray, R: float) -> list[tuple[np.ndarray, float, int]]:
        """[(unit normal, a, feature kind)] of the deepest penetration of the ring of radius R (or [])."""
        out = []
        for i, (a, d, L) in enumerate(zip(self.A, self.D, self.L)):
            rel = O - a
            t = rel @ d
            if not 0.0 <= t <= L:      # its ends too: a centre right over a corner still touches
                continue
            side = d[0] * rel[1] - d[1] * rel[0]
            if side <= 0:
                continue
            if side - R < 0:
                n = np.array([-d[1], d[0]])
                kind = FLAT if abs(d[1]) < 1e-9 else REAR_EDGE if d[1] > 0 else FLAT
                out.append((n, side - R, kind))
        for i, name in self.corners:
            V = self.P[i]
            rel = O - V
            if rel @ self.D[i - 1] > 0 and rel @ self.D[i] < 0:
                dist = math.hypot(rel[0], rel[1])
                if dist - R < 0:
                    out.append((rel / dist, dist - R, name))
        return [min(out, key=lambda c: c[1])] if out else []

    def contact(self, X: float, Z: float, R: float) -> tuple[float, float, float] | None:
        """:meth:`contacts` for one ring centre in plain floats: (n_x, n_z, a) of the deepest
        penetration, or None (the same tests in the same order, about a quarter of the time)."""
        best = None
        for ax, az, dx, dz, L in self._segs:
            rx, rz = X - ax, Z - az
            t = rx * dx + rz * dz
            if not 0.0 <= t <= L:      # its ends too: a centre right over a corner still touches
                continue
            side = dx * rz - dz * rx
            if 0 < side < R and (best is None or side - R < best[2]):
                best = (-dz, dx, side - R)
        for vx, vz, d0x, d0z, d1x, d1z in self._corner_geom:
            rx, rz = X - vx, Z - vz
            if rx * d0x + rz * d0z > 0 and rx * d1x + rz * d1z < 0:
                dist = math.hypot(rx, rz)
                if dist < R and (best is None or dist - R < best[2]):
                    best = (rx / dist, rz / dist, dist - R)
        return best


@dataclass
class Trajectory:
    t: np.ndarray
    y: np.ndarray                    # (n, 12)
    mode: np.ndarray                 # (n,) mode label per sample
    switches: list[tuple[float, int, int]]   # (t, from, to)
    params: WheelParams
    road: Road
    tau: float                       # the drive torque that holds the initial speed

    @cached_property
    def _contact(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(F_x, F_z, z̈_b) at every sample, computed when first asked for (the drive simulator needs
        only the ring's path, and these cost about a tenth of the integration)."""
        fx, fz, az = np.empty(len(self.t)), np.empty(len(self.t)), np.empty(len(self.t))
        for i, yy in enumerate(self.y):
            acc, fx[i], fz[i], _ = _forces(yy, self.params, self.road, self.tau)
            az[i] = acc[1]
        return fx, fz, az

    @property
    def fx(self) -> np.ndarray:
        """Longitudinal contact force (N)."""
        return self._contact[0]

    @property
    def fz(self) -> np.ndarray:
        """Vertical contact force (N)."""
        return self._contact[1]

    @property
    def az(self) -> np.ndarray:
        """Body vertical acceleration (m/s²)."""
        return self._contact[2]

    @property
    def sequence(self) -> list[int]:
        seq = [int(self.mode[0])] if len(self.mode) else []
        for _, _, b in self.switches:
            seq.append(int(b))
        return seq


def contact_force(n: np.ndarray, a: np.ndarray, V: np.ndarray, om: np.ndarray, p: WheelParams):
    """Tread force of a contact (rows: one per state): normal ``n`` (m×2), deflection ``a`` (< 0 compressed),
    ring velocity ``V`` (m×2), spin ``om`` → (F_x, F_z, friction f)."""
    adot = np.einsum("ij,ij->i", V, n)
    N = np.where(a < 0, np.maximum(0.0, -p.k4 * a - p.c4 * adot), 0.0)
    t = np.column_stack([n[:, 1], -n[:, 0]])
    vt = np.einsum("ij,ij->i", V, t)
    slip = vt - om * (p.radius + a)
    f = p.mu(-slip / np.maximum(np.abs(vt), 0.5)) * N
    return N * n[:, 0] + f * t[:, 0], N * n[:, 1] + f * t[:, 1], f


def accelerations(Y: np.ndarray, Fx: np.ndarray, Fz: np.ndarray, f: np.ndarray, a: np.ndarray, p: WheelParams,
                  tau: float) -> np.ndarray:
    """The six second derivatives of (2.8)–(2.10) for states ``Y`` (m×12) under the given contact forces."""
    xb, zb, zr, X, Z = Y[:, 0], Y[:, 1], Y[:, 2], Y[:, 3], Y[:, 4]
    vxb, vzb, vzr, vX, vZ = Y[:, 6], Y[:, 7], Y[:, 8], Y[:, 9], Y[:, 10]
    fs = p.k1 * (zb - zr) + p.c1 * (vzb - vzr)
    fw = p.k2 * (zr - Z) + p.c2 * (vzr - vZ)
    fh = p.k3 * (X - xb) + p.c3 * (vX - vxb)
    return np.column_stack([(fh - p.c_ad * vxb * np.abs(vxb) - p.c_d * vxb) / (p.m_b + p.m_r),
                            (-p.m_b * G - fs) / p.m_b, (-p.m_r * G + fs - fw) / p.m_r, (-fh + Fx) / p.m_t,
                            (-p.m_t * G + fw + Fz) / p.m_t, (tau - f * (p.radius + a)) / p.inertia])


def _forces(y: np.ndarray, p: WheelParams, road: Road, tau: float) -> tuple[np.ndarray, float, float, float]:
    """Scalar form of :func:`contact_force` + :func:`accelerations` for one state (the integrator's
    hot path: plain floats are three times faster than one-row arrays; a test checks they agree)."""
    xb, zb, zr, X, Z, th, vxb, vzb, vzr, vX, vZ, om = y.tolist()   # plain floats: the fast arithmetic
    Fx = Fz = torque_f = 0.0
    c = road.contact(X, Z, p.radius)
    if c is not None:
        nx, nz, a = c
        N = max(0.0, -p.k4 * a - p.c4 * (vX * nx + vZ * nz))
        vt = vX * nz - vZ * nx
        f = float(p.mu(-(vt - om * (p.radius + a)) / max(abs(vt), 0.5))) * N
        Fx, Fz, torque_f = N * nx + f * nz, N * nz - f * nx, f * (p.radius + a)
    fs = p.k1 * (zb - zr) + p.c1 * (vzb - vzr)
    fw = p.k2 * (zr - Z) + p.c2 * (vzr - vZ)
    fh = p.k3 * (X - xb) + p.c3 * (vX - vxb)
    acc = np.array([(fh - p.drag(vxb)) / (p.m_b + p.m_r), (-p.m_b * G - fs) / p.m_b,
                    (-p.m_r * G + fs - fw) / p.m_r, (-fh + Fx) / p.m_t, (-p.m_t * G + fw + Fz) / p.m_t,
                    (tau - torque_f) / p.inertia])
    return acc, Fx, Fz, torque_f


def equilibrium(p: WheelParams, v0: float, ground: float = 0.0) -> tuple[np.ndarray, float]:
    """Steady rolling on flat ground at ``v0``: the state and the drive torque that holds the speed."""
    W = (p.m_b + p.m_r + p.m_t) * G
    a0 = -W / p.k4
    Z = ground + p.radius + a0
    zr = Z - (p.m_b + p.m_r) * G / p.k2
    zb = zr - p.m_b * G / p.k1
    Fd = p.drag(v0)
    x3 = Fd / p.k3
    # slip that makes f = F_D: solve μ(κ) N = F_D on the rising branch
    ratio = min(Fd / (W * p.mu_p), 0.999) if p.mu_p > 0 else 0.0
    kappa = p.kappa_p * (1 - math.sqrt(1 - ratio * ratio)) / ratio if ratio > 0 else 0.0
    om = v0 * (1 + kappa) / (p.radius + a0)
    y = np.array([0.0 - x3, zb, zr, 0.0, Z, 0.0, v0, 0.0, 0.0, v0, 0.0, om])
    return y, Fd * (p.radius + a0)


def _terminal(direction: int) -> Callable[[Callable[..., float]], Callable[..., float]]:
    """Mark an event function for ``solve_ivp``: integration stops where it crosses zero in ``direction``."""
    def mark(fn: Callable[..., float]) -> Callable[..., float]:
        setattr(fn, "terminal", True)
        setattr(fn, "direction", direction)
        return fn
    return mark


def simulate(pothole: Pothole | None, v0: float, p: WheelParams | None = None, t_end: float | None = None,
             x_start: float = -1.0, sample_dt: float = 1e-4, max_step: float = 2e-4,
             rtol: float = 1e-7, atol: float = 1e-9, closed_run_up: bool = True) -> Trajectory:
    """Roll at ``v0`` from ``x_start`` (m before the pothole's front edge at x = pothole.x_m) over it.

    Integrates with RK45 between mode switches (terminal events), sampled every ``sample_dt``; the
    run-up on flat ground, which starts at the steady rolling of :func:`equilibrium`, is taken in
    closed form (uniform motion) up to the front edge (``closed_run_up=False``: by RK45 too, the
    reference a test holds it to)."""
    p = p or WheelParams()
    road = Road(pothole)
    y0, tau = equilibrium(p, v0)
    xp = pothole.x_m if pothole is not None else 0.0
    L = pothole.length_m if pothole is not None else 0.0
    h = pothole.depth_m if pothole is not None else 0.0
    y0[0] += xp + x_start
    y0[3] += xp + x_start
    if t_end is None:
        t_end = (abs(x_start) + L + 1.5) / max(v0, 0.5)
    w2 = np.array([xp + L, pothole.edge_diff_m if pothole is not None else 0.0])
    R = p.radius

    def rhs(t, y):
        acc = _forces(y, p, road, tau)[0]
        return np.concatenate([y[6:], acc])

    @_terminal(1)
    def ev_front(t, y):                    # mode 1 → 2: the centre passes over w1
        return y[3] - xp

    @_terminal(-1)
    def ev_rear_contact(t, y):             # → 3: the ring touches w2 (or the rear wall)
        return math.hypot(y[3] - w2[0], y[4] - w2[1]) - R if y[4] >= w2[1] else (w2[0] - y[3]) - R

    @_terminal(-1)
    def ev_bottom(t, y):                   # 2 → 1 (large pothole): the ring touches the bottom
        return y[4] - R + h

    @_terminal(1)
    def ev_out(t, y):                      # 3 → 1: the centre passes over w2
        return y[3] - w2[0]

    @_terminal(1)
    def ev_over(t, y):                     # 2 → 1: flew over the rear edge without touching its corner
        return y[3] - w2[0] - R

    events_by_mode = {("flat-before",): [ev_front], (FRONT_EDGE,): [ev_rear_contact, ev_bottom, ev_over],
                      ("bottom",): [ev_rear_contact, ev_out], (REAR_EDGE,): [ev_out], ("flat-after",): []}
    state: str | int = "flat-before" if pothole is not None and road.corners else "flat-after"
    label = {"flat-before": FLAT, FRONT_EDGE: FRONT_EDGE, "bottom": FLAT, REAR_EDGE: REAR_EDGE, "flat-after": FLAT}
    t0, y = 0.0, y0
    T: list[np.ndarray] = []
    Y: list[np.ndarray] = []
    M: list[np.ndarray] = []
    switches: list[tuple[float, int, int]] = []

    def samples(t0: float, t1: float) -> np.ndarray:
        ts = np.arange(math.ceil(t0 / sample_dt - 1e-9) * sample_dt, t1 + 1e-12, sample_dt)
        ts = ts[(ts >= t0 - 1e-12) & (ts <= t1 + 1e-12)]
        return ts[1:] if T and len(ts) and ts[0] <= T[-1][-1] + 1e-12 else ts

    if state == "flat-before" and closed_run_up:
        # Rolling on flat ground from the equilibrium is steady (the accelerations are zero to
        # round-off): until the centre passes over w1 the state moves in closed form,
        # y(t) = y0 + t·ẏ0, where RK45 would take (|x_start| / v0) / max_step steps to the same place.
        rate = np.concatenate([y0[6:], np.zeros(6)])
        t1 = (xp - y0[3]) / v0 if y0[3] < xp else math.inf
        ts = samples(0.0, min(t1, t_end))
        if len(ts):
            T.append(ts); Y.append(y0 + ts[:, None] * rate); M.append(np.full(len(ts), FLAT))
        if t1 < t_end:
            t0, y = t1, y0 + t1 * rate
            switches.append((t0, FLAT, FRONT_EDGE if y[4] - R + h > 0 else FLAT))
            state = FRONT_EDGE if y[4] - R + h > 0 else "bottom"
            t0 = t0 + 1e-12
        else:
            t0 = t_end
    while t0 < t_end - 1e-12:
        evs = events_by_mode[(state,)]
        sol = solve_ivp(rhs, (t0, t_end), y, method="RK45", events=evs or None, dense_output=True,
                        max_step=max_step, rtol=rtol, atol=atol)
        t1 = sol.t[-1]
        ts = samples(t0, t1)
        if len(ts):
            T.append(ts); Y.append(sol.sol(ts).T); M.append(np.full(len(ts), label[state]))
        fired = [k for k, te in enumerate(sol.t_events or []) if len(te)]
        if sol.status != 1 or not fired:
            break
        k = fired[0]
        y = sol.y_events[k][0]
        t0 = float(sol.t_events[k][0])
        ev = evs[k]
        after_event: dict[Callable[..., float], str | int] = {
            ev_front: FRONT_EDGE, ev_rear_contact: REAR_EDGE, ev_bottom: "bottom", ev_out: "flat-after",
            ev_over: "flat-after"}
        new = after_event[ev]
        if new == FRONT_EDGE and y[4] - R + h <= 0:          # no drop at all (depth 0): straight onto the bottom
            new = "bottom"
        switches.append((t0, label[state], label[new]))
        state = new
        y = y + 0.0
        t0 = t0 + 1e-12
    t = np.concatenate(T)
    Yall = np.vstack(Y)
    mode = np.concatenate(M)
    # collapse repeated labels (bottom → flat keeps the label 1)
    sw = [s for s in switches if s[1] != s[2]]
    return Trajectory(t, Yall, mode, sw, p, road, tau)


def energy(tr: Trajectory) -> np.ndarray:
    """Mechanical energy (kinetic + gravity + springs) along a trajectory, for the conservation check."""
    p, y = tr.params, tr.y
    xb, zb, zr, X, Z = y[:, 0], y[:, 1], y[:, 2], y[:, 3], y[:, 4]
    vxb, vzb, vzr, vX, vZ, om = y[:, 6], y[:, 7], y[:, 8], y[:, 9], y[:, 10], y[:, 11]
    kin = 0.5 * (p.m_b * (vxb ** 2 + vzb ** 2) + p.m_r * (vxb ** 2 + vzr ** 2) + p.m_t * (vX ** 2 + vZ ** 2)
                 + p.inertia * om ** 2)
    pot = G * (p.m_b * zb + p.m_r * zr + p.m_t * Z)
    spr = 0.5 * (p.k1 * (zb - zr) ** 2 + p.k2 * (zr - Z) ** 2 + p.k3 * (X - xb) ** 2)
    tread = np.zeros(len(y))
    for i in range(len(y)):
        for n, a, _ in tr.road.contacts(np.array([X[i], Z[i]]), p.radius):
            tread[i] += 0.5 * p.k4 * a * a
    return kin + pot + spr + tread


def frictionless(p: WheelParams) -> WheelParams:
    """No damping, friction or drag: the energy-conserving limit."""
    return replace(p, c1=0.0, c2=0.0, c3=0.0, c4=0.0, c_ad=0.0, c_d=0.0, mu_p=0.0)
