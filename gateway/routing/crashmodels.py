"""Crash-frequency models of thesis §6.2 compared as in Table 6.2, plus the count-data models
of road-safety practice.  Pure: arrays in, fitted models and predictions out.

Data (``../shared/data/hsis-washington``): segment-years with ``lnaadt``, ``lnlength``
(miles), ``speed50`` (speed limit ≥ 50 mph) and ``ShouldWidth04`` (shoulder ≥ 4 ft); the
response is the year's total crash count (fatal and injury counts are too sparse —
0.003 and 0.04 per segment-year — to model on their own; the severity split (6.1) uses
their observed shares).  Models, each ``fit(X, y)`` / ``predict(X)``:

* OLS (6.3)–(6.5);
* quantile regression (6.6) for τ at the middles of N equal intervals, predicted as
  (6.7) ``n = Σ p_k xᵀβ_τk`` — each τ an exact linear programme (scipy HiGHS);
* a neural network (one hidden layer of 20, as §6.2.3.3; scikit-learn);
* the hybrid of §6.2.3.5: fuzzy c-means (3 clusters) on the standardised inputs, one
  network per cluster, each input sent to the network of its nearest centre;
* Poisson and negative-binomial (NB2) regression with a log link — the safety
  performance functions of road-safety practice — by maximum likelihood.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linprog, minimize
from scipy.special import gammaln

FEATURES = ("lnaadt", "lnlength", "speed50", "ShouldWidth04")


def design(X: np.ndarray) -> np.ndarray:
    return np.column_stack([np.ones(len(X)), X])


@dataclass
class OLS:
    name: str = "Ordinary least squares (6.3)"
    beta: np.ndarray | None = None

    def fit(self, X, y):
        self.beta, *_ = np.linalg.lstsq(design(X), y, rcond=None)
        return self

    def predict(self, X):
        return design(X) @ self.beta


@dataclass
class QuantileRegression:
    """(6.6)–(6.7): ``min Σ ρ_τ(y − xᵀβ)`` as an LP with ``y − Xβ = u⁺ − u⁻``, ``u± ≥ 0``."""

    intervals: int = 5
    name: str = "Quantile regression (6.6)–(6.7)"
    betas: list = field(default_factory=list)

    def fit(self, X, y):
        A = design(X)
        n, p = A.shape
        self.taus = (np.arange(self.intervals) + 0.5) / self.intervals
        self.betas = []
        for tau in self.taus:
            c = np.concatenate([np.zeros(p), tau * np.ones(n), (1 - tau) * np.ones(n)])
            A_eq = np.hstack([A, np.eye(n), -np.eye(n)])
            bounds = [(None, None)] * p + [(0, None)] * (2 * n)
            res = linprog(c, A_eq=A_eq, b_eq=y, bounds=bounds, method="highs")
            if not res.success:
                raise RuntimeError(f"quantile regression τ={tau}: {res.message}")
            self.betas.append(res.x[:p])
        return self

    def predict(self, X):
        A = design(X)
        return np.mean([A @ b for b in self.betas], axis=0)     # p_k = 1/N for N equal intervals


def _scaler(X):
    mu, sd = X.mean(axis=0), X.std(axis=0)
    sd[sd == 0] = 1.0
    return mu, sd


@dataclass
class NeuralNet:
    hidden: int = 20
    seed: int = 0
    name: str = "Neural network (20 hidden, §6.2.3.3)"

    def fit(self, X, y):
        from sklearn.neural_network import MLPRegressor
        self.mu, self.sd = _scaler(X)
        self.net = MLPRegressor(hidden_layer_sizes=(self.hidden,), alpha=1e-3, max_iter=3000, early_stopping=True,
                                random_state=self.seed).fit((X - self.mu) / self.sd, y)
        return self

    def predict(self, X):
        return np.maximum(self.net.predict((X - self.mu) / self.sd), 0.0)


def fuzzy_cmeans(Z: np.ndarray, c: int = 3, m: float = 2.0, iters: int = 300, seed: int = 0,
                 tol: float = 1e-8) -> tuple[np.ndarray, np.ndarray]:
    """Bezdek's fuzzy c-means: centres (c, d) and memberships (n, c)."""
    rng = np.random.default_rng(seed)
    U = rng.dirichlet(np.ones(c), len(Z))
    for _ in range(iters):
        W = U ** m
        C = (W.T @ Z) / W.sum(axis=0)[:, None]
        D = np.linalg.norm(Z[:, None, :] - C[None], axis=2) + 1e-12
        Un = 1.0 / ((D[:, :, None] / D[:, None, :]) ** (2 / (m - 1))).sum(axis=2)
        if np.abs(Un - U).max() < tol:
            U = Un
            break
        U = Un
    return C, U


