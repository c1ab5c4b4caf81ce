"""Whitened matched filters: how well each kind of road feature explains a candidate's signals.

The learned decision (:mod:`onboard.detection.window`) must tell small
potholes from smooth sunk manholes, and at speed their responses have almost
the same shape (correlation 0.97 at 12–25 m/s,
``benchmarks/confounder_separability.py``).  What tells them apart lies where
the road's own excitation is weak, so it is lost in a plain window of samples
but not in a *whitened* one: for a response h in Gaussian noise of covariance
Σ the best test statistic is the matched filter hᵀΣ⁻¹x, and its square over
hᵀΣ⁻¹h is how much of x the best-scaled h explains, in noise units (the
generalised likelihood ratio of "h is there" against "road only").  With the
road itself as the noise (windows of featureless drives) the detectability of
a small pothole against the best-fitting manhole is d' = 9–15 on class A–B
roads at 12 m/s and 4.5–8 at 20–25 m/s (same benchmark), where a plain
window barely tells them apart.

A :class:`TemplateBank` holds, per speed bin, the whitened responses
g = Σ⁻¹h of a grid of features of each family (small and large potholes and
sunk manholes on either side, speed bumps, road joints) and their norms hᵀΣ⁻¹h;
``replay/sim/template_bank.py`` builds one for a car by simulation, the trainer
stores it in the model file.  :meth:`TemplateBank.features` gives, per
family, log(1 + max over its templates and over time shifts of
max(gᵀx, 0)² / hᵀΣ⁻¹h): one number per family, appended to the decision's window.

A bank may hold the same responses whitened against more than one noise (a
*group* per ISO 8608 road class): class C roads excite the car about four
times as much as class B, and a filter whitened against the wrong road gives
away separation at the true arrival (``benchmarks/template_noise_class.py``).
Each group gives its own eight family scores, for the decision's trees to
weigh by the ŵ level around the candidate.  A group's filters are stored over
the first group's channel scale (``scale`` is that of group 0; the ratio is
folded into the filters), so every template is one column of one product.
The shipped banks hold one group, class B: a second, class C, gained the
decision 0.002 out of fold (``benchmarks/template_groups.py``).

Pure: arrays in, arrays out.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.lib.stride_tricks import as_strided

from onboard.errors import ConfigError

#: the families, in the order of the features
FAMILIES = ("small_left", "small_right", "manhole_left", "manhole_right", "large_left", "large_right",
            "bump", "joint")


@dataclass(frozen=True)
class TemplateBank:
    """Whitened responses of feature templates, per speed bin.

    A template's window runs from ``pre`` samples before the front axle meets the
    feature to ``post`` after; a candidate (the peak of ŵ, a few samples after
    that) is matched at shifts ``lag_lo`` … ``lag_hi`` samples of that alignment.
    Channels are those of the decision's layout (deflections as rates, m/s), each
    less its window mean and over ``scale`` (the road's RMS of that channel).
    """

    channels: tuple[str, ...]
    speeds: np.ndarray            # (B,) m/s, increasing
    scale: np.ndarray             # (B, C)
    filters: np.ndarray           # (B, T, D): Σ⁻¹ h, D = (pre + post) · C, sample-major
    norms: np.ndarray             # (B, T): hᵀ Σ⁻¹ h
    families: tuple[str, ...]     # (T,) one of FAMILIES each
    pre: int = 15
    post: int = 30
    lag_lo: int = -5
    lag_hi: int = 10
    # (T,) the noise group of each template (0 … G-1, each present), () for one group; and the road
    # class each group was whitened against, for the record
    groups: tuple[int, ...] = ()
    noise_classes: tuple[str, ...] = ()
    # where the templates are aligned: the car this far past the candidate (0: the front axle at the
    # feature; the wheelbase: a *rear-axle* bank, its templates aligned where the rear axle meets it)
    axle_offset_m: float = 0.0
    # the product's forms, made once from the arrays (``__post_init__``)
    _n_groups: int = field(init=False, repr=False, compare=False)
    _used: list[int] = field(init=False, repr=False, compare=False)
    _gT: list[np.ndarray] = field(init=False, repr=False, compare=False)
    _gsumT: list[np.ndarray] = field(init=False, repr=False, compare=False)
    _order: np.ndarray = field(init=False, repr=False, compare=False)
    _starts: np.ndarray = field(init=False, repr=False, compare=False)
    _present: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        B, C = len(self.speeds), len(self.channels)
        win = self.pre + self.post
        ok = (B >= 1 and C >= 1 and win >= 2 and self.lag_lo <= self.lag_hi
              and np.isfinite(self.axle_offset_m) and self.axle_offset_m >= 0
              and self.scale.shape == (B, C) and self.filters.shape[0] == B and self.filters.shape[2] == win * C
              and self.norms.shape == self.filters.shape[:2] and len(self.families) == self.filters.shape[1]
              and bool(np.all(np.diff(self.speeds) > 0)) and bool(np.all(self.scale > 0))
              and bool(np.all(self.norms > 0)) and set(self.families) <= set(FAMILIES)
              and bool(np.all(np.isfinite(self.filters))))
        T = self.filters.shape[1] if self.filters.ndim == 3 else 0
        groups = tuple(int(g) for g in self.groups) if len(self.groups) else (0,) * T
        n_groups = max(groups) + 1 if groups else 1
        ok = (ok and len(groups) == T and set(groups) == set(range(n_groups))
              and (not self.noise_classes or len(self.noise_classes) == n_groups))
        if not ok:
            raise ConfigError("detector template bank: inconsistent arrays")
        object.__setattr__(self, "groups", groups)
        object.__setattr__(self, "_n_groups", n_groups)
        # the filters over each channel's scale, as (D, T) per bin, so a window of raw samples is taken
        # as it lies in memory; the mean of each channel is taken out by the filters' sums per channel:
        # ((x - m)/σ)·g = x·(g/σ) - Σ_c m_c Σ_i g_ic/σ_c
        g = self.filters.reshape(B, T, win, C) / self.scale[:, None, None, :]
        # a bin whose windows end early (front-axle templates) has zero filters beyond: those samples are
        # left out of the product
        gT = [g[j].reshape(T, win * C).T for j in range(B)]
        used = [int(np.flatnonzero(np.any(m != 0, axis=1))[-1]) + 1 if np.any(m != 0) else 1 for m in gT]
        object.__setattr__(self, "_used", used)
        object.__setattr__(self, "_gT", [np.ascontiguousarray(m[:u]) for m, u in zip(gT, used)])
        object.__setattr__(self, "_gsumT", [np.ascontiguousarray(g[j].sum(axis=1).T) for j in range(B)])
        # the templates ordered by (group, family), for one reduction per family of each group (a family
        # without templates gives 0)
        fam_idx = np.array([g * len(FAMILIES) + FAMILIES.index(f) for g, f in zip(groups, self.families)])
        order = np.argsort(fam_idx, kind="stable")
        present, starts = np.unique(fam_idx[order], return_index=True)
        object.__setattr__(self, "_order", order)
        object.__setattr__(self, "_starts", starts)
        object.__setattr__(self, "_present", present)

    @property
    def n_features(self) -> int:
        """Eight family scores per noise group."""
        return len(FAMILIES) * self._n_groups

    @property
    def rows_before(self) -> int:
        """Samples before the candidate a window needs (one more for the rates)."""
        return self.pre - self.lag_lo + 1

    @property
    def rows_after(self) -> int:
        """Samples after the candidate a window needs (one more for the rates)."""
        return self.lag_hi + self.post

    def features(self, t: np.ndarray, ch: np.ndarray, defl_columns: np.ndarray, k: int, speed: float) -> np.ndarray:
        """The family scores of a candidate at row ``k`` of ``t`` (K,) and the raw channels ``ch`` (K, C)
        (deflections in m, converted here to rates); rows missing at either end repeat the edge."""
        win = self.pre + self.post
        C = len(self.channels)
        a = k + self.lag_lo - self.pre - 1          # first row needed (one before, for the rates)
        b = k + self.lag_hi - self.pre + win + 1    # one past the last
        lo, hi = max(a, 0), min(b, len(t))
        if lo == a and hi == b:                     # the usual case: central differences in place
            x = np.array(ch[a + 1:b - 1], dtype=float)
            if len(defl_columns):
                dt = t[a + 2:b] - t[a:b - 2]
                with np.errstate(divide="ignore", invalid="ignore"):
                    r = (ch[a + 2:b, defl_columns] - ch[a:b - 2, defl_columns]) / np.where(dt > 0, dt, np.nan)[:, None]
                x[:, defl_columns] = np.nan_to_num(r)
        else:                                       # at the buffer's ends: one-sided rates, the edge repeated
            x = ch[lo:hi].astype(float, copy=True)
            tt = t[lo:hi]
            if len(defl_columns):
                if len(tt) > 1:
                    dt = np.gradient(tt)
                    dt = np.where(dt > 0, dt, np.nan)
                    x[:, defl_columns] = np.nan_to_num(np.gradient(x[:, defl_columns], axis=0) / dt[:, None])
                else:
                    x[:, defl_columns] = 0.0
            x = np.pad(x, ((lo - a, b - hi), (0, 0)), mode="edge")[1:-1]
        # rows a+1 … b-2 hold every shift's window; a window is a contiguous run of x's memory
        x = np.ascontiguousarray(x)
        n_shift = len(x) - win + 1
        j = int(np.argmin(np.abs(self.speeds - speed))) if np.isfinite(speed) else 0
        item = x.itemsize
        segs = as_strided(x, shape=(n_shift, win * C), strides=(C * item, item), writeable=False)
        cs = np.concatenate([np.zeros((1, C)), np.cumsum(x, axis=0)])
        means = (cs[win:] - cs[:-win]) / win        # (shifts, C)
        s = segs[:, :self._used[j]] @ self._gT[j] - means @ self._gsumT[j]      # (shifts, T)
        e = (np.maximum(s, 0.0) ** 2 / self.norms[j][None, :]).max(axis=0)
        out = np.zeros(self.n_features)
        out[self._present] = np.log1p(np.maximum.reduceat(e[self._order], self._starts))
        return out

    # ------------------------------------------------------------------ storage
    def to_arrays(self, prefix: str = "bank.") -> dict[str, np.ndarray]:
        return {prefix + "channels": np.array(self.channels, dtype=str), prefix + "speeds": self.speeds,
                prefix + "scale": self.scale, prefix + "filters": self.filters.astype(np.float32),
                prefix + "norms": self.norms, prefix + "families": np.array(self.families, dtype=str),
                prefix + "window": np.array([self.pre, self.post, self.lag_lo, self.lag_hi], np.int64),
                prefix + "groups": np.array(self.groups, np.int64),
                prefix + "noise_classes": np.array(self.noise_classes, dtype=str),
                prefix + "axle_offset_m": np.array([self.axle_offset_m], float)}

    @classmethod
    def from_arrays(cls, arrs: dict[str, np.ndarray], prefix: str = "bank.", where: str = "model") -> "TemplateBank | None":
        """The bank stored under ``prefix``, or None where the file has none."""
        if prefix + "filters" not in arrs:
            return None
        try:
            pre, post, lo, hi = (int(x) for x in arrs[prefix + "window"])
            return cls(tuple(arrs[prefix + "channels"].tolist()), np.asarray(arrs[prefix + "speeds"], float),
                       np.asarray(arrs[prefix + "scale"], float), np.asarray(arrs[prefix + "filters"], float),
                       np.asarray(arrs[prefix + "norms"], float), tuple(arrs[prefix + "families"].tolist()),
                       pre, post, lo, hi,
                       # files written before groups existed hold one group, whitened against class B
                       tuple(int(g) for g in arrs.get(prefix + "groups", np.zeros(0, np.int64))),
                       tuple(arrs[prefix + "noise_classes"].tolist()) if prefix + "noise_classes" in arrs
                       else ("B",),
                       float(arrs[prefix + "axle_offset_m"][0]) if prefix + "axle_offset_m" in arrs else 0.0)
        except ConfigError:
            raise
        except (KeyError, ValueError, TypeError) as e:
            raise ConfigError(f"{where}: bad template bank ({e})") from None
