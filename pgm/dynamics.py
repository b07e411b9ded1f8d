"""Stage 2: task dynamics shared by two interacting humans.

For each human ``s`` in {1, 2} of a trial, over its frames ``t`` (masked where the
window ``x_{t:t+w}`` is incomplete)::

    h^s_t = f(h^s_{t-1}, x^s_{t-1})                 (GRU or LSTM; h^s_0 from x^s_{-1} = 0)
    d^s_t ~ p(d_t | h^s_t) = N(mu(h^s_t), diag sigma(h^s_t)^2)
    z^s_t ~ p(z_t | d^s_t) = N(nu(d^s_t), diag tau(d^s_t)^2)

Objective (the paper's task loss), with ``q`` the frozen stage-1 encoder::

    sum_s KL(p(z_t | d^s_t) || q(z_t | x^s_{t:t+w}))  +  lambda * JSD(p(d_t | h^1_t) || p(d_t | h^2_t))

As a Pyro program: ``d^s_t`` is a sample site whose guide is ``p(d_t | h^s_t)`` itself
(there is no separate inference network for ``d``, so its KL term is exactly zero). The
KL direction is declared: ``"pq"`` (the paper's KL(p || q), added as the factor
``kl_s`` in closed form) or ``"qp"`` (the ELBO's KL(q || p): ``z^s_t`` becomes a sample
site with guide ``q``). The JSD has no closed form; it is estimated by Monte Carlo with
reparameterised samples and enters as the factor ``jsd``. Data with one human only
(the human side of human-robot trials, ``hri_only``) has no JSD term. Time is vectorised
(``pyro.plate("time")``): given the observed frames, the ``d_t`` are conditionally
independent, because ``h_t`` depends on observations only.
"""
from __future__ import annotations

import pyro
import pyro.distributions as dist
import torch
from torch import nn

from .divergences import jsd_mc
from .nets import GaussianHead, Recurrent, shift_right

KL_DIRECTIONS = ("pq", "qp")


def check_sequence_batch(batch: dict, keys: tuple[str, ...]) -> tuple[int, int]:
    """Assert the shapes of a batch of padded sequences; return ``(B, T)``."""
    mask = batch["mask"]
    assert mask.dtype == torch.bool and mask.dim() == 2, (mask.dtype, mask.shape)
    B, T = mask.shape
    for k in keys:
        assert batch[k].shape[:2] == (B, T), (k, batch[k].shape, (B, T))
    return B, T


