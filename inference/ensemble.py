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
  With ``predictive = "centred"`` (a run's ``members_predictive``) each member's draws of
  :meth:`EnsemblePredictor.predict` are moved by the difference between the ensemble's mean and
  the member's own (``x - mean_i + mean``): the members' (calibrated) spreads around the mean the
  robot is commanded, without the spread between the members' means, which the mixture adds on
  top of spreads each fitted to its member's own errors. The sampled command paths of
  :meth:`EnsemblePredictor.next_window` stay the members' own. Where the run holds a calibration
  of the ensemble itself (:attr:`EnsemblePredictor.calibration`, ``RUN/calibration_ensemble.json``:
  an error model of the ensemble mean's own errors), the centred ``robot_samples`` are that model
  applied to the members' raw draws centred on the mean (``robot_samples_raw``).

The members must share the window; :func:`check_compatible` also checks that the runs share
the rate, the human representation and the robot's joint ranges. Every member is told
nothing the single runs are not (``told_gesture = False``).

**Stacked members** (the fast path): where the members are numpy
:class:`~inference.predictor.ChainPredictor` of one architecture and the same loop settings,
:class:`StackedMembers` runs all ``K`` chains as one batch of ``K`` rows, member ``i``'s
parameters on row ``i`` (:func:`pgm.lean.stack`): filtering and the mean predictions cost
one pass instead of ``K``, which is what the 40 Hz loop spends its time on. Draws are still
each member's own: before a member is asked for samples, its state is set to its row of the
stacked state, so the predictions and the draws are the same as the members' one by one
(to rounding).
"""
from __future__ import annotations

import numpy as np

from pgm import kernels
from pgm.chain import Chain, Draws

from . import predictor as _predictor
from .predictor import ChainPredictor


class EnsemblePredictor:
    """The mean (and the mixture predictive) of ``members`` (>= 2 methods of one window).

    Args:
        members: online predictors (``reset`` / ``observe`` / ``predict`` / ``next_window``).
        name: the method's name.
    """

    told_gesture = False

    PREDICTIVES = ("mixture", "centred")

    def __init__(self, members, *, name: str = "ensemble", stacked: bool | None = None,
                 predictive: str = "mixture"):
        if predictive not in self.PREDICTIVES:
            raise ValueError(f"predictive must be one of {self.PREDICTIVES}, got {predictive!r}")
        self.predictive = predictive
        #: a post-hoc calibration of the centred predictive on the ensemble mean's own errors
        #: (``RUN/calibration_ensemble.json``; set by :meth:`inference.trained.TrainedRun.predictor`): applied to the
        #: members' raw draws centred on their mean, in place of the members' calibrated draws (``robot_samples``)
        self.calibration = None
        self._cal_rng = np.random.default_rng(104729)
        from .winding import unwound
        # members of runs fitted in one winding of the wrist (data.robot_turns = "home") act unwrapped
        # behind the ensemble's one Winding (self.winding; None: the joints as recorded)
        members, self.winding = unwound(members)
        if len(members) < 2:
            raise ValueError(f"an ensemble needs at least 2 members, got {len(members)}")
        windows = sorted({int(m.window) for m in members})
        if len(windows) != 1:
            raise ValueError(f"ensemble members must share the window, got windows {windows}")
        self.members, self.name = members, name
        self.samples = all(getattr(m, "samples", False) for m in members)
        #: the members run as one stacked batch (None: where they can, see StackedMembers.why_not)
        why = StackedMembers.why_not(members)
        if stacked and why:
            raise ValueError(f"the members cannot be stacked: {why}")
        self.stacked = StackedMembers(members) if (stacked is None or stacked) and not why else None
        self._synced = True

    @property
    def window(self) -> int:
        return int(self.members[0].window)

    @property
    def predicts_human(self) -> bool:
        return all(getattr(m, "predicts_human", False) for m in self.members)

    def shares(self, samples: int) -> list[int]:
        """Draws per member of ``samples`` (as even as possible, the first members one more)."""
        K = len(self.members)
        return [samples // K + (i < samples % K) for i in range(K)]

    # ------------------------------------------------------------ the loop
    def fit(self, train) -> "EnsemblePredictor":
        return self      # the members are fitted runs

    def reset(self, *, action: str | None = None, seed: int | None = None) -> None:
        """Every member back to its initial state; member ``i``'s draws restart from ``seed + 1009 i``."""
        if self.winding is not None:
            self.winding.reset()
        for i, m in enumerate(self.members):
            m.reset(action=action, seed=None if seed is None else int(seed) + 1009 * i)
        if seed is not None:
            self._cal_rng = np.random.default_rng(int(seed) + 104729)
        if self.stacked is not None:
            self.stacked.reset()
        self._synced = True

    # the interface, in the robot's winding of the wrist where the members see another (self.winding)
    def observe(self, human, robot, *, tick: bool = True) -> bool:
        return self._observe(human, robot if self.winding is None else self.winding.into(robot), tick=tick)

    def observe_many(self, human: np.ndarray, robot: np.ndarray, *, tick: bool = True) -> None:
        if self.winding is not None and len(robot):
            robot = self.winding.into(robot)
        self._observe_many(human, robot, tick=tick)

    def predict(self, horizon: int, *, samples: int = 0, human: bool = True) -> dict:
        out = self._predict(horizon, samples=samples, human=human)
        return out if self.winding is None else self.winding.back_dict(out)

    def next_window(self, *, samples: int = 0, path: int | None = None) -> np.ndarray:
        win = self._next_window(samples=samples, path=path)
        return win if self.winding is None else self.winding.back(win)

    def _members(self) -> list:
        """The members, their states set to the stacked state's rows where stacked."""
        if self.stacked is not None and not self._synced:
            self.stacked.sync(self.members)
            self._synced = True
        return self.members

    def _member(self, i: int):
        """Member ``i`` alone, its state set to its row of the stacked state (the others are left as they are)."""
        if self.stacked is not None and not self._synced:
            self.stacked.sync(self.members, only=i)
        return self.members[i]

    def _observe(self, human, robot, *, tick: bool = True) -> bool:
        if self.stacked is not None:
            self._synced = False
            return self.stacked.observe(human, robot, tick=tick)
        kw = {} if tick else {"tick": False}     # members that are no chains know no clock
        oks = [m.observe(human, robot, **kw) for m in self.members]
        return all(oks)

    def _observe_many(self, human: np.ndarray, robot: np.ndarray, *, tick: bool = True) -> None:
        if self.stacked is not None:
            self._synced = False
            self.stacked.observe_many(human, robot, tick=tick)
            return
        kw = {} if tick else {"tick": False}
        for m in self.members:
            m.observe_many(human, robot, **kw)

    def advance(self, n: int) -> None:
        if self.stacked is not None:
            self._synced = False
            self.stacked.advance(n)
            return
        for m in self.members:
            m.advance(n)

    def _predict(self, horizon: int, *, samples: int = 0, human: bool = True) -> dict:
        """``robot (H, Dr)`` the members' mean; ``human (H, Dh)`` where every member predicts one;
        with ``samples`` the mixture's ``robot_samples (S, H, Dr)`` (and ``human_samples``)."""
        if samples < 0:
            raise ValueError(f"samples must be >= 0, got {samples}")
        shares = self.shares(samples) if samples else [0] * len(self.members)
        if self.stacked is not None:
            out = self.stacked.predict(horizon, human=human)
            if not samples:
                return out
            outs = [m.predict(horizon, samples=n, human=human) for m, n in zip(self._members(), shares) if n]
            drawn = outs
        else:
            outs = [m.predict(horizon, samples=n, human=human) for m, n in zip(self.members, shares)]
            out = {"robot": np.mean([o["robot"] for o in outs], axis=0)}
            if human and all("human" in o for o in outs):
                out["human"] = np.mean([o["human"] for o in outs], axis=0)
            drawn = [o for o, n in zip(outs, shares) if n]
        if samples:
            for key in ("robot_samples", "robot_samples_raw", "human_samples"):
                if all(key in o for o in drawn):
                    mean = key.split("_")[0]             # the member's mean it scatters around
                    if self.predictive == "centred" and mean in out and all(mean in o for o in drawn):
                        parts = [o[key] - o[mean][None] + out[mean][None] for o in drawn]
                    else:
                        parts = [o[key] for o in drawn]
                    out[key] = np.concatenate(parts, axis=0)
            if self.calibration is not None and self.predictive == "centred" and "robot_samples" in out:
                raw = out.get("robot_samples_raw", out["robot_samples"])
                out["robot_samples_raw"] = raw
                out["robot_samples"] = self.calibration.apply(raw, rng=self._cal_rng)
        return out

    def _next_window(self, *, samples: int = 0, path: int | None = None) -> np.ndarray:
        """The members' mean next window ``(w, Dr)``, or the mixture's ``(S, w, Dr)`` paths, or
        with ``path = k`` path ``k`` of them alone ``(w, Dr)`` (decoded by the member it belongs to)."""
        if not samples:
            if self.stacked is not None:
                return self.stacked.next_window()
            return np.mean([m.next_window() for m in self.members], axis=0)
        shares = self.shares(samples)
        if path is not None:
            if not 0 <= path < samples:
                raise ValueError(f"path must be in 0..{samples - 1}, got {path}")
            i = int(np.searchsorted(np.cumsum(shares), path, side="right"))
            return self._member(i).next_window(samples=shares[i], path=path - sum(shares[:i]))
        parts = [m.next_window(samples=n) for m, n in zip(self._members(), shares) if n]
        return np.concatenate(parts, axis=0)


class StackedMembers:
    """``K`` numpy :class:`~inference.predictor.ChainPredictor` of one architecture run as one
    chain of batch ``K`` (row ``i``: member ``i``'s parameters and normalisers): filtering,
    anchoring and the mean predictions as :class:`~inference.predictor.ChainPredictor` computes
    them, averaged over the members. Shapes: ``observe(human (Dh,), robot (Dr,))``;
    ``predict`` returns ``robot (H, Dr)`` (and ``human (H, Dh)``), ``next_window`` ``(w, Dr)``."""

    SHARED = ("stride", "robot_stride", "anchor", "smoothing")

    @classmethod
    def why_not(cls, members) -> str | None:
        """Why ``members`` cannot be stacked (None: they can)."""
        if not all(type(m) is ChainPredictor for m in members):
            return "not every member is a ChainPredictor"
        if any(m.ops.name != "numpy" for m in members):
            return "not every member runs on the numpy mirrors"
        for key in cls.SHARED:
            if len({getattr(m, key) for m in members}) != 1:
                return f"the members' {key} differ"
        c = [m.chain for m in members]
        for key in ("input", "relative", "human_relative", "window", "clock"):
            if len({getattr(x, key) for x in c}) != 1:
                return f"the members' chains differ in {key}"
        from pgm.lean import stack
        try:
            for part in ("human", "dynamics", "robot", "embodiment"):
                stack([getattr(x, part) for x in c])
        except ValueError as e:
            return str(e)
        return None

    def __init__(self, members):
        from pgm.lean import stack

        first, self.K = members[0], len(members)
        c = [m.chain for m in members]
        self.chain = Chain(*(stack([getattr(x, part) for x in c]) for part in ("human", "dynamics", "robot", "embodiment")),
                           stage4_input=first.chain.input, relative=first.chain.relative, ops=first.ops,
                           human_relative=first.chain.human_relative, clock=first.chain.clock)
        self.ops, self.window = first.ops, first.window
        self.predicts_human = first.predicts_human
        self.stride, self.robot_stride, self.anchor, self.smoothing = (getattr(first, k) for k in self.SHARED)
        self.hm, self.hs = np.stack([m.hm for m in members]), np.stack([m.hs for m in members])     # (K, Dh)
        self.rm, self.rs = np.stack([m.rm for m in members]), np.stack([m.rs for m in members])     # (K, Dr)
        self._decay, self._smooth = first._decay, first._smooth
        self._rs, self._rm = self.rs[:, None], self.rm[:, None]                                    # (K, 1, Dr)
        self._wdecay = self._decay(self.window)[None] if self.anchor else None                     # (1, w, 1)
        self._wdecay_flat = np.ascontiguousarray(self._decay(self.window)[:, 0])                   # (w,)
        self.reset()

    def reset(self) -> None:
        self.state = self.chain.initial_state(self.K)
        self.frames = self.missing = 0
        self.residual = np.zeros_like(self.rm)        # (K, Dr) rad, each member's own
        self._cache = None

    def _mean_windows(self) -> np.ndarray:
        """``(K, w, Dr)`` rad: each member's mean window from its row of the state (cached)."""
        if self._cache is None or self._cache[0] is not self.state:
            win = self.chain.robot_window(self.state, Draws(self.ops, "mean"))
            self._cache = (self.state, win * self._rs + self._rm)
        return self._cache[1]

    def observe(self, human, robot, *, tick: bool = True) -> bool:
        robot = np.asarray(robot, np.float64)
        if self.anchor and human is not None and _predictor.COMPILED_IO and kernels.enabled:
            return self._observe_fast(np.asarray(human, np.float64), robot, tick)
        if self.anchor:
            self.residual = robot - self._mean_windows()[:, 0]
        xr = (robot - self.rm) / self.rs
        ok = human is not None and bool(np.isfinite(human).all())
        xh = (np.asarray(human, np.float64) - self.hm) / self.hs if ok else self.state.last_human
        if self.anchor:     # as ChainPredictor.observe: the next mean windows in the same call
            self.state, win = self.chain.consume_window(self.state, xh, xr, hold_human=not ok, tick=tick)
            self._cache = (self.state, win * self._rs + self._rm)
        else:
            self.state = self.chain.consume(self.state, xh, xr, hold_human=not ok, tick=tick)
        self.frames += 1
        self.missing += int(not ok)
        return ok

    def _observe_fast(self, human: np.ndarray, robot: np.ndarray, tick: bool) -> bool:
        """:meth:`observe` of anchored members where the compiled kernels are on: its arithmetic in
        two calls around the chain's step (:func:`pgm.kernels.anchored_inputs` /
        :func:`~pgm.kernels.anchored_outputs`: the same values); the mean command window of
        :meth:`next_window` is computed here and cached."""
        xh, xr, self.residual, ok = kernels.anchored_inputs(human, robot, self.hm, self.hs, self.rm, self.rs,
                                                            self._mean_windows())
        self.state, win = self.chain.consume_window(self.state, xh if ok else self.state.last_human, xr,
                                                    hold_human=not ok, tick=tick)
        den, mean = kernels.anchored_outputs(win, self.rs, self.rm, self.residual, self._wdecay_flat)
        self._cache = (self.state, den, mean)
        self.frames += 1
        self.missing += int(not ok)
        return ok

    #: the anchoring split of ChainPredictor (the last frame observed alone), around _observe_block
    observe_many = ChainPredictor.observe_many

    def _observe_block(self, human: np.ndarray, robot: np.ndarray, *, tick: bool = True) -> None:
        xh = (np.asarray(human, np.float64)[None] - self.hm[:, None]) / self.hs[:, None]     # (K, L, Dh)
        xr = (np.asarray(robot, np.float64)[None] - self.rm[:, None]) / self.rs[:, None]
        self.state, _ = self.chain.observe(self.state, xh, xr, tick=tick)
        self.frames += len(robot)

    #: ChainPredictor's: the stacked state consumes the members' own mean predictions
    advance = ChainPredictor.advance

    def predict(self, horizon: int, *, human: bool = True) -> dict:
        want_h = human and self.predicts_human
        ph, pr, _ = self.chain.rollout(self.state, horizon, stride=self.stride, robot_stride=self.robot_stride,
                                       human=want_h)
        robot = pr * self.rs[:, None] + self.rm[:, None] + self.residual[:, None] * self._decay(horizon)[None]
        out = {"robot": self._smooth(robot).mean(axis=0)}
        if want_h:
            out["human"] = (ph * self.hs[:, None] + self.hm[:, None]).mean(axis=0)
        return out

    def next_window(self) -> np.ndarray:
        c = self._cache
        if c is not None and len(c) == 3 and c[0] is self.state:     # computed by _observe_fast
            return c[2].copy()
        win = self._mean_windows()
        if self.anchor:
            win = win + self.residual[:, None] * self._wdecay
        return win.sum(axis=0) / self.K

    def sync(self, members, *, only: int | None = None) -> None:
        """Set every member's state (``only``: member ``only``'s) to its row of the stacked state (before it draws)."""
        for i, m in enumerate(members):
            if only is not None and i != only:
                continue
            m.set_state(self.state.select(self.ops, np.array([i])), residual=self.residual[i].copy(),
                        frames=self.frames, missing=self.missing)


def check_compatible(runs) -> None:
    """Refuse runs that cannot act as one method (naming the run and what differs): the rate,
    the window, the human representation and the robot's joint ranges must agree."""
    first = runs[0]
    rep = lambda r: (r.variant.data.human_frame, r.variant.data.scale_arm, r.variant.data.arm_scale_frames,  # noqa: E731
                     r.variant.data.canonical_arm)
    for r in runs[1:]:
        for what, a, b in (("rate_hz", first.rate_hz, r.rate_hz), ("window", first.variant.window, r.variant.window),
                           ("human representation", rep(first), rep(r))):
            if a != b:
                raise ValueError(f"run {r.path}: {what} {b} differs from {first.path}'s {a}; an ensemble's runs must agree")
        if not np.allclose(first.joint_ranges, r.joint_ranges, rtol=0.05):
            raise ValueError(f"run {r.path}: joint ranges differ from {first.path}'s by more than 5 %: fitted on "
                             "other robot data; an ensemble's runs must agree")


def ensemble_of_runs(runs, *, predictor=None, name: str | None = None, stacked: bool | None = None,
                     **predictor_kwargs) -> EnsemblePredictor:
    """An :class:`EnsemblePredictor` of trained runs (checked by :func:`check_compatible`), its
    predictive the first run's ``members_predictive``.

    ``predictor(run)`` makes each member (default: the run's numpy predictor with
    ``predictor_kwargs``, :meth:`~inference.trained.TrainedRun.predictor`); ``name`` defaults
    to the first member's; ``stacked`` as :class:`EnsemblePredictor` (default: where it can)."""
    runs = list(runs)
    if len(runs) < 2:
        raise ValueError(f"an ensemble needs at least 2 runs, got {len(runs)}")
    check_compatible(runs)
    make = predictor or (lambda r: r.predictor(backend="numpy", **predictor_kwargs))
    members = [make(r) for r in runs]
    predictive = getattr(getattr(runs[0], "variant", None), "members_predictive", "mixture")
    return EnsemblePredictor(members, name=name or members[0].name, stacked=stacked, predictive=predictive)
