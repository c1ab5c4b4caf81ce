"""Build the learned decision's template bank for a car by simulation (:mod:`onboard.detection.templates`).

For each speed bin (5–25 m/s every 2.5 m/s by default) and each template
feature — small potholes (the suite's 0.2–0.45 m × 25–45 mm), sunk manholes
(0.6–0.8 m, 5–15 mm, edges 20–35 cm), large potholes on either side, speed
bumps and road joints — the car (the vehicle file's nominal plant and sensors)
drives over it alone on a class A road without sensor noise or bias; its log
goes through the DBC and the pipeline, and the feature's response is the
channels the decision is handed, less those of the same drive without it, from
``pre`` ticks before the front axle meets it to ``post`` after.  The
noise is the road: windows of a 300 s featureless class B drive at that
speed with the suite's sensor noise, their covariance Σ by Ledoit–Wolf
shrinkage (scikit-learn).  The bank keeps Σ⁻¹h and hᵀΣ⁻¹h per template.

About a minute on two cores.  Used by ``v2c2v sim train-detector``.
"""
from __future__ import annotations

import dataclasses
import itertools
import logging
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from onboard.config import PipelineConfig
from onboard.detection.templates import TemplateBank
from onboard.detection.window import WindowDetector, WindowLayout
from onboard.pipeline import OnboardPipeline
from onboard.replay_run import make_tracker, replay_frames
from onboard.vehicle import Vehicle
from replay.logs import drive_frames
from replay.sim.drive import DriveSpec, FeatureRanges, simulate_drive
from replay.sim.road import Feature

log = logging.getLogger(__name__)

SPEEDS = tuple(np.arange(5.0, 25.01, 2.5))
X0 = 60.0          # where a template feature lies (m)


def template_features(r: FeatureRanges = FeatureRanges()) -> list[tuple[str, Feature]]:
    """(family, feature) of every template: a grid over the simulator's feature sizes."""
    out: list[tuple[str, Feature]] = []
    for side in ("left", "right"):
        for L, d in itertools.product(np.linspace(*r.small_pothole_len, 3), np.linspace(*r.small_pothole_depth, 3)):
            out.append((f"small_{side}", Feature(f"small_pothole_{side}", X0, float(L), side, -float(d), {"edge_m": 0.02})))
        for L, d, e in itertools.product((0.6, 0.7, 0.8), (0.005, 0.01, 0.015), (0.2, 0.35)):
            out.append((f"manhole_{side}", Feature("manhole", X0, L, side, -d, {"edge_m": e})))
        for L, d in itertools.product(np.linspace(*r.large_pothole_len, 3), r.large_pothole_depth):
            out.append((f"large_{side}", Feature(f"large_pothole_{side}", X0, float(L), side, -float(d), {"edge_m": 0.03})))
    for L, h in itertools.product((0.3, 0.6, 0.9), (0.04, 0.08)):
        out.append(("bump", Feature("speed_bump", X0, L, "both", h)))
    for step in (-0.012, 0.0, 0.012):
        out.append(("joint", Feature("road_joint", X0, 0.05, "both", -0.015, {"step_m": step})))
    return out


class _ChannelRecorder(WindowDetector):
    """A detector that only records the tick times and channel values the pipeline hands it."""

    def __init__(self, channels: tuple[str, ...]) -> None:
        super().__init__(PipelineConfig().detector, None, WindowLayout(channels=channels))
        self.rows: list[tuple[float, ...]] = []

    def step(self, t, s, v, w1, w2, channels):          # type: ignore[override]
        self.rows.append((t, *channels))
        return []


