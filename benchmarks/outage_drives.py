"""What the GPS-outage benchmarks (``gps_bridge.py``, ``dead_reckoning.py``) share: a simulated drive's
valid fixes against its true odometer and the yaw rate its rear wheel speeds give, as the runtime
decodes them (rounded to the DBC's 0.01 rad/s), and the ``--outage LO,HI`` flag."""
from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np

from onboard.cli import seconds_range
from onboard.heading import rear_yaw_rate
from replay.sim.drive import DriveResult, simulate_drive


@dataclass(frozen=True)
class DriveFixes:
    r: DriveResult
    t: np.ndarray          # sample times of the truth traces
    odo: np.ndarray        # true odometer at ``t`` (trapezoidal integral of the speed)
    fix_t: np.ndarray      # valid fixes: times, odometer, latitude, longitude
    fix_s: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    yaw_rate: np.ndarray   # rad/s at ``t``, from the rear wheel speeds
    dt: np.ndarray         # seconds each yaw rate stands for


def drive_fixes(spec, v, tyre_mismatch: float = 0.0, no_yaw: bool = False,
                yaw_scale_error: float = 0.0) -> DriveFixes:
    """Simulate ``spec`` with ``v`` as plant and sensors.  ``tyre_mismatch``: the right rear tyre's
    radius that much larger than the left's (the yaw angle drifts); ``no_yaw``: the right rear wheel's
    speed is the left's (wheel speeds that carry no yaw); ``yaw_scale_error``: the yaw rate (1 + X)
    times the car's (a rolling radius or a track off the vehicle file)."""
    r = simulate_drive(spec, v, v)
    tt = r.truth_traces
    odo = np.concatenate([[0.0], np.cumsum(0.5 * (tt["speed"][1:] + tt["speed"][:-1]) * np.diff(tt["t"]))])
    valid = r.gps["GpsFixValid"].astype(bool)
    T = r.gps_t[valid]
    rl = np.round(r.signals["WheelSpeedRL"] / 0.01) * 0.01
    rr = rl.copy() if no_yaw else np.round(r.signals["WheelSpeedRR"] / (1.0 + tyre_mismatch) / 0.01) * 0.01
    yaw_rate = rear_yaw_rate(rl, rr, v.effective_radius_m, v.cg_to_left_m + v.cg_to_right_m) * (1.0 + yaw_scale_error)
    return DriveFixes(r, tt["t"], odo, T, np.interp(T, tt["t"], odo), r.gps["GpsLatitude"][valid],
                      r.gps["GpsLongitude"][valid], yaw_rate, np.diff(tt["t"], prepend=tt["t"][0] - 0.01))


def outage_range(text: str) -> tuple[float, float]:
    """``--outage LO,HI``: seconds, 5 <= LO <= HI <= 100 (a 120 s drive)."""
    lo, hi = seconds_range(text)
    if not 5.0 <= lo <= hi <= 100.0:
        raise argparse.ArgumentTypeError(f"need 5 <= LO <= HI <= 100 s (a 120 s drive), got {text!r}")
    return lo, hi
