"""Build the learned decision's template bank for a car by simulation (:mod:`onboard.detection.templates`).

For each speed bin (5–25 m/s every 2.5 m/s by default) and each template
feature — small potholes (the suite's 0.2–0.45 m × 25–45 mm), sunk manholes
(0.6–0.8 m, 5–15 mm, edges 20–35 cm), large potholes on either side, speed
bumps and road joints — the car (the vehicle file's nominal plant and sensors)
drives over it alone on a class A road without sensor noise or bias; its log
goes through the DBC and the pipeline, and the feature's response is the
channels the decision is handed, less those of the same drive without it, from
``pre`` ticks before the front axle meets it to ``post`` after.  The
noise is the road: windows of a 300 s featureless drive at that speed with
the suite's sensor noise, their covariance Σ by Ledoit–Wolf shrinkage
(scikit-learn), on a class B road (:data:`NOISE_CLASSES`; more road classes
give more groups of family scores from the same responses).  The bank keeps
Σ⁻¹h and hᵀΣ⁻¹h per template and group.

A whitened filter is sharp, so each template is built at four arrival phases
against the 100 Hz tick grid, and each bin's window ends before the rear axle
meets the feature at the bin's top speed (:func:`build_bank`;
``benchmarks/template_robustness.py`` measures what either costs).

About 11 minutes on two cores (a second road class adds about one).  Used by ``v2c2v sim train-detector``.
"""
from __future__ import annotations

import dataclasses
import itertools
import logging

import numpy as np

from onboard.config import PipelineConfig
from onboard.detection.templates import TemplateBank
from onboard.detection.window import WindowDetector, WindowLayout
from onboard.pipeline import OnboardPipeline
from onboard.quiet import quieter
from onboard.replay_run import make_tracker, replay_frames
from onboard.vehicle import Vehicle
from replay.logs import drive_frames
from replay.sim.drive import DriveSpec, FeatureRanges, simulate_drive
from replay.sim.road import ISO8608_GD0, Feature
from replay.workers import worker_pool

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

    def step(self, t, s, v, w1, w2, channels, held=None):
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
                 duration_s: float, defl_delay_s: float = 0.0):
    """A drive at constant ``speed`` over ``features`` alone; no sensor bias, no GPS outage; the suite's
    sensor noise or none; the deflections sampled ``defl_delay_s`` after the body sensors (a car whose
    suspension ECU samples on its own clock).  The same road (seed 7) every time, so that two drives
    differ by their features."""
    base = DriveSpec()
    spec = DriveSpec(duration_s=duration_s, seed=7, speed_mps=speed, road_class=road_class, features=features,
                     accel_bias_mps2=0.0, roll_bias_rps=0.0, gps_outages=0,
                     accel_noise=base.accel_noise if noise else 0.0, roll_noise=base.roll_noise if noise else 0.0,
                     defl_noise=base.defl_noise if noise else 0.0, defl_delay_s=defl_delay_s)
    return simulate_drive(spec, v, v)


