"""The road ahead of a car, from the crowd: the deterministic road-velocity preview
``ṙ_o(t)``, the noise intensity ``b₀`` (thesis 5.4–5.5) and the potholes it will
meet with their hit probabilities (5.32).  Pure: segment records and cluster
features in, arrays and dataclasses out.

**Where the road goes.**  Vehicles upload a segment per 100 m of odometer with
the GPS positions of its two ends and the road slope in 1 m bins
(:mod:`gateway.preview.records`).  A query walks ahead of the car from its
position along its heading: at each point it takes, among the segments whose
line passes within ``lateral_tol_m`` and whose direction is within
``heading_tol_deg`` of the walk, the crowd's line (their mean direction and
offset), walks it, at the car's own lateral offset from it, to the end of the
closest segment, and averages the slope of every segment that covers the same points (the
crowdsourced deterministic part: GPS errors of a few metres blur wavelengths
shorter than that, so the averaged slope is low-passed at ``min_wavelength_m``
and shorter waves are left to the noise intensity, which covers all wavelengths).  Where no segment
covers the road the walk goes straight on, the slope counts as zero and the
noise intensity as the prior ``default_b0``.  Distances ahead are road
metres (the vehicles' odometers), not map metres: each segment's GPS length is
scaled to its odometer length, so the preview stays in step with a car that
moves ``v·t`` along the road.  At the end of a segment with no
continuation in its direction (a corner), the walk takes the segment starting
there that turns least (up to ``max_turn_deg``): without the car's route, going
on as straight as the road allows is the best guess at a junction.  Positions are in a local east–north
plane around the first segment (equirectangular: fine over a city or region).

**Potholes.**  Main clusters labelled ``large_pothole_*`` / ``small_pothole_*``
within ``cluster_lateral_max_m`` of the walked path.  A cluster's position is
where the centres of the cars that hit it were (the reports' front-axle centre).
A car in the same lane hits it when its centre passes within ``h`` of that
position (``h`` half the pothole width plus half a tyre width); its lateral
position in the lane varies with ``σ² = σ_lane² + σ_c²/n`` (lane keeping, the
standard error of the cluster centre from its covariance and report count), so
``p_lane = Φ(h/σ) − Φ(−h/σ)``.  Whether the car is in that lane follows from the
cluster's offset ``δ`` from the path, measured with the car's GPS error
``σ_gps``: ``P(lane) = Φ((w_lane/2 − |δ|)/σ_gps)``, and ``p = p_lane · P(lane)``
(5.32).  (The GPS error says where we think the car is, not where it drives, so
it does not widen ``p_lane``.)  Each pothole's geometry (length, depth, edge
difference) is the label's default.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.special import ndtr

EARTH_R = 6_378_137.0

#: geometry per pothole label: length along the road, depth, rear-edge difference, width (m) —
#: the centres of the simulator's size ranges (replay.sim.drive.FeatureRanges)
POTHOLE_GEOMETRY = {
    "large_pothole": {"length_m": 1.0, "depth_m": 0.075, "edge_diff_m": 0.01, "width_m": 0.6},
    "small_pothole": {"length_m": 0.33, "depth_m": 0.035, "edge_diff_m": 0.005, "width_m": 0.35},
}


@dataclass(frozen=True)
class PreviewConfig:
    step_m: float = 1.0
    lateral_tol_m: float = 6.0
    heading_tol_deg: float = 35.0
    max_turn_deg: float = 120.0          # at a road's end, follow the segment that turns least, up to this
    default_b0: float = 0.011            # noise intensity at v0 where nothing is reported (ISO 8608 class A–B)
    v0_mps: float = 20.0                 # speed the intensities refer to (5.5)
    noise_speed_exponent: float = 0.5    # B_w = b0 (v/v0)^e: 0.5 for a white-slope road, 1 as printed in (5.5)
    min_wavelength_m: float = 6.0        # shorter waves are not trusted as deterministic (GPS alignment)
    lane_sigma_m: float = 0.3
    lane_width_m: float = 3.5
    tyre_width_m: float = 0.22
    cluster_lateral_max_m: float = 4.0
    cell_m: float = 50.0
    geometry: dict = field(default_factory=lambda: {k: dict(v) for k, v in POTHOLE_GEOMETRY.items()})


@dataclass(frozen=True)
class PotholeAhead:
    cluster_id: str
    label: str
    distance_m: float        # along the path from the query point
    lateral_m: float         # cluster centre's offset from the path (left positive)
    prob: float              # hit probability (5.32)
    length_m: float
    depth_m: float
    edge_diff_m: float


@dataclass(frozen=True)
class RoadPreview:
    step_m: float
    slope: np.ndarray        # road slope at 0, step, 2·step, … ahead (mean of the covering segments)
    covered: np.ndarray      # bool per point: some segment covers it
    b0: float                # noise intensity at v0_mps (mean over the covering segments, else the prior)
    v0_mps: float
    potholes: tuple[PotholeAhead, ...]
    path_en: np.ndarray      # (n+1, 2) the walked path in the index's local plane (m)
    noise_speed_exponent: float = 0.5

    @property
    def coverage(self) -> float:
        return float(self.covered.mean()) if len(self.covered) else 0.0

    def rdot(self, speed_mps: float, dt: float, horizon_s: float, shift_m: float = 0.0) -> np.ndarray:
        """``ṙ_o(t) = v · slope(v t + shift)`` at ``t = 0, dt, …, horizon`` (constant speed, §5.4)."""
        t = np.arange(int(round(horizon_s / dt)) + 1) * dt
        s = speed_mps * t + shift_m
        grid = np.arange(len(self.slope)) * self.step_m
        return speed_mps * np.interp(s, grid, self.slope, left=0.0, right=0.0)

    def b_w(self, speed_mps: float) -> float:
        """The noise scale at this speed: ``b₀ (v_car / v_car,0)^e`` — (5.5) prints ``e = 1``; a road
        whose slope is white (ISO 8608) has ``ṙ = v r'`` of intensity ``∝ v``, so ``e = ½``."""
        return self.b0 * (speed_mps / self.v0_mps) ** self.noise_speed_exponent


