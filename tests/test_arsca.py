"""ARSCA (thesis chapter 4): the update equations, lazy decay, the §4.4 reproduction, the two
city-scale failure modes of the faithful algorithm and their fixes, and the CLI."""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
from scipy.stats import chi2

from gateway.cluster_cli import run_cluster
from gateway.clustering.arsca import Arsca, ArscaConfig
from onboard.errors import ConfigError
from replay.sim.report_streams import T0, DAY, _offset, _report, city_stream, thesis_4_4


def test_bound_is_chi2_and_table_4_2_defaults():
    cfg = ArscaConfig()
    assert cfg.bound == pytest.approx(chi2.ppf(1 - 0.0027, 2)) and cfg.bound == pytest.approx(11.83, abs=0.01)
    assert (cfg.alpha, cfg.lam, cfg.h_o, cfg.h_m, cfg.T_o, cfg.gamma) == (2.0, 0.2, 80.0, 50.0, 5, 1e8)
    with pytest.raises(ConfigError, match="h_o > h_m"):
        ArscaConfig(h_o=40, h_m=50)


@pytest.mark.parametrize("mode", ["faithful", "robust"])
def test_woodbury_update_is_the_exact_inverse(mode):
    """(4.13)–(4.14): Σ⁻¹ recursion equals the inverse of the covariance recursion it implements."""
    cfg = ArscaConfig(mode=mode, min_sigma_m=1e-6)
    a = Arsca(cfg)
    rng = np.random.default_rng(0)
    pts = np.array([-83.7, 42.29]) + rng.normal(0, 3e-5, (40, 2))
    cid = a.add(1, *pts[0])
    S = np.linalg.inv(np.array([[a.clusters[cid].Si[0], a.clusters[cid].Si[1]],
                                [a.clusters[cid].Si[1], a.clusters[cid].Si[2]]]))
    v = pts[0].copy(); w = 1.0
    for p in pts[1:]:
        assert a.add(1, *p) == cid
        d = p - v
        S = w / (w + 1) * S + (w / (w + 1) ** 2 if mode == "robust" else 1 / (w + 1)) * np.outer(d, d)
        v = (w * v + p) / (w + 1); w += 1
    c = a.clusters[cid]
    Si = np.array([[c.Si[0], c.Si[1]], [c.Si[1], c.Si[2]]])
    assert np.allclose(Si @ S, np.eye(2), atol=1e-8)
    assert np.allclose(c.v, v) and c.w == pytest.approx(w)


def _daily(mode):
    cfg = ArscaConfig(mode=mode)
    reps, _, _ = thesis_4_4(3)
    return cfg, reps


@pytest.mark.parametrize("mode", ["faithful", "robust"])
def test_lazy_decay_equals_daily_maintenance(mode):
    """Catching clusters up when they are read gives exactly what a sweep of every cluster every day gives."""
    cfg = ArscaConfig(mode=mode)
    lazy, eager = Arsca(cfg), Arsca(cfg)
    rng = np.random.default_rng(1)
    sites = [(-83.7 + 0.001 * k, 42.29) for k in range(6)]
    for day in range(1, 40):
        for k, (lo, la) in enumerate(sites):
            n = {0: 30, 1: 12, 2: 3}.get(k, 1) if day < 8 + 4 * k else (2 if day == 20 + k else 0)
            for _ in range(n):
                lon, lat = lo + rng.normal(0, 2e-5), la + rng.normal(0, 2e-5)
                lazy.add(day, lon, lat); eager.add(day, lon, lat)
        lazy.end_of_day(day)
        eager.end_of_day(day)
        eager.sweep()
        for c in eager.clusters.values():
            assert c.day == day
        if day % 7 == 0 or day == 39:
            a = {c.cid: (round(c.w, 9), c.kind) for c in lazy.snapshot()}
            b = {c.cid: (round(c.w, 9), c.kind) for c in eager.snapshot()}
            assert a == b and (lazy.stats.pruned, lazy.stats.demoted) == (eager.stats.pruned, eager.stats.demoted)