def road_noise(v: Vehicle, channels: tuple[str, ...], speed: float, road_class: str, win: int,
               duration_s: float = 300.0, defl_delay_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The road as noise: (each channel's RMS, Σ⁻¹ of ``win``-sample windows in those units) of a
    featureless drive of ``road_class`` at ``speed`` with the suite's sensor noise (Ledoit–Wolf)."""
    from sklearn.covariance import LedoitWolf
    _, x = pipeline_channels(steady_drive(v, speed, road_class, [], True, duration_s, defl_delay_s), v, channels)
    x = x[100:]
    x = x - x.mean(axis=0)
    scale = np.sqrt(np.mean(x ** 2, axis=0))
    x = x / scale
    windows = np.stack([x[k:k + win].ravel() for k in range(0, len(x) - win, 3)])
    return scale, np.linalg.inv(LedoitWolf().fit(windows).covariance_)


def responses(v: Vehicle, channels: tuple[str, ...], speed: float, features: list[Feature], pre: int,
              post: int, phases_s: tuple[float, ...] = (0.0,), defl_delay_s: float = 0.0,
              align_m: float = 0.0) -> list[np.ndarray]:
    """Each feature's response ((pre + post) × C) at each arrival phase (feature-major: the features of
    ``features`` in turn, each at every phase): a noise-free class A drive over it less the same drive
    without it, from ``pre`` samples before the front axle meets it to ``post`` after.  A phase φ moves
    the feature by ``speed``·φ, so that the front axle meets it φ later against the 100 Hz tick grid.
    ``align_m``: the windows are aligned where the car is that far past the feature (the wheelbase:
    where the rear axle meets it) instead of where the front axle meets it."""
    x0 = max(X0, 5.0 * speed)      # met well after the pipeline's warm-up (2 s), on a whole second
    dur = x0 / speed + 3.0
    t_ref, ref = pipeline_channels(steady_drive(v, speed, "A", [], False, dur, defl_delay_s), v, channels)
    out = []
    for f in features:
        for ph in phases_s:
            r = steady_drive(v, speed, "A", [dataclasses.replace(f, x_start_m=x0 + speed * ph)], False, dur,
                             defl_delay_s)
            t, x = pipeline_channels(r, v, channels)
            if len(t) != len(t_ref):
                raise RuntimeError("template drive and its reference ticked differently")
            k = int(np.searchsorted(t, r.truth_features[0]["time"] + align_m / speed))
            out.append((x - ref)[k - pre:k + post])
    return out


def front_post(v: Vehicle, speed_hi: float, post: int, period_s: float) -> int:
    """Samples after the front axle meets a feature that a front-axle template keeps: up to the sample
    before the rear axle meets it at ``speed_hi`` (the top of the bin), at most ``post``."""
    return int(max(2, min(post, np.floor(v.wheelbase_m / max(speed_hi, 0.1) / period_s) - 1)))


def speed_bin(v: Vehicle, channels: tuple[str, ...], speed: float, pre: int, post: int,
              noise_s: float = 300.0, phases_s: tuple[float, ...] = (0.0,), post_used: int | None = None,
              features: list[tuple[str, Feature]] | None = None, road_classes: tuple[str, ...] = ("B",),
              defl_delay_s: float = 0.0, align_m: float = 0.0
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str], list[int]]:
    """One bin: (scale (C,), Σ⁻¹h (T, D), hᵀΣ⁻¹h (T,), families, groups), T = templates × phases ×
    noise classes: the same responses whitened against a featureless drive of each of
    ``road_classes`` in turn (group g against ``road_classes[g]``).  ``scale`` is the first class's
    channel RMS; the other groups' filters carry the ratio of their scale to it (see
    :class:`~onboard.detection.templates.TemplateBank`).

    With ``post_used`` < ``post`` the templates and Σ cover ``pre + post_used`` samples only and the
    filters are zero beyond, so the scores read nothing after that."""
    if not road_classes:
        raise ValueError("template bank: no road class to whiten against")
    n_post = post if post_used is None else post_used
    feats = template_features() if features is None else features
    H = responses(v, channels, speed, [f for _, f in feats], pre, n_post, phases_s, defl_delay_s, align_m)
    fams0 = [fam for fam, _ in feats for _ in phases_s]
    C = len(channels)
    scale0, Gs, Ns, fams, groups = None, [], [], [], []
    for g, cls in enumerate(road_classes):
        scale, P = road_noise(v, channels, speed, cls, pre + n_post, noise_s, defl_delay_s)
        Hs = np.stack([(h / scale).ravel() for h in H])
        G = Hs @ P
        Ns.append(np.einsum("td,td->t", G, Hs))
        if scale0 is None:
            scale0 = scale
        # over scale0 at run time: (x/scale0)·(G·scale0/scale) = (x/scale)·G
        Gs.append((G.reshape(len(G), pre + n_post, C) * (scale0 / scale)).reshape(len(G), -1))
        fams += fams0
        groups += [g] * len(fams0)
    G = np.concatenate(Gs)
    Gp = np.zeros((len(G), (pre + post) * C))
    Gp[:, :(pre + n_post) * C] = G          # sample-major: the samples kept come first
    assert scale0 is not None               # road_classes is not empty
    return scale0, Gp, np.concatenate(Ns), fams, groups


def _bin_job(args):
    v, channels, speed, pre, post, phases_s, post_used, features, noise_s, road_classes, defl_delay_s, align_m = args
    with quieter():
        return speed_bin(v, channels, speed, pre, post, noise_s, phases_s=phases_s, post_used=post_used,
                         features=features, road_classes=road_classes, defl_delay_s=defl_delay_s, align_m=align_m)


#: arrival phases of the templates against the 100 Hz tick grid: a whitened filter built at one phase
#: keeps 0.56–0.70 of a small pothole's explained energy when it arrives half a tick (5 ms) off
#: (``benchmarks/template_robustness.py``, 12.5 and 20 m/s)
PHASES_S = (0.0, 0.0025, 0.005, 0.0075)

#: the road classes the shipped banks whiten against, one group of family scores each.  A second group
#: whitened against class C (``road_classes=("B", "C")``) separates a small pothole from a sunk manhole
#: better on class C roads (AUC 0.980 / 0.942 against 0.957 / 0.909, plant nominal / off,
#: ``benchmarks/template_noise_class.py``), but the decision trained with both found 0.8015 out of fold
#: against 0.7994 with class B alone (the default car's 200-drive recipe; docs/estimation.md): not worth
#: twice the templates, so the default is one
NOISE_CLASSES = ("B",)


def build_bank(vehicle: Vehicle, channels: tuple[str, ...], speeds: tuple[float, ...] = SPEEDS,
               pre: int = 15, post: int = 30, lag_lo: int = -5, lag_hi: int = 10, jobs: int = 1,
               progress: bool = True, phases_s: tuple[float, ...] = PHASES_S, front_only: bool = True,
               period_s: float = 0.01, features: list[tuple[str, Feature]] | None = None,
               noise_s: float = 300.0, road_classes: tuple[str, ...] = NOISE_CLASSES,
               defl_delay_s: float = 0.0, rear: bool = False) -> TemplateBank:
    """The bank of ``vehicle`` (nominal plant) on the decision's ``channels``.

    ``phases_s``: each template at these arrival phases against the tick grid.  ``front_only``: each
    bin's templates end before the rear axle meets the feature at the bin's top speed
    (:func:`front_post`); a window that holds the rear axle's hit too fits only at the template's exact
    speed (the hit's delay, wheelbase / speed, moves 17 ms per m/s at 12.5 m/s), and a filter whitened
    against the road's own front-to-rear echo keeps 0.22–0.64 of a small pothole's explained energy
    0.6–1 m/s off its bin; with both changes 0.87 or more (``benchmarks/template_robustness.py``).  ``features``: (family, feature)
    pairs instead of :func:`template_features`; ``noise_s``: length of each bin's featureless drive, of
    ISO 8608 class ``road_classes`` (the noises the filters are whitened against, one group of family
    scores each); ``defl_delay_s``: the car's deflections sampled this long after its body sensors (a
    bank for such a car, ``v2c2v sim train-detector --defl-delay``).  ``rear``: a *rear-axle* bank,
    its templates aligned where the rear axle meets each feature, one wheelbase after the front
    (``axle_offset_m``; ``front_only`` does not apply: no axle comes after it)."""
    from tqdm import tqdm
    sp = np.asarray(speeds, float)
    if len(sp) == 0 or not np.all(np.isfinite(sp)) or np.any(sp <= 0) or np.any(np.diff(sp) <= 0):
        raise ValueError(f"template bank: speeds must be positive and increasing, got {tuple(speeds)}")
    if not phases_s or any(not (0.0 <= p < period_s) for p in phases_s):
        raise ValueError(f"template bank: phases must lie in [0, {period_s}) s, got {tuple(phases_s)}")
    if not 0.0 <= defl_delay_s < period_s:
        raise ValueError(f"template bank: the deflections' delay must lie in [0, {period_s}) s, got {defl_delay_s}")
    if not road_classes or any(c not in ISO8608_GD0 for c in road_classes) or len(set(road_classes)) < len(road_classes):
        raise ValueError(f"template bank: road classes must be distinct ones of {', '.join(ISO8608_GD0)}, "
                         f"got {tuple(road_classes)}")
    edges = np.append((sp[:-1] + sp[1:]) / 2, sp[-1] + (sp[-1] - sp[-2]) / 2 if len(sp) > 1 else sp[-1])
    args = [(vehicle, tuple(channels), float(s), pre, post, tuple(phases_s),
             front_post(vehicle, float(e), post, period_s) if front_only and not rear else None, features, noise_s,
             tuple(road_classes), float(defl_delay_s), float(vehicle.wheelbase_m) if rear else 0.0)
            for s, e in zip(sp, edges)]
    with worker_pool(jobs) as ex:
        bins = list(tqdm(ex.map(_bin_job, args), total=len(args), desc="template bank", disable=not progress))
    fams = bins[0][3]
    return TemplateBank(tuple(channels), np.array(speeds, float), np.stack([b[0] for b in bins]),
                        np.stack([b[1] for b in bins]), np.stack([b[2] for b in bins]), tuple(fams),
                        pre, post, lag_lo, lag_hi, tuple(bins[0][4]), tuple(road_classes),
                        float(vehicle.wheelbase_m) if rear else 0.0)
