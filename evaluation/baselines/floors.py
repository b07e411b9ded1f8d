"""Sanity floors: hold the last observed robot pose; extrapolate its last velocity."""
from __future__ import annotations

import numpy as np

from .base import last_observed


class HoldLastPose:
    """``x_{a+h} = x_{last}``: what any predictor must beat to be useful."""

    name = "hold"
    samples = False

    def fit(self, train) -> "HoldLastPose":
        return self

    def predict(self, human, robot, action, anchor, horizon, observed, *, n_samples=0, rng=None):
        k = last_observed(observed, anchor)
        return np.repeat(robot[k][None], horizon, 0), None


class ConstantVelocity:
    """``x_{a+h} = x_{last} + (h + gap) * (x_{last} - x_{last-1})``, clipped to the joint limits."""

    name = "const_vel"
    samples = False

    def __init__(self, lower: np.ndarray | None = None, upper: np.ndarray | None = None):
        self.lower, self.upper = lower, upper

    def fit(self, train) -> "ConstantVelocity":
        if self.lower is None:
            from robot import facts

            self.lower, self.upper = facts().lower, facts().upper
        return self

    def predict(self, human, robot, action, anchor, horizon, observed, *, n_samples=0, rng=None):
        k = last_observed(observed, anchor)
        v = robot[k] - robot[k - 1] if k >= 1 and observed[k - 1] else np.zeros(robot.shape[1])
        steps = np.arange(anchor - k, anchor - k + horizon)[:, None]
        return np.clip(robot[k] + steps * v, self.lower, self.upper), None
