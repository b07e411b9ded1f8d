"""Interaction ProMP (Maeda et al. 2014/2017): one joint human-robot ProMP per gesture,
with phase estimation, conditioned on the observed frames.

Written here on numpy rather than taken from a library: ``movement_primitives`` (the
maintained ProMP implementation) conditions on via-points of all dimensions at one
phase, while an interaction ProMP needs Gaussian conditioning on a subset of dimensions
(the human's, and the robot's observed past) at many phases, plus a phase estimate --
both a few lines of Gaussian algebra.

Model, per gesture: channels ``c`` (9 human + 7 robot), phase ``s = t / (T - 1)``,
``y_c(s) = phi(s)^T w_c + eps``, ``phi`` normalised Gaussian basis functions, and
``w = [w_1 .. w_C] ~ N(mu_w, Sigma_w)`` fitted over the training demonstrations (ridge
per demonstration, Ledoit-Wolf shrinkage of ``Sigma_w``), ``eps ~ N(0, sigma_c^2)`` the
residual variance. At an anchor the trial's duration ``T`` is estimated (maximum
marginal likelihood of the observed human frames over a grid around the training
durations), then ``w`` is conditioned on the observed human and robot frames (at most
``max_obs`` of them, the most recent), and the robot's future is read at the future
phases (clipped at the end).
"""
from __future__ import annotations

import numpy as np
from sklearn.covariance import LedoitWolf

from .base import last_observed


def basis(phase: np.ndarray, n: int, width: float | None = None) -> np.ndarray:
    """``(len(phase), n)`` normalised Gaussian basis functions on [0, 1]."""
    c = np.linspace(-0.1, 1.1, n)
    h = width or (c[1] - c[0]) ** 2
    B = np.exp(-0.5 * (np.asarray(phase)[:, None] - c[None]) ** 2 / h)
    return B / B.sum(1, keepdims=True)


class InteractionProMP:
    """Joint human-robot ProMP per gesture with phase estimation and conditioning."""

    name = "promp"
    samples = True

    def __init__(self, *, n_basis: int = 15, ridge: float = 1e-6, max_obs: int = 20, durations: int = 21,
                 condition_robot: bool = True):
        self.n_basis, self.ridge, self.max_obs = n_basis, ridge, max_obs
        self.n_durations, self.condition_robot = durations, condition_robot
        self.g: dict[str, dict] = {}

    def fit(self, train) -> "InteractionProMP":
        by: dict[str, list] = {}
        for r in train:
            by.setdefault(r.action, []).append(np.concatenate([r.streams["human"], r.streams["robot"]], 1)
                                               .astype(float))
        for action, demos in by.items():
            W, res = [], []
            for Y in demos:
                P = basis(np.linspace(0, 1, len(Y)), self.n_basis)
                A = P.T @ P + self.ridge * np.eye(self.n_basis)
                w = np.linalg.solve(A, P.T @ Y)                       # (n_basis, C)
                W.append(w.T.reshape(-1))                             # channel-major
                res.append(((Y - P @ w) ** 2).mean(0))
            W = np.stack(W)
            if len(W) > 2:
                cov = LedoitWolf().fit(W).covariance_
            else:   # one or two demonstrations: a broad isotropic prior around them
                cov = np.diag(W.var(0)) + 1e-2 * np.eye(W.shape[1])
            lens = np.array([len(Y) for Y in demos])
            self.g[action] = {"mu": W.mean(0), "cov": cov + 1e-8 * np.eye(W.shape[1]),
                              "noise": np.mean(res, 0) + 1e-6, "C": demos[0].shape[1],
                              "durations": np.linspace(0.7 * lens.min(), 1.3 * lens.max(), self.n_durations)}
        return self

    def _design(self, phases: np.ndarray, channels: np.ndarray, C: int) -> np.ndarray:
        """Rows: one per (phase, channel) observation; columns: the stacked weights."""
        P = basis(np.clip(phases, 0, 1), self.n_basis)
        Psi = np.zeros((len(phases) * len(channels), C * self.n_basis))
        for k, c in enumerate(channels):
            Psi[k::len(channels), c * self.n_basis:(c + 1) * self.n_basis] = P
        return Psi

    def _observations(self, human, robot, observed, anchor):
        idx = np.flatnonzero(observed[:anchor])[-self.max_obs:]
        return idx, np.concatenate([human[idx], robot[idx]], 1)

    def predict(self, human, robot, action, anchor, horizon, observed, *, n_samples=0, rng=None):
        if action not in self.g:
            raise KeyError(f"the ProMP has no training trials of {action!r} (fitted: {sorted(self.g)})")
        g = self.g[action]
        C, Dh = g["C"], human.shape[1]
        last_observed(observed, anchor)
        idx, Y = self._observations(human, robot, observed, anchor)
        hum = np.arange(Dh)
        chans = np.arange(C) if self.condition_robot else hum
        # phase estimate: the duration that best explains the observed human frames
        best, best_ll = float(np.median(g["durations"])), -np.inf
        y_h = Y[:, hum].reshape(-1)
        for T in g["durations"]:
            Psi = self._design(idx / (T - 1), hum, C)
            S = Psi @ g["cov"] @ Psi.T + np.diag(np.tile(g["noise"][hum], len(idx)))
            r = y_h - Psi @ g["mu"]
            L = np.linalg.cholesky(S)
            a = np.linalg.solve(L, r)
            ll = -0.5 * a @ a - np.log(np.diag(L)).sum()
            if np.isfinite(ll) and ll > best_ll:
                best, best_ll = T, ll
        Psi = self._design(idx / (best - 1), chans, C)
        y = Y[:, chans].reshape(-1)
        S = Psi @ g["cov"] @ Psi.T + np.diag(np.tile(g["noise"][chans], len(idx)))
        K = np.linalg.solve(S, Psi @ g["cov"]).T
        mu = g["mu"] + K @ (y - Psi @ g["mu"])
        cov = g["cov"] - K @ Psi @ g["cov"]
        rob = np.arange(Dh, C)
        Pf = self._design(np.arange(anchor, anchor + horizon) / (best - 1), rob, C)
        mean = (Pf @ mu).reshape(horizon, len(rob))
        if not n_samples:
            return mean, None
        rng = rng or np.random.default_rng(0)
        cov = 0.5 * (cov + cov.T) + 1e-9 * np.eye(len(mu))
        ws = rng.multivariate_normal(mu, cov, size=n_samples, method="cholesky")
        noise = rng.standard_normal((n_samples, horizon, len(rob))) * np.sqrt(g["noise"][rob])
        return mean, (ws @ Pf.T).reshape(n_samples, horizon, len(rob)) + noise