def test_lazy_read_costs_nothing_until_read():
    a = Arsca(ArscaConfig())
    for _ in range(100):
        a.add(1, -83.7, 42.29)
    c = next(iter(a.clusters.values()))
    a.end_of_day(1)            # the first maintenance merges what was touched that day
    for day in range(2, 32):   # then thirty maintenance days pass without touching the cluster
        a.end_of_day(day)
    assert c.day == 1          # nothing was spent on it
    w = c.w
    snap = a.snapshot()        # reading it applies the 30 days exactly
    assert snap == [] or (snap[0].day == 31 and snap[0].w == pytest.approx(w * 2 ** (-0.2 * 30)))


def _days(run_dir, day):
    fc = json.loads((run_dir / f"day-{day}.geojson").read_text())
    return [f["properties"] for f in fc["features"]], fc


def test_thesis_4_4_reproduction(tmp_path):
    """Faithful mode: the outcomes the thesis states for days 1, 5, 10 and 15."""
    reps, anomalies, false_alarms = thesis_4_4(0)
    run = run_cluster([json.dumps(r) for r in reps], ArscaConfig(mode="faithful"), tmp_path)
    by_day = {d: _days(tmp_path, d)[0] for d in (1, 5, 10, 15)}
    # day 1: no cluster above h_o, all outliers; 1–3 and 6–8 form one cluster each (9 anomalies, 5 clusters)
    assert len(by_day[1]) == 5 and all(p["kind"] == "outlier" for p in by_day[1])
    # day 5: the clusters of 1–3 and 6–8 are main; four outliers from the false alarms
    main5 = [p for p in by_day[5] if p["kind"] == "main"]
    assert len(main5) == 2 and all(p["report_count"] > 150 for p in main5)
    assert sum(p["report_count"] == 1 for p in by_day[5]) == 4
    # day 10: the false-alarm outliers are pruned (T_o = 5); 6–8 (repaired) still main, its weight decaying
    assert not any(p["report_count"] == 1 for p in by_day[10])
    g68_5 = min(main5, key=lambda p: p["report_count"])
    g68_10 = [p for p in by_day[10] if p["report_count"] == g68_5["report_count"]]
    assert g68_10 and g68_10[0]["kind"] == "main" and g68_10[0]["weight"] < g68_5["weight"]
    # day 15: its weight is below h_m = 50: relabelled outlier and kept in the buffer
    g68_15 = [p for p in by_day[15] if p["report_count"] == g68_5["report_count"]]
    assert g68_15 and g68_15[0]["kind"] == "outlier" and g68_15[0]["weight"] < 50
    assert run.summary()["mode"] == "faithful"


def test_snapshot_format_follows_the_contract(tmp_path):
    reps, _, _ = thesis_4_4(1)
    run_cluster([json.dumps(r) for r in reps], ArscaConfig(), tmp_path)
    props, fc = _days(tmp_path, 5)
    f = fc["features"][0]
    assert fc["type"] == "FeatureCollection" and f["type"] == "Feature" and f["geometry"]["type"] == "Point"
    lon, lat = f["geometry"]["coordinates"]
    assert -84 < lon < -83 and 42 < lat < 43
    p = f["properties"]
    contract = {"cluster_id", "kind", "weight", "created", "label", "cov_deg2", "report_count"}
    assert set(p) - contract == {"assisted_count"} and contract <= set(p)   # GeoJSON properties may hold more
    assert p["assisted_count"] == 0                                         # no report here carries known_cluster
    assert p["cluster_id"].startswith("c-") and p["kind"] in ("main", "outlier")
    cov = np.array(p["cov_deg2"])
    assert cov.shape == (2, 2) and np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0)
    assert p["created"] >= T0 and (p["created"] - T0) % DAY == 0


def _stray_then_busy():
    """One busy anomaly; a stray report 9 m away arrives first on day 2 and opens a wide cluster."""
    lat0, lon0 = 42.3, -71.06
    reps, k = [], 0
    rng = np.random.default_rng(5)
    for day in range(1, 11):
        if day == 2:
            lo, la = _offset(lat0, lon0, 9.0, 0.0)
            reps.append(_report(k, T0 + (day - 1) * DAY + 10, la, lo, "speed_bump")); k += 1
        for j in range(120):
            e, n = rng.normal(0, 3.0, 2)
            lo, la = _offset(lat0, lon0, e, n)
            reps.append(_report(k, T0 + (day - 1) * DAY + 100 + j * 300, la, lo, "speed_bump")); k += 1
    return reps


