"""A trained run as an online predictor in recording units: reset, observe, predict.

:class:`ChainPredictor` wraps the generative chain (:class:`pgm.chain.Chain`) of a run
with its normalisations. It is the one way a trained model is driven, frame by frame:
by the evaluation protocols (open loop: it observes the recorded robot), by the closed
loop (it observes the simulator's joints) and by :meth:`ibg.api.TrainedModel.predict`.

* :meth:`observe` consumes one frame: ``human (Dh,)`` in the run's human representation,
  ``robot (Dr,)`` rad. A human frame that is missing (``None`` or non-finite) leaves the
  human state where it was (the robot is then driven by the last ``d``).
* :meth:`predict` rolls out ``horizon`` frames from a copy of the state (the state itself
  does not move): the mean, and with ``samples = S`` posterior-predictive draws.
* :meth:`advance` lets ``n`` frames pass unobserved: the state consumes the model's own
  mean predictions (the ``paper_blocks`` protocol between blocks).

**Anchoring** (``anchor_frames = tau > 0``): the model's prediction of each observed robot
frame is kept, and the innovation ``e = observed - predicted`` of the last frame is added
to the predicted future with weight ``exp(-(k + 1) / tau)`` at step ``k`` (a decaying
persistence of the last residual, as a forecaster corrects a level): absolute windows then
continue from where the robot is instead of jumping to where the model expected it. It
changes only the returned frames, never what the chain consumes.

Posterior-predictive draws are ``paths`` by default: one standard-normal draw per
sample and latent kind, kept from :meth:`reset` to the end of the trial, so sample ``k``
is one coherent behaviour over the whole interaction; ``draws="sample"`` redraws every
window. Shapes: ``predict`` returns ``robot (H, Dr)``, ``robot_samples (S, H, Dr)`` (and
``robot_samples_raw`` where a post-hoc calibration is applied) and,
for the paper's method, ``human (H, Dh)``, ``human_samples (S, H, Dh)``.
"""
from __future__ import annotations

import numpy as np

from pgm import kernels
from pgm.chain import Chain, ChainState, Draws


#: an anchored numpy predictor (:class:`ChainPredictor`, :class:`~inference.ensemble.StackedMembers`)
#: computes a frame's normalisation, anchoring residual and mean window in the compiled
#: :func:`pgm.kernels.anchored_inputs` / :func:`~pgm.kernels.anchored_outputs` (the same values as
#: the numpy lines, bit for bit; off: those lines, e.g. to compare the two)
COMPILED_IO = True


