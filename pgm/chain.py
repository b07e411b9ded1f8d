"""The generative chain of a trained run: filtering, rollout and posterior-predictive draws.

This is the paper's Sec. "Generating interactions", written once on the stages' one-step
definitions (:class:`~pgm.dynamics.DynamicsSteps`, :class:`~pgm.embodiment.EmbodimentSteps`,
:class:`~pgm.embedding.EmbeddingSteps`), so it runs on the torch modules and on their
numpy mirrors (:mod:`pgm.lean`) alike. Indexing follows the models::

    h_t   = f(h_{t-1}, x_{t-1})          state after consuming frames 0 .. t-1
    d_t   ~ p(d_t | h_t),  z_t ~ p(z_t | d_t),  x_{t:t+w} ~ p(x | z_t)          (human)
    h^r_t = f_r(h^r_{t-1}, [x^r_{t-1}, u_{t-1}]),  z^r_t ~ p(z^r | h^r_t),  x^r_{t:t+w} ~ p(x^r | z^r_t)

* **Filtering** (:meth:`Chain.consume`): the recurrent states consume observed frames.
* **Rollout** (:meth:`Chain.rollout`): decode the next window, take its first ``stride``
  frames, feed them back as if observed, repeat until the horizon is covered. The human's
  future comes from the human-human model (its ``d`` and ``z``); the robot's from the
  embodiment mapping driven by it. With stage-4 input ``human_raw`` ("Raw HR") the last
  observed human pose is held as input; with ``none`` ("Raw R") the robot sees only itself.
* **Window origin**: with ``relative`` windows the decoded windows are displacements from
  the last frame consumed, which is added back.
* **Draws** (:class:`Draws`): ``mean`` uses the means of ``d``, ``z``, ``z^r``; ``sample``
  draws them afresh for every decoded window; ``paths`` keeps one standard-normal draw per
  rollout and site kind for a whole rollout, so that rollout ``k`` is one coherent
  behaviour (its latent path keeps its quantile over time). Observation noise of
  ``p(x | z)`` (the decoder's declared likelihood) is added to the emitted frames only
  when asked (``obs_noise``): the predictive of one observation rather than of the mean
  trajectory; it is never fed back.

Shapes: ``B`` parallel rollouts, ``Dh`` human channels, ``Dr`` robot joints; everything in
normalised units.
"""
from __future__ import annotations

from dataclasses import dataclass

from .clock import clock_features, tick as tick_clock

MODES = ("mean", "sample", "paths")


@dataclass
class ChainState:
    """Recurrent states of ``B`` parallel chains."""

    human: object           # (B, H) or ((B, H), (B, H)) for an LSTM
    robot: object
    last_human: object      # (B, Dh) the last human frame consumed (normalised)
    last_robot: object      # (B, Dr)
    clock: object = None    # (B, 1) frames consumed since the interaction began (a chain with a clock)

    def select(self, ops, idx) -> "ChainState":
        """The chains ``idx`` (repeats allowed)."""
        return ChainState(_map(self.human, lambda s: ops.take(s, idx)), _map(self.robot, lambda s: ops.take(s, idx)),
                          ops.take(self.last_human, idx), ops.take(self.last_robot, idx),
                          None if self.clock is None else ops.take(self.clock, idx))

    @staticmethod
    def cat(ops, states: list["ChainState"]) -> "ChainState":
        def cat(parts):
            if isinstance(parts[0], tuple):
                return tuple(ops.concat0([p[i] for p in parts]) for i in range(len(parts[0])))
            return ops.concat0(parts)
        clocks = [s.clock for s in states]
        if any(c is None for c in clocks) and not all(c is None for c in clocks):
            raise ValueError("ChainState.cat: states with and without a clock")
        return ChainState(cat([s.human for s in states]), cat([s.robot for s in states]),
                          ops.concat0([s.last_human for s in states]), ops.concat0([s.last_robot for s in states]),
                          None if clocks[0] is None else ops.concat0(clocks))

    @property
    def batch(self) -> int:
        return self.last_robot.shape[0]


def _map(state, f):
    return tuple(f(s) for s in state) if isinstance(state, tuple) else f(state)


class Draws:
    """How a rollout draws its latents (``mode`` in :data:`MODES`).

    ``paths``: one fixed ``eps`` per rollout and site kind (``"d"``, ``"z"``, ``"zr"``),
    drawn on first use and kept (``(B, dim)``); ``sample``: fresh draws every window.
    ``gen`` is the array library's generator.
    """

    def __init__(self, ops, mode: str = "mean", gen=None):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.ops, self.mode, self.gen = ops, mode, gen
        self.fixed: dict = {}

    def eps(self, kind: str, like):
        if self.mode == "mean":
            return None
        if self.mode == "sample":
            return self.ops.normal(like.shape, self.gen, like)
        if kind not in self.fixed or self.fixed[kind].shape != like.shape:
            self.fixed[kind] = self.ops.normal(like.shape, self.gen, like)
        return self.fixed[kind]

    def __call__(self, kind: str, loc, scale):
        e = self.eps(kind, loc)
        return loc if e is None else loc + scale * e


