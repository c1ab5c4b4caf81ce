"""Algorithm 3.1 labels and repeated-pattern suppression; RI (7.1); IRI (ASTM E1926)."""
from __future__ import annotations

import numpy as np
import pytest

from onboard.detection.algorithm31 import AnomalyDetector, DetectorConfig, classify
from onboard.detection.roughness import RoughnessAccumulator, golden_car_matrices, iri


@pytest.mark.parametrize("v1,v2,label", [
    (1.0, 0.2, "large_pothole_left"), (0.2, 1.0, "large_pothole_right"), (1.0, 0.95, "speed_bump"),
    (0.3, 0.05, "small_pothole_left"), (0.05, 0.3, "small_pothole_right"), (0.3, 0.28, "road_joint"),
    (0.05, 0.04, None),
    (1.0, 0.0, "large_pothole_left"),   # min(v̂₁, v̂₂) = 0: one-sided, no division by zero
    (0.0, 0.3, "small_pothole_right"),
])
def test_algorithm_3_1_labels(v1, v2, label):
    assert classify(v1, v2, th1=0.5, th2=0.15, th_perc=0.3) == label


def _feed(det, events, speed=10.0, T=0.01, duration=12.0, rng=None):
    """Feed a synthetic ŵ: Gaussian pulses (t0, left amp, right amp, width)."""
    out = []
    rng = rng or np.random.default_rng(0)
    for k in range(int(duration / T)):
        t = k * T
        w1 = w2 = 0.0
        for t0, a1, a2, wd in events:
            g = np.exp(-0.5 * ((t - t0) / wd) ** 2)
            w1 += a1 * g; w2 += a2 * g
        out += det.step(t, speed * t, speed, w1 + rng.normal(0, 0.01), w2 + rng.normal(0, 0.01))
    return out + det.flush()


@pytest.mark.parametrize("v1,v2,label", [
    (1.0, 0.95, "large_pothole_left"), (0.9, 1.0, "large_pothole_right"),   # alike, but the wheel dropped first
    (1.0, 0.2, "large_pothole_left"), (0.3, 0.28, "road_joint"),            # one-sided, small: as before
])
def test_a_large_event_that_leads_down_is_a_pothole_not_a_bump(v1, v2, label):
    assert classify(v1, v2, th1=0.5, th2=0.15, th_perc=0.3, leads_down=True) == label


def test_bump_and_pothole_told_apart_by_the_wheels_first_move():
    """With one front deflection sensor a large right pothole shows on v̂₁ almost as much as on
    v̂₂ (alike, so the thesis's test alone says bump); the wheel dropping first says pothole."""
    cfg = DetectorConfig()
    L = 1.5 * cfg.th1(10.0)
    dets = _feed(AnomalyDetector(cfg, 2.87), [
        (2.0, -0.5 * L, -0.6 * L, 0.02), (2.07, 0.85 * L, L, 0.02),   # pothole: drop, then the far edge's impact
        (8.0, 0.6 * L, 0.55 * L, 0.02), (8.07, -L, -0.9 * L, 0.02),  # bump: rise, then the fall off its crest
    ])
    assert [d.label for d in dets] == ["large_pothole_right", "speed_bump"]


def test_rear_axle_echo_is_suppressed_but_a_second_anomaly_is_not():
    cfg = DetectorConfig()
    wb = 2.87
    speed = 10.0
    echo_dt = wb / speed
    L = 1.5 * cfg.th1(speed)       # a large anomaly's peak
    det = AnomalyDetector(cfg, wb)
    dets = _feed(det, [(2.0, L, 0.1, 0.02), (2.0 + echo_dt, 0.6 * L, 0.1, 0.02),    # front + rear echo
                       (6.0, 0.1, L, 0.02), (6.0 + 0.15, 0.1, 0.7 * L, 0.02),       # one pothole, two edges
                       (9.0, L, 0.1, 0.02), (9.0 + echo_dt * 1.6, 0.1, L, 0.02)])  # two anomalies 4.6 m apart
    labels = [d.label for d in dets]
    assert labels == ["large_pothole_left", "large_pothole_right", "large_pothole_left", "large_pothole_right"]
    assert det.stats.echoes_suppressed == 1
    assert dets[0].t_onset == pytest.approx(2.0, abs=0.05)


