"""Kalman-filter baseline (filterpy), with the thesis's W and V (§3.3.2).

The thesis tunes its Kalman filter with ``W = 10·I₄`` (process noise on the four
states) and ``V = 10⁻⁴·I₃`` (measurement noise); it treats the road input as
that process noise and ignores the feed-through ``D w`` of the accelerometer.
This class does the same, on the same bias-augmented model as the JDP
estimator (so the comparison is about the gain, not the bias handling).  The
continuous ``W`` is discretised with Van Loan's method; ``V`` is the covariance
of a sample.  Same interface as :class:`~onboard.estimation.jdp.JDPEstimator`,
with the known load-transfer input ``u`` (``load_transfer``) as the filter's control input
(``B = ∫Φ B_u``, zero-order hold) and subtracted from the measurement (``D_u u``).
"""
from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter

from onboard.estimation.base import EstimatorConfig, StateEstimator
from onboard.estimation.discretize import van_loan_q, zoh


class KalmanEstimator(StateEstimator):
    """Discrete Kalman filter per damping mode; the covariance carries over when the mode changes."""

    def __init__(self, vehicle, cfg: EstimatorConfig, period_s: float) -> None:
        self._mats: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        super().__init__(vehicle, cfg, period_s)
        for m in self.models:
            ne = m.A.shape[0]
            Qc = np.zeros((ne, ne))
            Qc[:4, :4] = cfg.kf_w * np.eye(4)
            Qc += m.Gamma_b @ m.Gamma_b.T
            Phi, Bd = zoh(m.A, m.Bu, period_s)
            Qd = van_loan_q(m.A, Qc, period_s)
            self._mats.append((Phi, Qd, m.C, Bd))
        p = self.models[0].C.shape[0]
        ne = self.models[0].A.shape[0]
        self.kf = KalmanFilter(dim_x=ne, dim_z=p)
        self.kf.R = cfg.kf_v * np.eye(p)
        self.reset()

    def reset(self) -> None:
        if not hasattr(self, "kf"):
            return
        ne = self.kf.dim_x
        self.kf.x = np.zeros((ne, 1))
        P = np.eye(ne) * 1e-2
        P[4:, 4:] = np.eye(ne - 4) * 1e-2
        self.kf.P = P
        self._started = False
        self._u_prev: np.ndarray | None = None

    def step(self, y: np.ndarray, mode: int, u: np.ndarray | None = None) -> np.ndarray:
        Phi, Qd, C, Bd = self._mats[mode]
        self.kf.F = Phi
        self.kf.Q = Qd
        self.kf.H = C
        z = np.asarray(y, float).reshape(-1, 1)
        uk = None
        if self.cfg.load_transfer and u is not None:
            uk = np.asarray(u, float).reshape(2, 1)
            z = z - self.models[mode].Du @ uk
        if self._started:
            if uk is not None and self._u_prev is not None:
                self.kf.predict(u=self._u_prev, B=Bd)      # zero-order hold: last tick's input over the period
            else:
                self.kf.predict()
        self._started = True
        self._u_prev = uk
        self.kf.update(z)
        return self.kf.x[:4, 0].copy()

    def _state(self) -> np.ndarray:
        return self.kf.x[:, 0]

    @property
    def bias(self) -> dict[str, float]:
        names = self.models[0].bias_outputs
        return {n: float(self.kf.x[4 + i, 0]) for i, n in enumerate(names)}

    @property
    def covariance(self) -> np.ndarray:
        return np.array(self.kf.P[:4, :4])
