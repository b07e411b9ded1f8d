"""Generating interactions from a trained run: online filtering and open-loop rollout.

This is the paper's Sec. "Generating interactions", written as plain tensor code on the
trained parameters (no Pyro tracing: that belongs in training). Indexing follows the
models (:mod:`pgm.dynamics`, :mod:`pgm.embodiment`)::

    h_t   = f(h_{t-1}, x_{t-1})          state after consuming frames 0 .. t-1
    d_t   ~ p(d_t | h_t),  z_t ~ p(z_t | d_t),  x_{t:t+w} ~ p(x | z_t)          (human)
    h^r_t = f_r(h^r_{t-1}, [x^r_{t-1}, u_{t-1}]),  z^r_t ~ p(z^r | h^r_t),  x^r_{t:t+w} ~ p(x^r | z^r_t)

* **Filtering** (:meth:`Generator.observe`): the recurrent states consume observed frames.
* **Rollout** (:meth:`Generator.rollout`): from the current states, decode the next
  window, take its first ``stride`` frames, feed them back as if observed, repeat until
  the horizon is covered. The human's future comes from the human-human model (its ``d``
  and ``z``); the robot's from the embodiment mapping driven by it. With stage-4 input
  ``human_raw`` ("Raw HR") the last observed human pose is held as input; with ``none``
  ("Raw R") the robot sees only itself.
* **Window origin**: with ``window_origin = "previous_frame"`` the decoded windows are
  displacements from the last frame consumed, which is added back.
* **Posterior-predictive sampling**: ``mode="sample"`` draws ``d``, ``z`` (and ``z^r``)
  at every decoded window, plus observation noise of ``p(x | z)`` when ``obs_noise``;
  ``mode="mean"`` uses the means. Samples are a batch dimension, so S futures cost one
  batched pass.

All tensors here are in normalised units; :class:`Generator` converts from and to the
recording's units with the run's normalisers. Shapes: ``B`` parallel rollouts (anchors x
samples), ``Dh = 9`` human channels, ``Dr = 7`` robot joints.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

MODES = ("mean", "sample")


def cell_step(rnn: torch.nn.Module, x: torch.Tensor, state):
    """One step of a single-layer ``nn.GRU``/``nn.LSTM`` with its own weights: ``x (B, in)``."""
    w = (rnn.weight_ih_l0, rnn.weight_hh_l0, rnn.bias_ih_l0, rnn.bias_hh_l0)
    if isinstance(rnn, torch.nn.LSTM):
        return torch.lstm_cell(x, state, *w)
    return torch.gru_cell(x, state, *w)


def _hidden(state):
    return state[0] if isinstance(state, tuple) else state


def _zeros_state(rnn: torch.nn.Module, B: int):
    h = torch.zeros(B, rnn.hidden_size)
    return (h, h.clone()) if isinstance(rnn, torch.nn.LSTM) else h


def _index(state, idx):
    return tuple(s[idx] for s in state) if isinstance(state, tuple) else state[idx]


@dataclass
class State:
    """Recurrent states of one batch of rollouts."""

    human: object           # (B, H) or ((B, H), (B, H)) for an LSTM; None without a human model
    robot: object
    last_human: torch.Tensor  # (B, Dh) last human frame consumed (normalised), for "Raw HR"
    last_robot: torch.Tensor  # (B, Dr)

    def select(self, idx: torch.Tensor) -> "State":
        return State(None if self.human is None else _index(self.human, idx), _index(self.robot, idx),
                     self.last_human[idx], self.last_robot[idx])


class Generator:
    """Filtering and rollout of a trained run (``models`` from :func:`inference.staged.load_models`).

    Args:
        models: the frozen four stages.
        variant: the run's variant (window and stage-4 input).
        norms: ``{"human": Normaliser, "robot": Normaliser}`` of the run.
    """

    def __init__(self, models, variant, norms):
        self.m, self.v = models, variant
        self.window = variant.window
        self.input = variant.model.stage4_input
        self.h_norm, self.r_norm = norms["human"], norms["robot"]
        self.h_rnn = models.dynamics.rnn.rnn
        self.r_rnn = models.embodiment.rnn.rnn
        self.relative = variant.model.window_origin == "previous_frame"
        self.h_sigma = models.human.log_obs_scale.exp()
        self.r_sigma = models.robot.log_obs_scale.exp()

    # ---------------------------------------------------------------- units
    def normalise(self, human: np.ndarray | None, robot: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Recording units ``(T, 9)``, ``(T, 7)`` -> normalised float32 tensors."""
        xh = None if human is None else torch.as_tensor(self.h_norm.transform("human", human), dtype=torch.float32)
        xr = torch.as_tensor(self.r_norm.transform("robot", robot), dtype=torch.float32)
        return xh, xr

    def denormalise(self, xh: torch.Tensor | None, xr: torch.Tensor) -> tuple[np.ndarray | None, np.ndarray]:
        h = None if xh is None else self.h_norm.inverse("human", xh.numpy())
        return h, self.r_norm.inverse("robot", xr.numpy())

    # ------------------------------------------------------------ filtering
    def initial_state(self, B: int = 1) -> State:
        """``h_0 = f(0, 0)``: the states before any frame (the models' ``shift_right``)."""
        Dh, Dr = self.m.dynamics.channels, self.m.embodiment.robot_channels
        zero_h, zero_r = torch.zeros(B, Dh), torch.zeros(B, Dr)
        h = cell_step(self.h_rnn, zero_h, _zeros_state(self.h_rnn, B))
        r_in = torch.zeros(B, Dr + self.m.embodiment.input_dim)
        r = cell_step(self.r_rnn, r_in, _zeros_state(self.r_rnn, B))
        return State(h, r, zero_h, zero_r)

    def _robot_input(self, state: State, xh: torch.Tensor, hold: bool) -> torch.Tensor:
        """``u_{t-1}`` for the robot cell, from the human state *before* consuming ``x^h_{t-1}``."""
        if self.input == "dynamics":
            loc, _ = self.m.dynamics.d_head(_hidden(state.human))
            return loc
        if self.input == "human_raw":
            return state.last_human if hold else xh
        return xh.new_zeros(xh.shape[0], 0)

    def consume(self, state: State, xh: torch.Tensor, xr: torch.Tensor, *, hold_human: bool = False) -> State:
        """Feed one frame ``xh (B, Dh)``, ``xr (B, Dr)`` (normalised) to both recurrent states."""
        u = self._robot_input(state, xh, hold_human)
        robot = cell_step(self.r_rnn, torch.cat([xr, u], -1) if u.shape[-1] else xr, state.robot)
        human = cell_step(self.h_rnn, xh, state.human)
        return State(human, robot, state.last_human if hold_human else xh, xr)

    @torch.no_grad()
    def observe(self, state: State, xh: torch.Tensor, xr: torch.Tensor, *, keep: list[int] | None = None):
        """Consume ``xh (B, L, Dh)``, ``xr (B, L, Dr)``; returns the final state, and the states
        after ``k`` frames for every ``k`` in ``keep`` (concatenated along the batch)."""
        kept = []
        keep = sorted(set(keep or []))
        if 0 in keep:
            kept.append(state)
        for t in range(xr.shape[1]):
            state = self.consume(state, xh[:, t], xr[:, t])
            if t + 1 in keep:
                kept.append(state)
        return state, kept

    # --------------------------------------------------------------- rollout
    def _draw(self, loc, scale, mode, gen):
        if mode == "mean":
            return loc
        return loc + scale * torch.randn(loc.shape, generator=gen)

    def decode_next(self, state: State, *, mode: str = "mean", obs_noise: bool = False,
                    gen: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """The next windows ``(B, w, Dh)``, ``(B, w, Dr)`` from the current states."""
        if self.input == "dynamics" or state.human is not None:
            d_loc, d_scale = self.m.dynamics.d_head(_hidden(state.human))
            d = self._draw(d_loc, d_scale, mode, gen)
            z_loc, z_scale = self.m.dynamics.z_given_d(d)
            xh = self.m.human.decode(self._draw(z_loc, z_scale, mode, gen))
            if self.relative:
                xh = xh + state.last_human[:, None]
            if obs_noise and mode == "sample":
                xh = xh + self.h_sigma * torch.randn(xh.shape, generator=gen)
        else:
            xh = None
        zr_loc, zr_scale = self.m.embodiment.z_head(_hidden(state.robot))
        xr = self.m.robot.decode(self._draw(zr_loc, zr_scale, mode, gen))
        if self.relative:
            xr = xr + state.last_robot[:, None]
        if obs_noise and mode == "sample":
            xr = xr + self.r_sigma * torch.randn(xr.shape, generator=gen)
        return xh, xr

    @torch.no_grad()
    def rollout(self, state: State, horizon: int, *, mode: str = "mean", stride: int | None = None,
                obs_noise: bool = False, gen: torch.Generator | None = None):
        """Predict ``horizon`` frames by feeding predictions back.

        Returns ``xh (B, horizon, Dh)`` (the human-human model's prediction of the human;
        the held last pose for "Raw HR" and "Raw R"), ``xr (B, horizon, Dr)`` and the
        state after consuming the predictions.
        """
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        stride = stride or self.window
        if not 1 <= stride <= self.window:
            raise ValueError(f"stride must be in 1..{self.window} (the window), got {stride}")
        hold = self.input != "dynamics"
        out_h, out_r = [], []
        n = 0
        while n < horizon:
            wh, wr = self.decode_next(state, mode=mode, obs_noise=obs_noise, gen=gen)
            for j in range(min(stride, horizon - n)):
                xh = state.last_human if hold else wh[:, j]
                out_h.append(xh)
                out_r.append(wr[:, j])
                state = self.consume(state, xh, wr[:, j], hold_human=hold)
                n += 1
        return torch.stack(out_h, 1), torch.stack(out_r, 1), state

    # ----------------------------------------------- the two evaluation protocols
    @torch.no_grad()
    def predict_anchors(self, human: np.ndarray, robot: np.ndarray, anchors: list[int], horizon: int, *,
                        samples: int = 0, mode: str = "mean", stride: int | None = None, obs_noise: bool = True,
                        seed: int = 0) -> dict:
        """At each anchor ``a``: observe true frames ``< a``, predict frames ``a .. a+horizon-1``.

        Returns recording-unit arrays ``human (A, H, 9)``, ``robot (A, H, 7)`` (mean mode)
        and, with ``samples = S > 0``, ``human_samples``/``robot_samples`` ``(S, A, H, .)``.
        """
        xh, xr = self.normalise(human, robot)
        _, kept = self.observe(self.initial_state(1), xh[None], xr[None], keep=anchors)
        states = _cat_states(kept)
        A = len(anchors)
        ph, pr, _ = self.rollout(states, horizon, mode="mean", stride=stride)
        H_, R_ = self.denormalise(ph.reshape(-1, ph.shape[-1]), pr.reshape(-1, pr.shape[-1]))
        out = {"human": H_.reshape(A, horizon, -1), "robot": R_.reshape(A, horizon, -1)}
        if samples:
            gen = torch.Generator().manual_seed(seed)
            rep = torch.arange(A).repeat(samples)
            sh, sr, _ = self.rollout(states.select(rep), horizon, mode="sample", stride=stride, obs_noise=obs_noise,
                                     gen=gen)
            H_, R_ = self.denormalise(sh.reshape(-1, sh.shape[-1]), sr.reshape(-1, sr.shape[-1]))
            out["human_samples"] = H_.reshape(samples, A, horizon, -1)
            out["robot_samples"] = R_.reshape(samples, A, horizon, -1)
        return out

    @torch.no_grad()
    def predict_blocks(self, human: np.ndarray, robot: np.ndarray, *, observe: int = 10, predict: int = 30,
                       stride: int | None = None) -> dict:
        """The ``paper_blocks`` protocol: observe ``observe`` true frames, predict ``predict``
        frames feeding predictions back, and repeat block after block to the end of the trial.

        Returns ``starts`` (first predicted frame of each block), ``human (K, P, 9)`` and
        ``robot (K, P, 7)`` (mean mode; the last block may run past the trial's end).
        """
        xh, xr = self.normalise(human, robot)
        state = self.initial_state(1)
        starts, ph, pr = [], [], []
        for b in block_starts(len(robot), observe, predict):
            state, _ = self.observe(state, xh[None, b:b + observe], xr[None, b:b + observe])
            h, r, state = self.rollout(state, predict, mode="mean", stride=stride)
            starts.append(b + observe)
            ph.append(h[0])
            pr.append(r[0])
        if not starts:
            return {"starts": [], "human": np.zeros((0, predict, 9)), "robot": np.zeros((0, predict, 7))}
        H_, R_ = self.denormalise(torch.cat(ph), torch.cat(pr))
        K = len(starts)
        return {"starts": starts, "human": H_.reshape(K, predict, -1), "robot": R_.reshape(K, predict, -1)}

    @torch.no_grad()
    def filtered_streams(self, human: np.ndarray, robot: np.ndarray) -> dict:
        """Along a whole trial (true frames): the human's ``d`` means ``(T, d)`` and the
        robot's ``z^r`` prior means ``(T, Z)`` (the entrainment analysis), and the one-step
        robot prediction ``(T, 7)`` (first frame of each predicted window)."""
        xh, xr = self.normalise(human, robot)
        state = self.initial_state(1)
        d, zr, r1 = [], [], []
        for t in range(len(robot)):
            if state.human is not None and self.m.dynamics is not None:
                d.append(self.m.dynamics.d_head(_hidden(state.human))[0][0])
            loc, _ = self.m.embodiment.z_head(_hidden(state.robot))
            zr.append(loc[0])
            r1.append(self.m.robot.decode(loc)[0, 0] + (state.last_robot[0] if self.relative else 0.0))
            state = self.consume(state, xh[None, t], xr[None, t])
        _, r1 = self.denormalise(None, torch.stack(r1))
        return {"d": torch.stack(d).numpy(), "z_robot": torch.stack(zr).numpy(), "robot_one_step": r1}


def block_starts(n_frames: int, observe: int, predict: int) -> list[int]:
    """First frames of the ``paper_blocks`` protocol's blocks: ``0, observe + predict, ...``
    while the block's observed frames are followed by at least one frame."""
    return list(range(0, max(n_frames - observe, 0), observe + predict))


def _cat_states(states: list[State]) -> State:
    def cat(parts):
        if parts[0] is None:
            return None
        if isinstance(parts[0], tuple):
            return tuple(torch.cat([p[i] for p in parts]) for i in range(len(parts[0])))
        return torch.cat(parts)
    return State(cat([s.human for s in states]), cat([s.robot for s in states]),
                 torch.cat([s.last_human for s in states]), torch.cat([s.last_robot for s in states]))


@torch.no_grad()
def human_human_predictions(models, variant, norm, x: np.ndarray, anchors: list[int], horizon: int,
                            stride: int | None = None) -> np.ndarray:
    """Stages 1-2 alone on one human of a human-human trial: ``(A, H, 9)`` predictions (mean)."""
    m, w = models, variant.window
    stride = stride or w
    rnn = m.dynamics.rnn.rnn
    xn = torch.as_tensor(norm.transform("human", x), dtype=torch.float32)
    h = cell_step(rnn, torch.zeros(1, xn.shape[1]), _zeros_state(rnn, 1))
    kept = {}
    for t in range(len(xn) + 1):
        if t in anchors:
            kept[t] = h
        if t < len(xn):
            h = cell_step(rnn, xn[None, t], h)
    state = _cat_states([State(kept[a], torch.zeros(1, 1), torch.zeros(1, 1), torch.zeros(1, 1)) for a in anchors]).human
    relative = variant.model.window_origin == "previous_frame"
    last = torch.stack([xn[a - 1] if a > 0 else torch.zeros(xn.shape[1]) for a in anchors])
    out, n = [], 0
    while n < horizon:
        d, _ = m.dynamics.d_head(_hidden(state))
        z, _ = m.dynamics.z_given_d(d)
        win = m.human.decode(z) + (last[:, None] if relative else 0.0)
        for j in range(min(stride, horizon - n)):
            out.append(win[:, j])
            state = cell_step(rnn, win[:, j], state)
            last = win[:, j]
            n += 1
    pred = torch.stack(out, 1)
    return norm.inverse("human", pred.reshape(-1, pred.shape[-1]).numpy()).reshape(len(anchors), horizon, -1)
