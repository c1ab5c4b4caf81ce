"""Front half-car model, thesis eqs. (3.1)–(3.3), built from a vehicle file.

States ``x = [q1, q2, ż, θ̇]`` (left/right front suspension deflection, heave
velocity and roll rate of the front half-body), road velocity inputs
``w = [v1, v2]`` at the left/right front wheel::

    ẋ1 = x3 + L1·x4 − v1
    ẋ2 = x3 − L2·x4 − v2
    ½m_b·ẋ3 = −k_s(x1 + x2) − c_s(ẋ1 + ẋ2)
    ½I_x·ẋ4 = −L1(k_s x1 + c_s ẋ1) + L2(k_s x2 + c_s ẋ2)                 (3.1)

and ``ẋ = A x + Γ w``, ``y = C x + D w + D₂ ν`` (3.3).  The measurement vector
is built for the sensor set the vehicle declares (3.2 is the thesis's set
``[q1, z̈, θ̇]``): each front deflection present (``SuspDeflFL`` → x1,
``SuspDeflFR`` → x2), ``BodyAccelZ`` and ``RollRate``.  Rear deflections are not
states of the front half-car and are not used by it.

Known inputs ``u = [F, M]`` (:func:`known_inputs`): a heave force on the front half-body and a roll
moment on it, the front axle's share of the load transfer when the car brakes, pulls away or
turns (:mod:`onboard.estimation.load_transfer`); ``ẋ = A x + Γ w + B_u u``, ``y = … + D_u u``.
The thesis's model has none: its car drives steadily.

``BodyAccelZ`` is measured on the front-axle centre line (contract), which lies
``(L1 − L2)/2`` to the left of the half-car's CG, so its row is
``z̈ + (L1 − L2)/2 · θ̈`` — the thesis's ``z̈`` when L1 = L2.

Pure numerics: no I/O, no clock.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from onboard.errors import ObservabilityError
from onboard.vehicle import Vehicle

STATE_NAMES = ("q1", "q2", "zdot", "thetadot")


@dataclass(frozen=True)
class HalfCarModel:
    """Continuous-time matrices of (3.3) and the names of the rows of ``y``."""

    A: np.ndarray
    Gamma: np.ndarray
    C: np.ndarray
    D: np.ndarray
    outputs: tuple[str, ...]
    damping_ns_per_m: float
    Bu: np.ndarray            # 4 × 2, the known input u = [F, M] (known_inputs)
    Du: np.ndarray            # p × 2
    lever_left_m: float = 0.0     # L1, L2 of (3.1): the corners' roll arms
    lever_right_m: float = 0.0

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def p(self) -> int:
        return self.C.shape[0]


def _dynamics(v: Vehicle, cs: float) -> tuple[np.ndarray, np.ndarray]:
    mb = v.sprung_mass_kg / 2.0
    ix = v.roll_inertia_kgm2 / 2.0
    ks = v.spring_rate_n_per_m
    l1, l2 = v.cg_to_left_m, v.cg_to_right_m
    # ẋ1, ẋ2 as rows over [x; w]
    dq1 = np.array([0.0, 0.0, 1.0, l1, -1.0, 0.0])
    dq2 = np.array([0.0, 0.0, 1.0, -l2, 0.0, -1.0])
    q1 = np.array([1.0, 0, 0, 0, 0, 0])
    q2 = np.array([0, 1.0, 0, 0, 0, 0])
    dx3 = (-ks * (q1 + q2) - cs * (dq1 + dq2)) / mb
    dx4 = (-l1 * (ks * q1 + cs * dq1) + l2 * (ks * q2 + cs * dq2)) / ix
    M = np.vstack([dq1, dq2, dx3, dx4])
    return M[:, :4].copy(), M[:, 4:].copy()


def known_inputs(vehicle: Vehicle, outputs: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """``(B_u, D_u)`` for ``u = [F, M]``: a heave force F (N, up) and a roll moment M (N·m, left up)
    on the front half-body of (3.1), which add ``F/(½m_b)`` to ẋ3 and ``M/(½I_x)`` to ẋ4, and
    reach ``BodyAccelZ`` (row ``z̈ + (L1 − L2)/2·θ̈``) directly."""
    mb = vehicle.sprung_mass_kg / 2.0
    ix = vehicle.roll_inertia_kgm2 / 2.0
    Bu = np.zeros((4, 2))
    Bu[2, 0] = 1.0 / mb
    Bu[3, 1] = 1.0 / ix
    Du = np.zeros((len(outputs), 2))
    if "BodyAccelZ" in outputs:
        off = (vehicle.cg_to_left_m - vehicle.cg_to_right_m) / 2.0
        Du[outputs.index("BodyAccelZ")] = Bu[2] + off * Bu[3]
    return Bu, Du


def build_halfcar(vehicle: Vehicle, mode: int | None = None, *, damping_ns_per_m: float | None = None,
                  check: bool = True) -> HalfCarModel:
    """Build (3.1)–(3.3) for ``vehicle`` with the c_s of damping ``mode``.

    ``damping_ns_per_m`` overrides the mode's c_s.  With ``check`` (the default)
    the sensor set is refused with :class:`ObservabilityError` when it leaves
    ``(C, A)`` unobservable or makes ``D₂D₂ᵀ`` singular (Theorem 3.1).
    """
    mode = vehicle.default_mode if mode is None else mode
    cs = vehicle.damping(mode) if damping_ns_per_m is None else float(damping_ns_per_m)
    A, G = _dynamics(vehicle, cs)
    rows_c: list[np.ndarray] = []
    rows_d: list[np.ndarray] = []
    names: list[str] = []
    s = vehicle.sensors
    if "FL" in s.susp_defl:
        rows_c.append(np.eye(4)[0]); rows_d.append(np.zeros(2)); names.append("SuspDeflFL")
    if "FR" in s.susp_defl:
        rows_c.append(np.eye(4)[1]); rows_d.append(np.zeros(2)); names.append("SuspDeflFR")
    if s.body_accel_z:
        off = (vehicle.cg_to_left_m - vehicle.cg_to_right_m) / 2.0
        rows_c.append(A[2] + off * A[3]); rows_d.append(G[2] + off * G[3]); names.append("BodyAccelZ")
    if s.roll_rate:
        rows_c.append(np.eye(4)[3]); rows_d.append(np.zeros(2)); names.append("RollRate")
    if not rows_c:
        raise ObservabilityError(f"vehicle {vehicle.name!r} declares none of the sensors the front half-car uses "
                                 "(SuspDeflFL, SuspDeflFR, BodyAccelZ, RollRate)")
    Bu, Du = known_inputs(vehicle, tuple(names))
    model = HalfCarModel(A=A, Gamma=G, C=np.vstack(rows_c), D=np.vstack(rows_d), outputs=tuple(names),
                         damping_ns_per_m=cs, Bu=Bu, Du=Du, lever_left_m=vehicle.cg_to_left_m,
                         lever_right_m=vehicle.cg_to_right_m)
    if check:
        check_observable(model, vehicle.name)
    return model


def observability_margin(model: HalfCarModel) -> float:
    """Smallest singular value of the scaled observability matrix, relative to its largest.

    States are scaled to their typical magnitudes (0.01 m, 0.1 m/s, 0.05 rad/s) and
    outputs to their noise, so the number compares sensor sets fairly.
    """
    n = model.n
    T = np.diag([0.01, 0.01, 0.1, 0.05])
    An = np.linalg.solve(T, model.A @ T)
    Cn = model.C @ T
    scale = max(np.abs(np.linalg.eigvals(An)).max(), 1e-9)
    blocks = [Cn]
    for _ in range(n - 1):
        blocks.append(blocks[-1] @ (An / scale))
    O = np.vstack(blocks)
    O = O / np.linalg.norm(O, axis=1, keepdims=True).clip(1e-300)
    sv = np.linalg.svd(O, compute_uv=False)
    return float(sv[-1] / sv[0])


#: below this margin a sensor set counts as unobservable (rank-deficient up to rounding)
OBSERVABILITY_TOL = 1e-6


def check_observable(model: HalfCarModel, name: str = "") -> None:
    """Raise :class:`ObservabilityError` unless ``(C, A)`` is observable (PBH test) with margin."""
    n = model.n
    for lam in np.linalg.eigvals(model.A):
        M = np.vstack([lam * np.eye(n) - model.A, model.C])
        sv = np.linalg.svd(M, compute_uv=False)
        if sv[-1] <= 1e-9 * sv[0]:
            raise ObservabilityError(
                f"vehicle {name!r}: sensors {list(model.outputs)} leave the front half-car (3.1) unobservable "
                f"(mode at eigenvalue {lam:.3g}); it needs a front suspension deflection (SuspDeflFL or SuspDeflFR), "
                "or both BodyAccelZ and RollRate")
    margin = observability_margin(model)
    if margin < OBSERVABILITY_TOL:
        raise ObservabilityError(
            f"vehicle {name!r}: sensors {list(model.outputs)} leave the front half-car (3.1) practically "
            f"unobservable (observability margin {margin:.2e} < {OBSERVABILITY_TOL:g})")
    if np.linalg.matrix_rank(model.Gamma) < model.Gamma.shape[1]:
        raise ObservabilityError(f"vehicle {name!r}: Γ has rank < 2, the input observer (3.5) is undefined")