def test_failure_1_stray_report_splits_a_busy_anomaly_and_the_fix(tmp_path):
    reps = _stray_then_busy()
    faithful = run_cluster([json.dumps(r) for r in reps], ArscaConfig(mode="faithful"))
    robust = run_cluster([json.dumps(r) for r in reps], ArscaConfig())
    n_main = lambda run: sum(c.kind == "m" for c in run.arsca.snapshot())
    assert n_main(faithful) >= 2          # the printed algorithm: one anomaly, several main clusters
    assert n_main(robust) == 1


def _slow_anomaly():
    """A real anomaly reported 12 times a day: it needs more than T_o days to reach h_o."""
    lat0, lon0 = 42.35, -71.07
    rng = np.random.default_rng(9)
    reps, k = [], 0
    for day in range(1, 25):
        for j in range(12):
            e, n = rng.normal(0, 3.0, 2)
            lo, la = _offset(lat0, lon0, e, n)
            reps.append(_report(k, T0 + (day - 1) * DAY + 1000 + j * 3000, la, lo, "large_pothole_left")); k += 1
    return reps


def test_failure_2_pruning_by_age_restarts_slow_anomalies_and_the_fix():
    reps = _slow_anomaly()
    faithful = run_cluster([json.dumps(r) for r in reps], ArscaConfig(mode="faithful"))
    robust = run_cluster([json.dumps(r) for r in reps], ArscaConfig())
    assert faithful.arsca.stats.pruned >= 2 and not any(c.kind == "m" for c in faithful.arsca.snapshot())
    assert [c.kind for c in robust.arsca.snapshot()] == ["m"]


def test_repaired_busy_anomaly_is_retired_within_10_days():
    lat0, lon0 = 42.36, -71.05
    rng = np.random.default_rng(2)
    reps, k = [], 0
    for day in range(1, 31):
        if day <= 12:
            for j in range(150):
                e, n = rng.normal(0, 3, 2)
                lo, la = _offset(lat0, lon0, e, n)
                reps.append(_report(k, T0 + (day - 1) * DAY + 100 + j * 500, la, lo, "speed_bump")); k += 1
        else:   # keep the map's clock running with a report elsewhere
            lo, la = _offset(lat0, lon0, 3000, 3000)
            reps.append(_report(k, T0 + (day - 1) * DAY + 100, la, lo, "road_joint")); k += 1
    import tempfile
    from pathlib import Path
    d = Path(tempfile.mkdtemp())
    run_cluster([json.dumps(r) for r in reps], ArscaConfig(), d)
    props, _ = _days(d, 22)        # repaired after day 12: more than 10 days later nothing is main there
    assert not any(p["kind"] == "main" and p["report_count"] > 100 for p in props)
    faithful_dir = Path(tempfile.mkdtemp())
    run_cluster([json.dumps(r) for r in reps], ArscaConfig(mode="faithful"), faithful_dir)
    fprops, _ = _days(faithful_dir, 22)
    assert any(p["kind"] == "main" and p["report_count"] > 100 for p in fprops)   # decay alone is too slow


def test_city_stream_recall_precision_localisation():
    reps, anomalies = city_stream(n_anomalies=150, days=20, seed=4)
    run = run_cluster([json.dumps(r) for r in reps], ArscaConfig())
    last = 20
    present = [a for a in anomalies if a.first_day <= last - 3 and a.last_day >= last]
    gone = [a for a in anomalies if a.last_day < last - 10]
    main = [c for c in run.arsca.snapshot() if c.kind == "m"]
    from replay.sim.scoring import dist_m
    def near(c, a, r=10.0):
        return dist_m(a.lat, a.lon, c.v[1], c.v[0]) < r
    found = [a for a in present if any(near(c, a) for c in main)]
    true_main = [c for c in main if any(near(c, a) for a in anomalies if a.last_day >= last - 10)]
    assert len(found) / len(present) >= 0.95
    assert len(true_main) / len(main) >= 0.95
    assert not any(near(c, a) for c in main for a in gone)
    errs = [min(dist_m(a.lat, a.lon, c.v[1], c.v[0]) for c in main) for a in found]
    assert np.median(errs) <= 2.0


