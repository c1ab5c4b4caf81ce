"""Scoring detections against simulator ground truth (benchmarks, demo, tests). Pure."""
from __future__ import annotations

import math
from collections import Counter, defaultdict

import numpy as np
from scipy.stats import binomtest

EARTH_R = 6_378_137.0


def dist_m(lat1, lon1, lat2, lon2) -> float:
    dn = math.radians(lat2 - lat1) * EARTH_R
    de = math.radians(lon2 - lon1) * EARTH_R * math.cos(math.radians(lat1))
    return math.hypot(dn, de)


def score(truth: list[dict], reports: list[dict], match_m: float = 8.0, attribute_m: float = 12.0) -> dict:
    """Greedy nearest matching of reports to true anomalies by position.

    Each false report is put down to the road feature nearest to it within ``attribute_m``
    (a confounder such as ``manhole``, or an anomaly already matched: a duplicate) or to
    ``road`` (the random roughness) in ``false_near``: what the detector mistakes, by kind.
    ``bridged``: the reports placed across a GPS outage (``position_method`` "bridge" or "yaw_bridge") and how
    many of them matched nothing: a report found at the right time but placed too far off counts
    as a miss and a false report; ``bridged_off`` says, for each of those, how far the nearest true
    anomaly lies, of what kind, and its time less the report's (s). ``reckoned``: the same count for
    the reports dead-reckoned after the last fix (``position_method`` "dead_reckoning" or
    "yaw_dead_reckoning": a longer outage than the report's wait for fixes). ``false_assisted``: the ``known_cluster`` of each false report the
    cloud's map helped make (the map's cluster that lowered its threshold).
    """
    anomalies = [f for f in truth if f["anomaly"] and f["time"] is not None]
    used = set()
    tp = 0; correct = 0; errs = []
    per_class: defaultdict[str, list[int]] = defaultdict(lambda: [0, 0])
    matched: list[tuple[str, float, bool]] = []      # (kind, speed at the anomaly, found)
    for f in anomalies:
        per_class[f["kind"]][1] += 1
        best, bd = None, match_m
        for i, r in enumerate(reports):
            if i in used:
                continue
            d = dist_m(f["lat"], f["lon"], r["lat"], r["lon"])
            if d < bd:
                best, bd = i, d
        matched.append((f["kind"], float(f.get("speed_mps", math.nan)), best is not None))
        if best is not None:
            used.add(best)
            tp += 1
            per_class[f["kind"]][0] += 1
            errs.append(bd)
            correct += reports[best]["label"] == f["kind"]
    fp = len(reports) - len(used)
    located = [f for f in truth if f.get("lat") is not None and f.get("lon") is not None]
    false_near: Counter = Counter()
    false_assisted: list[str] = []
    for i, r in enumerate(reports):
        if i in used:
            continue
        if r.get("known_cluster") is not None:
            false_assisted.append(str(r["known_cluster"]))
        near = min(((dist_m(f["lat"], f["lon"], r["lat"], r["lon"]), f["kind"]) for f in located),
                   default=(math.inf, "road"))
        false_near[near[1] if near[0] <= attribute_m else "road"] += 1
    bridged = [i for i, r in enumerate(reports) if r.get("position_method") in ("bridge", "yaw_bridge")]
    bridged_off = []
    for i in bridged:
        if i in used or not anomalies:
            continue
        r = reports[i]
        d, f = min(((dist_m(f["lat"], f["lon"], r["lat"], r["lon"]), f) for f in anomalies), key=lambda x: x[0])
        bridged_off.append((round(d, 1), f["kind"], round(float(f["time"]) - float(r["time"]), 2))
                           if "time" in r else (round(d, 1), f["kind"], math.nan))
    reckoned = [i for i, r in enumerate(reports) if r.get("position_method") in ("dead_reckoning", "yaw_dead_reckoning")]
    return {"tp": tp, "fp": fp, "n_true": len(anomalies), "correct": correct, "errs": errs, "per_class": per_class,
            "matched": matched, "false_near": false_near, "false_assisted": false_assisted,
            "bridged": [len(bridged), sum(i not in used for i in bridged)], "bridged_off": bridged_off,
            "reckoned": [len(reckoned), sum(i not in used for i in reckoned)]}


