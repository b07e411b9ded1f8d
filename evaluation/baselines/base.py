"""The interface every baseline implements, so that all are evaluated on the same anchors.

A baseline is fitted on training trials (``fit``) and then, for one test trial and one
anchor ``a``, predicts the robot's frames ``a .. a+H-1`` from what it is allowed to see:
the frames marked in ``observed`` (a ``(T,)`` bool mask; under the ``anchors`` protocol,
every frame before ``a``; under ``paper_blocks``, the true blocks seen so far). Arrays are
in recording units (robot rad, human m), ``human (T, 9)``, ``robot (T, 7)``.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np


class Baseline(Protocol):
    name: str
    samples: bool           #: whether ``predict`` can return posterior-predictive samples

    def fit(self, train) -> "Baseline":
        ...

    def predict(self, human: np.ndarray, robot: np.ndarray, action: str, anchor: int, horizon: int,
                observed: np.ndarray, *, n_samples: int = 0,
                rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """``(H, 7)`` mean prediction and ``(S, H, 7)`` samples (or None)."""
        ...


def last_observed(observed: np.ndarray, anchor: int) -> int:
    idx = np.flatnonzero(observed[:anchor])
    if len(idx) == 0:
        raise ValueError(f"no observed frame before anchor {anchor}")
    return int(idx[-1])
