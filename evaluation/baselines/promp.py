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
phases (clipped at the end). The gesture is inferred the same way (the gesture whose
best duration explains the observed human best), unless the method is told it.
"""
from __future__ import annotations

import numpy as np
from sklearn.covariance import LedoitWolf

from .base import OnlineBaseline


def basis(phase: np.ndarray, n: int, width: float | None = None) -> np.ndarray:
    """``(len(phase), n)`` normalised Gaussian basis functions on [0, 1]."""
    c = np.linspace(-0.1, 1.1, n)
    h = width or (c[1] - c[0]) ** 2
    B = np.exp(-0.5 * (np.asarray(phase)[:, None] - c[None]) ** 2 / h)
    return B / B.sum(1, keepdims=True)


#: how the ProMP infers a gesture it is not told (``InteractionProMP(recognition=...)``)
RECOGNITIONS = ("dtw", "likelihood")


class InteractionProMP(OnlineBaseline):
    """Joint human-robot ProMP per gesture with phase estimation and conditioning.

    Args:
        told_gesture: use the trial's gesture label (``reset(action=...)``); by default the
            gesture is inferred from the observed human, as in closed loop.
        recognition: how an untold gesture is inferred: ``"dtw"`` (default) the person's whole
            history against the training people by open-end DTW
            (:class:`~evaluation.baselines.recognise.GestureRecogniser`), then the duration that
            best explains the last frames under that gesture's ProMP; ``"likelihood"`` (the
            recogniser before 2026-12-22) the maximum marginal likelihood of the last frames over
            gestures and durations, which on the real data named one gesture whatever the person did.
        refresh: frames between re-estimates of gesture and phase (1: at every prediction);
            the estimate uses every other one of the last ``max_obs`` observed frames.
    """

    name = "promp"
    samples = True

    def __init__(self, *, n_basis: int = 15, ridge: float = 1e-6, max_obs: int = 20, durations: int = 21,
                 condition_robot: bool = True, told_gesture: bool = False, refresh: int = 1,
                 recognition: str = "dtw"):
        if recognition not in RECOGNITIONS:
            raise ValueError(f"recognition must be one of {RECOGNITIONS}, got {recognition!r}")
        self.recognition = recognition
        self.recogniser = None
        self.n_basis, self.ridge, self.max_obs = n_basis, ridge, max_obs
        self.n_durations, self.condition_robot = durations, condition_robot
        self.told_gesture, self.refresh = told_gesture, max(1, int(refresh))
        self.estimate_stride = 2     # every other observed frame for gesture and phase (a 4x cheaper search)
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
        if not self.told_gesture and self.recognition == "dtw":
            from .recognise import GestureRecogniser

            self.recogniser = GestureRecogniser().fit(train)
        return self

    def reset(self, *, action=None, seed=0):
        super().reset(action=action, seed=seed)
        self._estimate = None       # (frame, gesture, duration)

    # The design matrix Psi of m observed phases and k channels is a Kronecker product (row
    # (i, c): the basis row P[i] in channel c's block of weights), so its products with a weight
    # covariance are computed block-wise -- P (m, n_basis) against the covariance's channel
    # blocks -- instead of with the dense (m k, C n_basis) matrix: ~10x fewer operations, the
    # same values to rounding (tested against the dense products).
    def _basis_at(self, frames: np.ndarray, T: float) -> np.ndarray:
        """``(len(frames), n_basis)``: the basis at the phases ``frames / (T - 1)`` of a trial of ``T``
        frames, clipped to [0, 1] (the last phase is held past the trial's end)."""
        return basis(np.clip(np.asarray(frames) / (T - 1), 0, 1), self.n_basis)

    def _gain(self, P: np.ndarray, cov: np.ndarray, chans: np.ndarray, C: int) -> np.ndarray:
        """``Psi @ cov`` for ``P (..., m, nb)`` at the channels ``chans (k,)`` of ``C``:
        ``(..., m * k, C * nb)``, rows ordered (phase, channel)."""
        nb = self.n_basis
        blocks = cov.reshape(C, nb, C * nb)[chans].transpose(1, 0, 2).reshape(nb, -1)     # (nb, k * C * nb)
        G = P @ blocks                                                                     # (..., m, k * C * nb)
        return G.reshape(*P.shape[:-2], P.shape[-2] * len(chans), C * nb)

    def _innovation_cov(self, G: np.ndarray, P: np.ndarray, chans: np.ndarray, C: int) -> np.ndarray:
        """``G @ Psi^T`` (``G = Psi @ cov`` from :meth:`_gain`): ``(..., m * k, m * k)``."""
        nb, m, k = self.n_basis, P.shape[-2], len(chans)
        Gc = G.reshape(*G.shape[:-1], C, nb)[..., chans, :]                               # (..., m k, k, nb)
        S = Gc.reshape(*G.shape[:-2], m * k * k, nb) @ np.swapaxes(P, -1, -2)             # (..., m k k, m)
        S = S.reshape(*G.shape[:-2], m * k, k, m)
        return np.swapaxes(S, -1, -2).reshape(*G.shape[:-2], m * k, m * k)

    def _mean_at(self, P: np.ndarray, w: np.ndarray, chans: np.ndarray, C: int) -> np.ndarray:
        """``Psi @ w`` for weights ``w (..., C * nb)``: ``(..., m, k)`` (flattened: rows (phase, channel))."""
        W = w.reshape(*w.shape[:-1], C, self.n_basis)[..., chans, :]                      # (..., k, nb)
        return P @ np.swapaxes(W, -1, -2)

    def _human_fit(self, g: dict, idx: np.ndarray, y_h: np.ndarray) -> tuple[float, float]:
        """The duration that best explains the observed human frames, and its log likelihood
        (all candidate durations at once, on the human channels' weights only)."""
        Dh = y_h.shape[1]
        n_h = Dh * self.n_basis
        mu, cov = g["mu"][:n_h], g["cov"][:n_h, :n_h]
        y = y_h.reshape(-1)
        noise = np.tile(g["noise"][:Dh], len(idx))
        chans = np.arange(Dh)
        P = np.stack([self._basis_at(idx, T) for T in g["durations"]])                            # (K, m, nb)
        S = self._innovation_cov(self._gain(P, cov, chans, Dh), P, chans, Dh)                      # (K, n, n)
        S[:, np.arange(len(y)), np.arange(len(y))] += noise
        L = np.linalg.cholesky(S)
        r = y[None] - self._mean_at(P, mu, chans, Dh).reshape(len(P), -1)                          # (K, n)
        a = np.linalg.solve(L, r[..., None])[..., 0]
        ll = -0.5 * (a ** 2).sum(-1) - np.log(np.diagonal(L, axis1=1, axis2=2)).sum(-1)
        ll = np.where(np.isfinite(ll), ll, -np.inf)
        k = int(np.argmax(ll))
        return float(g["durations"][k]), float(ll[k])

    def _observations(self):
        ok = np.flatnonzero(self.observed())[-self.max_obs:]
        if len(ok) == 0:
            raise ValueError(f"{self.name}: no frame observed yet")
        return ok, self.H[ok], self.R[ok]

    def estimate(self) -> tuple[str, float]:
        """The gesture (told, or inferred) and the trial's duration, re-estimated every ``refresh`` frames."""
        if self._estimate is not None and self.t - self._estimate[0] < self.refresh:
            return self._estimate[1], self._estimate[2]
        idx, Hh, _ = self._observations()
        idx, Hh = idx[::self.estimate_stride], Hh[::self.estimate_stride]
        if self.told_gesture:
            candidates = [self.need_gesture()]
        elif self.recognition == "dtw":
            candidates = [self.recogniser.estimate()[0]]
        else:
            candidates = sorted(self.g)
        missing = [a for a in candidates if a not in self.g]
        if missing:
            raise KeyError(f"the ProMP has no training trials of {missing[0]!r} (fitted: {sorted(self.g)})")
        fits = {a: self._human_fit(self.g[a], idx, Hh) for a in candidates}
        action = max(fits, key=lambda a: fits[a][1])
        self._estimate = (self.t, action, fits[action][0])
        return action, fits[action][0]

    def predict(self, horizon, *, samples=0):
        action, T = self.estimate()
        g = self.g[action]
        C = g["C"]
        idx, Hh, Rr = self._observations()
        Dh = Hh.shape[1]
        Y = np.concatenate([Hh, Rr], 1)
        chans = np.arange(C) if self.condition_robot else np.arange(Dh)
        P = self._basis_at(idx, T)
        G = self._gain(P, g["cov"], chans, C)                                  # Psi @ cov
        S = self._innovation_cov(G, P, chans, C)
        S[np.arange(len(S)), np.arange(len(S))] += np.tile(g["noise"][chans], len(idx))
        r = Y[:, chans].reshape(-1) - self._mean_at(P, g["mu"], chans, C).reshape(-1)
        rob = np.arange(Dh, C)
        Pf = self._basis_at(np.arange(self.t, self.t + horizon), T)
        if not samples:       # the mean alone: one right-hand side, mu + cov Psi^T S^-1 r
            mu = g["mu"] + G.T @ np.linalg.solve(S, r)
            return {"robot": self._mean_at(Pf, mu, rob, C), "gesture": action}
        K = np.linalg.solve(S, G).T
        mu = g["mu"] + K @ r
        cov = g["cov"] - K @ G
        out = {"robot": self._mean_at(Pf, mu, rob, C), "gesture": action}
        cov = 0.5 * (cov + cov.T) + 1e-9 * np.eye(len(mu))
        ws = self.rng.multivariate_normal(mu, cov, size=samples, method="cholesky")
        noise = self.rng.standard_normal((samples, horizon, len(rob))) * np.sqrt(g["noise"][rob])
        out["robot_samples"] = self._mean_at(Pf, ws, rob, C) + noise
        return out
