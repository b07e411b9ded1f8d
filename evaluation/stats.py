"""Paired comparisons that respect what is independent: the test trials, not seeds x trials.

Re-running a method with another seed on the *same* trials gives no new trials: the
(seed, trial) pairs of a sweep are not independent samples. :func:`paired_over_trials`
first averages each method's score over the seeds within every trial, then runs a
one-sided Wilcoxon signed-rank test (scipy) over the trials: "is the reference's score
lower?". With ``n`` trials the smallest attainable p-value is ``2**-n`` (0.0039 for 8).
"""
from __future__ import annotations

import numpy as np
from scipy import stats


def paired_over_trials(ref: dict, other: dict, *, alpha: float = 0.05) -> dict | None:
    """``ref``, ``other``: ``{trial: [score per seed]}`` (lower is better).

    Returns ``{pairs, seeds, mean_difference, p_value, beats_beyond_noise, unit}`` over the
    trials both have (``None`` with fewer than two)."""
    trials = [t for t in ref if t in other and len(ref[t]) and len(other[t])]
    if len(trials) < 2:
        return None
    a = np.array([np.mean(ref[t]) for t in trials])
    b = np.array([np.mean(other[t]) for t in trials])
    diff = a - b
    p = 1.0 if np.allclose(diff, 0) else float(stats.wilcoxon(a, b, alternative="less").pvalue)
    seeds = sorted({len(ref[t]) for t in trials} | {len(other[t]) for t in trials})
    return {"pairs": len(trials), "seeds": seeds, "mean_difference": float(diff.mean()), "p_value": p,
            "beats_beyond_noise": p < alpha, "unit": "test trials (seeds averaged within each trial)"}