def pipeline_rows(sim, vehicle: Vehicle, channels: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(tick times (K,), raw channel values (K, C)) of a simulated drive as the learned decision is handed
    them: through the DBC, the signal tracker and the pipeline's tick grid, so that a template has the
    runtime's timing (frame phases, the sample a tick holds) and quantisation."""
    cfg = PipelineConfig()
    rec = _ChannelRecorder(channels)
    pipe = OnboardPipeline(vehicle, cfg, detector=rec)
    replay_frames(drive_frames(sim), vehicle, cfg, make_tracker(vehicle, cfg), pipeline=pipe)
    a = np.array(rec.rows, float).reshape(-1, 1 + len(channels))
    return a[:, 0], a[:, 1:]


def pipeline_channels(sim, vehicle: Vehicle, channels: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """As :func:`pipeline_rows`, with the deflections as rates (m/s), as the templates take them."""
    t, x = pipeline_rows(sim, vehicle, channels)
    x = x.copy()
    defl = [j for j, c in enumerate(channels) if c.startswith("SuspDefl")]
    if defl and len(t) > 1:
        x[:, defl] = np.gradient(x[:, defl], axis=0) / np.gradient(t)[:, None]
    return t, x


def steady_drive(v: Vehicle, speed: float, road_class: str, features: list[Feature], noise: bool,
                 duration_s: float):
    """A drive at constant ``speed`` over ``features`` alone; no sensor bias, no GPS outage; the suite's
    sensor noise or none.  The same road (seed 7) every time, so that two drives differ by their features."""
    base = DriveSpec()
    spec = DriveSpec(duration_s=duration_s, seed=7, speed_mps=speed, road_class=road_class, features=features,
                     accel_bias_mps2=0.0, roll_bias_rps=0.0, gps_outages=0,
                     accel_noise=base.accel_noise if noise else 0.0, roll_noise=base.roll_noise if noise else 0.0,
                     defl_noise=base.defl_noise if noise else 0.0)
    return simulate_drive(spec, v, v)


def road_noise(v: Vehicle, channels: tuple[str, ...], speed: float, road_class: str, win: int,
               duration_s: float = 300.0) -> tuple[np.ndarray, np.ndarray]:
    """The road as noise: (each channel's RMS, Σ⁻¹ of ``win``-sample windows in those units) of a
    featureless drive of ``road_class`` at ``speed`` with the suite's sensor noise (Ledoit–Wolf)."""
    from sklearn.covariance import LedoitWolf
    _, x = pipeline_channels(steady_drive(v, speed, road_class, [], True, duration_s), v, channels)
    x = x[100:]
    x = x - x.mean(axis=0)
    scale = np.sqrt(np.mean(x ** 2, axis=0))
    x = x / scale
    windows = np.stack([x[k:k + win].ravel() for k in range(0, len(x) - win, 3)])
    return scale, np.linalg.inv(LedoitWolf().fit(windows).covariance_)


def responses(v: Vehicle, channels: tuple[str, ...], speed: float, features: list[Feature], pre: int,
              post: int) -> list[np.ndarray]:
    """Each feature's response ((pre + post) × C): a noise-free class A drive over it less the same
    drive without it, from ``pre`` samples before the front axle meets it to ``post`` after."""
    x0 = max(X0, 5.0 * speed)      # met well after the pipeline's warm-up (2 s)
    dur = x0 / speed + 3.0
    t_ref, ref = pipeline_channels(steady_drive(v, speed, "A", [], False, dur), v, channels)
    out = []
    for f in features:
        r = steady_drive(v, speed, "A", [dataclasses.replace(f, x_start_m=x0)], False, dur)
        t, x = pipeline_channels(r, v, channels)
        if len(t) != len(t_ref):
            raise RuntimeError("template drive and its reference ticked differently")
        k = int(np.searchsorted(t, r.truth_features[0]["time"]))
        out.append((x - ref)[k - pre:k + post])
    return out


def speed_bin(v: Vehicle, channels: tuple[str, ...], speed: float, pre: int, post: int,
              noise_s: float = 300.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
    """One bin: (scale (C,), Σ⁻¹h (T, D), hᵀΣ⁻¹h (T,), families)."""
    feats = template_features()
    H = responses(v, channels, speed, [f for _, f in feats], pre, post)
    fams = [fam for fam, _ in feats]
    scale, P = road_noise(v, channels, speed, "B", pre + post, noise_s)
    Hs = np.stack([(h / scale).ravel() for h in H])
    G = Hs @ P
    return scale, G, np.einsum("td,td->t", G, Hs), fams


def _bin_job(args):
    v, channels, speed, pre, post = args
    logging.getLogger("onboard").setLevel(logging.ERROR)
    return speed_bin(v, channels, speed, pre, post)


def build_bank(vehicle: Vehicle, channels: tuple[str, ...], speeds: tuple[float, ...] = SPEEDS,
               pre: int = 15, post: int = 30, lag_lo: int = -5, lag_hi: int = 10, jobs: int = 1,
               progress: bool = True) -> TemplateBank:
    """The bank of ``vehicle`` (nominal plant) on the decision's ``channels``."""
    from tqdm import tqdm
    args = [(vehicle, tuple(channels), float(s), pre, post) for s in speeds]
    with ProcessPoolExecutor(max_workers=jobs) as ex:
        bins = list(tqdm(ex.map(_bin_job, args), total=len(args), desc="template bank", disable=not progress))
    fams = bins[0][3]
    return TemplateBank(tuple(channels), np.array(speeds, float), np.stack([b[0] for b in bins]),
                        np.stack([b[1] for b in bins]), np.stack([b[2] for b in bins]), tuple(fams),
                        pre, post, lag_lo, lag_hi)
