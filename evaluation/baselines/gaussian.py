"""The paper's Gaussian baseline: DTW-aligned training trajectories, one full-covariance
Gaussian per gesture and joint.

For each gesture, the training trial of median length is the reference; every training
trial's joint ``j`` is aligned to the reference's joint ``j`` by dynamic time warping
(dtaidistance), and the aligned values per reference frame averaged. The aligned
``(n_trials, T_DTW)`` matrix of each joint gets a Gaussian with a full ``T_DTW x T_DTW``
covariance (Ledoit-Wolf shrinkage: a handful of trials cannot estimate it unshrunk).
Predictions are non-adaptive: whole trajectories started at the trial's onset (frame 0),
read at the predicted frames, without looking at the robot; past ``T_DTW`` the last value
holds. Samples are whole trajectories, drawn once per trial at ``reset`` (a sample is one
coherent behaviour).

The paper's model is told the gesture (``told_gesture=True``, the default here, and said
so in every table); with ``told_gesture=False`` the gesture is inferred from the observed
human by open-end DTW against the training people
(:class:`~evaluation.baselines.recognise.GestureRecogniser`; as in closed loop, where only the
``gesture_mean`` floor is told).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from dtaidistance import dtw
from sklearn.covariance import LedoitWolf

from .base import OnlineBaseline


def dtw_align(reference: np.ndarray, series: np.ndarray) -> np.ndarray:
    """``series`` warped onto the frames of ``reference`` (both 1-D): ``(len(reference),)``."""
    path = dtw.warping_path_fast(np.ascontiguousarray(reference, dtype=np.double),
                                 np.ascontiguousarray(series, dtype=np.double))   # the C implementation
    out, n = np.zeros(len(reference)), np.zeros(len(reference))
    for i, j in path:
        out[i] += series[j]
        n[i] += 1
    return out / np.maximum(n, 1)


@dataclass
class _JointGaussian:
    mean: np.ndarray       # (T_DTW,)
    chol: np.ndarray       # (T_DTW, T_DTW)


class DTWGaussian(OnlineBaseline):
    """Per gesture and joint: a full-covariance Gaussian over DTW-aligned trajectories."""

    name = "gaussian"
    samples = True

    def __init__(self, *, stream: str = "robot", told_gesture: bool = True):
        self.stream, self.told_gesture = stream, told_gesture
        self.models: dict[str, list[_JointGaussian]] = {}
        self.aligned: dict[str, np.ndarray] = {}
        self.recogniser = None

    def fit(self, train) -> "DTWGaussian":
        by_action: dict[str, list[np.ndarray]] = {}
        for rec in train:
            by_action.setdefault(rec.action, []).append(rec.streams[self.stream].astype(float))
        for action, trajs in by_action.items():
            ref = sorted(trajs, key=len)[len(trajs) // 2]
            D = ref.shape[1]
            aligned = np.stack([np.stack([dtw_align(ref[:, j], x[:, j]) for j in range(D)], 1) for x in trajs])
            self.aligned[action] = aligned                        # (n, T_DTW, D)
            joints = []
            for j in range(D):
                X = aligned[:, :, j]
                mean = X.mean(0)
                if len(X) > 1:
                    cov = LedoitWolf(assume_centered=False).fit(X).covariance_
                else:
                    cov = np.eye(X.shape[1]) * 1e-4
                cov = cov + 1e-8 * np.eye(len(mean))
                joints.append(_JointGaussian(mean, np.linalg.cholesky(cov)))
            self.models[action] = joints
        if not self.told_gesture:
            from .recognise import GestureRecogniser

            self.recogniser = GestureRecogniser().fit(train)
        return self

    def _model(self, action: str) -> list[_JointGaussian]:
        if action not in self.models:
            raise KeyError(f"the Gaussian baseline has no training trials of {action!r} "
                           f"(fitted: {sorted(self.models)})")
        return self.models[action]

    def trajectory(self, action: str, frames: np.ndarray) -> np.ndarray:
        """Mean trajectory at ``frames`` (since onset): ``(len(frames), D)``."""
        js = self._model(action)
        idx = np.clip(frames, 0, len(js[0].mean) - 1)
        return np.stack([g.mean[idx] for g in js], 1)

    def sample_trajectories(self, action: str, n: int, rng: np.random.Generator) -> np.ndarray:
        """``(n, T_DTW, D)`` whole trajectories from the onset."""
        js = self._model(action)
        return np.stack([g.mean + rng.standard_normal((n, len(g.mean))) @ g.chol.T for g in js], -1)

    # ------------------------------------------------------------------ online
    def reset(self, *, action=None, seed=0):
        super().reset(action=action, seed=seed)
        self._paths: dict = {}

    def gesture(self) -> str:
        if self.told_gesture:
            return self.need_gesture()
        return self.recogniser.estimate()[0]

    def predict(self, horizon, *, samples=0):
        action = self.gesture()
        frames = np.arange(self.t, self.t + horizon)
        out = {"robot": self.trajectory(action, frames), "gesture": action}
        if samples:
            key = (action, samples)
            if key not in self._paths:       # one set of whole trajectories per trial and gesture
                self._paths[key] = self.sample_trajectories(action, samples, self.rng)
            S = self._paths[key]
            out["robot_samples"] = S[:, np.clip(frames, 0, S.shape[1] - 1)]
        return out
