"""Algorithm 3.1 with a learned decision (the thesis's future work, §8.3).

Algorithm 3.1 decides on two numbers per event, the peaks of |v̂₁| and |v̂₂|,
against th₁(v̄), th₂(v̄).  On the simulated suite that leaves most small
potholes and road joints unfound at precision 0.95, although the signals
around them still tell them from the rough road and sunk manholes: the rear
wheel meets the same spot one wheelbase later (``SuspDeflRL``), and the shape
of the deflection, heave and roll traces over a few metres differs.  The
thesis proposes "machine learning techniques to determine optimal thresholds"
(§8.3); this module is that, kept inside Algorithm 3.1's frame:

1. **candidates** come from ŵ as in Algorithm 3.1, at a lower threshold: a
   sample whose ``max(|v̂₁|, |v̂₂|) / th₂(v)`` exceeds ``c0`` and is the largest
   within ±``peak_m``;
2. **the decision** is a boosted tree ensemble (:mod:`onboard.detection.trees`)
   on a window of the signals around the candidate, on the odometer: v̂₁, v̂₂,
   the rate of each suspension deflection, the body acceleration and roll rate
   (less their window mean, so a sensor bias is not a feature), plus the speed
   and the level of ŵ around (the quantile context of
   :class:`~onboard.detection.algorithm31.AnomalyDetector`), and where the
   model file has a template bank the whitened matched filters' score of each
   kind of feature (:mod:`onboard.detection.templates`: small and large
   potholes and sunk manholes on either side, bumps, joints), which tell a
   small pothole from a sunk manhole where a plain window of samples cannot;
   the model's probability against its threshold — or, where the caller says a confirmed
   anomaly of the cloud's map lies at the candidate's onset (:attr:`WindowDetector.known_threshold_at`,
   :mod:`onboard.detection.known`), against the lower threshold it gives there;
3. accepted candidates closer than ``nms_m`` (a pothole and its rear-axle
   echo, 2.87 m on) keep the most probable one; on a car whose wheelbase is
   longer than the training car's, ``nms_m`` grows by the difference and an
   accepted candidate up to one wheelbase + ``ECHO_TAIL_M`` after a group's
   first is the rear axle's echo (Algorithm 3.1's echo test), and on any car the
   rear deflections are read one wheelbase on (:attr:`WindowDetector.rear_shift_m`); one
   confirmed anomaly of the map gives one report: the candidates at its cluster join one group,
   and one the map helped is dropped where its cluster's anomaly was reported just before;
4. **the label** comes from a second, multi-class ensemble on the same window
   where the model file has one (trained on the true kinds of the positive
   candidates); else it is Algorithm 3.1's rule
   (:func:`~onboard.detection.algorithm31.classify`, lines 4–19, with th₂
   lowered to the candidate's peak when the model found an anomaly below it).
   On weak candidates the rule's two-sides test calls many one-sided small
   potholes road joints: with one front deflection sensor the far wheel's v̂
   carries the near one's through the body.

Pure: arrays in, :class:`~onboard.detection.algorithm31.Detection` out, time
and odometer given by the caller.  The layout of the feature window is stored
in the model file (:meth:`WindowLayout.to_meta`), so a model is only ever run on
the features it was trained on; ``replay/sim/train_detector.py`` trains one.
"""
from __future__ import annotations

import ast
import logging
import math
from collections import deque
from dataclasses import asdict, dataclass, field, replace
from functools import cached_property
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from onboard.detection.algorithm31 import Detection, DetectorConfig, _interp, classify
from onboard.detection.modebanks import ModeBanks, check_like, mode_thresholds
from onboard.detection.plantid import HopBands
from onboard.detection.templates import TemplateBank
from onboard.detection.trees import TreeEnsemble
from onboard.errors import ConfigError

log = logging.getLogger(__name__)

DEFAULT_CHANNELS = ("SuspDeflFL", "SuspDeflRL", "BodyAccelZ", "RollRate")
LABELS = {"large_pothole_left", "large_pothole_right", "small_pothole_left", "small_pothole_right",
          "speed_bump", "road_joint"}
CONTEXT_FEATURES = 7
REAR_DEFLECTIONS = ("SuspDeflRL", "SuspDeflRR")
PLANT_BLOCK = 100                      # rows handed to the wheel-hop bands at a time (1 s at 100 Hz)
#: on a car with a longer wheelbase than the training car's, an accepted candidate up to this far past one
#: wheelbase after a group's first one is the rear axle meeting the same feature: its peak in ŵ lay
#: 0.4–1.35 m past the wheelbase for bumps and large potholes (3.60 m wheelbase, docs/estimation.md)
ECHO_TAIL_M = 1.5


