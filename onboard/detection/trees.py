"""Boosted tree ensembles as plain arrays: load, save, evaluate (pure numerics).

The learned decision (:mod:`onboard.detection.window`) is trained with
scikit-learn's ``HistGradientBoostingClassifier`` but not run with it: a
single-row ``predict_proba`` costs 5–25 ms there (thread-pool start-up per
call), more than the loop's 10 ms tick, and a pickled estimator is bound to
the scikit-learn version that wrote it.  The trees are exported once to flat
arrays (an ``.npz`` file, no pickle) and evaluated here for all trees at once
by QuickScorer's bit-vector rule (Lucchese et al., SIGIR 2015): every split
whose test sends ``x`` right rules out the leaves of its left subtree, and the
leaf reached is the leftmost one no split rules out.  That is a handful of
numpy operations over all splits, whatever the depth: about 0.04 ms per
candidate (a level-by-level walk, kept for trees of more than 64 leaves,
takes 0.17 ms for 400 trees of depth up to 21).

Semantics are those of scikit-learn's ``TreePredictor`` for numerical
features: go left when ``x[feature] <= threshold``, a NaN goes the way
``missing_left`` says; a class's raw score is its baseline plus the values of
the leaves its trees reach (the learning rate is already in them); the
probability is the logistic of the one score (binary) or the softmax of the
class scores (multi-class).  One file may hold several named ensembles
(:func:`save_models`, :func:`load_models`).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from onboard.errors import ConfigError


_ARRAYS = ("feature", "threshold", "left", "right", "missing_left", "is_leaf", "value")


@dataclass(frozen=True)
class TreeEnsemble:
    """Classification trees, ``T`` trees padded to ``N`` nodes each; tree ``i`` adds to the
    score of class ``tree_class[i]``; ``baseline`` has one entry per score (1: binary).

    ``meta`` carries what the trainer recorded (feature layout, channels,
    decision threshold, class names, training figures); it is stored as string pairs.
    """

    feature: np.ndarray        # (T, N) int32
    threshold: np.ndarray      # (T, N) float64
    left: np.ndarray           # (T, N) int32
    right: np.ndarray          # (T, N) int32
    missing_left: np.ndarray   # (T, N) bool
    is_leaf: np.ndarray        # (T, N) bool
    value: np.ndarray          # (T, N) float64
    baseline: np.ndarray       # (K,) float64
    tree_class: np.ndarray     # (T,) int32, in [0, K)
    depth: int
    meta: dict[str, str] = field(default_factory=dict)
    # evaluation forms, made once from the arrays (``__post_init__``)
    _flat: tuple = field(init=False, repr=False, compare=False)
    _qs: tuple | None = field(init=False, repr=False, compare=False)

    @property
    def n_features(self) -> int:
        return int(self.meta.get("n_features", int(self.feature.max()) + 1))

    @property
    def classes(self) -> list[str]:
        """Class names (multi-class), in score order."""
        return self.meta["classes"].split(",") if "classes" in self.meta else []

    def __post_init__(self) -> None:
        # flat form for evaluation: node k of tree i is i·N + k; a leaf points to itself both ways
        T, N = self.feature.shape
        base = (np.arange(T) * N)[:, None]
        own = base + np.arange(N)[None, :]
        left = np.where(self.is_leaf, own, base + self.left).ravel()
        right = np.where(self.is_leaf, own, base + self.right).ravel()
        child = np.stack([left, right], axis=1).ravel()          # child[2k + go_right]
        object.__setattr__(self, "_flat", (self.feature.ravel(), self.threshold.ravel(), child,
                                           self.missing_left.ravel(), self.value.ravel(), base.ravel(), None))
        object.__setattr__(self, "_qs", self._bitvectors())

    def _bitvectors(self) -> tuple | None:
        """QuickScorer's form: per split (of every tree, in tree order, each tree led by a
        split that never fires) its feature, threshold, NaN way and the mask of the leaves
        left standing when it sends ``x`` right; per tree its first split and its leaves'
        values, left to right.  Built for all trees at once, a node index per step, which
        needs children stored after their parent (as scikit-learn grows them).  None (the
        walk is used) when that does not hold or a tree has more than 64 leaves."""
        T, N = self.feature.shape
        rows = np.arange(T)
        inner = ~self.is_leaf
        reach = np.zeros((T, N), bool)
        reach[:, 0] = True
        for k in range(N):                                   # which nodes the root reaches
            r = rows[reach[:, k] & inner[:, k]]
            if len(r):
                if (self.left[r, k] <= k).any() or (self.right[r, k] <= k).any():
                    return None
                reach[r, self.left[r, k]] = True
                reach[r, self.right[r, k]] = True
        nl = np.ones((T, N), np.int64)                       # leaves under each node, bottom up
        for k in range(N - 1, -1, -1):
            r = rows[reach[:, k] & inner[:, k]]
            nl[r, k] = nl[r, self.left[r, k]] + nl[r, self.right[r, k]]
        if (nl[:, 0] > 64).any():
            return None
        first = np.zeros((T, N), np.int64)                   # rank of each node's leftmost leaf, top down
        for k in range(N):
            r = rows[reach[:, k] & inner[:, k]]
            first[r, self.left[r, k]] = first[r, k]
            first[r, self.right[r, k]] = first[r, k] + nl[r, self.left[r, k]]
        split = reach & inner
        a = np.where(split, first[rows[:, None], np.where(split, self.left, 0)], 0).astype(np.uint64)
        c = np.where(split, nl[rows[:, None], np.where(split, self.left, 0)], 0).astype(np.uint64)
        left_bits = ((np.uint64(1) << c) - np.uint64(1)) << a
        leaf = reach & self.is_leaf
        lv = np.zeros((T, int(nl[:, 0].max()) if T else 1))
        t_idx, n_idx = np.nonzero(leaf)
        lv[t_idx, first[t_idx, n_idx]] = self.value[t_idx, n_idx]
        # one leading sentinel per tree (threshold +inf, NaN left: never sends x right)
        keep = np.concatenate([np.ones((T, 1), bool), split], axis=1).ravel()
        pad = lambda arr, v: np.concatenate([np.full((T, 1), v, arr.dtype), arr], axis=1).ravel()[keep]
        counts = split.sum(axis=1) + 1
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.intp)
        return (pad(self.feature.astype(np.intp), 0), pad(self.threshold, np.inf), pad(self.missing_left, True),
                pad(~left_bits, ~np.uint64(0)), starts, lv)

    def scores(self, x: np.ndarray) -> np.ndarray:
        """Raw scores (K,) of one feature vector ``x``: all trees walked together, a level per step."""
        x = np.asarray(x, float)
        if x.ndim != 1 or len(x) != self.n_features:
            raise ValueError(f"expected {self.n_features} features, got shape {x.shape}")
        nan = bool(np.isnan(x).any())
        if self._qs is not None and len(self.tree_class):
            feat, thr, miss, masks, starts, leafval = self._qs
            xv = x[feat]
            go_right = xv > thr
            if nan:
                go_right = np.where(np.isnan(xv), ~miss, go_right)
            # a split that sends x left keeps every leaf: its mask OR all ones (0 - 1 wraps)
            alive = np.bitwise_and.reduceat(masks | (go_right.astype(np.uint64) - np.uint64(1)), starts)
            lowest = alive & (~alive + np.uint64(1))                   # the leftmost leaf standing
            leaf = np.frexp(lowest.astype(float))[1] - 1
            vals = leafval[np.arange(len(starts)), leaf]
            return self.baseline + np.bincount(self.tree_class, weights=vals, minlength=len(self.baseline))
        feat, thr, child, miss, value, node, _ = self._flat
        for level in range(self.depth):
            xv = x[feat[node]]
            go_right = xv > thr[node]
            if nan:
                go_right = np.where(np.isnan(xv), ~miss[node], go_right)
            nxt = child[2 * node + go_right]
            if level >= 8 and np.array_equal(nxt, node):
                break
            node = nxt
        return self.baseline + np.bincount(self.tree_class, weights=value[node], minlength=len(self.baseline))

    def probability(self, x: np.ndarray) -> float:
        """P(class 1 | x) of a binary ensemble."""
        if len(self.baseline) != 1:
            raise ValueError("probability() is for binary ensembles; use probabilities()")
        return float(1.0 / (1.0 + np.exp(-self.scores(x)[0])))

    def probabilities(self, x: np.ndarray) -> np.ndarray:
        """Class probabilities (K,) of a multi-class ensemble (softmax of the scores)."""
        z = self.scores(x)
        e = np.exp(z - z.max())
        return e / e.sum()

    # ------------------------------------------------------------------
    def to_arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        out = {prefix + k: getattr(self, k) for k in _ARRAYS}
        out[prefix + "baseline"] = np.asarray(self.baseline, float)
        out[prefix + "tree_class"] = self.tree_class
        out[prefix + "depth"] = np.array(self.depth)
        out[prefix + "meta_keys"] = np.array(list(self.meta.keys()), dtype=str)
        out[prefix + "meta_values"] = np.array(list(self.meta.values()), dtype=str)
        return out

    @classmethod
    def from_arrays(cls, arrs: dict[str, np.ndarray], prefix: str = "", where: str = "model") -> "TreeEnsemble":
        need = _ARRAYS + ("baseline", "tree_class", "depth")
        missing = [k for k in need if prefix + k not in arrs]
        if missing:
            raise ConfigError(f"{where}: lacks {', '.join(prefix + k for k in missing)}")
        a = {k: arrs[prefix + k] for k in need}
        shapes = {a[k].shape for k in _ARRAYS}
        if len(shapes) != 1 or len(next(iter(shapes))) != 2:
            raise ConfigError(f"{where}: tree arrays differ in shape")
        T = a["feature"].shape[0]
        K = a["baseline"].size
        if a["tree_class"].shape != (T,) or K < 1 or (T and not 0 <= a["tree_class"].min() <= a["tree_class"].max() < K):
            raise ConfigError(f"{where}: tree classes do not fit the baseline")
        N = a["feature"].shape[1]
        inner = ~a["is_leaf"].astype(bool)
        for k in ("left", "right"):
            if inner.any() and not (0 <= a[k][inner].min() and a[k][inner].max() < N):
                raise ConfigError(f"{where}: {prefix + k} points outside its tree")
        if inner.any() and a["feature"][inner].min() < 0:
            raise ConfigError(f"{where}: negative feature index")
        keys, vals = arrs.get(prefix + "meta_keys", np.array([])), arrs.get(prefix + "meta_values", np.array([]))
        meta = dict(zip(keys.tolist(), vals.tolist()))
        try:
            nf = int(meta.get("n_features", int(a["feature"].max()) + 1 if T else 0))
        except ValueError:
            raise ConfigError(f"{where}: bad n_features {meta['n_features']!r}") from None
        if inner.any() and a["feature"][inner].max() >= nf:
            raise ConfigError(f"{where}: a split reads feature {int(a['feature'][inner].max())} of {nf}")
        return cls(a["feature"].astype(np.int32), a["threshold"].astype(float), a["left"].astype(np.int32),
                   a["right"].astype(np.int32), a["missing_left"].astype(bool), a["is_leaf"].astype(bool),
                   a["value"].astype(float), a["baseline"].astype(float).ravel(), a["tree_class"].astype(np.int32),
                   int(a["depth"]), meta)

    def save(self, path: str | Path) -> None:
        save_models(path, {"": self})

    @classmethod
    def load(cls, path: str | Path) -> "TreeEnsemble":
        """Read a single model written by :meth:`save`; a missing or broken file is a :class:`ConfigError`."""
        return load_models(path)[""]

    @classmethod
    def from_sklearn(cls, clf, meta: dict[str, str] | None = None) -> "TreeEnsemble":
        """Export a fitted ``HistGradientBoostingClassifier`` (numerical features only)."""
        K = int(getattr(clf, "n_trees_per_iteration_", 1))
        trees = [(p[k].nodes, k) for p in clf._predictors for k in range(K)]
        if any(t["is_categorical"].any() for t, _ in trees):
            raise ValueError("categorical splits are not supported")
        T, N = len(trees), max(len(t) for t, _ in trees)
        out = {k: np.zeros((T, N), dt) for k, dt in (("feature", np.int32), ("threshold", float), ("left", np.int32),
                                                    ("right", np.int32), ("missing_left", bool), ("value", float))}
        out["is_leaf"] = np.ones((T, N), bool)
        for i, (t, _) in enumerate(trees):
            n = len(t)
            out["feature"][i, :n] = t["feature_idx"]
            out["threshold"][i, :n] = t["num_threshold"]
            out["left"][i, :n] = t["left"]
            out["right"][i, :n] = t["right"]
            out["missing_left"][i, :n] = t["missing_go_to_left"]
            out["is_leaf"][i, :n] = t["is_leaf"]
            out["value"][i, :n] = t["value"]
        depth = int(max(t["depth"].max() for t, _ in trees)) + 1
        m = {"n_features": str(int(clf.n_features_in_))}
        if K > 1:
            m["classes"] = ",".join(str(c) for c in clf.classes_)
        m |= dict(meta or {})
        return cls(baseline=np.ravel(clf._baseline_prediction).astype(float),
                   tree_class=np.array([k for _, k in trees], np.int32), depth=depth, meta=m, **out)


def save_models(path: str | Path, models: dict[str, "TreeEnsemble"], extra: dict[str, np.ndarray] | None = None) -> None:
    """Write named ensembles to one ``.npz`` (the name "" for a single one), with ``extra`` arrays
    (such as the decision's template bank) under their own keys."""
    arrs: dict[str, np.ndarray] = {"names": np.array(list(models), dtype=str)}
    for name, m in models.items():
        arrs |= m.to_arrays(f"{name}." if name else "")
    clash = set(arrs) & set(extra or {})
    if clash:
        raise ValueError(f"extra arrays clash with the ensembles' keys: {sorted(clash)}")
    stored: dict[str, Any] = arrs | (extra or {})      # Any: numpy's stubs type the keywords as its flags
    np.savez_compressed(path, **stored)


def read_meta(path: str | Path, name: str = "decide") -> dict[str, str]:
    """The metadata of ensemble ``name`` in a model file, without loading its trees (to choose a model)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            names = z["names"].tolist() if "names" in z.files else [""]
            if name not in names:
                name = "" if "" in names else name
            prefix = f"{name}." if name else ""
            if prefix + "meta_keys" not in z.files:
                raise ConfigError(f"detector model {path}: no ensemble {name!r}")
            return dict(zip(z[prefix + "meta_keys"].tolist(), z[prefix + "meta_values"].tolist()))
    except FileNotFoundError:
        raise ConfigError(f"detector model {path}: no such file") from None
    except ConfigError:
        raise
    except Exception as e:        # zip / format errors of a damaged file
        raise ConfigError(f"detector model {path}: unreadable ({e})") from None


def read_arrays(path: str | Path) -> dict[str, np.ndarray]:
    """Every array of a model file; a missing or broken file is a :class:`ConfigError`."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise ConfigError(f"detector model {path}: no such file") from None
    except Exception as e:        # zip / format errors of a damaged file
        raise ConfigError(f"detector model {path}: unreadable ({e})") from None


def with_meta(arrs: dict[str, Any], changes: dict[str, str], name: str = "decide",
              where: str = "model", drop: Iterable[str] = ()) -> dict[str, Any]:
    """A model file's arrays (:func:`read_arrays`) with metadata keys of ensemble ``name`` set (and the
    keys ``drop`` removed); the rest is the same arrays."""
    prefix = f"{name}." if "names" in arrs and name in arrs["names"].tolist() else ""
    if prefix + "meta_keys" not in arrs:
        raise ConfigError(f"detector model {where}: no ensemble {name!r}")
    meta = dict(zip(arrs[prefix + "meta_keys"].tolist(), arrs[prefix + "meta_values"].tolist()))
    gone = set(drop)
    new = {k: v for k, v in meta.items() if k not in gone} | {str(k): str(v) for k, v in changes.items()}
    return arrs | {prefix + "meta_keys": np.array(list(new.keys()), dtype=str),
                   prefix + "meta_values": np.array(list(new.values()), dtype=str)}


def write_arrays(dest: str | Path, arrs: dict[str, Any]) -> None:
    """Write a model file's arrays to ``dest``: aside first, then renamed over it, so a failed write
    leaves the old file whole; a :class:`ConfigError` says why it failed."""
    dest = Path(dest)
    tmp = dest.with_name(dest.name + ".part.npz")
    try:
        np.savez_compressed(tmp, **arrs)
        os.replace(tmp, dest)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise ConfigError(f"detector model {dest}: cannot write ({e.strerror or e})") from None


def update_meta(path: str | Path, changes: dict[str, str], out: str | Path | None = None,
                name: str = "decide") -> dict[str, str]:
    """Set metadata keys of ensemble ``name`` in a model file (or write the result to ``out``); its trees,
    other ensembles and banks are copied unchanged.  Returns the metadata before the change."""
    arrs: dict[str, Any] = read_arrays(path)      # Any: numpy's stubs type savez's keywords as its flags
    before = read_meta(path, name)
    write_arrays(out if out is not None else path, with_meta(arrs, changes, name, str(path)))
    return before


def load_models(path: str | Path, arrs: dict[str, np.ndarray] | None = None) -> dict[str, TreeEnsemble]:
    """Read what :func:`save_models` wrote (from ``arrs`` where already read); a missing or broken
    file is a :class:`ConfigError`."""
    if arrs is None:
        arrs = read_arrays(path)
    names = arrs["names"].tolist() if "names" in arrs else [""]
    return {n: TreeEnsemble.from_arrays(arrs, f"{n}." if n else "", f"detector model {path}") for n in names}
