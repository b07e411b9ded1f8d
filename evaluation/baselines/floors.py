"""Floors every learned method must beat: hold a pose, extrapolate, replay the gesture's mean.

* ``hold``        -- ``x_{a+h} = x_{last}``: the last observed robot pose;
* ``const_vel``   -- the last observed velocity, extrapolated (clipped to the joint limits);
* ``hold_first``  -- the first observed pose for the whole trial (in closed loop: stand still);
* ``gesture_mean``-- the per-gesture mean of the training trajectories, frame by frame from
  the trial's onset (trials shorter than others hold their last frame), *told the gesture*
  and blind to the person;
* ``gesture_recognised`` -- the same playback, not told: the gesture is recognised online from
  the person observed so far (open-end DTW against the training people, as the closed loop's
  DTW Gaussian and the ProMP recognise it): "recognise, then replay", the classic pipeline;
* ``nearest_demo`` -- not told either: the robot of the ``k`` training demonstrations whose people
  best match the person so far (the same open-end DTW), each replayed from the frame its person has
  reached, averaged: nearest-neighbour imitation with phase estimation, no model.
"""
from __future__ import annotations

import numpy as np

from .base import OnlineBaseline


class HoldLastPose(OnlineBaseline):
    name = "hold"

    def predict(self, horizon, *, samples=0):
        _, r = self.last_robot()
        return {"robot": np.repeat(r[None], horizon, 0)}


class HoldFirstPose(OnlineBaseline):
    name = "hold_first"

    def predict(self, horizon, *, samples=0):
        R = self.R
        ok = np.flatnonzero(np.all(np.isfinite(R), 1))
        if len(ok) == 0:
            raise ValueError("hold_first: no robot frame observed yet")
        return {"robot": np.repeat(R[ok[0]][None], horizon, 0)}


class ConstantVelocity(OnlineBaseline):
    """``x_{a+h} = x_{last} + (h + gap) * (x_{last} - x_{last-1})``, clipped to the joint limits."""

    name = "const_vel"

    def __init__(self, lower: np.ndarray | None = None, upper: np.ndarray | None = None):
        self.lower, self.upper = lower, upper

    def fit(self, train) -> "ConstantVelocity":
        if self.lower is None:
            from robot import facts

            self.lower, self.upper = facts().lower, facts().upper
        return self

    def predict(self, horizon, *, samples=0):
        k, r = self.last_robot()
        R = self.R
        v = r - R[k - 1] if k >= 1 and np.all(np.isfinite(R[k - 1])) else np.zeros_like(r)
        steps = np.arange(self.t - k, self.t - k + horizon)[:, None]
        return {"robot": np.clip(r + steps * v, self.lower, self.upper)}


class GestureMean(OnlineBaseline):
    """Per-gesture mean robot trajectory, indexed by the frame since the trial's onset."""

    name = "gesture_mean"
    told_gesture = True

    def fit(self, train) -> "GestureMean":
        by: dict[str, list[np.ndarray]] = {}
        for r in train:
            by.setdefault(r.action, []).append(r.streams["robot"].astype(float))
        self.means = {}
        for action, trajs in by.items():
            T = max(len(x) for x in trajs)
            padded = np.stack([np.concatenate([x, np.repeat(x[-1:], T - len(x), 0)]) for x in trajs])
            self.means[action] = padded.mean(0)
        return self

    def trajectory(self, action: str, frames: np.ndarray) -> np.ndarray:
        if action not in self.means:
            raise KeyError(f"gesture_mean has no training trials of {action!r} (fitted: {sorted(self.means)})")
        m = self.means[action]
        return m[np.clip(frames, 0, len(m) - 1)]

    def predict(self, horizon, *, samples=0):
        return {"robot": self.trajectory(self.need_gesture(), np.arange(self.t, self.t + horizon))}


class RecognisedGestureMean(GestureMean):
    """:class:`GestureMean` not told the gesture: it plays the mean of the gesture that
    :class:`~evaluation.baselines.recognise.GestureRecogniser` names from the person's history
    so far (the nearest training person by open-end DTW). Where the estimate changes, the
    playback switches to the other gesture's mean at the same frame (the safety filter limits
    the jump). Before it has seen the person it plays the first gesture's (alphabetically)."""

    name = "gesture_recognised"
    told_gesture = False

    def fit(self, train) -> "RecognisedGestureMean":
        from .recognise import GestureRecogniser

        super().fit(train)
        self.recogniser = GestureRecogniser().fit(train)
        return self

    def predict(self, horizon, *, samples=0):
        action = self.recogniser.estimate()[0]
        return {"robot": self.trajectory(action, np.arange(self.t, self.t + horizon)), "gesture": action}


class NearestDemonstration(OnlineBaseline):
    """Nearest-neighbour playback with phase estimation, not told the gesture.

    The person's history is matched against every training person by open-end DTW
    (:class:`~evaluation.baselines.recognise.GestureRecogniser`); the robot of the ``k``
    nearest demonstrations is replayed from the frame where each one's person is where this
    person is now (:meth:`~evaluation.baselines.recognise.GestureRecogniser.nearest`), and the
    ``k`` replays are averaged frame by frame (frames ``f + 1 .. f + horizon`` of a demonstration
    whose person has reached its frame ``f``) (a demonstration's replay holds its last frame
    beyond its end). Before it has seen the person it holds the last observed robot pose.
    ``k = 3`` was chosen on validation splits 100-102 (closed loop, docs/evaluation.md
    "Nearest demonstrations, replayed"): one demonstration jumps between neighbours.

    Args:
        k: demonstrations averaged (>= 1).
        stride: the recogniser's frame stride (4: 10 Hz at 40 Hz).
    """

    name = "nearest_demo"
    told_gesture = False

    def __init__(self, *, k: int = 3, stride: int = 4):
        if isinstance(k, bool) or int(k) != k or k < 1:
            raise ValueError(f"nearest_demo: k must be a whole number >= 1, got {k!r}")
        self.k, self.stride = int(k), int(stride)

    def fit(self, train) -> "NearestDemonstration":
        from .recognise import GestureRecogniser

        self.recogniser = GestureRecogniser(stride=self.stride).fit(train)
        trials = list(train)
        self.robots = {i: np.asarray(trials[i].streams["robot"], float) for i in self.recogniser.demo_trials}
        return self

    def predict(self, horizon, *, samples=0):
        near = self.recogniser.nearest(self.k)
        if not near:
            _, r = self.last_robot()
            return {"robot": np.repeat(r[None], horizon, 0)}
        steps = 1 + np.arange(horizon)           # the next frames after the one the person has reached
        paths = [self.robots[i][np.clip(f + steps, 0, len(self.robots[i]) - 1)] for i, f in near]
        gesture = self.recogniser.demo_actions[self.recogniser.demo_trials.index(near[0][0])]
        return {"robot": np.mean(paths, 0), "gesture": gesture}
