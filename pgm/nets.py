"""Small neural building blocks shared by the models (plain ``torch.nn``), and their one-step API.

Every recurrent block runs in two ways that compute the same thing: over whole sequences
(``nn.GRU``/``nn.LSTM``, for training; a GRU on the CPU runs its sequence in the compiled
kernels of :mod:`pgm.fused_gru`, the same equations and parameters) and one step at a time
(:meth:`Recurrent.step`, for rollouts, the closed loop and free-running training). A recurrent *state* is a
``(B, H)`` tensor for a GRU and a pair ``((B, H), (B, H))`` for an LSTM.
"""
from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from .fused_gru import applies as fused_applies, gru_sequence
from .linear import linear

MIN_SCALE = 1e-3
CELLS = ("gru", "lstm")


def run_mlp(seq: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """``seq(x)`` for an :func:`mlp`, calling the functional ops directly (the same numbers):
    rollouts call these nets tens of thousands of times a step, and ``nn.Module.__call__``'s
    hook machinery costs more than a small layer's arithmetic (:func:`pgm.linear.linear` is
    ``F.linear`` with a faster backward for narrow inputs). Other layers go through their module."""
    for layer in seq:
        kind = type(layer)
        if kind is nn.Linear:
            x = linear(x, layer.weight, layer.bias)
        elif kind is nn.ELU:
            x = F.elu(x, layer.alpha, layer.inplace)
        else:
            x = layer(x)
    return x


def mlp(sizes: list[int], activation: type[nn.Module] = nn.ELU) -> nn.Sequential:
    """Fully connected net ``sizes[0] -> ... -> sizes[-1]``, no activation after the last layer."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(activation())
    return nn.Sequential(*layers)


class GaussianHead(nn.Module):
    """Maps features ``(..., F)`` to a diagonal Gaussian's ``loc, scale`` ``(..., out)``.

    ``hidden`` adds one hidden layer; ``scale`` is ``softplus(.) + MIN_SCALE``.
    """

    def __init__(self, in_dim: int, out_dim: int, hidden: int | None = None):
        super().__init__()
        sizes = [in_dim] + ([hidden] if hidden else []) + [2 * out_dim]
        self.net = mlp(sizes)
        self.out_dim = out_dim

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc, raw = run_mlp(self.net, x).split(self.out_dim, dim=-1)
        return loc, F.softplus(raw) + MIN_SCALE

    def loc(self, x: torch.Tensor) -> torch.Tensor:
        """``loc`` alone (``(..., out)``), as :meth:`forward` computes it."""
        return run_mlp(self.net, x)[..., :self.out_dim]


class Recurrent(nn.Module):
    """A single-layer GRU or LSTM: ``(B, T, in) -> (B, T, hidden)`` over whole sequences, or
    one step ``(B, in), state -> state``.

    ``h_t`` is computed from inputs ``u_0 .. u_t``; callers shift inputs so that
    ``h_t = f(h_{t-1}, x_{t-1})`` (see :func:`shift_right`).
    """

    def __init__(self, in_dim: int, hidden: int, cell: str = "gru"):
        super().__init__()
        if cell not in CELLS:
            raise ValueError(f"cell must be 'gru' or 'lstm', got {cell!r}")
        self.cell = cell
        self.rnn = (nn.GRU if cell == "gru" else nn.LSTM)(in_dim, hidden, batch_first=True)
        self.hidden = hidden
        self.in_dim = in_dim

    def forward(self, u: torch.Tensor, state=None) -> torch.Tensor:
        return self.run(u, state)[0]

    def run(self, u: torch.Tensor, state=None):
        """``(B, T, in)`` from ``state`` (default zeros) -> outputs ``(B, T, H)`` and the final state."""
        r = self.rnn
        if self.cell == "gru" and u.shape[1] > 0 and fused_applies(u, r.weight_ih_l0) and (
                state is None or fused_applies(state)):
            out = gru_sequence(u, state, r.weight_ih_l0, r.bias_ih_l0, r.weight_hh_l0, r.bias_hh_l0)
            return out, out[:, -1]
        out, last = r(u, self._batch_first_state(state))
        if self.cell == "lstm":
            return out, (last[0][0], last[1][0])
        return out, last[0]

    def _batch_first_state(self, state):
        if state is None:
            return None
        if self.cell == "lstm":
            return state[0][None].contiguous(), state[1][None].contiguous()
        return state[None].contiguous()

    def zero_state(self, B: int):
        h = self.rnn.weight_hh_l0.new_zeros(B, self.hidden)
        return (h, h.clone()) if self.cell == "lstm" else h

    def step(self, x: torch.Tensor, state):
        """One step ``x (B, in)`` -> the next state (the same weights as the sequence pass)."""
        r = self.rnn
        w = (r.weight_ih_l0, r.weight_hh_l0, r.bias_ih_l0, r.bias_hh_l0)
        if self.cell == "lstm":
            return torch.lstm_cell(x, state, *w)
        return torch.gru_cell(x, state, *w)

    @staticmethod
    def output(state) -> torch.Tensor:
        """The cell's output ``h`` of a state (``(B, H)``)."""
        return state[0] if isinstance(state, tuple) else state


def shift_right(x: torch.Tensor) -> torch.Tensor:
    """``(B, T, D) -> (B, T, D)`` with ``out[:, t] = x[:, t-1]`` and zeros at ``t = 0``."""
    return torch.cat([torch.zeros_like(x[:, :1]), x[:, :-1]], dim=1)


def scored_positions(mask: torch.Tensor) -> torch.Tensor | None:
    """``mask (B, T)`` -> ``idx (B, C)``: each row's scored frames (mask True) first, in time order,
    then unscored ones, ``C`` the most scored frames of any row; ``None`` where nothing would be
    dropped (``C == T``). Gathering a batch's frames at ``idx`` (:func:`gather_time`) keeps every
    scored frame and drops frames that only warm a recurrent state up (a chunk's burn-in) or pad a
    sequence."""
    counts = mask.sum(1)
    C = int(counts.max()) if mask.numel() else 0
    if C == mask.shape[1]:
        return None
    order = torch.sort((~mask).to(torch.int8), dim=1, stable=True).indices
    return order[:, :max(C, 1)]


def gather_time(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``x (B, T, ...)`` at the frames ``idx (B, C)`` -> ``(B, C, ...)``."""
    index = idx.reshape(idx.shape + (1,) * (x.dim() - 2)).expand(idx.shape + x.shape[2:])
    return torch.gather(x, 1, index)
