"""The multi-phase model against the simulator's tyre-enveloping model (thesis §2.3; FTire is not
available, the simulator's model is the reference the rest of the project uses).  Pure.

The enveloping side: the road profile of the pothole on a 5 mm grid, enveloped by
:func:`replay.sim.road.envelope` (a rigid ring over the profile plus a contact-patch average),
drives a linear quarter car with the same masses and springs (body ``m_b``; unsprung
``m_r + m_t``; suspension ``k1, c1``; tyre ``k2`` and ``k4`` in series, ``c2`` and ``c4``
likewise) at constant speed; its longitudinal force is the vertical tyre force tilted by the
envelope's slope, ``F_x = −F_z · de/dx``, and its wheel speed stays the steady rolling speed
(the enveloping model has no spin degree of freedom).  Compared over the crossing (from 0.2 m
before the front edge to 0.5 m after the rear one): body vertical acceleration, wheel speed
and longitudinal force, as differences of peaks and as RMS differences.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import lsim

from onboard.pothole.geometry import Pothole
from onboard.pothole.multiphase import G, Trajectory, WheelParams, equilibrium, simulate
from replay.sim.road import envelope


@dataclass(frozen=True)
class Envelope:
    t: np.ndarray
    az: np.ndarray
    omega: np.ndarray
    fx: np.ndarray
    x: np.ndarray


def enveloping_response(p: Pothole, v: float, w: WheelParams, x_start: float = -1.0, t_end: float | None = None,
                        dt: float = 1e-4) -> Envelope:
    dx = 0.005
    xs = np.arange(p.x_m + x_start - 1.0, p.x_m + p.length_m + 3.0, dx)
    prof = np.where(xs < p.x_m, 0.0, np.where(xs <= p.x_m + p.length_m, -p.depth_m, p.edge_diff_m))
    env = envelope(prof, dx, w.radius)
    if t_end is None:
        t_end = (abs(x_start) + p.length_m + 1.5) / v
    t = np.arange(0.0, t_end, dt)
    x = p.x_m + x_start + v * t
    r = np.interp(x, xs, env)
    rd = np.gradient(r, dt)
    mu = w.m_r + w.m_t
    kt = w.k2 * w.k4 / (w.k2 + w.k4)
    ct = w.c2 * w.c4 / (w.c2 + w.c4) if w.c2 + w.c4 > 0 else 0.0
    # state [z_b, z_u, ż_b, ż_u] about equilibrium; inputs [r, ṙ]
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1],
                  [-w.k1 / w.m_b, w.k1 / w.m_b, -w.c1 / w.m_b, w.c1 / w.m_b],
                  [w.k1 / mu, -(w.k1 + kt) / mu, w.c1 / mu, -(w.c1 + ct) / mu]])
    B = np.array([[0, 0], [0, 0], [0, 0], [kt / mu, ct / mu]])
    C = np.vstack([A[2], [0, -kt, 0, -ct]])
    D = np.array([[0, 0], [kt, ct]])
    _, yout, _ = lsim((A, B, C, D), np.column_stack([r, rd]), t)
    fz = (w.m_b + mu) * G + yout[:, 1]                      # total vertical tyre force
    slope = np.gradient(r, x)
    om0 = equilibrium(w, v)[0][11]          # the multi-phase model's steady spin (effective radius, slip)
    return Envelope(t, yout[:, 0], np.full(len(t), om0), -fz * slope, x)


@dataclass(frozen=True)
class Difference:
    az_peak_mp: float
    az_peak_env: float
    az_rms_diff: float
    omega_dev_mp: float          # largest |ω − ω₀| of the multi-phase model (the enveloping model: 0)
    fx_peak_mp: float
    fx_peak_env: float
    fx_rms_diff: float
    sequence: tuple[int, ...]


def compare(p: Pothole, v: float, w: WheelParams | None = None) -> tuple[Difference, Trajectory, Envelope]:
    w = w or WheelParams()
    tr = simulate(p, v, w, x_start=-1.0)
    env = enveloping_response(p, v, w, x_start=-1.0, t_end=float(tr.t[-1]) + 1e-4, dt=float(tr.t[1] - tr.t[0]))
    n = min(len(tr.t), len(env.t))
    xb = tr.y[:n, 3]
    win = (xb >= p.x_m - 0.2) & (xb <= p.x_m + p.length_m + 0.5)
    az_mp, az_env = tr.az[:n][win], env.az[:n][win]
    fx_mp = tr.fx[:n][win] - np.median(tr.fx[:n][:50])          # the steady drive force off
    fx_env = env.fx[:n][win]
    om = tr.y[:n, 11]
    d = Difference(float(np.abs(az_mp).max()), float(np.abs(az_env).max()),
                   float(np.sqrt(np.mean((az_mp - az_env) ** 2))), float(np.abs(om[win] - om[0]).max()),
                   float(np.abs(fx_mp).max()), float(np.abs(fx_env).max()),
                   float(np.sqrt(np.mean((fx_mp - fx_env) ** 2))), tuple(tr.sequence))
    return d, tr, env
