"""The one interface every method implements: fitted models, baselines and floors alike.

A method is fitted on training trials (``fit``), then, for one trial at a time, driven
online exactly as a robot would drive it (:class:`Method`):

    reset(action=None)      a new trial (``action`` only for methods told the gesture)
    observe(human, robot)   one frame: human ``(Dh,)`` in the run's representation (``None``
                            or NaN: missing), robot ``(Dr,)`` rad
    advance(n)              ``n`` frames pass unobserved
    predict(horizon, samples=S)
                            ``{"robot": (H, Dr), "robot_samples": (S, H, Dr)?, "human": (H, Dh)?}``
                            for the next ``horizon`` frames; the state does not move

The evaluation protocols (open loop: they observe the recorded robot), the posterior
predictive checks and the closed loop (it observes the simulator; the policy commands
the first predicted frame) all use this interface and nothing else. ``told_gesture``
says whether the method receives the trial's gesture label; every table says so.

:class:`OnlineBaseline` keeps the frames a baseline has seen (with their frame index),
so the baselines are written as functions of that history.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np


class Method(Protocol):
    name: str
    samples: bool           #: whether ``predict`` can return posterior-predictive samples
    told_gesture: bool      #: receives the trial's gesture label at ``reset``
    predicts_human: bool

    def reset(self, *, action: str | None = None, seed: int = 0) -> None: ...

    def observe(self, human, robot) -> None: ...

    def advance(self, n: int) -> None: ...

    def predict(self, horizon: int, *, samples: int = 0) -> dict: ...


class OnlineBaseline:
    """History-keeping base of the baselines: ``self.H (t, Dh)``, ``self.R (t, Dr)`` the
    frames seen so far (NaN rows where a frame was missing or skipped), ``self.t`` the
    next frame's index, ``self.action`` the told gesture (``None`` unless told).
    ``self.recogniser``: where a baseline infers an untold gesture, its
    :class:`~evaluation.baselines.recognise.GestureRecogniser`, which ``reset`` / ``observe`` /
    ``advance`` keep fed with the person."""

    name = "baseline"
    samples = False
    told_gesture = False
    predicts_human = False
    recogniser = None

    def fit(self, train) -> "OnlineBaseline":
        return self

    def reset(self, *, action: str | None = None, seed: int = 0) -> None:
        self.action = action if self.told_gesture else None
        self.rng = np.random.default_rng(seed)
        self._H: list[np.ndarray] = []
        self._R: list[np.ndarray] = []
        self._cache = None
        if self.recogniser is not None:
            self.recogniser.reset()

    @property
    def t(self) -> int:
        return len(self._R)

    @property
    def H(self) -> np.ndarray:
        return np.asarray(self._H, float)

    @property
    def R(self) -> np.ndarray:
        return np.asarray(self._R, float)

    def observe(self, human, robot) -> None:
        r = np.asarray(robot, float)
        h = np.full(self._dh(), np.nan) if human is None else np.asarray(human, float)
        self._H.append(h)
        self._R.append(r)
        self._cache = None
        if self.recogniser is not None:
            self.recogniser.observe(human)

    def _dh(self) -> int:
        return len(self._H[0]) if self._H else 9

    def advance(self, n: int) -> None:
        for _ in range(n):
            self._H.append(np.full(self._dh(), np.nan))
            self._R.append(np.full(len(self._R[-1]) if self._R else 7, np.nan))
        self._cache = None
        if self.recogniser is not None:
            self.recogniser.advance(n)

    def observed(self) -> np.ndarray:
        """``(t,)`` frames whose human and robot were both observed."""
        if not self._R:
            return np.zeros(0, bool)
        return np.all(np.isfinite(self.R), 1) & np.all(np.isfinite(self.H), 1)

    def last_robot(self) -> tuple[int, np.ndarray]:
        """Index and value of the last observed robot frame."""
        R = self.R
        ok = np.flatnonzero(np.all(np.isfinite(R), 1)) if len(R) else []
        if len(ok) == 0:
            raise ValueError(f"{self.name}: no robot frame observed yet")
        return int(ok[-1]), R[ok[-1]]

    def need_gesture(self) -> str:
        if self.action is None:
            raise ValueError(f"{self.name} is told the gesture: reset(action=...) must name it")
        return self.action
