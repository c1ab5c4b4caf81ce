"""Scoring against simulator ground truth: matching, and what each false report is put down to."""
from __future__ import annotations

import math

from replay.sim.scoring import EARTH_R, fmt, merge, score

LAT0, LON0 = 42.3, -83.2


def at(east_m: float) -> tuple[float, float]:
    """A point ``east_m`` east of the origin."""
    return LAT0, LON0 + math.degrees(east_m / (EARTH_R * math.cos(math.radians(LAT0))))


def feature(kind: str, east_m: float, anomaly: bool) -> dict:
    lat, lon = at(east_m)
    return {"kind": kind, "anomaly": anomaly, "time": 1.0, "lat": lat, "lon": lon, "speed_mps": 15.0}


def report(east_m: float, label: str = "small_pothole_left") -> dict:
    lat, lon = at(east_m)
    return {"lat": lat, "lon": lon, "label": label}


def test_false_reports_are_put_down_to_the_nearest_feature_or_the_road():
    truth = [feature("small_pothole_left", 100.0, True), feature("manhole", 200.0, False),
             feature("rough_patch", 300.0, False)]
    reps = [report(101.0), report(104.0),        # the pothole, and a duplicate of it 4 m on
            report(199.0), report(209.0),        # a manhole mistaken, at 1 m and at 9 m
            report(500.0)]                       # nothing within 12 m: the road itself
    sc = score(truth, reps)
    assert (sc["tp"], sc["fp"], sc["n_true"], sc["correct"]) == (1, 4, 1, 1)
    assert sc["false_near"] == {"small_pothole_left": 1, "manhole": 2, "road": 1}
    assert sum(sc["false_near"].values()) == sc["fp"]
    # a tighter attribution radius sends the 9 m one to the road
    assert score(truth, reps, attribute_m=5.0)["false_near"] == {"small_pothole_left": 1, "manhole": 1, "road": 2}
    both = merge(sc, score(truth, [report(300.5)]))
    assert both["fp"] == 5 and both["false_near"]["rough_patch"] == 1 and both["false_near"]["manhole"] == 2
    assert "false reports near: manhole=2" in fmt("x", both)
    assert "false reports near" not in fmt("x", score(truth, [report(100.0)]))


def test_reports_placed_across_a_gps_outage_are_counted_with_those_that_match_nothing():
    truth = [feature("small_pothole_left", 100.0, True), feature("speed_bump", 300.0, True)]
    reps = [dict(report(101.0), position_method="bridge"),              # bridged, found
            dict(report(312.0, "speed_bump"), position_method="bridge", time=1.5),  # bridged 12 m off: a miss and a false report
            dict(report(500.0), position_method="fit")]
    sc = score(truth, reps)
    assert (sc["tp"], sc["fp"], sc["bridged"]) == (1, 2, [2, 1])
    # the misplaced one: the bump it was, 12 m off, found 0.5 s after the front axle met it
    assert sc["bridged_off"] == [(12.0, "speed_bump", -0.5)]
    both = merge(sc, score(truth, [dict(report(300.0, "speed_bump"), position_method="bridge")]))
    assert both["bridged"] == [3, 1]
    assert "placed across a GPS outage: 3 reports, 1 of them matching nothing (nearest anomaly: speed_bump 12 m, -0.50 s)" \
        in fmt("x", both)
    assert "GPS outage" not in fmt("x", score(truth, [report(100.0)]))


def test_reports_dead_reckoned_after_the_last_fix_are_counted_apart_from_the_bridged():
    truth = [feature("small_pothole_left", 100.0, True), feature("speed_bump", 300.0, True)]
    reps = [dict(report(102.0), position_method="yaw_dead_reckoning"),   # found
            dict(report(330.0, "speed_bump"), position_method="dead_reckoning"),   # 30 m off
            dict(report(300.0, "speed_bump"), position_method="bridge")]
    sc = score(truth, reps)
    assert (sc["tp"], sc["fp"], sc["bridged"], sc["reckoned"]) == (2, 1, [1, 0], [2, 1])
    both = merge(sc, score(truth, [dict(report(100.0), position_method="dead_reckoning")]))
    assert both["reckoned"] == [3, 1]
    assert "dead-reckoned after the last fix: 3 reports, 1 of them matching nothing" in fmt("x", both)
    assert "dead-reckoned" not in fmt("x", score(truth, [report(100.0)]))


def test_false_reports_the_map_helped_make_carry_their_cluster():
    truth = [feature("small_pothole_left", 100.0, True), feature("manhole", 200.0, False)]
    reps = [dict(report(101.0), known_cluster="c-1"),     # found with the map's help: not false
            dict(report(105.0), known_cluster="c-1"),     # its second report, at the same cluster
            dict(report(200.0), known_cluster="c-9"),     # a manhole the map holds
            report(400.0)]                                # false, without the map's help
    sc = score(truth, reps)
    assert (sc["tp"], sc["fp"]) == (1, 3)
    assert sorted(sc["false_assisted"]) == ["c-1", "c-9"]
    assert merge(sc, score(truth, [dict(report(300.0), known_cluster="c-5")]))["false_assisted"] == ["c-1", "c-9", "c-5"]
    assert score(truth, [report(100.0)])["false_assisted"] == []