class PreviewIndex:
    """A spatial index of roughness segments that answers :meth:`query`."""

    def __init__(self, segments: list[dict], cfg: PreviewConfig | None = None,
                 ref_latlon: tuple[float, float] | None = None) -> None:
        self.cfg = cfg or PreviewConfig()
        segs = [s for s in segments if s.get("lat") is not None and s.get("lat_end") is not None
                and s.get("slope")]
        if ref_latlon is None:
            ref_latlon = (segs[0]["lat"], segs[0]["lon"]) if segs else (0.0, 0.0)
        self.ref = ref_latlon
        self._kx = EARTH_R * math.cos(math.radians(ref_latlon[0])) * math.pi / 180.0
        self._ky = EARTH_R * math.pi / 180.0
        self.A, self.B, self.L, self.D = (np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)))
        self.slopes: list[np.ndarray] = []
        self.dx, self.odo, self.b0 = np.zeros(0), np.zeros(0), np.zeros(0)
        self._grid: dict[tuple[int, int], list[int]] = {}
        self._append(segs, shared_cells=False)

    def extended(self, segments: list[dict]) -> "PreviewIndex":
        """A new index with ``segments`` added, in this one's plane; this one is left as it was (a
        reader may be walking it).  Its cost is that of the new segments, not of the whole index."""
        if not len(self):
            return PreviewIndex(segments, self.cfg)
        new = copy.copy(self)
        new._grid = dict(self._grid)                # cells shared until one gets a new segment
        new.slopes = list(self.slopes)
        new._append([s for s in segments if s.get("lat") is not None and s.get("lat_end") is not None
                     and s.get("slope")], shared_cells=True)
        return new

    def _append(self, segs: list[dict], shared_cells: bool) -> None:
        A, B, slopes, odo, dxs, b0 = [], [], [], [], [], []
        for s in segs:
            a = self.to_en(s["lat"], s["lon"])
            b = self.to_en(s["lat_end"], s["lon_end"])
            if np.hypot(*(b - a)) < 5.0:
                continue
            A.append(a); B.append(b)
            slopes.append(np.asarray(s["slope"], float))
            dxs.append(float(s["slope_dx_m"]))
            odo.append(float(s["s_end_m"]) - float(s["s_start_m"]))
            nb = s.get("noise_b0")
            b0.append(np.nan if nb is None else nb * self.cfg.v0_mps / float(s.get("v0_mps", self.cfg.v0_mps)))
        first = len(self.L)
        A_, B_ = np.array(A).reshape(-1, 2), np.array(B).reshape(-1, 2)
        d = B_ - A_
        L = np.hypot(d[:, 0], d[:, 1])
        self.A, self.B = np.concatenate([self.A, A_]), np.concatenate([self.B, B_])
        self.L = np.concatenate([self.L, L])
        self.D = np.concatenate([self.D, d / np.maximum(L, 1e-9)[:, None]])
        self.slopes.extend(slopes)
        self.dx, self.odo = np.concatenate([self.dx, dxs]), np.concatenate([self.odo, odo])
        self.b0 = np.concatenate([self.b0, b0])
        c = self.cfg.cell_m
        fresh: set[tuple[int, int]] = set()         # cells this call has copied (or made)
        for k in range(len(L)):
            i = first + k
            n = int(math.ceil(L[k] / (c / 2))) + 1
            for p in A_[k] + np.linspace(0, 1, n)[:, None] * d[k]:
                key = (int(p[0] // c), int(p[1] // c))
                if shared_cells and key not in fresh:
                    self._grid[key] = list(self._grid.get(key, ()))
                    fresh.add(key)
                cell = self._grid.setdefault(key, [])
                if not cell or cell[-1] != i:
                    cell.append(i)

    def __len__(self) -> int:
        return len(self.L)

    def to_en(self, lat: float, lon: float) -> np.ndarray:
        return np.array([(lon - self.ref[1]) * self._kx, (lat - self.ref[0]) * self._ky])

    def _near(self, pts: np.ndarray) -> np.ndarray:
        c = self.cfg.cell_m
        keys = {(int(x // c) + i, int(y // c) + j) for x, y in pts for i in (-1, 0, 1) for j in (-1, 0, 1)}
        out = {k for key in keys for k in self._grid.get(key, ())}
        return np.fromiter(sorted(out), int, len(out))

    def _match(self, idx: np.ndarray, pts: np.ndarray, heading: np.ndarray):
        """(u, lateral, ok) of points against segments ``idx``: arrays (len(idx), len(pts))."""
        rel = pts[None, :, :] - self.A[idx][:, None, :]
        D = self.D[idx][:, None, :]
        u = (rel * D).sum(-1)
        lat = D[..., 0] * rel[..., 1] - D[..., 1] * rel[..., 0]
        cos_h = self.D[idx] @ heading
        ok = ((u >= -0.5 * self.cfg.step_m) & (u <= self.L[idx][:, None])
              & (np.abs(lat) <= self.cfg.lateral_tol_m)
              & (cos_h[:, None] >= math.cos(math.radians(self.cfg.heading_tol_deg))))
        return u, lat, ok

    def _turn(self, idx: np.ndarray, P: np.ndarray, H: np.ndarray) -> int | None:
        """At the end of a road: the segment starting here that turns least (not back), or none."""
        dist = np.hypot(*(self.A[idx] - P).T)
        cos_h = self.D[idx] @ H
        ok = (dist <= self.cfg.lateral_tol_m) & (cos_h > math.cos(math.radians(self.cfg.max_turn_deg)))
        if not ok.any():
            return None
        cand = np.flatnonzero(ok)
        return int(idx[cand[np.argmax(cos_h[cand])]])

    def query(self, lat: float, lon: float, heading_deg: float, distance_m: float, clusters: Sequence[dict] = (),
              gps_sigma_m: float = 2.0) -> RoadPreview:
        """The preview over ``distance_m`` ahead of a car at (lat, lon) heading ``heading_deg`` (from north)."""
        cfg = self.cfg
        step = cfg.step_m
        n = int(math.ceil(distance_m / step))
        slope = np.zeros(n + 1)
        cnt = np.zeros(n + 1)
        path = np.zeros((n + 1, 2))
        b0_sum, b0_n = 0.0, 0
        P = self.to_en(lat, lon)
        h = math.radians(heading_deg)
        H = np.array([math.sin(h), math.cos(h)])
        k = 0
        offset = None                      # the car's lateral offset from the crowd's line, kept along the walk
        while k <= n:
            idx = self._near(P[None, :]) if len(self) else np.zeros(0, int)
            j, members = None, np.zeros(0, int)
            if len(idx):
                u, lt, ok = self._match(idx, P[None, :], H)
                if ok.any():
                    # the crowd's line from the segments that go on from here: one that ends here (the
                    # stretch before, whose end is this one's start) would turn the line its own way
                    ahead = ok[:, 0] & (u[:, 0] < self.L[idx] - 0.5 * step)
                    members = np.flatnonzero(ahead if ahead.any() else ok[:, 0])
                    j = int(idx[members[np.argmin(np.abs(lt[members, 0]))]])
                else:
                    j = self._turn(idx, P, H)
                    if j is not None:
                        u, lt, _ = self._match(idx, P[None, :], self.D[j])
                        members = np.flatnonzero(idx == j)
            if j is None:
                path[k] = P
                P = P + step * H
                k += 1
                continue
            # the crowd's line here: mean direction and mean offset of the segments that match
            Dm = self.D[idx[members]].mean(axis=0)
            Dm /= np.hypot(*Dm)
            nrm = np.array([-Dm[1], Dm[0]])
            lat_here = float(lt[members, 0].mean())
            if offset is None:
                offset = lat_here
            C = P - lat_here * nrm + offset * nrm
            u0 = float((C - self.A[j]) @ self.D[j])
            geo = step * self.L[j] / self.odo[j]       # a road metre (odometer) in map metres on this segment
            m = max(1, min(n + 1 - k, int((self.L[j] - max(u0, 0.0)) // geo) + 1))
            pts = C + np.arange(m)[:, None] * geo * Dm
            near = self._near(pts[[0, -1]])
            uu, _, ok = self._match(near, pts, Dm)
            for r in np.flatnonzero(ok.any(axis=1)):
                i = int(near[r])
                sel = ok[r]
                # the point stands for [u, u + step): sample the bin under its middle
                pos_odo = np.clip(uu[r, sel] + 0.5 * geo, 0.0, self.L[i]) * (self.odo[i] / self.L[i])
                bins = np.clip((pos_odo / self.dx[i]).astype(int), 0, len(self.slopes[i]) - 1)
                slope[k:k + m][sel] += self.slopes[i][bins]
                cnt[k:k + m][sel] += 1
                if np.isfinite(self.b0[i]):
                    b0_sum += self.b0[i] * sel.sum()
                    b0_n += int(sel.sum())
            path[k:k + m] = pts
            H = Dm
            P = pts[-1] + geo * H
            k += m
        covered = cnt > 0
        slope[covered] /= cnt[covered]
        if cfg.min_wavelength_m > 2 * step:
            # Gaussian low-pass, −3 dB at min_wavelength_m: σ = λ √ln2 / 2π
            slope = gaussian_filter1d(slope, cfg.min_wavelength_m * math.sqrt(math.log(2)) / (2 * math.pi) / step,
                                      mode="constant")
        b0 = b0_sum / b0_n if b0_n else cfg.default_b0
        return RoadPreview(step, slope, covered, float(b0), cfg.v0_mps,
                           self._potholes(path, clusters, gps_sigma_m), path, cfg.noise_speed_exponent)

    def _potholes(self, path: np.ndarray, clusters: Sequence[dict], gps_sigma_m: float) -> tuple[PotholeAhead, ...]:
        cfg = self.cfg
        if len(path) < 2:
            return ()
        d = np.diff(path, axis=0)
        d = np.vstack([d, d[-1:]])
        d /= np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
        lo, hi = path.min(axis=0) - cfg.cluster_lateral_max_m, path.max(axis=0) + cfg.cluster_lateral_max_m
        out = []
        for f in clusters:
            props = f.get("properties", {})
            label = props.get("label", "")
            kind = label.rsplit("_", 1)[0]
            if props.get("kind", "main") != "main" or kind not in cfg.geometry:
                continue
            lon, lat = f["geometry"]["coordinates"][:2]
            q = self.to_en(lat, lon)
            if np.any(q < lo) or np.any(q > hi):
                continue
            rel = q[None, :] - path
            dist = np.hypot(rel[:, 0], rel[:, 1])
            k = int(np.argmin(dist))
            along = float(rel[k] @ d[k])
            lateral = float(d[k, 0] * rel[k, 1] - d[k, 1] * rel[k, 0])
            s = k * cfg.step_m + along
            if abs(lateral) > cfg.cluster_lateral_max_m or s < 0 or s > (len(path) - 1) * cfg.step_m:
                continue
            geo = cfg.geometry[kind]
            nrm = np.array([-d[k, 1], d[k, 0]])
            cov = np.asarray(props.get("cov_deg2", [[0, 0], [0, 0]]), float)
            J = np.diag([self._kx, self._ky])
            var_c = float(nrm @ (J @ cov @ J) @ nrm) / max(1, int(props.get("report_count", 1)))
            sig = math.sqrt(cfg.lane_sigma_m ** 2 + var_c)
            half = 0.5 * (geo["width_m"] + cfg.tyre_width_m)
            p_lane = float(ndtr(half / sig) - ndtr(-half / sig))
            p = p_lane * float(ndtr((0.5 * cfg.lane_width_m - abs(lateral)) / max(gps_sigma_m, 1e-3)))
            out.append(PotholeAhead(str(props.get("cluster_id", "")), label, s, lateral, p,
                                    geo["length_m"], geo["depth_m"], geo["edge_diff_m"]))
        return tuple(sorted(out, key=lambda x: x.distance_m))