def test_echo_test_uses_distance_not_time():
    """At a changing speed the echo arrives one wheelbase later, whatever L/v̄ says."""
    cfg = DetectorConfig()
    det = AnomalyDetector(cfg, 2.87)
    T = 0.01
    out = []
    s = 0.0
    L = 1.5 * cfg.th1(5.0)
    for k in range(800):
        t = k * T
        v = 12.0 - 1.5 * t          # braking hard
        s += v * T
        w1 = L * np.exp(-0.5 * ((s - 20.0) / 0.2) ** 2) + 0.6 * L * np.exp(-0.5 * ((s - 22.87) / 0.2) ** 2)
        out += det.step(t, s, v, w1, 0.0)
    out += det.flush()
    assert [d.label for d in out] == ["large_pothole_left"]


def _wheel_hop(t, t0, amp, f=12.0, tau=0.05):
    """ŵ after a short impact: a decaying wheel-hop oscillation starting at t0."""
    u = t - t0
    return amp * np.exp(-u / tau) * np.sin(2 * np.pi * f * u + np.pi / 2) if u >= 0 else 0.0


def _drive_hops(det, hops, speed, duration=6.0, T=0.01, noise=0.01):
    rng = np.random.default_rng(1)
    out = []
    for k in range(int(duration / T)):
        t = k * T
        w1 = sum(_wheel_hop(t, h[0], h[1], tau=h[3] if len(h) > 3 else 0.05) for h in hops if h[2] == "left")
        w2 = sum(_wheel_hop(t, h[0], h[1], tau=h[3] if len(h) > 3 else 0.05) for h in hops if h[2] == "right")
        out += det.step(t, speed * t, speed, w1 + rng.normal(0, noise), w2 + rng.normal(0, noise))
    return out + det.flush()


def test_fast_small_pothole_whose_echo_comes_before_quiet_is_reported():
    """At 25 m/s the rear axle meets the pothole 0.11 s after the front: the event must close
    on distance (quiet_m), else front ringing and echo run into one over-long event that is
    judged as rough road."""
    speed, wb = 25.0, 2.87
    cfg = DetectorConfig()
    a = 1.2 * cfg.th2(speed)       # th1(25 m/s) is only 1.3 th2 there
    hops = [(2.0, a, "left"), (2.0 + wb / speed, 0.8 * a, "left")]
    dets = _drive_hops(AnomalyDetector(cfg, wb), hops, speed)
    assert [d.label for d in dets] == ["small_pothole_left"]
    assert dets[0].t_onset == pytest.approx(2.0, abs=0.03)
    # the time-based quiet rule of earlier versions loses it
    old = AnomalyDetector(DetectorConfig(quiet_s=0.1), wb)
    assert _drive_hops(old, hops, speed) == []


def test_reported_anomaly_does_not_mask_a_small_one_behind_it_but_a_string_of_events_does():
    """The CFAR context leaves out the windows of reported anomalies (a large pothole 15 m
    back must not raise the threshold for a small one), but keeps unreported events in."""
    speed, wb = 10.0, 2.87
    cfg = DetectorConfig()
    big, small = 1.5 * cfg.th1(speed), 1.1 * cfg.th2(speed)
    dets = _drive_hops(AnomalyDetector(cfg, wb), [(1.0, big, "left"), (2.5, small, "right")], speed)
    assert [d.label for d in dets] == ["large_pothole_left", "small_pothole_right"]
    # a string of sub-threshold events (a rough stretch) around the same small pothole hides it
    # (each event goes quiet before the next, so none is forced closed: only the CFAR can drop them)
    string = [(0.4 + 0.25 * k, 0.99 * cfg.th2(speed), side, 0.08) for k in range(20) for side in ("left", "right")
              if abs(0.4 + 0.25 * k - 2.6) > 0.15]
    det = AnomalyDetector(cfg, wb)
    dets = _drive_hops(det, string + [(2.6, small, "right")], speed)
    assert dets == [] and det.stats.below_threshold >= 1 and det.stats.rough_dropped == 0


