"""Several trained runs acting as one method: a deep ensemble over fits.

Full fits of one configuration that differ only in their seed drive the robot differently
on people they have never seen (closed-loop NRMSD 0.136-0.159 between three fits on one
validation split, docs/evaluation.md); the mean of their predictions is better than each.
:class:`EnsemblePredictor` holds one online predictor per run
(:class:`~inference.predictor.ChainPredictor`, or anything of the method interface), lets
every member filter the same frames, and predicts

* the robot's (and, where every member predicts one, the human's) future as the **mean of
  the members' means**, ``(H, Dr)``;
* posterior-predictive samples as the **mixture** of the members' predictives: of ``S``
  draws member ``i`` contributes ``len(np.array_split(range(S), K)[i])``, in member order,
  each with its own post-hoc calibration if its run holds one (``robot_samples (S, H, Dr)``;
  ``robot_samples_raw`` where every member has it). Path ``k`` of ``S`` always belongs to the
  same member, so a sampled command path stays one coherent behaviour over an episode.

The members must share the window; :func:`check_compatible` also checks that the runs share
the rate, the human representation and the robot's joint ranges. Every member is told
nothing the single runs are not (``told_gesture = False``).
"""
from __future__ import annotations

import numpy as np


class EnsemblePredictor:
    """The mean (and the mixture predictive) of ``members`` (>= 2 methods of one window).

    Args:
        members: online predictors (``reset`` / ``observe`` / ``predict`` / ``next_window``).
        name: the method's name.
    """

    told_gesture = False

    def __init__(self, members, *, name: str = "ensemble"):
        members = list(members)
        if len(members) < 2:
            raise ValueError(f"an ensemble needs at least 2 members, got {len(members)}")
        windows = sorted({int(m.window) for m in members})
        if len(windows) != 1:
            raise ValueError(f"ensemble members must share the window, got windows {windows}")
        self.members, self.name = members, name
        self.samples = all(getattr(m, "samples", False) for m in members)

    @property
    def window(self) -> int:
        return int(self.members[0].window)

    @property
    def predicts_human(self) -> bool:
        return all(getattr(m, "predicts_human", False) for m in self.members)

    def shares(self, samples: int) -> list[int]:
        """Draws per member of ``samples`` (as even as possible, the first members one more)."""
        return [len(a) for a in np.array_split(np.arange(samples), len(self.members))]

    # ------------------------------------------------------------ the loop
    def fit(self, train) -> "EnsemblePredictor":
        return self      # the members are fitted runs

    def reset(self, *, action: str | None = None, seed: int | None = None) -> None:
        """Every member back to its initial state; member ``i``'s draws restart from ``seed + 1009 i``."""
        for i, m in enumerate(self.members):
            m.reset(action=action, seed=None if seed is None else int(seed) + 1009 * i)

    def observe(self, human, robot) -> bool:
        oks = [m.observe(human, robot) for m in self.members]
        return all(oks)

    def observe_many(self, human: np.ndarray, robot: np.ndarray) -> None:
        for m in self.members:
            m.observe_many(human, robot)

    def advance(self, n: int) -> None:
        for m in self.members:
            m.advance(n)

    def predict(self, horizon: int, *, samples: int = 0, human: bool = True) -> dict:
        """``robot (H, Dr)`` the members' mean; ``human (H, Dh)`` where every member predicts one;
        with ``samples`` the mixture's ``robot_samples (S, H, Dr)`` (and ``human_samples``)."""
        if samples < 0:
            raise ValueError(f"samples must be >= 0, got {samples}")
        shares = self.shares(samples) if samples else [0] * len(self.members)
        outs = [m.predict(horizon, samples=n, human=human) for m, n in zip(self.members, shares)]
        out = {"robot": np.mean([o["robot"] for o in outs], axis=0)}
        if human and all("human" in o for o in outs):
            out["human"] = np.mean([o["human"] for o in outs], axis=0)
        if samples:
            drawn = [o for o, n in zip(outs, shares) if n]
            for key in ("robot_samples", "robot_samples_raw", "human_samples"):
                if all(key in o for o in drawn):
                    out[key] = np.concatenate([o[key] for o in drawn], axis=0)
        return out

    def next_window(self, *, samples: int = 0) -> np.ndarray:
        """The members' mean next window ``(w, Dr)``, or the mixture's ``(S, w, Dr)`` paths."""
        if not samples:
            return np.mean([m.next_window() for m in self.members], axis=0)
        parts = [m.next_window(samples=n) for m, n in zip(self.members, self.shares(samples)) if n]
        return np.concatenate(parts, axis=0)


def check_compatible(runs) -> None:
    """Refuse runs that cannot act as one method (naming the run and what differs): the rate,
    the window, the human representation and the robot's joint ranges must agree."""
    first = runs[0]
    rep = lambda r: (r.variant.data.human_frame, r.variant.data.scale_arm, r.variant.data.arm_scale_frames)
    for r in runs[1:]:
        for what, a, b in (("rate_hz", first.rate_hz, r.rate_hz), ("window", first.variant.window, r.variant.window),
                           ("human representation", rep(first), rep(r))):
            if a != b:
                raise ValueError(f"run {r.path}: {what} {b} differs from {first.path}'s {a}; an ensemble's runs must agree")
        if not np.allclose(first.joint_ranges, r.joint_ranges, rtol=0.05):
            raise ValueError(f"run {r.path}: joint ranges differ from {first.path}'s by more than 5 %: fitted on "
                             "other robot data; an ensemble's runs must agree")


def ensemble_of_runs(runs, *, predictor=None, name: str | None = None, **predictor_kwargs) -> EnsemblePredictor:
    """An :class:`EnsemblePredictor` of trained runs (checked by :func:`check_compatible`).

    ``predictor(run)`` makes each member (default: the run's numpy predictor with
    ``predictor_kwargs``, :meth:`~inference.trained.TrainedRun.predictor`); ``name`` defaults
    to the first member's."""
    runs = list(runs)
    if len(runs) < 2:
        raise ValueError(f"an ensemble needs at least 2 runs, got {len(runs)}")
    check_compatible(runs)
    make = predictor or (lambda r: r.predictor(backend="numpy", **predictor_kwargs))
    members = [make(r) for r in runs]
    return EnsemblePredictor(members, name=name or members[0].name)