@dataclass(frozen=True)
class WindowLayout:
    """Where candidates come from and what window of signals the model sees (metres of odometer)."""

    channels: tuple[str, ...] = DEFAULT_CHANNELS
    # candidate: max(|v̂₁|, |v̂₂|) ≥ c0 · th₂(v).  0.3 for new models (the default car's): at 0.45 a
    # sixth of the small potholes on class A roads made no candidate at all (benchmarks/candidate_coverage.py);
    # the older shipped models keep the 0.45 their layouts record
    c0: float = 0.3
    peak_m: float = 1.5               # ... and the largest within ± peak_m
    grid_from_m: float = -3.6         # the window, relative to the candidate
    grid_to_m: float = 4.0            # (reaches the rear axle's echo, one wheelbase on)
    grid_step_m: float = 0.15
    context_behind_m: float = 30.0    # the ŵ level around: this far behind ...
    context_ahead_m: float = 5.0      # ... and this far past the window's end
    exclude_from_m: float = -4.0      # the candidate's own stretch, left out of the level
    exclude_to_m: float = 5.0
    nms_m: float = 3.5                # accepted candidates this close: keep the most probable
    onset_fraction: float = 0.3       # onset: walk back from the peak while |ŵ| ≥ this × peak
    positive_from_m: float = -2.5     # training: a true anomaly at s_c + [from, to] makes it positive
    positive_to_m: float = 1.0
    # the th₂(v) table that normalises |ŵ| (Algorithm 3.1's calibrated one when trained): part of the
    # features, so it belongs to the model, not to the detector config a user may change
    norm_speeds_mps: tuple[float, ...] = DetectorConfig().speeds_mps
    norm_th2_mps: tuple[float, ...] = DetectorConfig().th2_mps
    # the whitened matched filters' family scores appended to the window (onboard/detection/templates.py;
    # the bank itself is in the model file): how many, 0 for none
    templates: int = 0
    # the rear-axle bank's family scores, appended after those (0 for none): the same kinds of feature
    # matched where the rear axle meets them, one wheelbase on (the bank is in the model file)
    rear_templates: int = 0
    # the car's wheel-hop bands (onboard/detection/plantid.py) appended after the template scores: band
    # edges as fractions of the vehicle file's wheel-hop frequency, () for none; their averaging time
    plant_bands: tuple[float, ...] = ()
    plant_tau_s: float = 30.0

    def __post_init__(self) -> None:
        if not self.channels:
            raise ConfigError("detector window: no channels")
        if len(self.norm_speeds_mps) != len(self.norm_th2_mps) or not all(x > 0 for x in self.norm_th2_mps):
            raise ConfigError("detector window: norm_speeds_mps and norm_th2_mps must pair up, th2 > 0")
        if not (self.grid_step_m > 0 and self.grid_to_m > self.grid_from_m and self.peak_m > 0 and self.c0 > 0):
            raise ConfigError("detector window: need grid_step_m > 0, grid_to_m > grid_from_m, peak_m > 0, c0 > 0")
        if self.plant_bands and (len(self.plant_bands) < 3 or not self.plant_tau_s > 0):
            raise ConfigError("detector window: plant_bands needs at least 3 edges (2 bands), plant_tau_s > 0")

    def th2(self, v: float) -> float:
        return _interp(v, self.norm_speeds_mps, self.norm_th2_mps)

    @cached_property
    def grid(self) -> np.ndarray:
        n = int(round((self.grid_to_m - self.grid_from_m) / self.grid_step_m)) + 1
        g = self.grid_from_m + self.grid_step_m * np.arange(n)
        g.flags.writeable = False
        return g

    @cached_property
    def defl_columns(self) -> np.ndarray:
        """Which channels are suspension deflections (they enter as rates)."""
        return np.array([c for c, name in enumerate(self.channels) if name.startswith("SuspDefl")], np.intp)

    @property
    def n_features(self) -> int:
        return ((2 + len(self.channels)) * len(self.grid) + CONTEXT_FEATURES + self.templates + self.rear_templates
                + self.n_plant)

    @property
    def n_plant(self) -> int:
        """How many wheel-hop band features (one per band and deflection channel)."""
        return max(len(self.plant_bands) - 1, 0) * len(self.defl_columns)

    @cached_property
    def lag_m(self) -> float:
        """How far past a candidate the car must be before it is judged."""
        return max(self.grid_to_m, self.exclude_to_m) + self.context_ahead_m

    def to_meta(self) -> dict[str, str]:
        d = asdict(self)
        return {f"layout.{k}": (",".join(v) if k == "channels" else repr(v)) for k, v in d.items()}

    @classmethod
    def from_meta(cls, meta: dict[str, str]) -> "WindowLayout":
        kw: dict[str, Any] = {}
        for k, v in meta.items():
            if not k.startswith("layout."):
                continue
            name = k[len("layout."):]
            if name not in cls.__dataclass_fields__:
                raise ConfigError(f"detector model: unknown layout key {name!r}")
            try:
                kw[name] = tuple(v.split(",")) if name == "channels" else ast.literal_eval(v)
            except (ValueError, SyntaxError):
                raise ConfigError(f"detector model: layout key {name!r} has a bad value {v!r}") from None
        try:
            return cls(**kw)
        except (TypeError, ValueError) as e:     # a value of the wrong kind (a string for a number, …)
            raise ConfigError(f"detector model: bad layout ({e})") from None


_CONTEXT_Q = np.array((0.5, 0.9, 0.98))