@dataclass
class HybridNet:
    clusters: int = 3
    seed: int = 0
    name: str = "Hybrid: fuzzy c-means + a network per cluster (§6.2.3.5)"

    def fit(self, X, y):
        self.mu, self.sd = _scaler(X)
        Z = (X - self.mu) / self.sd
        self.C, _ = fuzzy_cmeans(Z, self.clusters, seed=self.seed)
        lab = self._nearest(Z)
        self.nets = []
        for k in range(self.clusters):
            sel = lab == k
            self.nets.append(NeuralNet(seed=self.seed).fit(X[sel], y[sel]) if sel.sum() >= 20 else
                             OLS().fit(X[sel] if sel.sum() > 5 else X, y[sel] if sel.sum() > 5 else y))
        return self

    def _nearest(self, Z):
        return np.argmin(np.linalg.norm(Z[:, None, :] - self.C[None], axis=2), axis=1)

    def predict(self, X):
        lab = self._nearest((X - self.mu) / self.sd)
        out = np.zeros(len(X))
        for k, net in enumerate(self.nets):
            sel = lab == k
            if sel.any():
                out[sel] = net.predict(X[sel])
        return np.maximum(out, 0.0)


@dataclass
class PoissonGLM:
    name: str = "Poisson regression (log link)"
    beta: np.ndarray | None = None

    def fit(self, X, y):
        A = design(X)
        f = lambda b: float(np.exp(A @ b).sum() - y @ (A @ b))
        g = lambda b: A.T @ (np.exp(A @ b) - y)
        b0 = np.zeros(A.shape[1]); b0[0] = math.log(max(y.mean(), 1e-6))
        self.beta = minimize(f, b0, jac=g, method="BFGS").x
        return self

    def predict(self, X):
        return np.exp(design(X) @ self.beta)


@dataclass
class NegBinGLM:
    """NB2: ``Var = μ + αμ²``, log link; β and ``ln α`` by maximum likelihood."""

    name: str = "Negative binomial (NB2, log link)"
    beta: np.ndarray | None = None
    alpha: float = 0.0

    def fit(self, X, y):
        A = design(X)

        def nll(th):
            b, la = th[:-1], th[-1]
            a = math.exp(la)
            mu = np.exp(A @ b)
            r = 1.0 / a
            ll = gammaln(y + r) - gammaln(r) - gammaln(y + 1) + r * np.log(r / (r + mu)) + y * np.log(mu / (r + mu))
            return -float(ll.sum())
        start = np.concatenate([PoissonGLM().fit(X, y).beta, [0.0]])
        res = minimize(nll, start, method="L-BFGS-B")
        self.beta, self.alpha = res.x[:-1], math.exp(res.x[-1])
        return self

    def predict(self, X):
        return np.exp(design(X) @ self.beta)


def all_models() -> list:
    return [OLS(), QuantileRegression(), NeuralNet(), HybridNet(), PoissonGLM(), NegBinGLM()]


def poisson_deviance(y: np.ndarray, mu: np.ndarray) -> float:
    """Mean Poisson deviance, the count-data measure (0 for a perfect fit)."""
    mu = np.maximum(mu, 1e-9)
    t = np.where(y > 0, y * np.log(np.where(y > 0, y, 1) / mu), 0.0)
    return float(np.mean(2 * (t - (y - mu))))


def evaluate(models: list, Xtr, ytr, Xte, yte) -> list[dict]:
    """Fit each model on the training part; its held-out RMSE, MAE and mean Poisson deviance."""
    rows = []
    for m in models:
        m.fit(Xtr, ytr)
        p = m.predict(Xte)
        rows.append({"model": m.name, "rmse": float(np.sqrt(np.mean((p - yte) ** 2))),
                     "mae": float(np.mean(np.abs(p - yte))), "deviance": poisson_deviance(yte, p),
                     "train_rmse": float(np.sqrt(np.mean((m.predict(Xtr) - ytr) ** 2)))})
    return rows
