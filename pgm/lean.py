"""Numpy mirrors of the trained stages, for the 40 Hz loop.

At 40 Hz every step must update the recurrent states with one new frame and predict the
robot's next window well inside the 25 ms budget; eager torch spends most of that time in
per-operation overhead on such small tensors. :func:`lean` copies a trained stage's
parameters into numpy arrays. The mirrors share the stages' step definitions (the
``*Steps`` classes) and hence the generative chain (:mod:`pgm.chain`): what differs is
only the array library (the layers below mirror ``nn.Linear``, ``nn.ELU``, the GRU and
LSTM cells and :class:`~pgm.nets.GaussianHead` exactly, float64). Where numba is installed
the layers run as compiled kernels instead (:mod:`pgm.kernels`: one call per MLP or cell
step, float32 as the torch modules compute), several times cheaper per call.
"""
from __future__ import annotations

import functools

import numpy as np
import torch

from . import kernels
from .chain import ChainState
from .clock import tick as tick_clock
from .dynamics import DynamicsSteps, TaskDynamics
from .embedding import EmbeddingSteps, MotionEmbedding
from .embodiment import EmbodimentMapping, EmbodimentSteps
from .nets import MIN_SCALE, GaussianHead, Recurrent
from .ops import NUMPY


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().cpu().numpy().astype(np.float64).copy()


def _sigmoid(a):
    return 1.0 / (1.0 + np.exp(-a))


def _affine(x, W, b):
    """``x @ W + b``; with stacked weights ``W (K, in, out)``, ``b (K, 1, out)`` (:func:`stack`)
    the leading axis of ``x (B, ..., in)`` is member-major (``B = K * m``): rows ``i*m .. (i+1)*m``
    go through member ``i``'s weights."""
    if W.ndim == 2:
        return x @ W + b
    K = W.shape[0]
    y = x.reshape(K, -1, x.shape[-1]) @ W + b
    return y.reshape(*x.shape[:-1], W.shape[-1])


class LeanMLP:
    """``nn.Sequential`` of ``nn.Linear`` with ``nn.ELU`` between them."""

    def __init__(self, seq: torch.nn.Sequential):
        self.layers = []
        mods = list(seq)
        for i, m in enumerate(mods):
            if isinstance(m, torch.nn.Linear):
                act = i + 1 < len(mods) and isinstance(mods[i + 1], torch.nn.ELU)
                self.layers.append((_np(m.weight).T.copy(), _np(m.bias), act))
            elif not isinstance(m, torch.nn.ELU):
                raise TypeError(f"lean: unsupported layer {type(m).__name__} in an MLP")

    def __call__(self, x):
        if kernels.enabled:
            x = np.asarray(x, np.float64)
            y = kernels.mlp(np.ascontiguousarray(x.reshape(-1, x.shape[-1])), *self.packed)
            return y.reshape(*x.shape[:-1], y.shape[-1])
        for W, b, act in self.layers:
            x = _affine(x, W, b)
            if act:
                x = np.where(x > 0, x, np.expm1(np.minimum(x, 0)))
        return x

    @functools.cached_property
    def packed(self):
        """The layers as :mod:`pgm.kernels` takes them (packed once, shared by every caller)."""
        return kernels.pack(self.layers)


class LeanHead:
    """:class:`~pgm.nets.GaussianHead`: ``loc, softplus(raw) + MIN_SCALE``."""

    def __init__(self, head: GaussianHead):
        self.net, self.out_dim = LeanMLP(head.net), head.out_dim

    def __call__(self, x):
        y = self.net(x)
        return y[..., :self.out_dim], np.logaddexp(0.0, y[..., self.out_dim:]) + MIN_SCALE

    def loc(self, x):
        return self.net(x)[..., :self.out_dim]


