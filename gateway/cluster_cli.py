"""``v2c2v gateway cluster``: run ARSCA over a report file, with daily maintenance and snapshots.

Reports are processed in file order; the end-of-day maintenance runs at every
UTC midnight crossed and after the last report's day.  Day 1 is the UTC day of
the first report.  A malformed or out-of-range line is refused with its line
number and reason on stderr and skipped; a duplicate ``report_id`` counts once.
"""
from __future__ import annotations

import json
import logging
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, TextIO

from gateway.clustering.arsca import Arsca, ArscaConfig, Cluster
from onboard.reports import ReportError, validate_report

log = logging.getLogger(__name__)
DAY = 86_400.0


@dataclass
class ClusterRun:
    arsca: Arsca
    day0_epoch: float = 0.0
    lines: int = 0
    accepted: int = 0
    refused: int = 0
    duplicates: int = 0
    late: int = 0
    refusals: dict[str, int] = field(default_factory=dict)
    snapshots: list[Path] = field(default_factory=list)

    def summary(self) -> dict:
        s = self.arsca.stats
        clusters = self.arsca.snapshot()
        return {"lines": self.lines, "reports": self.accepted, "refused": self.refused,
                "duplicates": self.duplicates, "late_reports": self.late,
                "days": (self.arsca.day or 0), "clusters": len(clusters),
                "main_clusters": sum(c.kind == "m" for c in clusters),
                "outlier_clusters": sum(c.kind == "o" for c in clusters),
                "promoted": s.promoted, "demoted": s.demoted, "pruned": s.pruned, "merged": s.merged,
                "mode": self.arsca.cfg.mode}


def feature_collection(arsca: Arsca, day0_epoch: float) -> dict:
    """The cluster snapshot GeoJSON of ``shared/contracts/reports.md``."""
    feats = []
    for c in sorted(arsca.snapshot(), key=lambda c: c.cid):
        feats.append(cluster_feature(arsca, c, day0_epoch))
    return {"type": "FeatureCollection", "features": feats}


def assisted_report(rep: dict) -> bool:
    """Did the cloud's own map help make this report?  The onboard runtime sets the extra field
    ``known_cluster`` (the id of the main cluster it judged the candidate near) on a report it
    accepted only because the map held a cluster there (docs/estimation.md, "The cloud's map in the car").
    Any value but null counts: a report that says the map helped, however it says it, is not taken
    as independent evidence (the safe reading of a field the contract leaves free)."""
    return rep.get("known_cluster") is not None


def cluster_feature(arsca: Arsca, c: Cluster, day0_epoch: float) -> dict:
    """One feature of the cluster snapshot contract; ``assisted_count`` (an extra property) is how
    many of ``report_count`` the map itself helped make."""
    return {"type": "Feature",
            "geometry": {"type": "Point", "coordinates": [round(c.v[0], 7), round(c.v[1], 7)]},
            "properties": {"cluster_id": f"c-{c.cid:06d}", "kind": "main" if c.kind == "m" else "outlier",
                           "weight": round(c.w, 4), "created": day0_epoch + (c.t0 - 1) * DAY,
                           "label": c.label, "cov_deg2": arsca.covariance_deg2(c), "report_count": c.count,
                           "assisted_count": c.assisted}}


def run_cluster(lines: Iterable[str], cfg: ArscaConfig, snapshot_dir: Path | None = None,
                err: TextIO = sys.stderr, thresholds=None) -> ClusterRun:
    run = ClusterRun(Arsca(cfg, thresholds=thresholds))
    seen: set[str] = set()
    cur_day: int | None = None
    first_day_idx: int | None = None

    def maintain(through: int) -> None:
        nonlocal cur_day
        while cur_day is not None and cur_day < through:
            run.arsca.end_of_day(cur_day)
            if snapshot_dir is not None:
                p = snapshot_dir / f"day-{cur_day}.geojson"
                p.write_text(json.dumps(feature_collection(run.arsca, run.day0_epoch)))
                run.snapshots.append(p)
            cur_day += 1

    for lineno, line in enumerate(lines, 1):
        run.lines += 1
        text = line.strip()
        if not text:
            continue
        try:
            obj = json.loads(text)
            rep = validate_report(obj)
        except (json.JSONDecodeError, ReportError) as exc:
            reason = exc.msg if isinstance(exc, json.JSONDecodeError) else str(exc)
            reason = f"not JSON: {reason}" if isinstance(exc, json.JSONDecodeError) else reason
            run.refused += 1
            key = reason.split(" ")[0] if reason else "invalid"
            run.refusals[key] = run.refusals.get(key, 0) + 1
            if run.refused <= 1000:
                print(f"line {lineno}: refused: {reason}", file=err)
            continue
        rid = rep["report_id"]
        if rid in seen:
            run.duplicates += 1
            continue
        seen.add(rid)
        day_idx = int(math.floor(rep["time"] / DAY))
        if first_day_idx is None or cur_day is None:      # the first report (both set together)
            first_day_idx = day_idx
            run.day0_epoch = day_idx * DAY
            cur_day = 1
        day = day_idx - first_day_idx + 1
        if day > cur_day:
            maintain(day)
        elif day < cur_day:
            run.late += 1
            day = cur_day
        run.arsca.add(day, float(rep["lon"]), float(rep["lat"]), rep["label"], assisted_report(rep))
        run.accepted += 1
    if cur_day is not None:
        maintain(cur_day + 1)
    return run


def cmd_gateway_cluster(args) -> int:
    from onboard.config import build_section
    from onboard.tomlschema import load_toml

    cfg = ArscaConfig()
    if args.config:
        data = load_toml(args.config)
        unknown = set(data) - {"arsca"}
        if unknown:
            from onboard.errors import ConfigError
            raise ConfigError(f"{args.config}: [{sorted(unknown)[0]}]: unknown section (only [arsca])")
        cfg = build_section(ArscaConfig, data.get("arsca", {}), f"{args.config}: arsca")
    if args.thesis:
        import dataclasses
        cfg = dataclasses.replace(cfg, mode="faithful")
    snap = Path(args.snapshot_dir) if args.snapshot_dir else None
    if snap is not None:
        snap.mkdir(parents=True, exist_ok=True)
    path = Path(args.reports)
    if not path.exists():
        from onboard.errors import V2C2VError
        raise V2C2VError(f"{path}: report file not found")
    thresholds = None
    if args.aadt:
        import csv

        from gateway.clustering.arsca import aadt_thresholds
        from onboard.errors import V2C2VError
        try:
            with open(args.aadt, newline="") as fh:
                pts = [(float(r["lon"]), float(r["lat"]), float(r["aadt"])) for r in csv.DictReader(fh)]
        except (OSError, KeyError, ValueError) as exc:
            raise V2C2VError(f"{args.aadt}: need a CSV with columns lon,lat,aadt ({exc})") from None
        thresholds = aadt_thresholds(pts, cfg, base_aadt=args.base_aadt)
    with path.open("r", errors="replace") as fh:
        run = run_cluster(fh, cfg, snap, thresholds=thresholds)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(feature_collection(run.arsca, run.day0_epoch)))
    if args.plot:
        from gateway.clustering.plot import plot_clusters
        plot_clusters(run.arsca, args.plot, title=f"{path.name}: clusters after day {run.arsca.day}")
    print(json.dumps(run.summary(), indent=2))
    return 0