def test_cli_refuses_bad_lines_counts_duplicates_and_writes_snapshots(tmp_path):
    reps, _, _ = thesis_4_4(2)
    lines = [json.dumps(r) for r in reps[:400]]
    lines.insert(5, "{not json")
    lines.insert(9, json.dumps({**reps[0], "lat": 123.0}))
    lines.insert(12, json.dumps({**reps[0], "label": "crater", "report_id": "x"}))
    lines.append(lines[20])                       # a duplicate report_id
    f = tmp_path / "r.jsonl"
    f.write_text("\n".join(lines) + "\n")
    out = tmp_path / "c.geojson"
    cp = subprocess.run([sys.executable, "-m", "onboard.cli", "gateway", "cluster", str(f), "--out", str(out),
                         "--snapshot-dir", str(tmp_path / "snaps"), "--plot", str(tmp_path / "map.png")],
                        capture_output=True, text=True, timeout=120)
    assert cp.returncode == 0, cp.stderr
    s = json.loads(cp.stdout)
    assert s["refused"] == 3 and s["duplicates"] == 1 and s["reports"] == 400
    assert "line 6: refused: not JSON" in cp.stderr and "lat 123.0 out of range" in cp.stderr
    assert "unknown label 'crater'" in cp.stderr
    days = sorted(p.name for p in (tmp_path / "snaps").iterdir())
    assert days[0] == "day-1.geojson" and len(days) == s["days"]
    assert json.loads(out.read_text())["type"] == "FeatureCollection"
    assert (tmp_path / "map.png").stat().st_size > 5000


def test_cli_bad_config_is_refused(tmp_path):
    f = tmp_path / "r.jsonl"
    f.write_text("")
    cfg = tmp_path / "a.toml"
    cfg.write_text("[arsca]\nh_oo = 3\n")
    cp = subprocess.run([sys.executable, "-m", "onboard.cli", "gateway", "cluster", str(f), "--out",
                         str(tmp_path / "o.geojson"), "--config", str(cfg)], capture_output=True, text=True)
    assert cp.returncode == 2 and "arsca.h_oo: unknown key" in cp.stderr


def test_per_road_thresholds_by_aadt(tmp_path):
    """§4.3.4: on a busy road an anomaly needs more reports to become main than on a quiet one."""
    from gateway.clustering.arsca import aadt_thresholds
    quiet, busy = (42.30, -71.10), (42.30, -71.00)
    rng = np.random.default_rng(4)
    reps, k = [], 0
    for day in range(1, 8):
        for site in (quiet, busy):
            for j in range(15):
                e, n = rng.normal(0, 3.0, 2)
                lo, la = _offset(site[0], site[1], e, n)
                reps.append(_report(k, T0 + (day - 1) * DAY + 100 + j * 1000 + (site == busy), la, lo, "speed_bump")); k += 1
    pts = [(quiet[1], quiet[0], 2_500.0), (busy[1], busy[0], 40_000.0)]
    cfg = ArscaConfig(mode="faithful")
    run = run_cluster([json.dumps(r) for r in sorted(reps, key=lambda r: r["time"])], cfg,
                      thresholds=aadt_thresholds(pts, cfg))
    by_site = {}
    for c in run.arsca.snapshot():
        site = "quiet" if abs(c.v[0] - quiet[1]) < 0.01 else "busy"
        by_site[site] = (c.kind, c.h_o)
    assert by_site["quiet"] == ("m", pytest.approx(20.0)) and by_site["busy"] == ("o", pytest.approx(320.0))
    plain = run_cluster([json.dumps(r) for r in sorted(reps, key=lambda r: r["time"])], cfg)
    assert all(c.kind == "o" for c in plain.arsca.snapshot())       # with Table 4.2's h_o neither is main
    # the CLI takes the AADT points from a CSV
    f = tmp_path / "r.jsonl"
    f.write_text("\n".join(json.dumps(r) for r in sorted(reps, key=lambda r: r["time"])) + "\n")
    a = tmp_path / "aadt.csv"
    a.write_text("lon,lat,aadt\n" + "\n".join(f"{x},{y},{z}" for x, y, z in pts) + "\n")
    cp = subprocess.run([sys.executable, "-m", "onboard.cli", "gateway", "cluster", str(f), "--out",
                         str(tmp_path / "o.geojson"), "--thesis", "--aadt", str(a)], capture_output=True, text=True)
    assert cp.returncode == 0, cp.stderr
    assert json.loads(cp.stdout)["main_clusters"] == 1


