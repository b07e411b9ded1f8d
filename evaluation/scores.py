"""Proper scoring rules and the smoothness of sampled futures: small pure functions.

Shapes: ``samples (S, N, H, J)`` (S draws of N predicted futures of H steps and J joints,
rad), ``truth (N, H, J)``, ``mask (N, H)`` (True where the truth exists).

* **CRPS** per joint and step, with the *fair* ensemble estimator (unbiased for the CRPS of
  the distribution the S draws come from, whatever S; ``scoringrules.crps_ensemble``):

      CRPS(F, y) = E|X - y| - 1/2 E|X - X'|,   X, X' ~ F independent,
      fair estimate: 1/S sum_i |x_i - y| - 1/(2 S (S - 1)) sum_{i,j} |x_i - x_j|

  in rad; lower is better; for a point forecast it is the absolute error.
* **Energy score** of the whole ``H x J`` future as one vector (``scoringrules.es_ensemble``,
  fair estimator): ``ES(F, y) = E||X - y|| - 1/2 E||X - X'||`` with the Euclidean norm over
  the ``H * J`` values (rad). It rewards a predictive whose samples have the right
  dependence across steps and joints, which per-coordinate scores cannot see. Only
  futures with a full horizon are scored.
* **Roughness ratio**: the mean absolute second difference over steps of the sampled
  futures divided by that of the observed futures (1 for samples as smooth as the real
  motion; white noise on every frame makes it large).
"""
from __future__ import annotations

import numpy as np


def _check(samples: np.ndarray, truth: np.ndarray, mask: np.ndarray | None):
    samples, truth = np.asarray(samples, float), np.asarray(truth, float)
    if samples.ndim != 4 or samples.shape[1:] != truth.shape:
        raise ValueError(f"samples must be (S, N, H, J) and truth (N, H, J); got {samples.shape} and {truth.shape}")
    if samples.shape[0] < 2:
        raise ValueError(f"scoring an ensemble needs at least 2 samples, got {samples.shape[0]}")
    mask = np.ones(truth.shape[:2], bool) if mask is None else np.asarray(mask, bool)
    if mask.shape != truth.shape[:2]:
        raise ValueError(f"mask must be (N, H) = {truth.shape[:2]}, got {mask.shape}")
    return samples, truth, mask


def crps(samples: np.ndarray, truth: np.ndarray, mask: np.ndarray | None = None) -> dict:
    """``{"mean", "per_step" (H,), "per_joint" (J,)}`` of the fair-ensemble CRPS, rad."""
    import scoringrules as sr

    samples, truth, mask = _check(samples, truth, mask)
    # the fair estimator in its probability-weighted-moment form ("pwm": the same value from the sorted
    # draws, O(S log S); scoringrules' "fair" form builds all S x S differences: 11 GB for ibg ppc's 100
    # draws of ~500 futures; tests/evaluation/test_scores.py checks the two agree)
    c = np.asarray(sr.crps_ensemble(truth, np.moveaxis(samples, 0, -1), m_axis=-1, estimator="pwm"))   # (N, H, J)
    w = mask[..., None].astype(float) * np.ones_like(c)
    tot = max(w.sum(), 1.0)
    return {"mean": float((c * w).sum() / tot),
            "per_step": ((c * w).sum((0, 2)) / np.maximum(w.sum((0, 2)), 1.0)).tolist(),
            "per_joint": ((c * w).sum((0, 1)) / np.maximum(w.sum((0, 1)), 1.0)).tolist()}


def energy_score(samples: np.ndarray, truth: np.ndarray, mask: np.ndarray | None = None) -> dict:
    """``{"mean", "futures"}``: the fair-ensemble energy score of each full ``H x J`` future, rad."""
    import scoringrules as sr

    samples, truth, mask = _check(samples, truth, mask)
    full = mask.all(1)
    if not full.any():
        return {"mean": None, "futures": 0}
    S, N, H, J = samples.shape
    fct = np.moveaxis(samples[:, full].reshape(S, -1, H * J), 0, 1)        # (n, S, H*J)
    obs = truth[full].reshape(-1, H * J)
    # the fair estimator holds all S x S differences of a future's draws (S * S * H * J values): in chunks
    # of futures of at most ES_CHUNK_BYTES, not all at once (10 GB for ibg ppc's 100 draws of ~500 futures)
    per = max(1, int(ES_CHUNK_BYTES // (8 * S * S * H * J)))
    es = np.concatenate([np.asarray(sr.es_ensemble(obs[i:i + per], fct[i:i + per], m_axis=-2, v_axis=-1,
                                                   estimator="fair"))
                         for i in range(0, len(obs), per)])
    return {"mean": float(es.mean()), "futures": int(full.sum())}


#: memory bound of one chunk of :func:`energy_score`'s pairwise differences
ES_CHUNK_BYTES = 2 ** 28


def roughness(x: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Mean absolute second difference over steps of ``x (..., N, H, J)`` (where ``mask
    (N, H)`` holds at all three frames)."""
    x = np.asarray(x, float)
    d2 = np.abs(x[..., 2:, :] - 2 * x[..., 1:-1, :] + x[..., :-2, :])
    if mask is None:
        return float(d2.mean())
    m = np.asarray(mask, bool)
    m = np.broadcast_to((m[:, 2:] & m[:, 1:-1] & m[:, :-2])[..., None], d2.shape)
    return float(d2[m].mean()) if m.any() else float("nan")


def roughness_ratio(samples: np.ndarray, truth: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Roughness of the sampled futures over that of the observed futures."""
    samples, truth, mask = _check(samples, truth, mask)
    base = roughness(truth, mask)
    return float(roughness(samples, mask) / base) if base > 0 else float("nan")


def sample_scores(samples: np.ndarray, truth: np.ndarray, mask: np.ndarray | None = None) -> dict:
    """Everything above in one dict: ``crps_mean``, ``crps_per_step``, ``crps_per_joint``,
    ``energy_score_mean``, ``roughness_ratio``."""
    c = crps(samples, truth, mask)
    return {"crps_mean": c["mean"], "crps_per_step": c["per_step"], "crps_per_joint": c["per_joint"],
            "energy_score_mean": energy_score(samples, truth, mask)["mean"],
            "roughness_ratio": roughness_ratio(samples, truth, mask)}
