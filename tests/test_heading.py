"""The yaw angle from the rear wheel speeds and the GPS outage's bridge that follows it
(onboard/heading.py, onboard/positioning.py)."""
from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np
import pytest

from onboard.config import PipelineConfig
from onboard.heading import HeadingTrack, YawCheck, rear_yaw_rate, yaw_bridge
from onboard.pipeline import OnboardPipeline
from onboard.positioning import EARTH_R, GpsTrack
from onboard.replay_run import make_tracker, replay_frames
from replay.logs import drive_frames
from replay.sim.drive import DriveSpec, simulate_drive
from replay.sim.scoring import dist_m
from replay.sim.urban import UrbanSpec

LAT0, LON0 = 42.3, -83.2
M_LAT = math.radians(1.0) * EARTH_R
M_LON = M_LAT * math.cos(math.radians(LAT0))


def corner_path(s: np.ndarray, radius: float = 12.0, start: float = 100.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """East, north and direction (rad from east) of a path north, then a left right-angle turn of
    ``radius`` starting at ``start`` metres, then west."""
    s = np.asarray(s, float)
    arc = math.pi / 2 * radius
    e, n, d = np.zeros_like(s), np.zeros_like(s), np.zeros_like(s)
    a = s < start
    e[a], n[a], d[a] = 0.0, s[a], math.pi / 2
    b = (s >= start) & (s < start + arc)
    phi = (s[b] - start) / radius
    e[b], n[b], d[b] = -radius * (1 - np.cos(phi)), start + radius * np.sin(phi), math.pi / 2 + phi
    c = s >= start + arc
    e[c], n[c], d[c] = -radius - (s[c] - start - arc), start + radius, math.pi
    return e, n, d


def corner_track(outage: tuple[float, float], lead: float, tyre: float = 0.0, heading: bool = True,
                 noise: float = 0.0, seed: int = 0) -> GpsTrack:
    """A GpsTrack over the corner path with fixes every metre but in ``outage``, and (with ``heading``)
    the yaw angle sampled every 0.1 m from the path's direction ``lead`` metres back (the body points
    where the rear axle rolls), drifting by
    ``tyre`` rad a metre."""
    rng = np.random.default_rng(seed)
    hd = HeadingTrack() if heading else None
    if hd is not None:
        ss = np.arange(0.0, 260.0, 0.1)
        _, _, d = corner_path(ss - lead)
        for k in range(1, len(ss)):      # 10 m/s: 0.01 s a step
            rate = (d[k] - d[k - 1]) / 0.01 + tyre * 10.0
            hd.add(float(ss[k]), float(rate), 0.01)
    tr = GpsTrack(heading=hd, heading_lead_m=lead)
    for s in np.arange(0.0, 250.0, 1.0):
        if outage[0] < s < outage[1]:
            continue
        e, n, _ = corner_path(np.array([s]))
        e, n = e[0] + noise * rng.normal(), n[0] + noise * rng.normal()
        tr.add_fix(float(s), LAT0 + n / M_LAT, LON0 + e / M_LON)
    return tr


def corner_fixes(tr: GpsTrack, outage: tuple[float, float] = (80.0, 150.0)) -> GpsTrack:
    """``tr`` with noise-free fixes of the corner path every metre to 250 m, but inside ``outage``."""
    for s in np.arange(0.0, 250.0, 1.0):
        if not outage[0] < s < outage[1]:
            e, n, _ = corner_path(np.array([s]))
            tr.add_fix(float(s), LAT0 + n[0] / M_LAT, LON0 + e[0] / M_LON)
    return tr


def err_m(p, s: float) -> float:
    e, n, _ = corner_path(np.array([s]))
    return float(np.hypot((p.lon - LON0) * M_LON - e[0], (p.lat - LAT0) * M_LAT - n[0]))


def test_rear_wheels_give_the_yaw_rate_positive_turning_left():
    # 10 m/s on a 20 m-radius left turn, 1.6 m track, R 0.34: the outer (right) wheel rolls faster
    r, v, track, R = 20.0, 10.0, 1.6, 0.34
    wl, wr = v * (1 - 0.8 / r) / R, v * (1 + 0.8 / r) / R
    assert rear_yaw_rate(wl, wr, R, track) == pytest.approx(v / r)
    assert rear_yaw_rate(wr, wl, R, track) == pytest.approx(-v / r)


def test_heading_track_integrates_keeps_its_breaks_and_refuses_nan():
    hd = HeadingTrack()
    for k in range(1, 101):               # 1 m/s for 10 s at 0.1 rad/s: 1 rad over s = 0.1 … 10 m
        hd.add(k * 0.1, 0.1, 0.1)
    assert hd.angles(np.array([10.0]))[0] == pytest.approx(0.99, abs=0.03)
    assert hd.covers(1.0, 9.0)
    hd.add(10.5, float("nan"), 0.1)       # a bad sample: the angle turned is not known from here
    for k in range(1, 51):
        hd.add(10.5 + k * 0.1, 0.0, 0.1)
    assert not hd.covers(5.0, 14.0)       # across the break
    assert hd.covers(11.0, 15.0) and hd.covers(1.0, 9.0)
    assert not hd.covers(-5.0, 3.0) and not hd.covers(11.0, 20.0)     # beyond the samples


@pytest.mark.parametrize("tyre", [0.0, 0.002])
def test_a_right_angle_turn_inside_an_outage_is_bridged_along_the_turn(tyre):
    """An outage from 80 to 150 m of odometer over a 12 m-radius left turn at 100 m: the cubic
    between the two sides' directions cuts the corner by more than 8 m; the yaw bridge keeps it, also
    with the yaw angle drifting 0.002 rad a metre (a 0.3 % larger right rear tyre)."""
    cubic = corner_track((80.0, 150.0), 2.87, heading=False)
    yaw = corner_track((80.0, 150.0), 2.87, tyre=tyre)
    worst_cubic = worst_yaw = 0.0
    for s in np.arange(85.0, 150.0, 5.0):
        pc, py = cubic.position(float(s)), yaw.position(float(s))
        assert pc.method == "bridge" and py.method == "yaw_bridge"
        worst_cubic, worst_yaw = max(worst_cubic, err_m(pc, s)), max(worst_yaw, err_m(py, s))
    assert worst_cubic > 8.0
    assert worst_yaw < 0.3, worst_yaw
    p = yaw.position(130.0)                 # past the turn, heading west
    assert abs((p.heading_deg - 270.0 + 180) % 360 - 180) < 3.0


def test_the_yaw_bridge_with_gps_noise_beats_the_cubic():
    errs = {"cubic": [], "yaw": []}
    for seed in range(6):
        cubic = corner_track((80.0, 150.0), 2.87, heading=False, noise=0.5, seed=seed)
        yaw = corner_track((80.0, 150.0), 2.87, noise=0.5, seed=seed, tyre=0.001)
        for s in np.arange(85.0, 150.0, 5.0):
            errs["cubic"].append(err_m(cubic.position(float(s)), s))
            errs["yaw"].append(err_m(yaw.position(float(s)), s))
    assert max(errs["yaw"]) < 1.0 and max(errs["cubic"]) > 8.0
    assert np.median(errs["yaw"]) < 0.5 * np.median(errs["cubic"])


def test_a_report_placed_as_the_first_fix_after_the_outage_comes_is_yaw_bridged():
    """The runtime places a report as soon as a fix after it exists: the yaw angle's latest reading
    (not yet a kept sample, which come every 0.2 m) must count, or the bridge falls back to the cubic."""
    hd = HeadingTrack()
    tr = GpsTrack(heading=hd, heading_lead_m=2.87)
    tr.yaw_check.follows = True             # as a turn before this one would have shown
    ss = np.arange(0.0, 260.0, 0.15)
    _, _, d = corner_path(ss - 2.87)
    next_fix = 0.0
    for k in range(1, len(ss)):
        hd.add(float(ss[k]), (d[k] - d[k - 1]) / 0.015, 0.015)
        if ss[k] >= next_fix:               # a fix each metre, at the latest reading's odometer
            next_fix += 1.0
            if not 80.0 < ss[k] < 150.0:
                e, n, _ = corner_path(ss[k:k + 1])
                tr.add_fix(float(ss[k]), LAT0 + n[0] / M_LAT, LON0 + e[0] / M_LON)
                if ss[k] >= 150.0 and hd._s[-1] < ss[k]:
                    break                   # the first fix after the outage, past the last kept sample
    assert hd._s[-1] < tr.last_fix_s == hd.last_s and hd.covers(10.0, tr.last_fix_s)
    p = tr.position(120.0)
    assert p.method == "yaw_bridge" and err_m(p, 120.0) < 1.0


def test_without_the_yaw_angle_over_the_outage_the_bridge_is_the_cubic():
    yaw = corner_track((80.0, 150.0), 2.87)
    assert yaw.position(120.0).method == "yaw_bridge"
    yaw.heading.gap()                       # a break after the outage does not matter
    yaw.heading.add(300.0, 0.0, 0.01)
    assert yaw.position(120.0).method == "yaw_bridge"
    hd = HeadingTrack()                      # the angle broken inside the outage: not known across it
    _, _, d = corner_path(np.arange(0.0, 260.0, 0.1) - 2.87)
    for k in range(1, len(d)):
        if abs(k * 0.1 - 110.0) < 0.05:
            hd.gap()
        hd.add(k * 0.1, (d[k] - d[k - 1]) / 0.01, 0.01)
    assert corner_fixes(GpsTrack(heading=hd, heading_lead_m=2.87)).position(120.0).method == "bridge"


def test_a_yaw_angle_that_disagrees_with_the_fixes_is_not_used():
    """A yaw angle turning right where the road turns left (wheel speeds crossed over): the fit cannot
    place the fixes, and the bridge is the cubic."""
    hd = HeadingTrack()
    _, _, d = corner_path(np.arange(0.0, 260.0, 0.1) - 2.87)
    for k in range(1, len(d)):
        hd.add(k * 0.1, -(d[k] - d[k - 1]) / 0.01, 0.01)
    assert corner_fixes(GpsTrack(heading=hd, heading_lead_m=2.87)).position(120.0).method == "bridge"


def test_yaw_bridge_fit_finds_the_drift():
    s = np.arange(0.0, 200.0, 0.5)
    e, n, d = corner_path(s)
    fixes = (s < 60) | (s > 140)
    curve = yaw_bridge(s[fixes], e[fixes], n[fixes], s, d - 0.003 * s)    # the angle drifts -0.003 rad/m
    assert curve.bias_per_m == pytest.approx(0.003, abs=0.0005)
    assert curve.scale == pytest.approx(1.0, abs=0.01) and curve.rms_m < 0.2
    with pytest.raises(ValueError):
        yaw_bridge(s[:1], e[:1], n[:1], s, d)


def test_wheel_speeds_for_the_bridge_alone_do_not_move_the_tick_phase(vehicle):
    """With the yaw bridge (the default) the rear wheel speeds are decoded, but as auxiliary signals:
    their message neither chooses the tick phase nor counts in tick_aliasing, so the same reports
    come at the same times as without them; only the positions across an outage move."""
    cfg = PipelineConfig()
    assert "WheelSpeedRL" in OnboardPipeline.wanted_signals(vehicle, cfg)
    assert OnboardPipeline.auxiliary_signals(vehicle, cfg) == ["WheelSpeedRL", "WheelSpeedRR"]
    tr = make_tracker(vehicle, cfg)
    assert tr.auxiliary_ids == {0x120} and 0x120 not in tr.fast_ids(0.015)
    off = dataclasses.replace(cfg, runtime=dataclasses.replace(cfg.runtime, yaw_bridge=False))
    assert "WheelSpeedRL" not in OnboardPipeline.wanted_signals(vehicle, off)
    lt = dataclasses.replace(cfg, estimator=dataclasses.replace(cfg.estimator, load_transfer=True))
    assert OnboardPipeline.auxiliary_signals(vehicle, lt) == []       # the estimator reads them: not auxiliary
    assert 0x120 in make_tracker(vehicle, lt).fast_ids(0.015)


def test_town_drive_reports_across_an_outage_are_placed_by_the_yaw_bridge(vehicle):
    """A town drive (stops, right-angle turns) with GPS lost for 12 s twice: the same reports at the
    same times with the yaw bridge and without; those across an outage are placed by it, no further
    off their anomaly than the cubic placed them, and within 4 m."""
    spec = DriveSpec(duration_s=120, seed=115, road_class="B", gps_outages=2, urban=UrbanSpec())
    sim = simulate_drive(spec, vehicle)
    frames = drive_frames(sim)
    truth = [f for f in sim.truth_features if f["anomaly"] and f["time"] is not None]
    runs = {}
    for yb in (True, False):
        cfg = PipelineConfig()
        cfg = dataclasses.replace(cfg, runtime=dataclasses.replace(cfg.runtime, yaw_bridge=yb))
        runs[yb] = replay_frames(frames, vehicle, cfg, make_tracker(vehicle, cfg))
    a, b = runs[True], runs[False]
    assert [(r.time, r.label) for r in a.reports] == [(r.time, r.label) for r in b.reports]
    assert a.signals.tick_aliasing == b.signals.tick_aliasing
    bridged = [(x, y) for x, y in zip(a.reports, b.reports) if x.position_method == "yaw_bridge"]
    assert bridged and all(y.position_method == "bridge" for _, y in bridged)
    for x, y in bridged:
        f = min(truth, key=lambda f: abs(f["time"] - x.time))
        ex, ey = dist_m(f["lat"], f["lon"], x.lat, x.lon), dist_m(f["lat"], f["lon"], y.lat, y.lon)
        assert ex < 4.0 and ex < ey + 0.5, (f["kind"], ex, ey)


def _zigzag(s: np.ndarray) -> np.ndarray:
    """Course (rad) of a road of right-angle turns every 150 m, left then right."""
    k = np.floor(s / 150.0)
    return np.pi / 2 + np.where(k % 2 == 1, np.pi / 2, 0.0)


@pytest.mark.parametrize("case", ["follows", "no_yaw", "straight", "drift"])
def test_yaw_check_says_whether_the_wheels_yaw_follows_the_course(case):
    """Pairs every 20 m: a yaw angle that follows the course (with or without a tyre's drift) is
    shown right once the road turned; wheel speeds that carry no yaw are shown wrong; on a road
    that never turned nothing is shown."""
    chk = YawCheck()
    rng = np.random.default_rng(1)
    for s in np.arange(10.0, 1200.0, 20.0):
        course = float(_zigzag(np.array([s]))[0]) if case != "straight" else 0.3
        course += 0.01 * rng.normal()
        psi = {"follows": course - 1.0, "no_yaw": 0.0, "straight": course + 2.0,
               "drift": course - 0.003 * s}[case]
        chk.add(float(s), course, psi)
    assert chk.follows is {"follows": True, "no_yaw": False, "straight": None, "drift": True}[case]
    if case == "drift":
        assert chk.drift_per_m == pytest.approx(0.003, abs=0.0005)


@pytest.mark.parametrize("yaw", [True, False])
def test_gps_course_noise_on_gentle_bends_does_not_flip_the_verdict(yaw):
    """A road of gentle bends (the course about 0.11 rad rms about a window's line, just above
    ``min_turn_rad``) and the GPS course ±0.04 rad, what 20 m of metre-level fixes give: a yaw angle
    that follows the road is never shown wrong (a right angle's share of the course's rms is about
    0.35 there, where one threshold flipped the verdict); one that carries no yaw is."""
    chk = YawCheck()
    rng = np.random.default_rng(3)
    verdicts = []
    for s in np.arange(10.0, 4000.0, 20.0):
        true = 0.3 + 0.15 * math.sin(2 * math.pi * s / 400.0)
        chk.add(float(s), true + 0.04 * rng.normal(), true - 1.0 if yaw else 0.0)
        verdicts.append(chk.follows)
    if yaw:
        assert False not in verdicts and verdicts[-1] is True
    else:
        assert verdicts[-1] is False and True not in verdicts


def test_a_healthy_car_on_the_open_road_is_never_told_its_yaw_is_wrong(vehicle, caplog):
    """An open-road drive of the second set (seed 202, gentle bends): the rear wheel speeds' yaw is
    right, and the runtime never logs that it does not follow the GPS course (before the check
    had a band where it does not decide, it said so three times on this drive)."""
    sim = simulate_drive(DriveSpec(duration_s=120, seed=202, road_class="C"), vehicle)
    cfg = PipelineConfig()
    pipe = OnboardPipeline(vehicle, cfg)
    with caplog.at_level("INFO", logger="onboard.pipeline"):
        replay_frames(drive_frames(sim), vehicle, cfg, make_tracker(vehicle, cfg), pipeline=pipe)
    assert not [r for r in caplog.records if "does not follow" in r.getMessage()]
    assert pipe.gps.yaw_check.follows is True


def test_a_road_that_turned_more_than_half_a_turn_inside_an_outage_keeps_the_verdict():
    """The road turns left by three quarters of a turn between two pairs (three corners inside a GPS
    outage): the course alone reads that as a quarter turn right.  Unwrapped against the yaw angle's
    turn, ``course − ψ`` stays on its line and the angle still follows; unwrapped against the last
    pair alone it jumped by 2π and the check said the angle was wrong."""
    chk = YawCheck()
    rng = np.random.default_rng(2)
    for s in np.arange(10.0, 1000.0, 20.0):
        true = float(_zigzag(np.array([s]))[0]) + (1.5 * math.pi if s > 500.0 else 0.0)
        if 460.0 < s < 520.0:
            continue                                     # the outage: no pairs
        chk.add(float(s), math.remainder(true + 0.01 * rng.normal(), 2 * math.pi), true - 1.0)
        assert chk.follows is not False, s
    assert chk.follows is True


def test_yaw_check_refuses_thresholds_out_of_order():
    with pytest.raises(ValueError, match="max_share < wrong_share"):
        YawCheck(max_share=0.5, wrong_share=0.4)


def _no_yaw_after_a_left_turn(west_m: float) -> GpsTrack:
    """Wheel speeds equal left and right (no yaw) to 520 m of odometer, and fixes every metre: north
    100 m, a left turn, then ``west_m`` west."""
    hd = HeadingTrack()
    for k in range(1, 5200):
        hd.add(k * 0.1, 0.0, 0.01)
    tr = GpsTrack(heading=hd, heading_lead_m=2.87)
    pts = [(0.0, float(s)) for s in np.arange(0.0, 100.0, 1.0)]
    pts += [(-float(d), 100.0) for d in np.arange(0.0, west_m, 1.0)]
    for j, (e, n) in enumerate(pts):
        tr.add_fix(float(j), LAT0 + n / M_LAT, LON0 + e / M_LON)
    return tr


def test_wheel_speeds_without_yaw_leave_the_bridge_to_the_cubic():
    """Wheel speeds equal left and right (a log that carries no yaw) through a turn before the outage:
    the check shows the angle wrong, and the outage's bridge is the cubic, not a straight path."""
    tr = _no_yaw_after_a_left_turn(150.0)
    # then north-west: an outage over a bend
    assert tr.yaw_check.follows is False
    for j in range(250, 400):
        a = (j - 250) / 200.0                # a 200 m-radius bend to the right
        e, n = -150.0 - 200.0 * math.sin(a), 100.0 + 200.0 * (1 - math.cos(a))
        if not 290 < j < 360:
            tr.add_fix(float(j), LAT0 + n / M_LAT, LON0 + e / M_LON)
    assert tr.position(320.0).method == "bridge"


def test_before_any_turn_the_yaw_bridge_needs_a_close_fit():
    """No turn before the outage, so the check has not decided: a yaw angle that follows the road
    fits the fixes closely and bridges the corner; one that carries no yaw (equal wheel speeds)
    cannot bend the path round a right angle, and the bridge is the cubic."""
    right = corner_track((80.0, 150.0), 2.87)
    assert right.position(120.0).method == "yaw_bridge"      # the fixes after the turn: it decided
    for follows_yaw in (True, False):
        hd = HeadingTrack()
        tr = GpsTrack(heading=hd, heading_lead_m=2.87)
        ss = np.arange(0.0, 260.0, 0.1)
        _, _, d = corner_path(ss - 2.87)
        placed = None
        for k in range(1, len(ss)):
            hd.add(float(ss[k]), (d[k] - d[k - 1]) / 0.01 if follows_yaw else 0.0, 0.01)
            s = float(ss[k])
            if abs(s - round(s)) < 1e-6 and not 80.0 < s < 150.0:
                e, n, _ = corner_path(ss[k:k + 1])
                tr.add_fix(s, LAT0 + n[0] / M_LAT, LON0 + e[0] / M_LON)
            if placed is None and tr.resolvable(120.0):     # as the runtime places a report
                assert tr.yaw_check.follows is None
                placed = tr.position(120.0)
        assert placed is not None
        assert placed.method == ("yaw_bridge" if follows_yaw else "bridge")
        if follows_yaw:
            assert err_m(placed, 120.0) < 0.3


def test_a_position_across_an_outage_waits_for_a_fit_window_of_fixes_after_it():
    """Across an outage the far side's direction is a fit over the fixes after it: the track says
    a position there can be given only once those reach 30 m past the outage (from the first fix
    alone the direction is the chord's); elsewhere one fix after it is enough."""
    tr = GpsTrack()
    for s in np.arange(0.0, 80.0, 1.0):
        tr.add_fix(float(s), LAT0 + s / M_LAT, LON0)
    assert tr.resolvable(70.5) and not tr.resolvable(85.0)
    tr.add_fix(150.0, LAT0 + 150.0 / M_LAT, LON0)
    assert not tr.resolvable(120.0)
    for s in np.arange(151.0, 180.0, 1.0):
        tr.add_fix(float(s), LAT0 + s / M_LAT, LON0)
        assert tr.resolvable(120.0) == (s >= 180.0)
    tr.add_fix(180.0, LAT0 + 180.0 / M_LAT, LON0)
    assert tr.resolvable(120.0) and tr.resolvable(170.5)


def _turn_then_outage(wheels_yaw: bool = True) -> GpsTrack:
    """The corner path with fixes every metre up to 90 m (10 m before the turn) and none after, and
    the yaw angle on to 260 m: the car turns left inside the outage."""
    hd = HeadingTrack()
    ss = np.arange(0.0, 260.0, 0.1)
    _, _, d = corner_path(ss - 2.87)
    tr = GpsTrack(heading=hd, heading_lead_m=2.87)
    for k in range(1, len(ss)):
        hd.add(float(ss[k]), (d[k] - d[k - 1]) / 0.01 if wheels_yaw else 0.0, 0.01)
        s = float(ss[k])
        if abs(s - round(s)) < 1e-6 and s <= 90.0:
            e, n, _ = corner_path(ss[k:k + 1])
            tr.add_fix(s, LAT0 + n[0] / M_LAT, LON0 + e[0] / M_LON)
    return tr


def test_dead_reckoning_after_the_last_fix_follows_the_yaw_angle_round_a_turn():
    """GPS lost 10 m before a left right-angle turn: 100 m on, dead reckoning along the yaw angle is
    on the road after the turn; along the last fixes' heading it would be 70 m off, straight on
    north.  With the wheel speeds' yaw switched off it is that straight line."""
    tr = _turn_then_outage()
    p = tr.position(200.0)
    assert p.method == "yaw_dead_reckoning" and err_m(p, 200.0) < 0.5
    assert abs(p.heading_deg - 270.0) < 2.0                  # heading west after the turn
    straight = GpsTrack()
    for s, e, n in zip(tr._s, tr._e, tr._n):
        straight.add_fix(s, LAT0 + n / M_LAT, LON0 + e / M_LON)
    q = straight.position(200.0)
    assert q.method == "dead_reckoning" and err_m(q, 200.0) > 50.0
    off = GpsTrack(heading=None)
    for s, e, n in zip(tr._s, tr._e, tr._n):
        off.add_fix(s, LAT0 + n / M_LAT, LON0 + e / M_LON)
    assert off.position(200.0).method == "dead_reckoning"


def test_dead_reckoning_does_not_follow_an_angle_shown_wrong():
    """Wheel speeds without yaw after the check showed them wrong (a turn among the fixes): the dead
    reckoning is the straight line along the last fixes."""
    tr = _no_yaw_after_a_left_turn(300.0)
    assert tr.yaw_check.follows is False
    assert tr.position(450.0).method == "dead_reckoning"


def test_dead_reckoning_fits_only_the_fixes_under_an_unbroken_angle():
    """The wheel speeds were lost for a moment 40 m before the last fix: the angle before the break is
    not comparable with the one after, so the fit takes the 40 m after it, and still follows the turn."""
    hd = HeadingTrack()
    ss = np.arange(0.0, 260.0, 0.1)
    _, _, d = corner_path(ss - 2.87)
    tr = GpsTrack(heading=hd, heading_lead_m=2.87)
    for k in range(1, len(ss)):
        s = float(ss[k])
        if 49.95 < s < 50.25:
            hd.gap()
        else:
            hd.add(s, (d[k] - d[k - 1]) / 0.01 + (0.5 if s < 50 else 0.0), 0.01)   # wrong before the break
        if abs(s - round(s)) < 1e-6 and s <= 90.0:
            e, n, _ = corner_path(ss[k:k + 1])
            tr.add_fix(s, LAT0 + n[0] / M_LAT, LON0 + e[0] / M_LON)
    assert 50.0 <= hd.unbroken_from(150.0) <= 50.5
    p = tr.position(200.0)
    assert p.method == "yaw_dead_reckoning" and err_m(p, 200.0) < 0.5


def test_the_yaw_drift_to_dead_reckon_by_is_measured_and_shrunk_by_its_error():
    """A right rear tyre that drifts the angle by 0.002 rad a metre: 4 km of pairs measure the drift to
    a few per cent; from five noisy pairs it is shrunk toward 0 by its standard error."""
    rng = np.random.default_rng(5)
    chk = YawCheck()
    for s in np.arange(10.0, 4000.0, 20.0):
        course = float(_zigzag(np.array([s]))[0]) + 0.04 * rng.normal()
        chk.add(float(s), course, course - 0.3 + 0.002 * s + 0.04 * rng.normal())
    assert chk.drift_estimate() == pytest.approx(-0.002, rel=0.05)   # course − ψ falls 0.002 a metre
    few = YawCheck()
    for s in np.arange(10.0, 110.0, 20.0):
        course = 0.3 + 0.2 * rng.normal()
        few.add(float(s), course, course - 0.002 * s + 0.04 * rng.normal())
    assert abs(few.drift_estimate()) < abs(few.recent_drift_per_m)
    assert YawCheck().drift_estimate() == 0.0


def test_a_town_drive_with_a_long_outage_bridges_or_dead_reckons_its_reports_along_the_yaw(vehicle):
    """A town drive with GPS lost for 45 s (about 460 m, longer than the Hermite curve spans).  With
    ``gps_wait_s`` 15 s the reports inside it go out dead-reckoned: along the yaw angle within 15 m
    (1.8 m at the first, 12.8 m at the last, 45 s into the outage), where the straight line along the
    last fixes (the same drive without the yaw bridge) leaves the road by up to 120 m.  With the
    default wait (60 s) they wait for the fixes after the outage and the yaw bridge spans it: every
    one within 4 m.  The same reports at the same times in all three runs."""
    spec = DriveSpec(duration_s=120, seed=103, road_class="B", gps_outages=1, gps_outage_s=(45.0, 45.0),
                     urban=UrbanSpec())
    sim = simulate_drive(spec, vehicle)
    frames = drive_frames(sim)
    truth = [f for f in sim.truth_features if f["anomaly"] and f["time"] is not None]
    runs = {}
    for name, yb, wait in (("reckon", True, 15.0), ("straight", False, 15.0), ("default", True, None)):
        cfg = PipelineConfig()
        rt = dataclasses.replace(cfg.runtime, yaw_bridge=yb)
        if wait is not None:
            rt = dataclasses.replace(rt, gps_wait_s=wait)
        cfg = dataclasses.replace(cfg, runtime=rt)
        runs[name] = replay_frames(frames, vehicle, cfg, make_tracker(vehicle, cfg))
    a, b, c = runs["reckon"], runs["straight"], runs["default"]
    for run in (a, b, c):       # a report after the outage goes out before those waiting inside it
        run.reports.sort(key=lambda r: r.time)
    assert [(r.time, r.label) for r in a.reports] == [(r.time, r.label) for r in b.reports] \
        == [(r.time, r.label) for r in c.reports]
    inside = [k for k, x in enumerate(a.reports) if x.position_method == "yaw_dead_reckoning"]
    assert inside and all(b.reports[k].position_method == "dead_reckoning" for k in inside)
    assert a.pipeline.dead_reckoned == len(inside) and c.pipeline.dead_reckoned == 0
    assert all(c.reports[k].position_method == "yaw_bridge" for k in inside)

    def off(r) -> float:
        f = min(truth, key=lambda f: abs(f["time"] - r.time))
        return dist_m(f["lat"], f["lon"], r.lat, r.lon)
    ea, eb, ec = ([off(run.reports[k]) for k in inside] for run in (a, b, c))
    assert max(ea) < 15.0 and max(ea) < max(eb) / 4 and sum(ea) < sum(eb), (ea, eb)
    assert max(ec) < 4.0, ec


def test_bad_outage_and_track_settings_are_refused():
    """An outage length that is not (min, max) seconds with 0 < min <= max, a yaw bridge shorter than
    the cubic's, a verdict window longer than the drift's: each a clear error, not a silent default."""
    with pytest.raises(ValueError, match="gps_outage_s"):
        DriveSpec(gps_outage_s=(0.0, 5.0))
    with pytest.raises(ValueError, match="max_yaw_bridge_m"):
        GpsTrack(max_bridge_m=500.0, max_yaw_bridge_m=400.0)
    with pytest.raises(ValueError, match="drift_window"):
        YawCheck(window=300)
    from benchmarks.outage_drives import outage_range
    assert outage_range("30,60") == (30.0, 60.0)
    for bad in ("60,30", "x", "1,2", "30"):
        with pytest.raises(argparse.ArgumentTypeError):
            outage_range(bad)