# ------------------------------------------------------------------ reports the map helped make
def _spot_stream(own_days, assisted_days, own_per_day=6, assisted_per_day=6, seed=7, last_day=30):
    """One spot (a sunk manhole, say): own reports on ``own_days``, reports the map helped make
    (``known_cluster`` set) on ``assisted_days``, and one far report a day to keep the map's clock."""
    lat0, lon0 = 42.35, -71.06
    rng = np.random.default_rng(seed)
    reps, k = [], 0
    for day in range(1, last_day + 1):
        t = T0 + (day - 1) * DAY
        n_own = own_per_day if day in own_days else 0
        n_ass = assisted_per_day if day in assisted_days else 0
        for j in range(n_own + n_ass):
            e, n = rng.normal(0, 2.5, 2)
            lo, la = _offset(lat0, lon0, e, n)
            r = _report(k, t + 1000 + 600 * j, la, lo, "small_pothole_left"); k += 1
            if j >= n_own:
                r["known_cluster"] = "c-000001"
            reps.append(r)
        lo, la = _offset(lat0, lon0, 4000 + 300 * day, 4000)
        reps.append(_report(k, t + 50, la, lo, "road_joint")); k += 1
    return reps, (lat0, lon0)


def _main_at(run, lat0, lon0, r=10.0):
    from replay.sim.scoring import dist_m
    return [c for c in run.arsca.snapshot() if c.kind == "m" and dist_m(lat0, lon0, c.v[1], c.v[0]) < r]


def test_a_cluster_the_map_alone_keeps_reporting_is_demoted_and_pruned(tmp_path):
    """Rule 5: cars that know the map report a spot they would not have reported alone. Those reports do
    not hold off the silence demotion, so a cluster only the map keeps alive leaves the map as if the map
    did not exist; counted as independent reports, they keep it main for ever (the feedback loop)."""
    own, assisted = range(1, 4), range(4, 31)
    reps, (lat0, lon0) = _spot_stream(own, assisted)
    run = run_cluster([json.dumps(r) for r in reps], ArscaConfig(), tmp_path)
    props, _ = _days(tmp_path, 3)
    spot = [p for p in props if p["kind"] == "main" and p["report_count"] >= 18]
    assert len(spot) == 1 and spot[0]["assisted_count"] == 0          # main after 3 days of own reports
    assert not _main_at(run, lat0, lon0)                              # gone by day 30
    assert run.arsca.stats.assisted == 6 * 27 and run.arsca.stats.demoted >= 1
    props20, _ = _days(tmp_path, 12)
    assert not any(p["kind"] == "main" and p["report_count"] >= 18 for p in props20)
    # the same stream with the field stripped: every report counts, and the spot stays main
    plain = [{k: v for k, v in r.items() if k != "known_cluster"} for r in reps]
    run_plain = run_cluster([json.dumps(r) for r in plain], ArscaConfig())
    assert len(_main_at(run_plain, lat0, lon0)) == 1 and run_plain.arsca.stats.assisted == 0


def test_reports_the_map_helped_make_refine_a_cluster_that_cars_still_find_alone():
    """A real anomaly keeps its own reports coming: it stays main, every report is counted, the
    assisted ones at half weight, and its position uses them all."""
    reps, (lat0, lon0) = _spot_stream(range(1, 31), range(4, 31), own_per_day=3, assisted_per_day=2)
    run = run_cluster([json.dumps(r) for r in reps], ArscaConfig())
    (c,) = _main_at(run, lat0, lon0)
    assert c.count == 3 * 30 + 2 * 27 and c.assisted == 2 * 27
    from gateway.cluster_cli import cluster_feature
    p = cluster_feature(run.arsca, c, 0.0)["properties"]
    assert p["report_count"] == c.count and p["assisted_count"] == 54
    from replay.sim.scoring import dist_m
    assert dist_m(lat0, lon0, c.v[1], c.v[0]) < 1.5


