"""Stage 4: the interactive embodiment mapping from the human's dynamics to the robot.

For a human-robot trial, over its frames ``t``::

    h^r_t = f_r(h^r_{t-1}, x^r_{t-1}, u_{t-1})
    z^r_t ~ p(z^r_t | h^r_t) = N(nu(h^r_t), diag tau(h^r_t)^2)

Objective: KL(p(z^r_t | h^r_t) || q(z^r_t | x^r_{t:t+w})) with ``q`` the frozen stage-3
encoder (direction declared as in stage 2). The input ``u`` is a declared variant:

* ``dynamics``  -- the mean of ``p(d_t | h^{s1}_t)`` of the frozen stage-2 model run on the
  human of the human-robot trial (the paper's method, "Human Motion Embedding");
* ``human_raw`` -- the raw (normalised) human pose ("Raw Data HR");
* ``none``      -- no input: the robot's own past only ("Raw Data R").
"""
from __future__ import annotations

import pyro
import pyro.distributions as dist
import torch
from torch import nn

from .dynamics import KL_DIRECTIONS, check_sequence_batch
from .nets import GaussianHead, Recurrent, shift_right

STAGE4_INPUTS = ("dynamics", "human_raw", "none")


class EmbodimentMapping(nn.Module):
    """``batch``: ``xr (B, T, R)`` normalised robot joints, ``u (B, T, U)`` the input stream
    (``U = 0`` for ``none``), ``qr_loc, qr_scale (B, T, Z)`` and ``mask (B, T)``."""

    def __init__(self, *, robot_channels: int, input_dim: int, z_dim: int, rnn_hidden: int = 64,
                 hidden: int = 64, cell: str = "gru", kl_direction: str = "pq", name: str = "embodiment"):
        super().__init__()
        if kl_direction not in KL_DIRECTIONS:
            raise ValueError(f"kl_direction must be one of {KL_DIRECTIONS}, got {kl_direction!r}")
        self.robot_channels, self.input_dim, self.z_dim = robot_channels, input_dim, z_dim
        self.kl_direction, self.name = kl_direction, name
        self.rnn = Recurrent(robot_channels + input_dim, rnn_hidden, cell)
        self.z_head = GaussianHead(rnn_hidden, z_dim, hidden)

    def prior(self, xr: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``xr (B, T, R), u (B, T, U) -> loc, scale (B, T, Z)`` of ``p(z^r_t | h^r_t)``."""
        assert xr.shape[-1] == self.robot_channels and u.shape[-1] == self.input_dim, (xr.shape, u.shape)
        inp = torch.cat([xr, u], dim=-1) if self.input_dim else xr
        return self.z_head(self.rnn(shift_right(inp)))

    def model(self, batch: dict, *, batch_size: int | None = None) -> None:
        pyro.module(self.name, self)
        B, T = check_sequence_batch(batch, ("xr", "u", "qr_loc"))
        with pyro.plate("trials", B, subsample_size=batch_size, dim=-2) as idx:
            m = batch["mask"][idx]
            with pyro.plate("time", T, dim=-1):
                loc, scale = self.prior(batch["xr"][idx], batch["u"][idx])
                p = dist.Normal(loc, scale).to_event(1)
                if self.kl_direction == "qp":
                    pyro.sample("z_r", p.mask(m))
                else:
                    q = dist.Normal(batch["qr_loc"][idx], batch["qr_scale"][idx]).to_event(1)
                    pyro.factor("kl_r", -torch.distributions.kl_divergence(p, q) * m)

    def guide(self, batch: dict, *, batch_size: int | None = None) -> None:
        pyro.module(self.name, self)
        B, T = check_sequence_batch(batch, ("xr",))
        with pyro.plate("trials", B, subsample_size=batch_size, dim=-2) as idx:
            m = batch["mask"][idx]
            with pyro.plate("time", T, dim=-1):
                if self.kl_direction == "qp":
                    q = dist.Normal(batch["qr_loc"][idx], batch["qr_scale"][idx]).to_event(1)
                    pyro.sample("z_r", q.mask(m))
