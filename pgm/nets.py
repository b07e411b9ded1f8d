"""Small neural building blocks shared by the models (plain ``torch.nn``)."""
from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

MIN_SCALE = 1e-3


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
        loc, raw = self.net(x).split(self.out_dim, dim=-1)
        return loc, F.softplus(raw) + MIN_SCALE


class Recurrent(nn.Module):
    """A GRU or LSTM run over whole sequences: ``(B, T, in) -> (B, T, hidden)``.

    ``h_t`` is computed from inputs ``u_0 .. u_t``; callers shift inputs so that
    ``h_t = f(h_{t-1}, x_{t-1})`` (see :func:`shift_right`).
    """

    def __init__(self, in_dim: int, hidden: int, cell: str = "gru"):
        super().__init__()
        if cell not in ("gru", "lstm"):
            raise ValueError(f"cell must be 'gru' or 'lstm', got {cell!r}")
        self.cell = cell
        self.rnn = (nn.GRU if cell == "gru" else nn.LSTM)(in_dim, hidden, batch_first=True)
        self.hidden = hidden

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        out, _ = self.rnn(u)
        return out


def shift_right(x: torch.Tensor) -> torch.Tensor:
    """``(B, T, D) -> (B, T, D)`` with ``out[:, t] = x[:, t-1]`` and zeros at ``t = 0``."""
    return torch.cat([torch.zeros_like(x[:, :1]), x[:, :-1]], dim=1)