class TaskDynamics(nn.Module):
    """The shared task dynamics ``d`` of two interacting humans.

    ``batch`` (see :meth:`model`) holds, for the two humans ``s = 1, 2``:
    ``x1, x2 (B, T, D)`` normalised frames, ``q1_loc, q1_scale, q2_loc, q2_scale (B, T, Z)``
    the frozen encoder's ``q(z_t | x_{t:t+w})`` and ``mask (B, T)`` (complete windows).
    """

    def __init__(self, *, channels: int, z_dim: int, d_dim: int, rnn_hidden: int = 64, hidden: int = 64,
                 cell: str = "gru", kl_direction: str = "pq", jsd_weight: float = 1.0, jsd_samples: int = 8,
                 name: str = "task_dynamics"):
        super().__init__()
        if kl_direction not in KL_DIRECTIONS:
            raise ValueError(f"kl_direction must be one of {KL_DIRECTIONS}, got {kl_direction!r}")
        self.channels, self.z_dim, self.d_dim = channels, z_dim, d_dim
        self.kl_direction, self.jsd_weight, self.jsd_samples = kl_direction, jsd_weight, jsd_samples
        self.name = name
        self.rnn = Recurrent(channels, rnn_hidden, cell)
        self.d_head = GaussianHead(rnn_hidden, d_dim, hidden)
        self.z_head = GaussianHead(d_dim, z_dim, hidden)
        self._memo: dict = {}

    def _fingerprint(self) -> float:
        return float(sum(p.detach().sum() for p in self.parameters()))

    def _dynamics_of(self, batch: dict, s: int, idx: torch.Tensor, *, from_guide: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """``p(d_t | h^s_t)`` of the subsampled trials, computed once per SVI step.

        The guide and the model need the same recurrent pass. The guide (which SVI runs
        first) leaves its result in a one-shot memo; the model takes it if it is for the
        same batch, the same subsample and unchanged parameters, which halves the cost of
        a step. Otherwise the model recomputes.
        """
        key = (id(batch), s)
        if not from_guide:
            hit = self._memo.pop(key, None)
            if hit is not None and torch.equal(hit[0], idx) and hit[1] == self._fingerprint():
                return hit[2], hit[3]
        loc, scale = self.dynamics(batch[f"x{s}"][idx])
        if from_guide:
            self._memo = {k: v for k, v in self._memo.items() if k[0] == key[0]}
            self._memo[key] = (idx, self._fingerprint(), loc, scale)
        return loc, scale

    def dynamics(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``x (B, T, D) -> loc, scale (B, T, d)`` of ``p(d_t | h_t)``, ``h_t`` from ``x_{<t}``."""
        assert x.shape[-1] == self.channels, x.shape
        return self.d_head(self.rnn(shift_right(x)))

    def z_given_d(self, d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``d (..., d) -> loc, scale (..., Z)`` of ``p(z_t | d_t)``."""
        return self.z_head(d)

    @staticmethod
    def humans(batch: dict) -> tuple[int, ...]:
        """The humans present in ``batch``: (1, 2), or (1,) for single-human data (no JSD term)."""
        return (1, 2) if "x2" in batch else (1,)

    def model(self, batch: dict, *, batch_size: int | None = None) -> None:
        pyro.module(self.name, self)
        humans = self.humans(batch)
        B, T = check_sequence_batch(batch, tuple(f"x{s}" for s in humans) + tuple(f"q{s}_loc" for s in humans))
        with pyro.plate("trials", B, subsample_size=batch_size, dim=-2) as idx:
            m = batch["mask"][idx]
            with pyro.plate("time", T, dim=-1):
                p_d = []
                for s in humans:
                    loc, scale = self._dynamics_of(batch, s, idx, from_guide=False)
                    pd = dist.Normal(loc, scale).to_event(1)
                    p_d.append(pd)
                    d = pyro.sample(f"d_{s}", pd.mask(m))
                    z_loc, z_scale = self.z_given_d(d)
                    if self.kl_direction == "qp":
                        pyro.sample(f"z_{s}", dist.Normal(z_loc, z_scale).to_event(1).mask(m))
                    else:
                        q = dist.Normal(batch[f"q{s}_loc"][idx], batch[f"q{s}_scale"][idx]).to_event(1)
                        kl = torch.distributions.kl_divergence(dist.Normal(z_loc, z_scale).to_event(1), q)
                        pyro.factor(f"kl_{s}", -kl * m)
                if len(p_d) == 2:
                    jsd = jsd_mc(p_d[0], p_d[1], self.jsd_samples)  # (b, T)
                    pyro.factor("jsd", -self.jsd_weight * jsd * m)

    def guide(self, batch: dict, *, batch_size: int | None = None) -> None:
        pyro.module(self.name, self)
        humans = self.humans(batch)
        B, T = check_sequence_batch(batch, tuple(f"x{s}" for s in humans))
        with pyro.plate("trials", B, subsample_size=batch_size, dim=-2) as idx:
            m = batch["mask"][idx]
            with pyro.plate("time", T, dim=-1):
                for s in humans:
                    loc, scale = self._dynamics_of(batch, s, idx, from_guide=True)
                    pyro.sample(f"d_{s}", dist.Normal(loc, scale).to_event(1).mask(m))
                    if self.kl_direction == "qp":
                        q = dist.Normal(batch[f"q{s}_loc"][idx], batch[f"q{s}_scale"][idx]).to_event(1)
                        pyro.sample(f"z_{s}", q.mask(m))