def test_reports_the_map_helped_make_never_promote_a_cluster_alone(tmp_path):
    """Assisted reports are not evidence: at a spot with no main cluster (a stale map in the car) they
    make an outlier that is pruned, where as many own reports would make a main cluster."""
    reps, (lat0, lon0) = _spot_stream(own_days=(), assisted_days=range(1, 6), assisted_per_day=8)
    (tmp_path / "a").mkdir(); (tmp_path / "b").mkdir()
    run = run_cluster([json.dumps(r) for r in reps], ArscaConfig(), tmp_path / "a")
    for day in (2, 5):
        assert not any(p["kind"] == "main" and p["report_count"] >= 8 for p in _days(tmp_path / "a", day)[0])
    assert not _main_at(run, lat0, lon0) and run.arsca.stats.pruned >= 1
    plain = [{k: v for k, v in r.items() if k != "known_cluster"} for r in reps]
    run_cluster([json.dumps(r) for r in plain], ArscaConfig(), tmp_path / "b")
    assert any(p["kind"] == "main" and p["report_count"] >= 16 for p in _days(tmp_path / "b", 2)[0])
    # nor by weight: 200 of them in a day weigh 100 > h_o = 80 (Table 4.2), and it stays an outlier
    a = Arsca(ArscaConfig())
    rng = np.random.default_rng(11)
    for _ in range(200):
        e, n = rng.normal(0, 1.0, 2)
        a.add(1, *_offset(lat0, lon0, e, n), "small_pothole_left", assisted=True)
    (c,) = a.clusters.values()
    assert c.count == c.assisted == 200 and c.w == pytest.approx(100.0) and c.kind == "o"
    a.add(1, *_offset(lat0, lon0, 0.0, 0.0), "small_pothole_left")     # one own report: that may promote it
    assert c.kind == "m"


def test_assisted_report_update_is_the_exact_weighted_covariance():
    """With reports of weight r (1, or ``assisted_weight``) the Σ⁻¹ recursion is the inverse of the
    exact weighted covariance, v the weighted mean and w the summed weight."""
    cfg = ArscaConfig(min_sigma_m=1e-6, assisted_weight=0.3, p=1e-9)     # every point joins the one cluster
    a = Arsca(cfg)
    pts = np.array([-83.7, 42.29]) + np.random.default_rng(0).normal(0, 3e-5, (40, 2))
    flags = np.random.default_rng(3).random(40) < 0.4
    flags[0] = False
    cid = a.add(1, *pts[0])
    S = np.linalg.inv(np.array([[a.clusters[cid].Si[0], a.clusters[cid].Si[1]],
                                [a.clusters[cid].Si[1], a.clusters[cid].Si[2]]]))
    v, w = pts[0].copy(), 1.0
    for p, f in zip(pts[1:], flags[1:]):
        assert a.add(1, *p, assisted=bool(f)) == cid
        r = 0.3 if f else 1.0
        d = p - v
        S = w / (w + r) * S + w * r / (w + r) ** 2 * np.outer(d, d)
        v = (w * v + r * p) / (w + r); w += r
    c = a.clusters[cid]
    Si = np.array([[c.Si[0], c.Si[1]], [c.Si[1], c.Si[2]]])
    assert np.allclose(Si @ S, np.eye(2), atol=1e-8)
    assert np.allclose(c.v, v) and c.w == pytest.approx(w) and c.assisted == int(flags.sum())


def test_faithful_mode_counts_every_report_alike():
    a = Arsca(ArscaConfig(mode="faithful"))
    cid = a.add(1, -83.7, 42.29)
    a.add(1, -83.70001, 42.29001, assisted=True)
    c = a.clusters[cid]
    assert c.w == 2.0 and c.assisted == 0 and a.stats.assisted == 0


def test_assisted_weight_must_be_a_weight(tmp_path):
    with pytest.raises(ConfigError, match="assisted_weight"):
        ArscaConfig(assisted_weight=0.0)
    with pytest.raises(ConfigError, match="assisted_weight"):
        ArscaConfig(assisted_weight=1.5)