class LeanRecurrent:
    """:class:`~pgm.nets.Recurrent`'s one-step API (PyTorch's gate layout)."""

    def __init__(self, rec: Recurrent):
        r = rec.rnn
        self.cell, self.hidden, self.in_dim = rec.cell, rec.hidden, rec.in_dim
        self.W_ih, self.W_hh = _np(r.weight_ih_l0).T.copy(), _np(r.weight_hh_l0).T.copy()
        self.b_ih, self.b_hh = _np(r.bias_ih_l0), _np(r.bias_hh_l0)

    def zero_state(self, B: int):
        h = np.zeros((B, self.hidden))
        return (h, h.copy()) if self.cell == "lstm" else h

    def step(self, x, state):
        if kernels.enabled and np.ndim(x) == 2:
            packed = self.packed
            x = np.ascontiguousarray(x, np.float64)
            if self.cell == "lstm":
                h, c = state
                return kernels.lstm(x, np.ascontiguousarray(h), np.ascontiguousarray(c), *packed)
            return kernels.gru(x, np.ascontiguousarray(state, np.float64), *packed)
        if self.cell == "lstm":
            h, c = state
            i, f, g, o = np.split(_affine(x, self.W_ih, self.b_ih) + _affine(h, self.W_hh, self.b_hh), 4, axis=-1)
            c = _sigmoid(f) * c + _sigmoid(i) * np.tanh(g)
            return _sigmoid(o) * np.tanh(c), c
        H = self.hidden
        gi = _affine(x, self.W_ih, self.b_ih)
        gh = _affine(state, self.W_hh, self.b_hh)
        r = _sigmoid(gi[..., :H] + gh[..., :H])
        z = _sigmoid(gi[..., H:2 * H] + gh[..., H:2 * H])
        n = np.tanh(gi[..., 2 * H:] + r * gh[..., 2 * H:])
        return (1.0 - z) * n + z * state

    output = staticmethod(Recurrent.output)

    @functools.cached_property
    def packed(self):
        """The cell's weights as :mod:`pgm.kernels` takes them (packed once, shared by every caller)."""
        return kernels.pack_cell(self.W_ih, self.W_hh, self.b_ih, self.b_hh)


class LeanEmbedding(EmbeddingSteps):
    ops = NUMPY

    def __init__(self, m: MotionEmbedding):
        self.window, self.channels, self.z_dim, self.likelihood = m.window, m.channels, m.z_dim, m.likelihood
        self.decoder = LeanMLP(m.decoder)
        self.log_obs_scale = _np(m.log_obs_scale)


class LeanDynamics(DynamicsSteps):
    ops = NUMPY

    def __init__(self, m: TaskDynamics):
        self.channels, self.z_dim, self.d_dim = m.channels, m.z_dim, m.d_dim
        self.rnn, self.d_head, self.z_head = LeanRecurrent(m.rnn), LeanHead(m.d_head), LeanHead(m.z_head)


class LeanEmbodiment(EmbodimentSteps):
    ops = NUMPY

    def __init__(self, m: EmbodimentMapping):
        self.robot_channels, self.input_dim, self.z_dim = m.robot_channels, m.input_dim, m.z_dim
        self.rnn, self.z_head = LeanRecurrent(m.rnn), LeanHead(m.z_head)


_MIRRORS = ((MotionEmbedding, LeanEmbedding), (TaskDynamics, LeanDynamics), (EmbodimentMapping, LeanEmbodiment))


def lean(module):
    """The numpy mirror of a trained stage module."""
    for cls, mirror in _MIRRORS:
        if isinstance(module, cls):
            return mirror(module)
    raise TypeError(f"lean: no numpy mirror for {type(module).__name__}")


# ------------------------------------------------------------------ stacked members
def _stack_arrays(arrays, what: str, bias: bool):
    shapes = {a.shape for a in arrays}
    if len(shapes) != 1:
        raise ValueError(f"stack: {what} differs in shape between the members ({sorted(shapes)}): "
                         "not one architecture")
    out = np.stack(arrays)
    return out[:, None, :] if bias else out


def _stack_part(parts, what: str):
    first = parts[0]
    if isinstance(first, LeanMLP):
        if len({len(p.layers) for p in parts}) != 1:
            raise ValueError(f"stack: {what} has a different number of layers between the members")
        out = object.__new__(LeanMLP)
        out.layers = [(_stack_arrays([p.layers[i][0] for p in parts], what, False),
                       _stack_arrays([p.layers[i][1] for p in parts], what, True), first.layers[i][2])
                      for i in range(len(first.layers))]
        return out
    if isinstance(first, LeanHead):
        out = object.__new__(LeanHead)
        out.net, out.out_dim = _stack_part([p.net for p in parts], what), first.out_dim
        return out
    if isinstance(first, LeanRecurrent):
        if len({(p.cell, p.hidden, p.in_dim) for p in parts}) != 1:
            raise ValueError(f"stack: {what} differs in cell or size between the members")
        out = object.__new__(LeanRecurrent)
        out.cell, out.hidden, out.in_dim = first.cell, first.hidden, first.in_dim
        out.W_ih = _stack_arrays([p.W_ih for p in parts], what, False)
        out.W_hh = _stack_arrays([p.W_hh for p in parts], what, False)
        out.b_ih = _stack_arrays([p.b_ih for p in parts], what, True)
        out.b_hh = _stack_arrays([p.b_hh for p in parts], what, True)
        return out
    return None