class Chain:
    """The four stages of one run as one generative chain.

    Args:
        human, dynamics, robot, embodiment: the stages (torch modules or numpy mirrors).
        stage4_input: ``dynamics``, ``human_raw``, ``none`` or ``dynamics_pose`` (both of the first two).
        relative: windows measured from the previous frame (``window_origin``).
        human_relative: the same for the human's windows alone (default: ``relative``).
        ops: the array operations of the stages' library (:mod:`pgm.ops`).
        clock: the time constants (frames) of the interaction clock fed to the robot cell beside
            ``u`` (:mod:`pgm.clock`, ``model.stage4_clock_s``; ``()``: none).
    """

    def __init__(self, human, dynamics, robot, embodiment, *, stage4_input: str, relative: bool, ops,
                 human_relative: bool | None = None, clock: tuple = ()):
        self.human, self.dynamics, self.robot, self.embodiment = human, dynamics, robot, embodiment
        self.input, self.relative, self.ops = stage4_input, relative, ops
        self.clock = tuple(float(t) for t in clock)
        self.human_relative = relative if human_relative is None else human_relative
        self.window = robot.window
        self.Dh, self.Dr = dynamics.channels, embodiment.robot_channels

    @property
    def predicts_human(self) -> bool:
        return self.input in ("dynamics", "dynamics_pose")

    # ------------------------------------------------------------ filtering
    def initial_state(self, B: int = 1, like=None) -> ChainState:
        ops = self.ops
        return ChainState(self.dynamics.initial_state(B, like=like), self.embodiment.initial_state(B, like=like),
                          ops.zeros(B, self.Dh, like=like), ops.zeros(B, self.Dr, like=like),
                          ops.zeros(B, 1, like=like) if self.clock else None)

    def robot_input(self, state: ChainState, xh, *, hold: bool = False):
        """``u_{t-1}`` for the robot cell, from the human state *before* consuming ``x^h_{t-1}``
        (and, with a clock, the clock's features of the frames consumed before it)."""
        if self.input == "dynamics":
            u = self.dynamics.emit_loc(state.human)
        elif self.input == "human_raw":
            u = state.last_human if hold else xh
        elif self.input == "dynamics_pose":
            u = self.ops.cat([self.dynamics.emit_loc(state.human), state.last_human if hold else xh])
        else:
            u = self.ops.zeros(xh.shape[0], 0, like=xh)
        if not self.clock:
            return u
        return self.ops.cat([u, clock_features(state.clock, self.clock, self.ops)])

    def consume(self, state: ChainState, xh, xr, *, hold_human: bool = False, tick: bool = True) -> ChainState:
        """Feed one frame ``xh (B, Dh)``, ``xr (B, Dr)`` to both recurrent states.

        ``hold_human``: the human frame is not new (a rollout of "Raw HR"/"Raw R", or a
        missing sensor frame): the human state is not advanced and "Raw HR" is fed the last
        human frame consumed. ``tick = False``: the clock (if any) does not advance (a priming
        frame: the time before the interaction began).
        """
        u = self.robot_input(state, xh, hold=hold_human)
        robot = self.embodiment.step(state.robot, xr, u)
        clock = tick_clock(state.clock, tick)
        if hold_human:
            return ChainState(state.human, robot, state.last_human, xr, clock)
        return ChainState(self.dynamics.step(state.human, xh), robot, xh, xr, clock)

    def consume_window(self, state: ChainState, xh, xr, *, hold_human: bool = False, tick: bool = True):
        """:meth:`consume` one frame, then the robot's mean window of the new state
        (:meth:`robot_window` with ``Draws("mean")``): ``(state', window (B, w, Dr))``. On the
        numpy mirrors of a GRU chain this is one compiled call (:func:`pgm.lean.fused_step`:
        the 40 Hz loop's step); otherwise the two calls."""
        fused = self.__dict__.get("_fused", False)
        if fused is False:
            from .lean import fused_step

            fused = self._fused = fused_step(self)
        if fused is not None and fused.enabled():
            return fused(state, xh, xr, hold_human, tick)
        state = self.consume(state, xh, xr, hold_human=hold_human, tick=tick)
        return state, self.robot_window(state, Draws(self.ops, "mean"))

    def observe(self, state: ChainState, xh, xr, *, keep=(), tick: bool = True):
        """Consume ``xh (B, L, Dh)``, ``xr (B, L, Dr)``; returns the final state and, for every
        ``k`` in ``keep`` (in the caller's order, repeats allowed), the state after ``k`` frames.
        ``tick``: as :meth:`consume`'s."""
        keep = list(keep)
        bad = [k for k in keep if not 0 <= k <= xr.shape[1]]
        if bad:
            raise ValueError(f"keep: frame counts {bad} outside 0..{xr.shape[1]}")
        at = {0: state} if 0 in keep else {}
        for t in range(xr.shape[1]):
            state = self.consume(state, xh[:, t], xr[:, t], tick=tick)
            if t + 1 in keep:
                at[t + 1] = state
        return state, [at[k] for k in keep]

    # --------------------------------------------------------------- decoding
    def human_window(self, state: ChainState, draws: Draws):
        """The human's next window ``(B, w, Dh)`` from the dynamics' ``d`` and ``z``."""
        d_loc, d_scale = self.dynamics.emit(state.human)
        d = draws("d", d_loc, d_scale)
        z_loc, z_scale = self.dynamics.z_given_d(d)
        win = self.human.decode(draws("z", z_loc, z_scale))
        return win + state.last_human[:, None] if self.human_relative else win

    def robot_window(self, state: ChainState, draws: Draws):
        """The robot's next window ``(B, w, Dr)`` from ``z^r``."""
        loc = self.embodiment.emit_loc(state.robot)
        return self.embodiment.next_window(state.robot, self.robot, state.last_robot, eps=draws.eps("zr", loc),
                                           relative=self.relative, loc=loc)

    def robot_window_paths(self, state: ChainState, draws: Draws, samples: int, *, path: int | None = None):
        """``samples`` draws of the robot's next window from one state (batch 1): ``(S, w, Dr)``,
        what :meth:`robot_window` gives for the state repeated ``S`` times (the same draws), with
        ``p(z^r | h^r)`` evaluated once instead of for every repeat. ``path = k``: only draw ``k``
        of the ``S`` is decoded, ``(1, w, Dr)`` (the same window; the draws are made for all ``S``)."""
        if state.batch != 1:
            raise ValueError(f"robot_window_paths: a state of batch 1 expected, got {state.batch}")
        if path is not None and not 0 <= path < samples:
            raise ValueError(f"path must be in 0..{samples - 1}, got {path}")
        loc, scale = self.embodiment.emit(state.robot)                      # (1, Z)
        zeros = self.ops.zeros(samples, loc.shape[-1], like=loc)
        eps = draws.eps("zr", zeros)
        eps = zeros if eps is None else eps
        if path is not None:
            eps = eps[path:path + 1]
        win = self.robot.decode(loc + scale * eps)                          # (S, w, Dr) or (1, w, Dr)
        return win + state.last_robot[:, None] if self.relative else win

    def rollout(self, state: ChainState, horizon: int, *, draws: Draws | None = None, stride: int | None = None,
                robot_stride: int | None = None, obs_noise: bool = False, gen=None, human: bool = True):
        """Predict ``horizon`` frames by feeding predictions back.

        Returns ``xh (B, horizon, Dh)`` (the human-human model's prediction of the human;
        the held last pose for "Raw HR" and "Raw R", and ``None`` with ``human=False``),
        ``xr (B, horizon, Dr)`` and the state after consuming the predictions. The human's
        window is decoded every ``stride`` frames, the robot's every ``robot_stride``
        (default ``stride``; 1: the robot chain feeds back only the first frame of each window,
        as in free-running training and the receding closed loop). Observation noise
        (``obs_noise``) is added to the returned frames, never to what is fed back.
        """
        ops = self.ops
        draws = draws or Draws(ops, "mean")
        stride = stride or self.window
        robot_stride = robot_stride or stride
        for name, k in (("stride", stride), ("robot_stride", robot_stride)):
            if not 1 <= k <= self.window:
                raise ValueError(f"{name} must be in 1..{self.window} (the window), got {k}")
        hold = not self.predicts_human
        out_h, out_r = [], []
        wh = wr = None
        ih, ir = stride, robot_stride
        for _ in range(horizon):
            if not hold and ih == stride:
                wh, ih = self.human_window(state, draws), 0
            if ir == robot_stride:
                wr, ir = self.robot_window(state, draws), 0
            xh = state.last_human if hold else wh[:, ih]
            out_h.append(xh)
            out_r.append(wr[:, ir])
            state = self.consume(state, xh, wr[:, ir], hold_human=hold)
            ih, ir = ih + 1, ir + 1
        xr = ops.stack(out_r, 1)
        xh = ops.stack(out_h, 1) if human else None
        if obs_noise:
            xr = xr + self.robot.obs_noise(xr.shape, gen, xr)
            if xh is not None and not hold:
                xh = xh + self.human.obs_noise(xh.shape, gen, xh)
        return xh, xr, state