def test_rough_road_does_not_storm():
    det = AnomalyDetector(DetectorConfig(), 2.87)
    rng = np.random.default_rng(3)
    out = []
    for k in range(3000):
        t = k * 0.01
        amp = 0.12 if 5 < t < 25 else 0.02
        out += det.step(t, 10 * t, 10.0, rng.normal(0, amp), rng.normal(0, amp))
    out += det.flush()
    assert len(out) <= 2


def test_iri_matches_astm_e1926_reference_algorithm(shared_data):
    """Our FOH/expm IRI against the standard's slope-input recursion with its published
    0.25 m coefficients (Sayers 1995, ASTM E1926), on the measured profile of Šroubek et al. (2021)."""
    d = np.loadtxt(shared_data / "iri" / "profile_1.txt")
    x, y = d[:, 0], d[:, 1]
    dx = 0.25
    assert np.allclose(np.diff(x), dx)
    ST = np.array([[0.9966071, 0.01091514, -0.002083274, 0.0003190145],
                   [-0.5563044, 0.9438768, -0.8324718, 0.05064701],
                   [0.02153176, 0.002126763, 0.7508714, 0.008221888],
                   [3.335013, 0.3376467, -39.12762, 0.4347564]])
    PR = np.array([0.005476107, 1.388776, 0.2275968, 35.79262])
    ys = np.convolve(y, np.ones(1), mode="valid")       # 250 mm average at dx = 0.25 m is one sample
    slope0 = (ys[44] - ys[0]) / 11.0
    z = np.array([slope0, 0.0, slope0, 0.0])
    rs = []
    for i in range(1, len(ys)):
        yp = (ys[i] - ys[i - 1]) / dx
        z = ST @ z + PR * yp
        rs.append(abs(z[2] - z[0]))
    ref = 1000.0 * float(np.mean(rs))
    ours = iri(y, dx)
    assert ours == pytest.approx(ref, rel=0.01)
    assert ours == pytest.approx(3.33, abs=0.01)          # profile_1: 3.33 m/km (docs/estimation.md)


def test_iri_of_a_sinusoid_matches_the_golden_car_frequency_response():
    A, B = golden_car_matrices()
    v = 80 / 3.6
    lam, amp, dx = 5.0, 0.005, 0.05
    x = np.arange(0, 2000, dx)
    y = amp * np.sin(2 * np.pi * x / lam)
    w = 2 * np.pi * v / lam
    H = np.linalg.solve(1j * w * np.eye(4) - A, B)[:, 0]          # state response per unit elevation
    stroke_rate = abs(1j * w * (H[0] - H[2])) * amp                 # |ż_s − ż_u| amplitude
    expected = 1000 * stroke_rate * (2 / np.pi) / v                 # mean |sin| = 2/π, per metre
    assert iri(y, dx, smooth_m=0.0) == pytest.approx(expected, rel=0.02)


def test_iri_bad_input():
    with pytest.raises(ValueError, match="NaN"):
        iri(np.array([0.0, np.nan, 0.0, 0.0]), 0.25)
    with pytest.raises(ValueError):
        iri(np.zeros(2), 0.25)


def test_roughness_index_7_1_per_segment():
    acc = RoughnessAccumulator(segment_m=100.0)
    segs = []
    rng = np.random.default_rng(0)
    for k in range(4000):
        t = k * 0.01
        segs += acc.step(t, 10 * t, 10.0, rng.normal(0, 0.2 if t < 10 else 0.05), rng.normal(0, 0.1 if t < 10 else 0.05))
    segs += acc.flush()
    assert len(segs) == 4
    assert segs[0].ri == pytest.approx(0.5 * (0.2 + 0.1), rel=0.1)
    assert segs[2].ri == pytest.approx(0.05, rel=0.1)
    assert segs[0].iri_m_per_km is not None and segs[0].iri_m_per_km > segs[2].iri_m_per_km
