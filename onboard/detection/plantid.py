"""How the car's wheels answer the road, against its vehicle file: a running descriptor for the decision.

A car whose plant is off its file (softer tyres, heavier wheels, softer
dampers: the errors that cost detections, ``benchmarks/plant_sensitivity.py``)
moves its wheel-hop mode, ω_w = √((k_s + k_t)/m_u) for a quarter of the car
(the unsprung mass's equation of the full-car model behind (3.1)).  Over an
ISO 8608 road the rate of a suspension deflection has most of its power around
that mode, so the split of that power between a band below the file's ω_w and
a band above it says which way the car is off — a softer tyre or a heavier
wheel shifts it down, a lighter wheel or a softer damper (a sharper peak) up —
and does not depend on the sensor's white noise, which is spread evenly over
both.  :class:`HopBands` keeps, per deflection channel, the running power of
the deflection rate in bands whose edges are fractions of the file's ω_w
(band-pass Butterworth filters, ``scipy.signal``), averaged over ``tau_s``
seconds; :meth:`HopBands.features` gives log P₀ and log(P_k / P₀) per channel.
The learned decision (:mod:`onboard.detection.window`) appends them to every
candidate's window, so its trees, trained on cars whose plants are off their
files in every direction, can judge a shape by the car that made it.

Measured (``docs/estimation.md``): the default car retrained with the bands
(``v2c2v sim train-detector --plant-bands 0.5,0.88,1.25``, else the recipe of
the 400-drive model then shipped) found 0.814 with the plant ~20 % off on 24
drives, against 0.809 without, and the same 0.860 nominal; out of fold 0.797
against 0.795.  The bands do see the plant (a tyre 20 % softer moves the ratio
by about −0.2, the road class moves it too, by about +0.35 from A to C), but
400 training drives do not teach the trees what to make of it; so no shipped
model reads them.  Even a decision trained and run on each drive's *true* plant
(``train-detector --runtime-knows-plant``) finds only 0.814: what the plant-off
drives lose is in their signals, not in a mismatch a descriptor could undo.

Pure: the caller hands over blocks of deflection rates at the loop rate; no
clock.  A signal outage restarts the filters (their state is of the signals
before it) but keeps the averages: the car has not changed.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.signal import butter, sosfilt

from onboard.errors import ConfigError
from onboard.vehicle import Vehicle


def hop_frequency_hz(vehicle: Vehicle) -> float:
    """The vehicle file's wheel-hop frequency √((k_s + k_t)/m_u) / 2π, Hz (one corner, undamped)."""
    return math.sqrt((vehicle.spring_rate_n_per_m + vehicle.tire_stiffness_n_per_m) / vehicle.unsprung_mass_kg) \
        / (2.0 * math.pi)


class HopBands:
    """Running band powers of ``channels`` deflection rates around the file's wheel-hop frequency.

    ``edges`` are band edges as fractions of ``hop_hz`` (k + 1 edges: k adjacent bands);
    ``period_s`` the rows' sample period; ``tau_s`` the averaging time.
    """

    def __init__(self, channels: int, hop_hz: float, edges: tuple[float, ...], period_s: float,
                 tau_s: float = 30.0) -> None:
        nyq = 0.5 / period_s
        hz = [e * hop_hz for e in edges]
        if len(hz) < 3 or any(b <= a for a, b in zip(hz, hz[1:])) or hz[0] <= 0 or hz[-1] >= 0.95 * nyq:
            raise ConfigError(f"plant bands: edges {edges} × {hop_hz:.2f} Hz must rise, from above 0, and stay "
                              f"below 0.95 × the Nyquist frequency {nyq:.0f} Hz")
        if not (channels >= 1 and tau_s > 0):
            raise ConfigError("plant bands: need at least one channel and tau_s > 0")
        self.channels = channels
        self.period_s = period_s
        self.tau_s = tau_s
        self._sos = [butter(2, (lo, hi), btype="bandpass", fs=1.0 / period_s, output="sos")
                     for lo, hi in zip(hz, hz[1:])]
        self._sum = np.zeros((len(self._sos), channels))
        self._weight = 0.0
        self._zi: list[np.ndarray] | None = None

    @property
    def n_features(self) -> int:
        return len(self._sos) * self.channels

    def restart(self) -> None:
        """The signals broke off: the filters start afresh on the next block (the averages stay)."""
        self._zi = None

    def push(self, rates: np.ndarray) -> None:
        """Take a block of deflection rates (rows at the sample period, one column per channel)."""
        rates = np.asarray(rates, float)
        if rates.ndim != 2 or rates.shape[1] != self.channels or len(rates) == 0:
            raise ValueError(f"plant bands: expected (n, {self.channels}) rates, got {rates.shape}")
        rates = np.nan_to_num(rates)
        warming = self._zi is None
        zi = self._zi = self._zi or [np.zeros((len(sos), 2, self.channels)) for sos in self._sos]
        power = np.empty_like(self._sum)
        for b, sos in enumerate(self._sos):
            y, zi[b] = sosfilt(sos, rates, axis=0, zi=zi[b])
            power[b] = np.mean(y * y, axis=0)
        if warming:                   # the filters' start-up transient: not the car's answer
            return
        a = math.exp(-len(rates) * self.period_s / self.tau_s)
        self._sum = a * self._sum + (1.0 - a) * power
        self._weight = a * self._weight + (1.0 - a)

    def features(self) -> np.ndarray:
        """Per channel: log P₀ (the lowest band), then log(P_k / P₀) for each higher band; NaN until the
        first block after the start-up has been averaged (the decision's trees take NaN as missing)."""
        out = np.full(self.n_features, np.nan)
        if self._weight <= 0.0:
            return out
        p = np.maximum(self._sum / self._weight, 1e-12)
        lp = np.log(p)
        out[:self.channels] = lp[0]
        out[self.channels:] = (lp[1:] - lp[0]).ravel()
        return out