def quantiles(x: np.ndarray, q: np.ndarray = _CONTEXT_Q) -> np.ndarray:
    """``np.quantile(x, q)`` (the default, linear rule), bit for bit, at under half its cost:
    one partition at the neighbouring order statistics and numpy's own interpolation."""
    n = len(x)
    vi = (n - 1) * q
    prev = np.floor(vi)
    gamma = vi - prev
    lo = prev.astype(np.intp)
    hi = np.minimum(lo + 1, n - 1)
    p = np.partition(x, np.unique(np.concatenate([lo, hi])))
    a, b = p[lo], p[hi]
    d = b - a
    return np.where(gamma >= 0.5, b - d * (1 - gamma), a + d * gamma)


def _diff(f: np.ndarray) -> np.ndarray:
    """``np.gradient(f, axis=0)`` for ``len(f) ≥ 2``, the same numbers, without its generic set-up
    (central differences inside, one-sided at the ends; a window is judged on every candidate)."""
    out = np.empty_like(f, dtype=float)
    out[1:-1] = (f[2:] - f[:-2]) / 2.0
    out[0] = f[1] - f[0]
    out[-1] = f[-1] - f[-2]
    return out


def window_features(layout: WindowLayout, i: int, t: np.ndarray, s: np.ndarray, v: np.ndarray, w: np.ndarray,
                    ch: np.ndarray, a: np.ndarray, rear_shift_m: float = 0.0) -> np.ndarray:
    """The model's input for the candidate at sample ``i`` of the buffered arrays.

    ``w`` (K, 2) is ŵ, ``ch`` (K, C) the raw channels of ``layout.channels``, ``a`` the
    normalised ŵ magnitude max(|v̂₁|, |v̂₂|)/th₂(v).  Deflections enter as rates
    (m/s), the other channels less their mean over the window.  ``rear_shift_m``: the
    rear deflections (``SuspDeflRL``, ``SuspDeflRR``) are read that much further on, so
    that on a car whose wheelbase is not the training car's the rear wheel's hit lands
    where the model learned it (the car's wheelbase less the training car's).
    """
    sc = s[i]
    xs = sc + layout.grid
    xr = xs + rear_shift_m if rear_shift_m else xs
    # the window's own stretch (1 m of margin keeps the rates' one-sided ends out of the interpolation)
    g0 = max(int(np.searchsorted(s, min(xs[0], xr[0]) - 1.0, 'left')) - 1, 0)
    g1 = min(int(np.searchsorted(s, max(xs[-1], xr[-1]) + 1.0, 'right')) + 1, len(s))
    sg, tg = s[g0:g1], t[g0:g1]
    parts = [np.interp(xs, sg, w[g0:g1, 0]), np.interp(xs, sg, w[g0:g1, 1])]
    dt = _diff(tg) if len(tg) > 1 else np.ones(1)
    dt = np.where(dt > 0, dt, np.nan)
    dcols = layout.defl_columns
    if len(tg) > 1:          # all deflection rates in one pass (column by column, the same numbers)
        rates = np.nan_to_num(_diff(ch[g0:g1, dcols]) / dt[:, None])
    else:
        rates = np.zeros((1, len(dcols)))
    r = 0
    for c, name in enumerate(layout.channels):
        if r < len(dcols) and dcols[r] == c:
            parts.append(np.interp(xr if name in REAR_DEFLECTIONS else xs, sg, rates[:, r]))
            r += 1
        else:
            g = np.interp(xs, sg, ch[g0:g1, c])
            parts.append(g - g.mean())
    lo = int(np.searchsorted(s, sc - layout.context_behind_m, 'left'))
    hi = int(np.searchsorted(s, sc + layout.lag_m, 'right'))
    ss, aa = s[lo:hi], a[lo:hi]
    keep = (ss < sc + layout.exclude_from_m) | (ss > sc + layout.exclude_to_m)
    q = quantiles(aa[keep]) if keep.any() else np.zeros(3)
    ctx = [v[i], a[i], q[0], q[1], q[2], a[i] / (q[1] + 1e-3), float(keep.sum()) / max(len(keep), 1)]
    return np.concatenate(parts + [np.asarray(ctx, float)])


def chain_best(s: np.ndarray, p: np.ndarray, threshold: float | np.ndarray, nms_m: float) -> list[int]:
    """Batch form of the streaming suppression: of the candidates (in odometer order) with
    ``p ≥ threshold`` (one threshold, or one per candidate), chains whose neighbours lie within
    ``nms_m`` keep their most probable one."""
    out: list[int] = []
    best, last = None, -math.inf
    for k in np.nonzero(np.asarray(p) >= threshold)[0]:
        if best is not None and s[k] - last > nms_m:
            out.append(best)
            best = None
        if best is None or p[k] > p[best]:
            best = int(k)
        last = s[k]
    if best is not None:
        out.append(best)
    return out


@dataclass
class WindowStats:
    candidates: int = 0
    accepted: int = 0
    suppressed: int = 0
    reported: int = 0
    echoes_suppressed: int = 0     # accepted where the rear axle met a reported one (a longer car than the training car)
    known_accepted: int = 0        # accepted only because the cloud's map has a confirmed anomaly there