def merge(a: dict, b: dict) -> dict:
    if not a:
        return b
    out = {k: a[k] + b[k] for k in ("tp", "fp", "n_true", "correct", "errs", "matched")}
    pc: defaultdict[str, list[int]] = defaultdict(lambda: [0, 0])
    for src in (a["per_class"], b["per_class"]):
        for k, (h, n) in src.items():
            pc[k][0] += h; pc[k][1] += n
    out["per_class"] = pc
    out["false_near"] = a.get("false_near", Counter()) + b.get("false_near", Counter())
    out["false_assisted"] = list(a.get("false_assisted", [])) + list(b.get("false_assisted", []))
    out["bridged_off"] = list(a.get("bridged_off", [])) + list(b.get("bridged_off", []))
    out["bridged"] = [x + y for x, y in zip(a.get("bridged", (0, 0)), b.get("bridged", (0, 0)))]
    out["reckoned"] = [x + y for x, y in zip(a.get("reckoned", (0, 0)), b.get("reckoned", (0, 0)))]
    return out


def interval(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a proportion k/n (scipy); (0, 1) when n is 0.

    A suite of ~200 anomalies measures recall to about ±0.07, a class of ~30 to
    about ±0.17: the benchmark prints the interval so that differences smaller
    than that are not read as progress.
    """
    if n <= 0:
        return 0.0, 1.0
    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=level, method="wilson")
    return float(ci.low), float(ci.high)


def fmt(name: str, s: dict, width: int = 28) -> str:
    """One benchmark row: recall and precision with their 95 % Wilson intervals, labels, localisation
    (where ``s`` has the errors), and recall per class (found/total)."""
    n_rep = s["tp"] + s["fp"]
    rec = s["tp"] / max(s["n_true"], 1)
    prec = s["tp"] / max(n_rep, 1)
    lab = s["correct"] / max(s["tp"], 1)
    rl, rh = interval(s["tp"], s["n_true"])
    pl, ph = interval(s["tp"], n_rep)
    errs = s.get("errs")
    loc = f"  median loc err {float(np.median(errs)):.2f} m" if errs else ""
    pcs = " ".join(f"{k.replace('_pothole', '').replace('large', 'L').replace('small', 'S')}={h / max(n, 1):.2f}"
                   f" ({h}/{n})" for k, (h, n) in sorted(s["per_class"].items()))
    fn = s.get("false_near")
    false = (f"\n{'':{width}s} false reports near: " + " ".join(f"{k}={n}" for k, n in fn.most_common())) if fn else ""
    nb, nb_false = s.get("bridged", (0, 0))
    if nb:
        false += f"\n{'':{width}s} placed across a GPS outage: {nb} reports, {nb_false} of them matching nothing"
        off = s.get("bridged_off")
        if off:
            false += " (nearest anomaly: " + ", ".join(f"{k} {d:g} m, {dt:+.2f} s" for d, k, dt in sorted(off)) + ")"
    nr, nr_false = s.get("reckoned", (0, 0))
    if nr:
        false += f"\n{'':{width}s} dead-reckoned after the last fix: {nr} reports, {nr_false} of them matching nothing"
    return (f"{name:{width}s} recall {rec:.3f} [{rl:.2f}, {rh:.2f}]  precision {prec:.3f} [{pl:.2f}, {ph:.2f}]  "
            f"label acc {lab:.3f}{loc}  (tp {s['tp']}, fp {s['fp']}, true {s['n_true']})"
            f"\n{'':{width}s} per class: {pcs}{false}")


