"""Metrics as small pure functions of arrays.

Shapes: ``err2 (N, H, J)`` squared errors of N predictions (anchors over trials) of H
horizon steps and J channels, with an optional ``mask (N, H)`` (False where the truth
ends); ``ranges (J,)`` the joints' ranges (max - min) over the training trials.
"""
from __future__ import annotations

import numpy as np

from recordings.dataset import channel_ranges as joint_ranges  # noqa: F401  (re-exported: ranges over trials)


def _mean(err2: np.ndarray, mask: np.ndarray | None, axis) -> np.ndarray:
    if mask is None:
        return err2.mean(axis=axis)
    m = np.broadcast_to(mask[..., None], err2.shape).astype(float)
    return (err2 * m).sum(axis=axis) / np.maximum(m.sum(axis=axis), 1)


def nrmsd(err2: np.ndarray, ranges: np.ndarray, mask: np.ndarray | None = None) -> dict:
    """Normalised root-mean-square deviation.

    * ``per_joint (J,)``: ``sqrt(mean_{n,h} err2) / range_j`` (the usual RMSD / range);
    * ``per_step (H,)``: the same per horizon step, averaged over joints;
    * ``mean``: the mean of ``per_joint`` -- the headline;
    * ``paper_formula_mean``: the paper's typeset formula read literally,
      ``sqrt(MSE_j / range_j)``, averaged over joints.
    """
    err2, ranges = np.asarray(err2, float), np.asarray(ranges, float)
    if err2.ndim != 3 or err2.shape[-1] != len(ranges):
        raise ValueError(f"err2 must be (N, H, {len(ranges)}), got {err2.shape}")
    mse_j = _mean(err2, mask, (0, 1))
    mse_hj = _mean(err2, mask, 0)
    per_joint = np.sqrt(mse_j) / ranges
    per_step = (np.sqrt(mse_hj) / ranges).mean(-1)
    return {"mean": float(per_joint.mean()), "per_joint": per_joint.tolist(), "per_step": per_step.tolist(),
            "paper_formula_mean": float(np.sqrt(mse_j / ranges).mean())}


def mspe(pred: np.ndarray, truth: np.ndarray, mask: np.ndarray | None = None, *, points: int = 3) -> dict:
    """Mean squared prediction error of human joints (m^2): the squared Euclidean error of
    each of ``points`` 3-D points, averaged over points and predictions.

    ``pred, truth (N, H, 3 * points)`` -> ``{"mean", "per_step (H,)"}``.
    """
    pred, truth = np.asarray(pred, float), np.asarray(truth, float)
    if pred.shape != truth.shape or pred.shape[-1] != 3 * points:
        raise ValueError(f"pred and truth must both be (N, H, {3 * points}), got {pred.shape}, {truth.shape}")
    d2 = ((pred - truth) ** 2).reshape(*pred.shape[:2], points, 3).sum(-1)     # (N, H, points)
    per_step = _mean(d2, mask, 0).mean(-1)
    return {"mean": float(_mean(d2, mask, (0, 1)).mean()), "per_step": per_step.tolist()}


def central_interval_coverage(samples: np.ndarray, truth: np.ndarray, level: float,
                              mask: np.ndarray | None = None) -> dict:
    """Empirical coverage of the central ``level`` predictive interval.

    ``samples (S, N, H, J)``, ``truth (N, H, J)`` -> ``{"overall", "per_step (H,)",
    "per_joint (J,)"}``: the fraction of truths inside the samples' ``(1 - level) / 2`` and
    ``(1 + level) / 2`` quantiles.
    """
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), got {level}")
    lo, hi = np.quantile(samples, [(1 - level) / 2, (1 + level) / 2], axis=0)
    inside = ((truth >= lo) & (truth <= hi)).astype(float)
    return {"overall": float(_mean(inside, mask, (0, 1)).mean()), "per_step": _mean(inside, mask, 0).mean(-1).tolist(),
            "per_joint": _mean(inside, mask, (0, 1)).tolist()}


def normalised_xcorr(a: np.ndarray, b: np.ndarray, max_lag: int) -> tuple[float, int]:
    """Peak of the normalised cross-correlation of two 1-D signals over lags ``-max_lag..max_lag``.

    Returns ``(peak, lag)``; a positive lag means ``b`` follows ``a`` (``b[t + lag] ~ a[t]``).
    The peak is the largest absolute value (signed).
    """
    a = (a - a.mean()) / (a.std() + 1e-12)
    b = (b - b.mean()) / (b.std() + 1e-12)
    n = len(a)
    best, best_lag = 0.0, 0
    for lag in range(-max_lag, max_lag + 1):
        if lag >= 0:
            x, y = a[: n - lag], b[lag:]
        else:
            x, y = a[-lag:], b[: n + lag]
        if len(x) < 2:
            continue
        c = float(np.mean(x * y))
        if abs(c) > abs(best):
            best, best_lag = c, lag
    return best, best_lag
