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
(the human side of human-robot trials, ``hri_only``) has no JSD term; a batch mixing
pairs and single humans (``dynamics_data = "both"``) masks the JSD and the second KL of
the singles (``pair``) and weights each trial's terms (``weight``, the declared
``hri_dynamics_weight`` for the singles). Time is vectorised
(``pyro.plate("time")``): given the observed frames, the ``d_t`` are conditionally
independent, because ``h_t`` depends on observations only.

Model and guide need the same recurrent pass. :meth:`TaskDynamics.svi_inputs` computes it
once per SVI step (both humans in one batched pass) and hands it to both as ``pass_``;
called without it, model and guide compute it themselves.
"""
from __future__ import annotations

import pyro
import pyro.distributions as dist
import torch
from torch import nn

from .divergences import jsd_mc
from .nets import GaussianHead, Recurrent, gather_time, scored_positions, shift_right
from .ops import TORCH

KL_DIRECTIONS = ("pq", "qp")


def check_sequence_batch(batch: dict, keys: tuple[str, ...]) -> tuple[int, int]:
    """Assert the shapes of a batch of padded sequences; return ``(B, T)``."""
    mask = batch["mask"]
    assert mask.dtype == torch.bool and mask.dim() == 2, (mask.dtype, mask.shape)
    B, T = mask.shape
    for k in keys:
        assert batch[k].shape[:2] == (B, T), (k, batch[k].shape, (B, T))
    return B, T


def select(batch: dict, idx: torch.Tensor | None) -> dict:
    """The trials ``idx`` of a batch of padded sequences (all of them for ``None``)."""
    return batch if idx is None else {k: v[idx] for k, v in batch.items()}


class DynamicsSteps:
    """One step of the dynamics, one definition for the torch module and its numpy mirror:
    needs ``rnn`` (a :class:`~pgm.nets.Recurrent` or its mirror), ``d_head``, ``z_head``,
    ``channels`` and ``ops``. Shapes: ``x (B, D)``, ``d (B, d)``."""

    ops = TORCH

    def initial_state(self, B: int, like=None):
        """``h_0 = f(0, 0)``: the state before any frame (the sequence pass's ``shift_right``)."""
        return self.rnn.step(self.ops.zeros(B, self.channels, like=like), self.rnn.zero_state(B))

    def step(self, state, x):
        """Consume one frame: ``h_{t+1} = f(h_t, x_t)``."""
        return self.rnn.step(x, state)

    def emit(self, state):
        """``loc, scale (B, d)`` of ``p(d_t | h_t)``."""
        return self.d_head(self.rnn.output(state))

    def emit_loc(self, state):
        """``loc (B, d)`` of ``p(d_t | h_t)`` alone."""
        return self.d_head.loc(self.rnn.output(state))

    def z_given_d(self, d):
        """``d (..., d) -> loc, scale (..., Z)`` of ``p(z_t | d_t)``."""
        return self.z_head(d)


class TaskDynamics(DynamicsSteps, nn.Module):
    """The shared task dynamics ``d`` of two interacting humans.

    ``batch`` (see :meth:`model`) holds, for the two humans ``s = 1, 2``:
    ``x1, x2 (B, T, D)`` normalised frames, ``q1_loc, q1_scale, q2_loc, q2_scale (B, T, Z)``
    the frozen encoder's ``q(z_t | x_{t:t+w})`` and ``mask (B, T)`` (complete windows).
    """

    #: :meth:`svi_inputs` hands on the scored frames only (False: every frame, the code path before
    #: 2026-12-21, the same loss; ``benchmarks/train.py --compare-previous``)
    score_frames_only = True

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

    def dynamics(self, x: torch.Tensor, at: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``x (B, T, D) -> loc, scale (B, T, d)`` of ``p(d_t | h_t)``, ``h_t`` from ``x_{<t}``;
        with ``at (B, C)`` only at those frames (:func:`~pgm.nets.gather_time`): ``(B, C, d)``."""
        assert x.shape[-1] == self.channels, x.shape
        h = self.rnn(shift_right(x))
        return self.d_head(h if at is None else gather_time(h, at))

    @staticmethod
    def humans(batch: dict) -> tuple[int, ...]:
        """The humans present in ``batch``: (1, 2), or (1,) for single-human data (no JSD term)."""
        return (1, 2) if "x2" in batch else (1,)

    def recurrent_pass(self, batch: dict, at: torch.Tensor | None = None) -> dict:
        """``{s: (loc, scale) (b, T, d)}`` of ``p(d_t | h^s_t)`` for every human, in one pass
        (``(b, C, d)`` at the frames ``at (b, C)`` only, when given)."""
        humans = self.humans(batch)
        b = batch["mask"].shape[0]
        if "pair" in batch:      # a single human's "partner" is its own copy (never scored): not run twice
            pair = batch["pair"].nonzero()[:, 0]
            loc, scale = self.dynamics(torch.cat([batch["x1"], batch["x2"][pair]], 0),
                                       None if at is None else torch.cat([at, at[pair]], 0))
            l1, s1 = loc[:b], scale[:b]
            return {1: (l1, s1), 2: (l1.index_put((pair,), loc[b:]), s1.index_put((pair,), scale[b:]))}
        x = torch.cat([batch[f"x{s}"] for s in humans], 0)
        loc, scale = self.dynamics(x, None if at is None else torch.cat([at] * len(humans), 0))
        return {s: (loc[k * b:(k + 1) * b], scale[k * b:(k + 1) * b]) for k, s in enumerate(humans)}

    def svi_inputs(self, batch: dict, idx: torch.Tensor | None = None) -> tuple[tuple, dict]:
        """Arguments of one SVI step on the trials ``idx``: the sub-batch and its recurrent pass.
        The recurrent pass runs over every frame; the heads, the KL and the JSD only over the
        scored ones (:func:`~pgm.nets.scored_positions`: a chunk's burn-in and a trial's padding are
        never scored), so the sub-batch handed on holds those frames alone -- the same loss and
        gradient as the whole sub-batch's, whose other frames are masked out."""
        sub = select(batch, idx)
        at = scored_positions(sub["mask"]) if self.score_frames_only else None
        pass_ = self.recurrent_pass(sub, at)
        if at is not None:
            sub = {k: gather_time(v, at) if v.dim() >= 2 else v for k, v in sub.items()}
        return (sub,), {"pass_": pass_, "size": batch["mask"].shape[0]}

    @staticmethod
    def _masks(batch: dict):
        """``{s: mask (b, T)}`` of each human's scored frames and the per-trial weight
        ``(b, 1)`` (or 1.0). A batch mixing sources (``dynamics_data = "both"``) carries
        ``pair (b,)`` -- False for a single human, whose copy in ``x2`` is never scored --
        and ``weight (b,)``."""
        m = batch["mask"]
        masks = {1: m, 2: m & batch["pair"][:, None] if "pair" in batch else m}
        wt = batch["weight"][:, None] if "weight" in batch else 1.0
        return masks, wt

    def _plate(self, batch, size):
        b = batch["mask"].shape[0]
        return pyro.plate("trials", size or b, subsample=torch.arange(b), dim=-2)

    def model(self, batch: dict, *, pass_: dict | None = None, size: int | None = None) -> None:
        """``batch``: the trials of this step; ``size``: all trials (the likelihood's scale)."""
        pyro.module(self.name, self)
        humans = self.humans(batch)
        B, T = check_sequence_batch(batch, tuple(f"x{s}" for s in humans) + tuple(f"q{s}_loc" for s in humans))
        pass_ = pass_ if pass_ is not None else self.recurrent_pass(batch)
        with self._plate(batch, size):
            masks, wt = self._masks(batch)
            with pyro.plate("time", T, dim=-1):
                p_d = []
                for s in humans:
                    m = masks[s]
                    pd = dist.Normal(*pass_[s]).to_event(1)
                    p_d.append(pd)
                    d = pyro.sample(f"d_{s}", pd.mask(m))
                    z_loc, z_scale = self.z_given_d(d)
                    if self.kl_direction == "qp":
                        with pyro.poutine.scale(scale=wt):
                            pyro.sample(f"z_{s}", dist.Normal(z_loc, z_scale).to_event(1).mask(m))
                    else:
                        q = dist.Normal(batch[f"q{s}_loc"], batch[f"q{s}_scale"]).to_event(1)
                        kl = torch.distributions.kl_divergence(dist.Normal(z_loc, z_scale).to_event(1), q)
                        pyro.factor(f"kl_{s}", -kl * m * wt)
                if len(p_d) == 2:
                    jsd = jsd_mc(p_d[0], p_d[1], self.jsd_samples)  # (b, T)
                    pyro.factor("jsd", -self.jsd_weight * jsd * masks[2] * wt)

    def guide(self, batch: dict, *, pass_: dict | None = None, size: int | None = None) -> None:
        pyro.module(self.name, self)
        humans = self.humans(batch)
        B, T = check_sequence_batch(batch, tuple(f"x{s}" for s in humans))
        pass_ = pass_ if pass_ is not None else self.recurrent_pass(batch)
        with self._plate(batch, size):
            masks, wt = self._masks(batch)
            with pyro.plate("time", T, dim=-1):
                for s in humans:
                    pyro.sample(f"d_{s}", dist.Normal(*pass_[s]).to_event(1).mask(masks[s]))
                    if self.kl_direction == "qp":
                        q = dist.Normal(batch[f"q{s}_loc"], batch[f"q{s}_scale"]).to_event(1)
                        with pyro.poutine.scale(scale=wt):
                            pyro.sample(f"z_{s}", q.mask(masks[s]))