def trained_wheelbase(model: TreeEnsemble, rear_bank: TemplateBank | None = None) -> float | None:
    """The wheelbase of the car a model was trained on: its ``training.wheelbase_m``, else its
    rear-axle bank's offset; None where the model file records neither (an older model)."""
    text = model.meta.get("training.wheelbase_m")
    if text is not None:
        try:
            wb = float(text)
        except ValueError:
            raise ConfigError(f"detector model: bad training.wheelbase_m {text!r}") from None
        if not (math.isfinite(wb) and wb > 0):
            raise ConfigError(f"detector model: training.wheelbase_m must be positive, got {text!r}")
        return wb
    if rear_bank is not None and rear_bank.axle_offset_m > 0:
        return rear_bank.axle_offset_m
    return None


@dataclass
class CollectedCandidate:
    """A candidate as the trainer sees it (collect mode: no model)."""

    t: float
    s: float
    features: np.ndarray


@dataclass
class JudgedCandidate:
    """A candidate the model judged, accepted or not (:attr:`WindowDetector.judged`, a diagnostic):
    where the front axle met it (the onset, as a report's time), the model's probability and the
    label it would carry."""

    t_onset: float
    s: float
    p: float
    label: str


@dataclass
class _Pending:
    idx: int            # absolute sample index
    s: float
    rear_idx: int | None = None     # absolute index of the row where the rear axle meets it (rear bank)
    mode: int | None = None         # the damping mode in force when it was found (which bank judges it)