def _no_obs_noise(*args, **kwargs):
    raise NotImplementedError("a stacked mirror computes the members' means only; draw samples from each member")


def stack(mirrors):
    """``K`` numpy mirrors of one stage (same class and sizes) as one mirror whose batch axis is
    member-major: a batch of ``B = K * m`` rows runs rows ``i*m .. (i+1)*m`` through member
    ``i``'s parameters, in one matrix product per layer instead of ``K``. Its observation
    noise is not defined (the members' means only). Raises ``ValueError`` naming what differs."""
    mirrors = list(mirrors)
    kinds = {type(m) for m in mirrors}
    if len(kinds) != 1 or not mirrors:
        raise ValueError(f"stack: the members must be mirrors of one stage, got {sorted(k.__name__ for k in kinds)}")
    first = mirrors[0]
    out = object.__new__(type(first))
    for name, val in vars(first).items():
        stacked = _stack_part([getattr(m, name) for m in mirrors], f"{type(first).__name__}.{name}")
        if stacked is not None:
            setattr(out, name, stacked)
        elif isinstance(val, np.ndarray):
            setattr(out, name, np.stack([getattr(m, name) for m in mirrors]))
        else:
            if any(getattr(m, name) != val for m in mirrors[1:]):
                raise ValueError(f"stack: {type(first).__name__}.{name} differs between the members")
            setattr(out, name, val)
    out.obs_noise = _no_obs_noise
    out.members = len(mirrors)
    return out


# ------------------------------------------------------------------ the fused loop step
_MODES = {"dynamics": 0, "human_raw": 1, "none": 2, "dynamics_pose": 3}


def fused_step(chain):
    """The compiled :meth:`pgm.chain.Chain.consume_window` of ``chain`` (one kernel call,
    :func:`pgm.kernels.gru_chain_step`), or ``None`` where it does not apply: kernels off,
    stages that are not numpy mirrors, LSTM cells. (The human's window origin plays no part:
    the human's window is not decoded.) An interaction clock (:mod:`pgm.clock`) enters as the
    kernel's extra inputs and ticks as :meth:`~pgm.chain.Chain.consume`'s. Returns ``f(state, xh, xr, hold, tick=True)``; the weights are
    the mirrors' own packs (:meth:`LeanMLP.packed`, :meth:`LeanRecurrent.packed`)."""
    if not kernels.enabled or chain.ops is not NUMPY or chain.input not in _MODES:
        return None
    dyn, emb, dec = chain.dynamics, chain.embodiment, chain.robot
    if not (isinstance(dyn, LeanDynamics) and isinstance(emb, LeanEmbodiment) and isinstance(dec, LeanEmbedding)):
        return None
    if dyn.rnn.cell != "gru" or emb.rnn.cell != "gru":
        return None
    args = (dyn.rnn.packed, emb.rnn.packed, dyn.d_head.net.packed, emb.z_head.net.packed,
            dec.decoder.packed, int(dyn.d_head.out_dim), int(emb.z_head.out_dim))
    mode, relative, w, Dr = _MODES[chain.input], bool(chain.relative), dec.window, dec.channels

    taus = chain.clock
    rates = np.array([-1.0 / tau for tau in taus], np.float64)     # the clock's features, computed in the kernel
    no_clock = np.zeros((1, 1))      # no clock (rates empty): not read

    def step(state, xh, xr, hold, tick=True):
        xh = np.ascontiguousarray(xh, np.float64)
        xr = np.ascontiguousarray(xr, np.float64)
        clock = np.ascontiguousarray(state.clock, np.float64) if taus else no_clock
        hh, hr, win = kernels.gru_chain_step(np.ascontiguousarray(state.human, np.float64),
                                             np.ascontiguousarray(state.robot, np.float64), xh, xr,
                                             np.ascontiguousarray(state.last_human, np.float64), bool(hold), mode,
                                             relative, *args, clock, rates)
        clock = tick_clock(state.clock, tick)
        new = ChainState(state.human if hold else hh, hr, state.last_human if hold else xh, xr, clock)
        return new, win.reshape(len(win), w, Dr)

    step.enabled = lambda: kernels.enabled      # kernels.disabled() turns the fused step off too
    return step