class ChainPredictor:
    """Online filtering and prediction of one trained run (a :class:`evaluation.baselines.Method`).

    Args:
        chain: the run's generative chain (torch or numpy stages).
        human_norm, robot_norm: ``(mean, std)`` pairs of ``(Dh,)``, ``(Dr,)`` arrays.
        stride: frames of each decoded window fed back in a rollout (default the window).
        robot_stride: the same for the robot's windows (default ``stride``).
        obs_noise: add the decoder's observation noise to the sampled futures (the
            predictive of one observation); ``False``: the predictive of the mean trajectory.
        draws: ``"paths"`` (default) or ``"sample"`` (see the module doc).
        seed: seeds the draws; :meth:`reset` restarts them.
        calibration: a post-hoc :class:`~inference.calibration.SpreadCalibration` applied
            to ``robot_samples`` (the model's own are then ``robot_samples_raw``).
        smoothing: Gaussian smoothing (std in frames; 0: none) of the predicted robot
            futures along the horizon -- the mean and every sample path, before any
            calibration -- which removes the jumps between decoded windows.
    """

    samples = True
    told_gesture = False

    def __init__(self, chain: Chain, human_norm, robot_norm, *, stride: int | None = None,
                 robot_stride: int | None = None, obs_noise: bool = True,
                 draws: str = "paths", seed: int = 0, name: str = "model", anchor_frames: float = 0.0,
                 calibration=None, smoothing: float = 0.0):
        self.chain, self.ops = chain, chain.ops
        self.hm, self.hs = (np.asarray(a, np.float64) for a in human_norm)
        self.rm, self.rs = (np.asarray(a, np.float64) for a in robot_norm)
        self.stride, self.obs_noise, self.draw_mode, self.seed = stride, obs_noise, draws, seed
        self.robot_stride = robot_stride
        if anchor_frames < 0:
            raise ValueError(f"anchor_frames must be >= 0, got {anchor_frames}")
        self.anchor = float(anchor_frames)
        if smoothing < 0:
            raise ValueError(f"smoothing must be >= 0 frames, got {smoothing}")
        self.smoothing = float(smoothing)
        self._decays: dict = {}
        self._norms = tuple(np.ascontiguousarray(a[None]) for a in (self.hm, self.hs, self.rm, self.rs))   # (1, D)
        self._wdecay = np.ascontiguousarray(self._decay(chain.window)[:, 0])                                # (w,)
        self.name, self.calibration = name, calibration
        self._like = None
        if chain.ops.name == "torch":
            import torch
            self._like = torch.zeros(1)
        self.reset()

    @property
    def window(self) -> int:
        return self.chain.window

    @property
    def predicts_human(self) -> bool:
        return self.chain.predicts_human

    # --------------------------------------------------------------- units
    def _norm(self, x, mean, std):
        return self.ops.asarray(((np.asarray(x, np.float64) - mean) / std)[None], like=self._like)

    def _denorm(self, x, mean, std) -> np.ndarray:
        return self.ops.to_numpy(x).astype(np.float64) * std + mean

    def _gen(self, seed):
        if self.ops.name == "torch":
            import torch
            return torch.Generator().manual_seed(int(seed))
        return np.random.default_rng(seed)

    # ------------------------------------------------------------ the loop
    def fit(self, train) -> "ChainPredictor":
        return self     # fitted by `ibg train`

    def reset(self, *, action: str | None = None, seed: int | None = None) -> None:
        """Back to the state before any frame; the draws restart from ``seed``. The gesture
        (``action``) is never used: the model reads it from the human."""
        self.state: ChainState = self.chain.initial_state(1, like=self._like)
        self.frames = 0
        self.missing = 0
        s = self.seed if seed is None else seed
        self._draws = Draws(self.ops, self.draw_mode, self._gen(s))
        self._noise_gen = self._gen(s + 7919)
        self._cal_rng = np.random.default_rng(s + 104729)     # a calibration that draws its own noise
        self.residual = np.zeros(len(self.rm))      # rad: observed - predicted, last frame
        self._cache = None

    def set_state(self, state: ChainState, *, residual: np.ndarray, frames: int, missing: int) -> None:
        """Take over a filtered state (batch 1) and the anchoring residual ``(Dr,)`` rad from
        elsewhere (an ensemble that filtered its members in one stacked pass); the draws go on."""
        if state.batch != 1:
            raise ValueError(f"set_state: a state of batch 1 expected, got {state.batch}")
        self.state, self.residual, self.frames, self.missing = state, np.asarray(residual, np.float64), frames, missing
        self._cache = None

    def _mean_window(self) -> np.ndarray:
        """The mean window ``(w, Dr)`` rad decoded from the current state (cached per state:
        the closed loop asks for it, then observing the next frame needs it again)."""
        if self._cache is None or self._cache[0] is not self.state:
            win = self.chain.robot_window(self.state, Draws(self.ops, "mean"))
            self._cache = (self.state, self._denorm(win[0], self.rm, self.rs))
        return self._cache[1]

    def _expected_next(self) -> np.ndarray:
        return self._mean_window()[0]

    def _decay(self, horizon: int) -> np.ndarray:
        """``(horizon, 1)`` weights of the last residual over the predicted steps."""
        key = (horizon, self.anchor)
        if key not in self._decays:
            self._decays[key] = (np.exp(-np.arange(1, horizon + 1) / self.anchor)[:, None] if self.anchor
                                 else np.zeros((horizon, 1)))
        return self._decays[key]

    def observe(self, human, robot, *, tick: bool = True) -> bool:
        """Consume one frame; returns False when the human frame was missing (not consumed).
        ``tick = False``: a priming frame, which the interaction clock (``model.stage4_clock_s``)
        does not count."""
        if self.anchor and human is not None and self.ops.name == "numpy" and COMPILED_IO and kernels.enabled:
            return self._observe_fast(np.asarray(human, np.float64), np.asarray(robot, np.float64), tick)
        if self.anchor:
            self.residual = np.asarray(robot, np.float64) - self._expected_next()
        xr = self._norm(robot, self.rm, self.rs)
        ok = human is not None and bool(np.all(np.isfinite(human)))
        xh = self._norm(human, self.hm, self.hs) if ok else self.state.last_human
        if self.anchor:     # the next mean window is needed (the next residual, the loop's command): one call
            self.state, win = self.chain.consume_window(self.state, xh, xr, hold_human=not ok, tick=tick)
            self._cache = (self.state, self._denorm(win[0], self.rm, self.rs))
        else:
            self.state = self.chain.consume(self.state, xh, xr, hold_human=not ok, tick=tick)
        self.frames += 1
        self.missing += int(not ok)
        return ok

    def _observe_fast(self, human: np.ndarray, robot: np.ndarray, tick: bool) -> bool:
        """:meth:`observe` of an anchored numpy predictor where the compiled kernels are on: its
        arithmetic in two calls around the chain's step (:func:`pgm.kernels.anchored_inputs` /
        :func:`~pgm.kernels.anchored_outputs`, one member: the same values as the numpy lines); the
        mean command window of :meth:`next_window` is computed here and cached."""
        hm, hs, rm, rs = self._norms
        xh, xr, residual, ok = kernels.anchored_inputs(human, robot, hm, hs, rm, rs, self._mean_window()[None])
        self.residual = residual[0]
        self.state, win = self.chain.consume_window(self.state, xh if ok else self.state.last_human, xr,
                                                    hold_human=not ok, tick=tick)
        den, mean = kernels.anchored_outputs(win, rs, rm, residual, self._wdecay)
        self._cache = (self.state, den[0], mean)
        self.frames += 1
        self.missing += int(not ok)
        return ok

    def observe_many(self, human: np.ndarray, robot: np.ndarray, *, tick: bool = True) -> None:
        """Consume ``(L, Dh)``, ``(L, Dr)`` frames (all present) in one call (``tick``: as :meth:`observe`'s)."""
        if self.anchor and len(robot):   # the residual of the last frame, as observing frame by frame leaves it
            tau, self.anchor = self.anchor, 0.0
            try:
                self.observe_many(human[:-1], robot[:-1], tick=tick)
            finally:
                self.anchor = tau
            self.observe(human[-1], robot[-1], tick=tick)
            return
        if len(robot):
            self._observe_block(human, robot, tick=tick)

    def _observe_block(self, human: np.ndarray, robot: np.ndarray, *, tick: bool = True) -> None:
        """``observe_many`` without anchoring: ``L >= 1`` present frames through the chain at once."""
        xh = self.ops.asarray((np.asarray(human, np.float64) - self.hm) / self.hs, like=self._like)[None]
        xr = self.ops.asarray((np.asarray(robot, np.float64) - self.rm) / self.rs, like=self._like)[None]
        self.state, _ = self.chain.observe(self.state, xh, xr, tick=tick)
        self.frames += len(robot)

    def advance(self, n: int) -> None:
        """``n`` frames pass unobserved: the state consumes the model's own mean predictions."""
        if n > 0:
            _, _, self.state = self.chain.rollout(self.state, n, stride=self.stride, robot_stride=self.robot_stride,
                                                 human=False)
            self.frames += n
            self.residual = self.residual * float(np.exp(-n / self.anchor)) if self.anchor else self.residual

    def predict(self, horizon: int, *, samples: int = 0, human: bool = True) -> dict:
        """The next ``horizon`` frames (recording units), from a copy of the state."""
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        if samples < 0:
            raise ValueError(f"samples must be >= 0, got {samples}")
        want_h = human and self.predicts_human
        ph, pr, _ = self.chain.rollout(self.state, horizon, stride=self.stride, robot_stride=self.robot_stride,
                                       human=want_h)
        shift = self.residual * self._decay(horizon)
        out = {"robot": self._smooth(self._denorm(pr[0], self.rm, self.rs) + shift)}
        if want_h:
            out["human"] = self._denorm(ph[0], self.hm, self.hs)
        if samples:
            st = self.state.select(self.ops, np.zeros(samples, dtype=np.int64))
            sh, sr, _ = self.chain.rollout(st, horizon, draws=self._draws, stride=self.stride,
                                           robot_stride=self.robot_stride, human=want_h,
                                           obs_noise=self.obs_noise, gen=self._noise_gen)
            out["robot_samples"] = self._smooth(self._denorm(sr, self.rm, self.rs) + shift)
            if self.calibration is not None:
                out["robot_samples_raw"] = out["robot_samples"]
                out["robot_samples"] = self.calibration.apply(out["robot_samples_raw"], rng=self._cal_rng)
            if want_h:
                out["human_samples"] = self._denorm(sh, self.hm, self.hs)
        return out

    def _smooth(self, x: np.ndarray) -> np.ndarray:
        """``(..., H, Dr)`` smoothed along ``H`` (``smoothing`` frames std; edges held)."""
        if not self.smoothing or x.shape[-2] < 2:
            return x
        from scipy.ndimage import gaussian_filter1d

        return gaussian_filter1d(x, self.smoothing, axis=-2, mode="nearest")

    def next_window(self, *, samples: int = 0, path: int | None = None) -> np.ndarray:
        """The robot's next decoded window, rad: ``(w, Dr)`` (mean) or ``(S, w, Dr)`` (paths;
        no observation noise: these are commands), or with ``path = k`` path ``k`` of the ``S``
        alone, ``(w, Dr)`` (only it is decoded: what a policy commanding one path needs). The
        fast path of the 40 Hz loop."""
        if not samples:
            c = self._cache
            if c is not None and len(c) == 3 and c[0] is self.state:     # computed by _observe_fast
                return c[2].copy()
        shift = self.residual * self._decay(self.window) if self.anchor else 0.0
        if not samples:
            return self._mean_window() + shift
        win = self._denorm(self.chain.robot_window_paths(self.state, self._draws, samples, path=path), self.rm, self.rs)
        return (win[0] if path is not None else win) + shift