class WindowDetector:
    """Streaming Algorithm 3.1 with the learned decision; the interface of
    :class:`~onboard.detection.algorithm31.AnomalyDetector` plus the raw channels.

    ``model=None`` is collect mode (for training): every candidate's features are
    kept in :attr:`collected` and nothing is reported.
    """

    def __init__(self, cfg: DetectorConfig, model: TreeEnsemble | None, layout: WindowLayout | None = None,
                 threshold: float | None = None, label_model: TreeEnsemble | None = None,
                 bank: TemplateBank | None = None, plant: HopBands | None = None,
                 rear_bank: TemplateBank | None = None, wheelbase_m: float | None = None,
                 trained_wheelbase_m: float | None = None, bank_mode: int | None = None,
                 mode_banks: Mapping[int, ModeBanks] | None = None,
                 mode_map: Mapping[int, int] | None = None) -> None:
        """``plant``: the car's wheel-hop bands, where the layout reads them
        (:func:`~onboard.detection.plantid.HopBands` on the vehicle file's wheel-hop frequency).
        ``rear_bank``: a bank aligned where the rear axle meets the feature (its ``axle_offset_m``
        past the candidate), on some of the layout's channels, where the layout reads one.
        ``wheelbase_m``: the car's (vehicle file); where it is not the wheelbase the model was
        trained on (:func:`trained_wheelbase`), the rear axle's signals are read that much further
        on (:attr:`rear_shift_m`) and a rear-axle echo is merged that much further on.
        ``trained_wheelbase_m``: in collect mode (no model), the wheelbase the rear reads are aligned
        to (the trainer's base car, when each drive is another car of a family: ``--family``).
        ``bank_mode``: the damping mode ``bank`` and ``rear_bank`` were built in; ``mode_banks``: the
        banks of other modes (:mod:`onboard.detection.modebanks`), each like the model's own.  A
        candidate is judged with the banks of the mode in force when it was found
        (:meth:`set_damping_mode`); a mode without banks of its own is judged with the model's.
        ``mode_map``: the car's mode → the mode of the banks (and threshold) that judge it, where the
        car's dampers are not the banks' car's (:func:`~onboard.detection.modebanks.bank_modes_for`)."""
        lay = layout or (WindowLayout.from_meta(model.meta) if model is not None else WindowLayout())
        if lay.n_plant != (plant.n_features if plant is not None else 0) or (
                plant is not None and plant.channels != len(lay.defl_columns)):
            raise ConfigError(f"detector: the layout appends {lay.n_plant} wheel-hop band features, the detector "
                              f"was given {plant.n_features if plant is not None else 'none'}")
        if lay.templates != (bank.n_features if bank is not None else 0):
            raise ConfigError(f"detector: the layout appends {lay.templates} template scores, the model file's "
                              f"bank gives {bank.n_features if bank is not None else 'none'}")
        if bank is not None and bank.channels != lay.channels:
            raise ConfigError(f"detector template bank: channels {bank.channels} are not the layout's {lay.channels}")
        if lay.rear_templates != (rear_bank.n_features if rear_bank is not None else 0):
            raise ConfigError(f"detector: the layout appends {lay.rear_templates} rear-axle template scores, the "
                              f"model file's rear bank gives {rear_bank.n_features if rear_bank is not None else 'none'}")
        if rear_bank is not None and (set(rear_bank.channels) - set(lay.channels) or not rear_bank.axle_offset_m > 0):
            raise ConfigError(f"detector rear-axle bank: channels {rear_bank.channels} not all the layout's, or "
                              f"no axle offset ({rear_bank.axle_offset_m} m)")
        explicit = threshold is not None
        if model is not None:
            layout = layout or WindowLayout.from_meta(model.meta)
            if model.n_features != layout.n_features:
                raise ConfigError(f"detector model has {model.n_features} features, its layout {layout.n_features}")
            if threshold is None:
                if "threshold" not in model.meta:
                    raise ConfigError("detector model: no decision threshold recorded; give one")
                try:
                    threshold = float(model.meta["threshold"])
                except ValueError:
                    raise ConfigError(f"detector model: bad threshold {model.meta['threshold']!r}") from None
            if not 0.0 < threshold < 1.0:
                raise ConfigError(f"detector model: threshold must be in (0, 1), got {threshold}")
        if label_model is not None:
            if label_model.n_features != (layout or WindowLayout()).n_features or len(label_model.classes) < 2:
                raise ConfigError("detector label model: its features or classes do not fit the layout")
            unknown = set(label_model.classes) - LABELS
            if unknown:
                raise ConfigError(f"detector label model: unknown labels {sorted(unknown)}")
        self.cfg = cfg
        self.model = model
        self.label_model = label_model
        self.layout = layout or WindowLayout()
        self.bank = bank
        self.rear_bank = rear_bank
        self.bank_mode = bank_mode
        self.mode_banks: dict[int, ModeBanks] = dict(mode_banks or {})
        for m, (front, rear) in self.mode_banks.items():
            check_like(bank, front, f"detector: damping mode {m}'s template bank")
            check_like(rear_bank, rear, f"detector: damping mode {m}'s rear-axle bank")
        self.mode_map: dict[int, int] = dict(mode_map or {})
        self._damping_mode: int | None = bank_mode
        self._unbanked: set[int] = set()     # modes met without banks of their own (logged once each)
        if rear_bank is not None:
            self._rear_cols = np.array([self.layout.channels.index(c) for c in rear_bank.channels], np.intp)
            self._rear_defl = np.array([j for j, c in enumerate(rear_bank.channels) if c.startswith("SuspDefl")],
                                       np.intp)
            self._rear_all = tuple(rear_bank.channels) == tuple(self.layout.channels)
        self.plant = plant
        self.threshold = threshold
        #: the model's thresholds for damping modes that have their own (a threshold given overrides them)
        self.mode_thresholds = {} if (explicit or model is None) else mode_thresholds(model.meta)
        trained = trained_wheelbase(model, rear_bank) if model is not None else trained_wheelbase_m
        for what, wb in (("wheelbase", wheelbase_m), ("training wheelbase", trained_wheelbase_m)):
            if wb is not None and not (math.isfinite(wb) and wb > 0):
                raise ConfigError(f"detector: {what} must be a positive number of metres, got {wb}")
        #: how much further on than the training car's the car's rear axle meets what the front met
        self.rear_shift_m = (wheelbase_m - trained) if (wheelbase_m is not None and trained is not None) else 0.0
        self._rear_offset_m = (rear_bank.axle_offset_m + self.rear_shift_m) if rear_bank is not None else 0.0
        self._nms_m = self.layout.nms_m + max(self.rear_shift_m, 0.0)
        # the trees learned to turn the rear axle's echo down at the training car's wheelbase; past it
        # (a longer car) the echo test of Algorithm 3.1 does: how far after a group's first candidate
        self._echo_to_m = (wheelbase_m + ECHO_TAIL_M) if (wheelbase_m is not None and self.rear_shift_m > 0) \
            else -math.inf
        self._lag_m = self.layout.lag_m + max(self.rear_shift_m, 0.0)    # the shifted rear rows are in too
        self.stats = WindowStats()
        self.collected: list[CollectedCandidate] = []
        #: set to a list to have every judged candidate recorded there (benchmarks/cloud_prior.py); None: not
        self.judged: list[JudgedCandidate] | None = None
        #: the cloud's map, as the caller places it: given the odometer of a candidate's onset, the
        #: threshold to judge it against there and the confirmed anomaly's cluster id, or None for the
        #: model's own. Called only for a candidate below the model's threshold. None: no map.
        self.known_threshold_at: Callable[[float], tuple[float, str] | None] | None = None
        self.reset()

    @property
    def channels(self) -> tuple[str, ...]:
        return self.layout.channels

    def set_damping_mode(self, mode: int) -> None:
        """The damping mode now in force (``DampingModeActual``): candidates found from now on are
        judged with its template banks (those of the mode :attr:`mode_map` gives), where the model file
        holds them."""
        mode = self.mode_map.get(mode, mode)
        self._damping_mode = mode
        if (self.bank is not None and self.bank_mode is not None and mode != self.bank_mode
                and mode not in self.mode_banks and mode not in self._unbanked):
            self._unbanked.add(mode)
            log.info("detector model has no template bank for damping mode %d (it has %s): its mode-%s bank "
                     "judges; `v2c2v sim fit-bank MODEL --vehicle FILE --modes all` builds them", mode,
                     ", ".join(map(str, sorted({*self.mode_banks, *([] if self.bank_mode is None else [self.bank_mode])}))),
                     self.bank_mode)

    def _banks(self, mode: int | None) -> tuple[TemplateBank | None, TemplateBank | None]:
        """The (front, rear) banks that judge a candidate found in ``mode``."""
        if mode is not None and mode != self.bank_mode and mode in self.mode_banks:
            return self.mode_banks[mode]
        return self.bank, self.rear_bank

    @property
    def nms_m(self) -> float:
        """How far apart (odometer, m) two accepted candidates must lie to be two reports."""
        return self._nms_m

    def reset(self) -> None:
        """Forget the buffer and everything undecided (after a sensor outage)."""
        # one row per tick: t, s, v, v̂₁, v̂₂, a, then the channels; rows [0, _n) hold samples
        # _base, _base+1, …; old rows are shifted out in blocks (_trim), so a window is a view
        self._buf = np.empty((4096, 6 + len(self.layout.channels)))
        self._n = 0
        self._base = 0                 # absolute index of the buffer's first row
        # (absolute index, odometer) of the samples above c0 not yet tested for a peak, in order: a
        # sample is tested once the car is peak_m past it (those below c0 are never candidates)
        self._untested: deque[tuple[int, float]] = deque()
        self._pending: deque[_Pending] = deque()
        self._group: list[tuple[float, Detection]] = []
        self._group_last_s = -math.inf
        self._group_first_s = -math.inf
        # the map's clusters at the open group's candidates' onsets; and, for the reports made lately,
        # (the odometer of the group's last candidate, the map's cluster there): one known anomaly,
        # one report, whichever candidate came first
        self._group_clusters: set[str] = set()
        self._served: deque[tuple[float, str]] = deque()
        self._s_now = 0.0
        self._plant_next = 0           # absolute index of the first row the wheel-hop bands have not had
        # per channel: the absolute index of the first of its rows since held (no new frame), or None
        self._held_from: list[int | None] = [None] * len(self.layout.channels)
        self._holding = False
        self._bridge = 0               # ticks missed in a short pause, filled in at the next step
        if self.plant is not None:
            self.plant.restart()

    # ------------------------------------------------------------------
    def step(self, t: float, s: float, v: float, w1: float, w2: float, channels: Sequence[float],
             held: tuple[bool, ...] | None = None) -> list[Detection]:
        """Feed one tick (time, odometer, speed, v̂₁, v̂₂, raw channel values); return what is decided.

        ``held[c]``: channel ``c`` got no new frame since the last tick (a frame lost on the bus), so its
        value repeats the last one; once a new sample comes, the held rows are filled in by linear
        interpolation between the samples on either side, before any window holding them is judged."""
        cfg, lay = self.cfg, self.layout
        self._s_now = s
        if self._bridge:
            self._fill_bridge(t, s, v, w1, w2, channels)
        if self._n == len(self._buf):
            self._trim(s, force=True)
        ok = v >= cfg.min_speed_mps and math.isfinite(w1) and math.isfinite(w2)
        a = max(abs(w1), abs(w2)) / lay.th2(v) if ok else 0.0
        self._buf[self._n] = (t, s, v, w1, w2, a, *channels)
        if held is not None or self._holding:
            self._mend_held(held)
        if a > lay.c0:
            self._untested.append((self._base + self._n, s))
        self._n += 1
        untested, passed = self._untested, s - lay.peak_m
        while untested and untested[0][1] <= passed:
            self._test_peak(untested.popleft()[0])
        out: list[Detection] = []
        after = self.bank.rows_after if self.bank is not None else 0
        while (self._pending and s >= self._pending[0].s + self._lag_m
               and self._base + self._n - 1 - self._pending[0].idx >= after
               and (self.rear_bank is None or self._rear_ready(self._pending[0], s))):
            out += self._judge(self._pending.popleft())
        if self._group and s > (max(self._group_last_s + self._nms_m, self._group_first_s + self._echo_to_m,
                                    self._group_first_s + self._known_hold_m())
                                + self._lag_m + lay.peak_m):
            out += self._emit_group()
        if self.plant is not None and self._base + self._n - self._plant_next >= PLANT_BLOCK:
            self._feed_plant()
        if self._n > 3072:
            self._trim(s)
        return out

    def flush(self) -> list[Detection]:
        """End of data: judge what waits, on the window there is."""
        out: list[Detection] = []
        while self._untested:
            self._test_peak(self._untested.popleft()[0])
        while self._pending:
            out += self._judge(self._pending.popleft())
        out += self._emit_group()
        return out

    # ------------------------------------------------------------------
    def _test_peak(self, j: int) -> None:
        k = j - self._base
        buf = self._buf
        a = buf[k, 5]
        if a <= self.layout.c0:
            return
        # the quick refusal: a neighbour within ± peak_m that is larger (or, before it, as large) means
        # this is not the first largest (most samples above c0 on a rough road are on a slope)
        pk = self.layout.peak_m
        if k + 1 < self._n and buf[k + 1, 5] > a and buf[k + 1, 1] <= buf[k, 1] + pk:
            return
        if k >= 1 and buf[k - 1, 5] >= a and buf[k - 1, 1] >= buf[k, 1] - pk:
            return
        s = buf[:self._n, 1]
        lo = int(np.searchsorted(s, s[k] - self.layout.peak_m, "left"))
        hi = int(np.searchsorted(s, s[k] + self.layout.peak_m, "right"))
        if lo + int(np.argmax(buf[lo:hi, 5])) != k:      # not the (first) largest within ± peak_m
            return
        self.stats.candidates += 1
        self._pending.append(_Pending(j, float(s[k]), mode=self._damping_mode))

    def _rear_ready(self, c: _Pending, s_now: float) -> bool:
        """Whether the rows the rear-axle bank reads for ``c`` are all in."""
        rb = self.rear_bank
        assert rb is not None                   # asked only of a detector with a rear-axle bank
        if s_now < c.s + self._rear_offset_m:
            return False
        if c.rear_idx is None:
            k = int(np.searchsorted(self._buf[:self._n, 1], c.s + self._rear_offset_m, "left"))
            c.rear_idx = self._base + min(k, self._n - 1)
        return self._base + self._n - 1 - c.rear_idx >= rb.rows_after

    def _judge(self, c: _Pending) -> list[Detection]:
        buf = self._buf[:self._n]
        i = c.idx - self._base
        lo = min(int(np.searchsorted(buf[:, 1], c.s - self.layout.context_behind_m - 1.0, "left")), i)
        b = buf[lo:]
        t, s, v, w, ch, a = b[:, 0], b[:, 1], b[:, 2], b[:, 3:5], b[:, 6:], b[:, 5]
        i -= lo
        x = window_features(self.layout, i, t, s, v, w, ch, a, self.rear_shift_m)
        bank, rb = self._banks(c.mode)
        if bank is not None:
            x = np.concatenate([x, bank.features(t, ch, self.layout.defl_columns, i, float(v[i]))])
        if rb is not None:
            k = min(int(np.searchsorted(s, s[i] + self._rear_offset_m, "left")), len(s) - 1)
            rch = ch if self._rear_all else ch[:, self._rear_cols]
            x = np.concatenate([x, rb.features(t, rch, self._rear_defl, k, float(v[i]))])
        if self.plant is not None:
            x = np.concatenate([x, self.plant.features()])
        if self.model is None:
            self.collected.append(CollectedCandidate(float(t[i]), float(s[i]), x))
            return []
        p = self.model.probability(x)
        assert self.threshold is not None       # a model's threshold is set in __init__
        det: Detection | None = None
        if self.judged is not None:
            det = self._detection(i, t, s, v, w, x)
            self.judged.append(JudgedCandidate(det.t_onset, float(s[i]), float(p), det.label))
        thr = self.threshold if c.mode is None else self.mode_thresholds.get(c.mode, self.threshold)
        if p < thr:
            if self.known_threshold_at is None:
                return []
            det = det or self._detection(i, t, s, v, w, x)
            known = self.known_threshold_at(det.s_onset)
            if known is None or p < known[0]:
                return []
            self.stats.known_accepted += 1
            det = replace(det, known_cluster=known[1])
        self.stats.accepted += 1
        det = det or self._detection(i, t, s, v, w, x)
        cid = self._cluster_at(det)
        out: list[Detection] = []
        while self._served and self._served[0][0] < c.s - 2.0 * self.cfg.known_radius_m - self._nms_m:
            self._served.popleft()
        if det.known_cluster is not None and any(k == cid for _, k in self._served):
            # the map's anomaly is reported already (its first candidate passed on its own, a few metres
            # before): one anomaly, one report
            self.stats.suppressed += 1
            return []
        if cid is not None and cid in self._group_clusters and (
                det.known_cluster is not None or any(g.known_cluster is not None for _, g in self._group)):
            # the map's anomaly once more, a few metres on: one anomaly, one report (the likeliest)
            self._group.append((p, det))
            self._group_last_s = c.s
            return []
        if self._group and c.s - self._group_last_s > self._nms_m:
            if c.s - self._group_first_s <= self._echo_to_m:      # the rear axle meeting the group's feature
                self.stats.suppressed += 1
                self.stats.echoes_suppressed += 1
                return []
            out = self._emit_group()
        if not self._group:
            self._group_first_s = c.s
        self._group.append((p, det))
        if cid is not None:
            self._group_clusters.add(cid)
        self._group_last_s = c.s
        return out

    def _cluster_at(self, det: Detection) -> str | None:
        """The map's cluster at an accepted candidate's onset: the one that helped it, or, for a candidate
        that passed on its own, the one there is (None without a map or away from its clusters)."""
        if det.known_cluster is not None or self.known_threshold_at is None:
            return det.known_cluster
        hit = self.known_threshold_at(det.s_onset)
        return hit[1] if hit is not None else None

    def _known_hold_m(self) -> float:
        """How far past its first candidate a group that the map helped stays open: twice the map's
        radius (``detector.known_radius_m``), so that every candidate the same known anomaly lowers the
        threshold for joins it and only the likeliest is reported; 0 for a group the map did not help."""
        if any(d.known_cluster is not None for _, d in self._group):
            return 2.0 * self.cfg.known_radius_m
        return 0.0

    def _emit_group(self) -> list[Detection]:
        if not self._group:
            return []
        p, det = max(self._group, key=lambda g: g[0])
        self.stats.suppressed += len(self._group) - 1
        self.stats.reported += 1
        self._served.extend((self._group_last_s, k) for k in sorted(self._group_clusters))
        self._group = []
        self._group_clusters = set()
        return [det]

    def _detection(self, i: int, t, s, v, w, x: np.ndarray) -> Detection:
        """Label and onset of an accepted candidate (features ``x``)."""
        cfg, lay = self.cfg, self.layout
        lo = int(np.searchsorted(s, s[i] - lay.peak_m, 'left'))
        hi = int(np.searchsorted(s, s[i] + lay.peak_m, 'right'))
        a1, a2 = np.abs(w[lo:hi, 0]), np.abs(w[lo:hi, 1])
        v1, v2 = float(a1.max()), float(a2.max())
        mag = np.maximum(np.abs(w[:, 0]), np.abs(w[:, 1]))
        peak = mag[i]
        i0 = i
        while i0 > lo and mag[i0 - 1] >= lay.onset_fraction * peak:
            i0 -= 1
        lead = w[i0, 0] if abs(w[i0, 0]) >= abs(w[i0, 1]) else w[i0, 1]
        vbar = float(v[i0:hi].mean())
        th2 = min(cfg.th2(vbar), 0.999 * max(v1, v2))
        th1 = max(cfg.th1(vbar), th2 * 1.05)
        if self.label_model is not None:
            label = self.label_model.classes[int(np.argmax(self.label_model.probabilities(x)))]
        else:
            label = classify(v1, v2, th1, th2, cfg.th_perc, bool(lead < 0.0)) or "small_pothole_left"
        return Detection(label, float(t[i0]), float(s[i0]), float(t[hi - 1]), v1, v2, vbar)

    def bridge(self, missed: int) -> None:
        """Detection paused for ``missed`` ticks (a burst of lost frames) and goes on: keep the buffer,
        the candidates waiting and the open group; the next step fills the missed rows in by linear
        interpolation between the rows either side, as never-candidates, so that windows across the
        pause keep one row per tick."""
        self._bridge = max(int(missed), 0)

    def _fill_bridge(self, t: float, s: float, v: float, w1: float, w2: float, channels) -> None:
        k, self._bridge = self._bridge, 0
        if self._n == 0:
            return
        if self._n + k + 1 > len(self._buf):
            self._trim(s)
            if self._n + k + 1 > len(self._buf):      # nothing old enough to go: grow
                self._buf = np.concatenate([self._buf, np.empty((self._n + k + 1, self._buf.shape[1]))])
        last = self._buf[self._n - 1]
        new = np.array((t, s, v, w1, w2, 0.0, *channels), float)
        frac = (np.arange(1, k + 1) / (k + 1))[:, None]
        rows = last + frac * (new - last)
        rows[:, 5] = 0.0                              # a filled row is never a candidate
        self._buf[self._n:self._n + k] = rows
        self._n += k

    def _mend_held(self, held: tuple[bool, ...] | None) -> None:
        """Open a held run for each channel that holds at the row just written; close the runs of the
        channels fresh again by interpolating their held rows between the rows on either side."""
        j = self._base + self._n                      # the row just written (absolute)
        hf = self._held_from
        for c in range(len(hf)):
            h = held is not None and held[c]
            if h:
                if hf[c] is None:
                    hf[c] = j
                continue
            start = hf[c]
            if start is None:
                continue
            hf[c] = None
            a, b = start - 1 - self._base, j - self._base           # the fresh rows around the run
            if a >= 0:
                col, buf = 6 + c, self._buf
                frac = (buf[a + 1:b, 0] - buf[a, 0]) / (buf[b, 0] - buf[a, 0])
                buf[a + 1:b, col] = buf[a, col] + frac * (buf[b, col] - buf[a, col])
        self._holding = any(x is not None for x in hf)

    def _feed_plant(self) -> None:
        """Hand the rows since the last block to the wheel-hop bands, as deflection rates."""
        i0 = self._plant_next - self._base
        rows = self._buf[max(i0 - 1, 0):self._n]          # with the row before, for the first difference
        q = rows[:, 6 + self.layout.defl_columns]
        dt = np.diff(rows[:, 0])
        assert self.plant is not None           # fed only where the detector has the bands
        self.plant.push(np.diff(q, axis=0) / np.where(dt > 0, dt, np.nan)[:, None])
        self._plant_next = self._base + self._n

    def _trim(self, s_now: float, force: bool = False) -> None:
        """Shift out the rows no window will need again; grow the buffer if none can go."""
        keep_from = s_now - (self.layout.context_behind_m + self.layout.lag_m + 2 * self.layout.peak_m + 5.0)
        n = int(np.searchsorted(self._buf[:self._n, 1], keep_from, "left"))
        n = min(n, self._untested[0][0] - self._base if self._untested else n, self._n - 1)
        if self.plant is not None:
            n = min(n, max(self._plant_next - self._base - 1, 0))
        if n > 0:
            self._buf[:self._n - n] = self._buf[n:self._n]
            self._n -= n
            self._base += n
        if force and self._n == len(self._buf):
            self._buf = np.concatenate([self._buf, np.empty_like(self._buf)])
