"""Numpy mirrors of the trained stages, for the 40 Hz loop.

At 40 Hz every step must update the recurrent states with one new frame and predict the
robot's next window well inside the 25 ms budget; eager torch spends most of that time in
per-operation overhead on such small tensors. :func:`lean` copies a trained stage's
parameters into numpy arrays. The mirrors share the stages' step definitions (the
``*Steps`` classes) and hence the generative chain (:mod:`pgm.chain`): what differs is
only the array library (the layers below mirror ``nn.Linear``, ``nn.ELU``, the GRU and
LSTM cells and :class:`~pgm.nets.GaussianHead` exactly, float64).
"""
from __future__ import annotations

import numpy as np
import torch

from .dynamics import DynamicsSteps, TaskDynamics
from .embedding import EmbeddingSteps, MotionEmbedding
from .embodiment import EmbodimentMapping, EmbodimentSteps
from .nets import MIN_SCALE, GaussianHead, Recurrent
from .ops import NUMPY


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().cpu().numpy().astype(np.float64).copy()


def _sigmoid(a):
    return 1.0 / (1.0 + np.exp(-a))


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
        for W, b, act in self.layers:
            x = x @ W + b
            if act:
                x = np.where(x > 0, x, np.expm1(np.minimum(x, 0)))
        return x


class LeanHead:
    """:class:`~pgm.nets.GaussianHead`: ``loc, softplus(raw) + MIN_SCALE``."""

    def __init__(self, head: GaussianHead):
        self.net, self.out_dim = LeanMLP(head.net), head.out_dim

    def __call__(self, x):
        y = self.net(x)
        return y[..., :self.out_dim], np.logaddexp(0.0, y[..., self.out_dim:]) + MIN_SCALE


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
        if self.cell == "lstm":
            h, c = state
            i, f, g, o = np.split(x @ self.W_ih + self.b_ih + h @ self.W_hh + self.b_hh, 4, axis=-1)
            c = _sigmoid(f) * c + _sigmoid(i) * np.tanh(g)
            return _sigmoid(o) * np.tanh(c), c
        H = self.hidden
        gi = x @ self.W_ih + self.b_ih
        gh = state @ self.W_hh + self.b_hh
        r = _sigmoid(gi[..., :H] + gh[..., :H])
        z = _sigmoid(gi[..., H:2 * H] + gh[..., H:2 * H])
        n = np.tanh(gi[..., 2 * H:] + r * gh[..., 2 * H:])
        return (1.0 - z) * n + z * state

    output = staticmethod(Recurrent.output)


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
