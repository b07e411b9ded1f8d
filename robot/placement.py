"""Where the human partner stands relative to the robot.

Human points arrive in the recording's frame (the person's body frame: x forward, y left,
z up, relative to the shoulder at the trial's first frame) and a :class:`HumanPlacement`
puts them in the robot's base frame: a half turn about z (the person faces the robot) and
the shoulder's position.

The default placement was fitted on the real training trials of ``buetepage_hri``
(:func:`fit_placement`): for the hand shake and both fist bumps, the translation that best
puts the human's wrist on the robot's recorded tool point during the most extended 30 % of
frames. Averaged over the three gestures it is about (0.71, -0.05, 0.59) m: the person
stands 0.7 m in front of the robot's body, slightly to the robot's right.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class HumanPlacement:
    """Maps ``(T, 9)`` shoulder/elbow/wrist (person frame) to ``(T, 3, 3)`` robot-base points."""

    shoulder_m: tuple = (0.71, -0.05, 0.59)
    yaw_rad: float = np.pi          # a half turn: the person faces the robot

    def rotation(self) -> np.ndarray:
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def to_base(self, human) -> np.ndarray:
        H = np.asarray(human, dtype=float)
        if H.ndim != 2 or H.shape[1] != 9:
            raise ValueError(f"human must be (T, 9) shoulder/elbow/wrist xyz, got {H.shape}")
        pts = H.reshape(-1, 3, 3) - H[0, 0:3]           # relative to the first shoulder position
        return pts @ self.rotation().T + np.asarray(self.shoulder_m)


def fit_placement(dataset, yumi, *, actions=("hand_shake", "rocket", "parachute"), quantile: float = 70.0) -> HumanPlacement:
    """Fit the shoulder position from human-robot trials (see the module docstring)."""
    R = HumanPlacement().rotation()
    shifts = []
    for rec in dataset:
        if rec.action not in actions or "robot" not in rec.streams:
            continue
        H, tool = rec.streams["human"], yumi.tool_path(rec.streams["robot"])
        rel = (H[:, 6:9] - H[0, 0:3]) @ R.T
        sel = H[:, 6] >= np.percentile(H[:, 6], quantile)
        shifts.append((tool[sel] - rel[sel]).mean(0))
    if not shifts:
        raise ValueError(f"no human-robot trials of {actions} to fit the placement on")
    return HumanPlacement(shoulder_m=tuple(float(v) for v in np.mean(shifts, 0).round(3)))
