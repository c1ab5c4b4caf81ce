"""ARSCA — Anomaly Report Stream Clustering Algorithm, thesis Algorithm 4.1.

Each cluster is ``(w, v, Σ⁻¹, t⁰, L)`` (4.4): weight (a sum of decayed report
weights, f(τ) = α^(−λτ) per day), weighted mean (4.5), the inverse of the
weighted covariance (4.6), creation day and label (m = main, o = outlier).
A report joins the closest cluster when its squared Mahalanobis distance is
within ``χ²₂(p)`` (``scipy.stats.chi2.ppf(1 − p, 2)``), else it opens a new
o-cluster; an o-cluster whose weight passes ``h_o`` becomes main; at the end
of each day weights decay by ``α^(−λ)``, main clusters under ``h_m`` become
outliers, and outliers are pruned.

Covariance update (errata, chapter 4): (4.11) is not the exact weighted
covariance; the exact one carries ``w/(w+1)²`` on the outer product::

    Σ⁺ = w/(w+1)·Σ + w/(w+1)²·d dᵀ,   d = x − v        (exact; default)
    Σ⁺ = w/(w+1)·Σ + 1/(w+1)·d dᵀ                      (4.11; --thesis)

Both are rank-one updates; ``Σ⁻¹`` is updated by the Woodbury (Sherman–
Morrison) identity — for (4.11) exactly the final line of (4.13)–(4.14),
``(1 + 1/w) Σ⁻¹ (I − K Σ⁻¹)``, ``K = d [w + dᵀΣ⁻¹d]⁻¹ dᵀ``; for the exact
update ``K`` has ``w + 1`` in place of ``w``.  The intermediate line of (4.13)
with ``w/(w+1)`` is a misprint for ``(w+1)/w``.

Two modes:

* ``faithful`` (``--thesis``): as printed — raw lon/lat, ``Σ₀⁻¹ = γ·I`` with
  γ = 10⁸ deg⁻², nearest cluster by D², (4.11), prune an o-cluster when
  ``t − t⁰ = T_o`` (step 25; the §4.4 outcomes need "=": the day-5 outliers
  are gone at day 10, the repaired cluster stays an outlier at day 15).
* ``robust`` (default) fixes what the faithful algorithm gets wrong at city
  scale (see docs/clustering.md): (1) a new cluster's spread is
  ``initial_sigma_m`` *round in metres*, covariances are floored at
  ``min_sigma_m`` (GPS error), and the cluster a report joins is the most
  likely one — ``D² + ln det Σ`` — so a wide fresh cluster no longer steals
  the reports of an established one and splits a busy anomaly; (2) an
  o-cluster is pruned ``T_o`` days after its *last report* (or its demotion),
  not its creation, so an anomaly reported a dozen times a day keeps growing
  to ``h_o`` instead of restarting for ever; (3) a main cluster that has had no
  report for ``max(silence_days, silence_reports / rate)`` days — its report
  rate makes that silence implausible if the anomaly were still there — is
  demoted (repaired), instead of waiting for its weight to decay below
  ``h_m``, which for a busy anomaly takes three weeks; (4) an o-cluster is
  promoted when its weight passes ``h_o`` *or* it has ``min_reports_main``
  reports on at least two days (false alarms are stray reports; with Table
  4.2's ``h_o`` an anomaly reported fewer than ~10 times a day never reaches
  it, since the weight tends to rate/(1 − α^(−λ))); a demoted cluster needs
  three new reports to return; overlapping clusters are merged at maintenance;
  (5) a report that a car made only because the cloud's own map told it a
  main cluster lay there (``assisted``: the report's ``known_cluster`` field)
  is not independent evidence: it moves the cluster's mean and covariance
  with weight ``assisted_weight`` instead of 1, and it neither counts toward
  ``min_reports_main``, the days with a report or the reports since a
  demotion, nor resets the silence and pruning clocks, and it never
  promotes a cluster itself (a report made without the map must).  So a
  cluster the map alone keeps reporting (a sunk manhole that cars judge more loosely once
  the map holds it) is demoted and pruned as if the map did not exist.

Decay is lazy: each cluster keeps the day up to which maintenance was
applied; reading it applies the missed days exactly as the daily loop would,
so a cluster untouched for weeks costs nothing until read.  A grid index
limits each report to the clusters in the cells around it.  Pure: reports
(time in days, lon, lat, label) in, clusters out; no I/O, no clock.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable

from scipy.stats import chi2

from onboard.errors import ConfigError

EARTH_R = 6_378_137.0
DEG = math.pi / 180.0


@dataclass(frozen=True)
class ArscaConfig:
    """Parameters; defaults from thesis Table 4.2."""

    p: float = 0.0027
    alpha: float = 2.0
    lam: float = 0.2
    h_o: float = 80.0
    h_m: float = 50.0
    T_o: int = 5
    gamma: float = 1e8                   # faithful: Σ₀⁻¹ = γ·I in deg⁻²
    mode: str = "robust"                 # "robust" or "faithful"
    initial_sigma_m: float = 4.0         # robust: a new cluster's round spread (m)
    min_sigma_m: float = 1.5             # robust: covariance floor (m), about the GPS error
    cell_m: float = 60.0                 # grid cell of the spatial index (m)
    merge_at_maintenance: bool = True    # robust: merge clusters whose centres lie within each other's bound
    min_reports_main: int = 8            # robust: ... or promote with this many reports on >= 2 distinct days
    silence_days: float = 4.0            # robust: a main cluster silent this long (at least) is demoted
    silence_reports: float = 8.0         # robust: ... or silent for the time this many of its reports take
    assisted_weight: float = 0.5         # robust: weight of a report the map helped make (known_cluster)

    def __post_init__(self) -> None:
        if not 0 < self.p < 1:
            raise ConfigError(f"arsca.p: must be in (0, 1), got {self.p}")
        for k in ("alpha", "lam", "h_o", "h_m", "gamma", "initial_sigma_m", "min_sigma_m", "cell_m"):
            if not getattr(self, k) > 0:
                raise ConfigError(f"arsca.{k}: must be > 0, got {getattr(self, k)}")
        if not self.h_o > self.h_m:
            raise ConfigError(f"arsca: need h_o > h_m, got h_o={self.h_o}, h_m={self.h_m}")
        if self.T_o < 1:
            raise ConfigError(f"arsca.T_o: must be >= 1 day, got {self.T_o}")
        if not 0.0 < self.assisted_weight <= 1.0:
            raise ConfigError(f"arsca.assisted_weight: must be in (0, 1], got {self.assisted_weight}")
        if self.mode not in ("robust", "faithful"):
            raise ConfigError(f"arsca.mode: 'robust' or 'faithful', got {self.mode!r}")

    @property
    def bound(self) -> float:
        """χ²₂(p): the squared Mahalanobis distance within which a report joins a cluster."""
        return float(chi2.ppf(1.0 - self.p, 2))

    @property
    def daily_decay(self) -> float:
        return self.alpha ** (-self.lam)


@dataclass
class Cluster:
    cid: int
    w: float
    v: list[float]                 # mean (lon, lat) in degrees
    Si: list[float]                # Σ⁻¹ as [a, b, c] for [[a, b], [b, c]] in the working frame
    t0: int                        # creation day
    kind: str                      # "m" or "o"
    day: int                       # maintenance applied through this day
    last_report_day: int           # robust: of the last report made without the map's help
    count: int = 0
    labels: Counter = field(default_factory=Counter)
    cell: tuple[int, int] = (0, 0)
    demoted_day: int | None = None
    h_o: float | None = None       # per-road thresholds (§4.3.4), None: the config's
    h_m: float | None = None
    report_days: int = 1           # distinct days with a report
    since_demotion: int = 0        # reports since the last demotion
    peak_rate: float = 0.0         # robust: highest reports/day seen (w·(1 − f) at a report)
    assisted: int = 0              # robust: reports of ``count`` the map helped make (not evidence)

    @property
    def label(self) -> str:
        return self.labels.most_common(1)[0][0] if self.labels else ""


@dataclass
class ArscaStats:
    reports: int = 0
    assisted: int = 0
    new_clusters: int = 0
    promoted: int = 0
    demoted: int = 0
    pruned: int = 0
    merged: int = 0


class Arsca:
    """Stream clustering of anomaly reports (Algorithm 4.1)."""

    def __init__(self, cfg: ArscaConfig | None = None, ref_lat: float | None = None,
                 thresholds: "Callable[[float, float], tuple[float, float]] | None" = None) -> None:
        """``thresholds(lon, lat) -> (h_o, h_m)`` gives per-road thresholds (§4.3.4: a function of
        the road's AADT); a cluster takes those of its place when it is created."""
        self.cfg = cfg or ArscaConfig()
        self.thresholds = thresholds
        self.stats = ArscaStats()
        self.clusters: dict[int, Cluster] = {}
        self._grid: dict[tuple[int, int], set[int]] = {}
        self._next = 1
        self._bound = self.cfg.bound
        self._f = self.cfg.daily_decay
        self.day: int | None = None          # the last day whose end-of-day maintenance ran
        self._ref_lat = ref_lat
        self._kx = self._ky = 0.0
        self._touched: set[int] = set()      # clusters updated since the last maintenance

    # ---------------------------------------------------------------- frame
    def _init_frame(self, lat: float) -> None:
        self._ref_lat = lat if self._ref_lat is None else self._ref_lat
        self._ky = EARTH_R * DEG                       # metres per degree of latitude
        self._kx = EARTH_R * DEG * math.cos(self._ref_lat * DEG)

    def _cell(self, lon: float, lat: float) -> tuple[int, int]:
        c = self.cfg.cell_m
        return (int(math.floor(lon * self._kx / c)), int(math.floor(lat * self._ky / c)))

    def _robust(self) -> bool:
        return self.cfg.mode == "robust"

    def _initial_si(self) -> list[float]:
        if self._robust():
            # round in metres: Σ₀ = σ²·diag(1/kx², 1/ky²) deg² → Σ₀⁻¹ = diag(kx², ky²)/σ²
            s2 = self.cfg.initial_sigma_m ** 2
            return [self._kx ** 2 / s2, 0.0, self._ky ** 2 / s2]
        return [self.cfg.gamma, 0.0, self.cfg.gamma]

    # ---------------------------------------------------------------- decay
    def _catch_up(self, c: Cluster, to_day: int) -> bool:
        """Apply the end-of-day maintenance of days c.day+1 … to_day; False if the cluster is pruned."""
        cfg = self.cfg
        robust = self._robust()
        while c.day < to_day:
            d = c.day + 1
            c.w *= self._f
            if c.kind == "m":
                silent = d - c.last_report_day
                if robust:
                    demote = silent >= max(cfg.silence_days, cfg.silence_reports / max(c.peak_rate, 1e-9))
                else:
                    demote = c.w < (c.h_m if c.h_m is not None else cfg.h_m)          # steps 21–23
                if demote:
                    c.kind = "o"
                    c.demoted_day = d
                    c.since_demotion = 0
                    self.stats.demoted += 1
            if c.kind == "o":
                if robust:
                    since = c.demoted_day if c.demoted_day is not None else c.last_report_day
                    prune = d - max(since, c.last_report_day) >= cfg.T_o
                else:
                    prune = d - c.t0 == cfg.T_o
                if prune:
                    self._remove(c)
                    self.stats.pruned += 1
                    return False
            c.day = d
            # fast-forward: an o-cluster in faithful mode past its T_o day only decays
            if c.kind == "o" and not self._robust() and d - c.t0 > cfg.T_o and to_day - d > 1:
                n = to_day - d
                c.w *= self._f ** n
                c.day = to_day
        return True

    def _remove(self, c: Cluster) -> None:
        self.clusters.pop(c.cid, None)
        s = self._grid.get(c.cell)
        if s is not None:
            s.discard(c.cid)
            if not s:
                del self._grid[c.cell]

    # ---------------------------------------------------------------- stream
    def add(self, day: int, lon: float, lat: float, label: str = "", assisted: bool = False) -> int:
        """Process one report on ``day`` (integer day index); return the id of its cluster.

        ``assisted``: the car made the report only because the map said a main cluster lay there
        (its ``known_cluster`` field); robust mode weighs it ``assisted_weight`` and does not count
        it as evidence (rule 5 above).  The faithful mode treats every report alike."""
        if self._kx == 0.0:
            self._init_frame(lat)
        if self.day is not None and day <= self.day:
            day = self.day + 1          # a report after a maintenance belongs to the next day
        cfg = self.cfg
        self.stats.reports += 1
        assisted = bool(assisted) and self._robust()
        if assisted:
            self.stats.assisted += 1
        cx, cy = self._cell(lon, lat)
        best: Cluster | None = None
        best_score = math.inf
        best_d2 = math.inf
        best_main: Cluster | None = None        # robust: the most likely main cluster containing x
        best_main_score = math.inf
        robust = self._robust()
        grid = self._grid
        done_to = self.day if self.day is not None else -10**9
        for ix in (cx - 1, cx, cx + 1):
            for iy in (cy - 1, cy, cy + 1):
                ids = grid.get((ix, iy))
                if not ids:
                    continue
                for cid in list(ids):
                    c = self.clusters[cid]
                    if c.day < done_to and not self._catch_up(c, done_to):
                        continue
                    dx = lon - c.v[0]
                    dy = lat - c.v[1]
                    a, b, cc = c.Si
                    d2 = a * dx * dx + 2 * b * dx * dy + cc * dy * dy
                    if robust:
                        det_si = a * cc - b * b
                        score = d2 - math.log(det_si) if det_si > 0 else math.inf
                    else:
                        score = d2
                    if score < best_score:
                        best, best_score, best_d2 = c, score, d2
                    if robust and c.kind == "m" and d2 <= self._bound and score < best_main_score:
                        best_main, best_main_score = c, score
        if best_main is not None:
            best, best_d2 = best_main, 0.0
        if best is not None and best_d2 <= self._bound:
            self._update(best, lon, lat, day, label, assisted)
            return best.cid
        return self._new(day, lon, lat, label, assisted)

    def _new(self, day: int, lon: float, lat: float, label: str, assisted: bool = False) -> int:
        cid = self._next
        self._next += 1
        w0 = self.cfg.assisted_weight if assisted else 1.0
        c = Cluster(cid, w0, [lon, lat], self._initial_si(), day, "o",
                    self.day if self.day is not None else day - 1, day, 1, Counter({label: 1}) if label else Counter(),
                    assisted=int(assisted))
        if assisted:                    # no day with an own report yet
            c.report_days = 0
        c.cell = self._cell(lon, lat)
        if self.thresholds is not None:
            ho, hm = self.thresholds(lon, lat)
            if not ho > hm > 0:
                raise ValueError(f"per-road thresholds at ({lon}, {lat}): need h_o > h_m > 0, got {ho}, {hm}")
            c.h_o, c.h_m = float(ho), float(hm)
        self.clusters[cid] = c
        self._grid.setdefault(c.cell, set()).add(cid)
        self.stats.new_clusters += 1
        if c.w > self.cfg.h_o and not assisted:
            c.kind = "m"
        return cid

    def _update(self, c: Cluster, lon: float, lat: float, day: int, label: str, assisted: bool = False) -> None:
        """(4.9)–(4.14) for one report of weight ``r`` (1; ``assisted_weight`` for an assisted one).

        Robust mode, the exact weighted update: ``v⁺ = (w v + r x)/(w + r)``,
        ``Σ⁺ = w/(w+r)·Σ + w r/(w+r)²·d dᵀ``, whose inverse by Sherman–Morrison is
        ``(w+r)/w · (Σ⁻¹ − Σ⁻¹d dᵀΣ⁻¹ / ((w+r)/r + dᵀΣ⁻¹d))`` (r = 1: the default of the errata).
        """
        cfg = self.cfg
        w = c.w
        r = cfg.assisted_weight if assisted else 1.0
        dx, dy = lon - c.v[0], lat - c.v[1]
        a, b, cc = c.Si
        q = a * dx * dx + 2 * b * dx * dy + cc * dy * dy        # dᵀ Σ⁻¹ d
        sx, sy = a * dx + b * dy, b * dx + cc * dy              # Σ⁻¹ d
        denom = ((w + r) / r if self._robust() else w) + q       # (4.14), exact or as printed
        scale = (w + r) / w
        c.Si = [scale * (a - sx * sx / denom), scale * (b - sx * sy / denom), scale * (cc - sy * sy / denom)]
        if self._robust():
            self._floor(c)
        c.v = [(w * c.v[0] + r * lon) / (w + r), (w * c.v[1] + r * lat) / (w + r)]      # (4.10)
        c.w = w + r                                                                 # (4.9)
        c.count += 1
        if assisted:
            c.assisted += 1
        else:
            if day > c.last_report_day or c.report_days == 0:
                c.report_days += 1
            c.last_report_day = max(c.last_report_day, day)
            c.since_demotion += 1
            c.peak_rate = max(c.peak_rate, c.w * (1.0 - self._f))
        if label:
            c.labels[label] += 1
        evidence = (self._robust() and c.count - c.assisted >= cfg.min_reports_main and c.report_days >= 2
                    and (c.demoted_day is None or c.since_demotion >= 3))
        if (c.kind == "o" and not assisted                  # rule 5: the map's own reports never promote
                and (c.w > (c.h_o if c.h_o is not None else cfg.h_o) or evidence)):   # steps 13–14
            c.kind = "m"
            c.demoted_day = None
            self.stats.promoted += 1
        self._touched.add(c.cid)
        cell = self._cell(c.v[0], c.v[1])
        if cell != c.cell:
            self._grid[c.cell].discard(c.cid)
            if not self._grid[c.cell]:
                del self._grid[c.cell]
            c.cell = cell
            self._grid.setdefault(cell, set()).add(c.cid)

    def _floor(self, c: Cluster) -> None:
        """Keep Σ ≥ min_sigma_m² (in metres) so a cluster never gets more certain than GPS allows."""
        a, b, cc = c.Si
        kx, ky = self._kx, self._ky
        # Σ⁻¹ in metres: divide by k's
        am, bm, cm = a / (kx * kx), b / (kx * ky), cc / (ky * ky)
        tr, det = am + cm, am * cm - bm * bm
        disc = math.sqrt(max(tr * tr / 4 - det, 0.0))
        lmax = tr / 2 + disc                                  # largest eigenvalue of Σ⁻¹ (1/m²)
        cap = 1.0 / self.cfg.min_sigma_m ** 2
        if lmax <= cap:
            return
        lmin = tr / 2 - disc
        # eigenvector of lmax
        if abs(bm) > 1e-30:
            ex, ey = lmax - cm, bm
        else:
            ex, ey = (1.0, 0.0) if am >= cm else (0.0, 1.0)
        n = math.hypot(ex, ey)
        ex, ey = ex / n, ey / n
        l1, l2 = cap, min(lmin, cap)
        # Σ⁻¹ = l1 e eᵀ + l2 e⊥ e⊥ᵀ
        am = l1 * ex * ex + l2 * ey * ey
        cm = l1 * ey * ey + l2 * ex * ex
        bm = (l1 - l2) * ex * ey
        c.Si = [am * kx * kx, bm * kx * ky, cm * ky * ky]

    # ----------------------------------------------------------- maintenance
    def end_of_day(self, day: int) -> None:
        """Steps 20–27 for ``day``: O(1) here — every cluster applies the days it missed when it is
        next touched or read (:meth:`_catch_up`), exactly as a daily sweep would have."""
        if self.day is not None and day <= self.day:
            return
        self.day = day
        if self._robust() and self.cfg.merge_at_maintenance:
            self._merge_overlapping()
        self._touched.clear()

    def sweep(self) -> None:
        """Apply the pending maintenance to every cluster now (what a non-lazy implementation does daily)."""
        if self.day is not None:
            for c in list(self.clusters.values()):
                self._catch_up(c, self.day)

    def _merge_overlapping(self) -> None:
        """Only clusters updated since the last maintenance can newly overlap another."""
        day = self.day
        if day is None:                 # no maintenance ran yet: nothing to merge
            return
        seen = set()
        for cid in list(self._touched):
            c = self.clusters.get(cid)
            if c is None or cid in seen or not self._catch_up(c, day):
                continue
            cx, cy = c.cell
            for ix in (cx - 1, cx, cx + 1):
                for iy in (cy - 1, cy, cy + 1):
                    for oid in list(self._grid.get((ix, iy), ())):
                        if oid == cid or oid not in self.clusters:
                            continue
                        o = self.clusters[oid]
                        if o.day < day and not self._catch_up(o, day):
                            continue
                        if c.cid not in self.clusters:
                            break
                        if self._overlap(c, o):
                            self._absorb(c, o)
                            if c.cid not in self.clusters:
                                break
            seen.add(cid)

    def _cov(self, c: Cluster) -> tuple[float, float, float]:
        a, b, cc = c.Si
        det = a * cc - b * b
        return cc / det, -b / det, a / det

    def _overlap(self, c: Cluster, o: Cluster) -> bool:
        """Two clusters describe one anomaly: an outlier whose centre lies within a main cluster's
        bound (a satellite of GPS-tail reports), or centres within half the bound of their summed spread."""
        dx, dy = o.v[0] - c.v[0], o.v[1] - c.v[1]
        for m, other, sgn in ((c, o, 1.0), (o, c, -1.0)):
            if m.kind == "m" and other.kind == "o":
                a, b, cc = m.Si
                if a * dx * dx + 2 * b * dx * dy + cc * dy * dy <= self._bound:
                    return True
        sa, sb, sc = self._cov(c)
        ta, tb, tc = self._cov(o)
        a, b, cc = sa + ta, sb + tb, sc + tc
        det = a * cc - b * b
        if det <= 0:
            return False
        d2 = (cc * dx * dx - 2 * b * dx * dy + a * dy * dy) / det
        return d2 <= self._bound / 2.0

    def _absorb(self, c: Cluster, o: Cluster) -> None:
        """Merge the lighter of ``c``, ``o`` into the heavier: weights add, means and covariances
        combine (moment matching), report statistics are kept from both."""
        if o.w > c.w or (o.kind == "m" and c.kind == "o"):
            c, o = o, c
        w1, w2 = c.w, o.w
        W = w1 + w2
        m = [(w1 * c.v[0] + w2 * o.v[0]) / W, (w1 * c.v[1] + w2 * o.v[1]) / W]
        s1, s2 = self._cov(c), self._cov(o)
        def spread(s, v):
            dx, dy = v[0] - m[0], v[1] - m[1]
            return (s[0] + dx * dx, s[1] + dx * dy, s[2] + dy * dy)
        e1, e2 = spread(s1, c.v), spread(s2, o.v)
        a, b, cc = [(w1 * x + w2 * y) / W for x, y in zip(e1, e2)]
        det = a * cc - b * b
        c.Si = [cc / det, -b / det, a / det]
        c.v = m
        c.w = W
        c.count += o.count
        c.assisted += o.assisted
        c.labels.update(o.labels)
        c.t0 = min(c.t0, o.t0)
        c.last_report_day = max(c.last_report_day, o.last_report_day)
        c.report_days = max(c.report_days, o.report_days)
        c.peak_rate = max(c.peak_rate, o.peak_rate)
        c.day = max(c.day, o.day)
        if c.kind == "o" and (o.kind == "m" or c.w > self.cfg.h_o):
            c.kind = "m"
        self._remove(o)
        self.stats.merged += 1

    # ----------------------------------------------------------------- read
    def snapshot(self) -> list[Cluster]:
        """All clusters, caught up to the last maintenance day."""
        if self.day is not None:
            for c in list(self.clusters.values()):
                self._catch_up(c, self.day)
        return list(self.clusters.values())

    def covariance_deg2(self, c: Cluster) -> list[list[float]]:
        s = self._cov(c)
        return [[s[0], s[1]], [s[1], s[2]]]


def aadt_thresholds(points: list[tuple[float, float, float]], cfg: ArscaConfig, base_aadt: float = 10_000.0,
                    lo: float = 0.25, hi: float = 4.0) -> Callable[[float, float], tuple[float, float]]:
    """Per-road thresholds from AADT points (lon, lat, AADT): the nearest point's AADT scales
    ``h_o`` and ``h_m`` by ``AADT / base_aadt`` (clamped to [lo, hi]) — busier roads need more
    reports for the same credibility (§4.3.4)."""
    if not points:
        raise ValueError("aadt_thresholds: no AADT points")
    import numpy as np
    P = np.asarray(points, float)
    kx = math.cos(math.radians(float(P[:, 1].mean())))

    def fn(lon: float, lat: float) -> tuple[float, float]:
        d = ((P[:, 0] - lon) * kx) ** 2 + (P[:, 1] - lat) ** 2
        f = min(max(float(P[int(d.argmin()), 2]) / base_aadt, lo), hi)
        return cfg.h_o * f, cfg.h_m * f
    return fn
