"""Stages 1 and 3: the motion embedding, a VAE over windows ``x_{t:t+w}``.

Generative process (one window ``n`` of ``N``; ``w`` frames of ``D`` channels)::

    z_n ~ N(0, I_Z)
    x_n ~ p(x | z_n) = prod_{k, j} L(x_{n,k,j} | mu_theta(z_n)_{k,j}, sigma_j)

with ``L`` the declared likelihood (``normal``, ``laplace`` or ``student_t`` with 4
degrees of freedom) and ``sigma`` the declared observation scale in normalised units
(fixed, or learned per channel). Guide: ``q_phi(z_n | x_n) = N(m_phi(x_n), diag s_phi(x_n)^2)``.
One embedding serves both humans (stage 1); the same class embeds the robot (stage 3).
"""
from __future__ import annotations

import math

import pyro
import pyro.distributions as dist
import torch
from pyro import poutine
from torch import nn

from . import window_likelihood
from .nets import GaussianHead, mlp, run_mlp
from .ops import TORCH, standard_noise

LIKELIHOODS = ("normal", "laplace", "student_t")
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)
#: set False for ``dist.Normal`` over the expanded scale (the code path before 2026-12-21's third session;
#: ``benchmarks/train.py --compare-previous``): the same distribution
CHANNEL_NORMAL = True


class ChannelNormal(dist.Normal):
    """``Normal(loc, scale)`` whose ``scale (D,)`` is one per channel (the last dimension), broadcast
    over ``loc (..., D)``: the same distribution, with ``log_prob`` taking ``log scale`` of the ``D``
    channels once instead of over every element of the expanded scale (stage 4 scores ~1.4e6 window
    values a step: ``Normal.log_prob``'s ``log`` and ``pow`` on them were ~5 % of it)."""

    def __init__(self, loc: torch.Tensor, channel_scale: torch.Tensor, validate_args=None):
        if channel_scale.dim() != 1 or channel_scale.shape[0] != loc.shape[-1]:
            raise ValueError(f"channel_scale must be ({loc.shape[-1]},), one per channel of loc "
                             f"{tuple(loc.shape)}, got {tuple(channel_scale.shape)}")
        self.channel_scale = channel_scale
        super().__init__(loc, channel_scale.expand_as(loc), validate_args=validate_args)

    def expand(self, batch_shape, _instance=None):
        return ChannelNormal(self.loc.expand(batch_shape), self.channel_scale, validate_args=False)

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        if self._validate_args:
            self._validate_sample(value)
        z = (value - self.loc) / self.channel_scale
        return -0.5 * z.square() - (self.channel_scale.log() + _LOG_SQRT_2PI)


class EmbeddingSteps:
    """The decoder side of the embedding, one definition for the torch module and its numpy
    mirror (:mod:`pgm.lean`): needs ``decoder``, ``window``, ``channels``, ``likelihood``,
    ``log_obs_scale`` and ``ops``."""

    ops = TORCH

    def decode(self, z):
        """``z (..., Z) -> mean window (..., w, D)``."""
        y = run_mlp(self.decoder, z) if isinstance(self.decoder, nn.Sequential) else self.decoder(z)
        return y.reshape(tuple(y.shape[:-1]) + (self.window, self.channels))

    def obs_scale(self):
        """``(D,)`` the observation scale ``sigma`` (normalised units)."""
        return self.ops.exp(self.log_obs_scale)

    def obs_noise(self, shape, gen=None, like=None):
        """Observation noise of ``p(x | z)`` around its location: ``shape`` ending in ``D``,
        drawn from the declared likelihood (normal, Laplace or Student-t) times ``sigma``."""
        return standard_noise(self.ops, self.likelihood, shape, gen, like) * self.obs_scale()


class MotionEmbedding(EmbeddingSteps, nn.Module):
    """VAE over windows of one agent's motion.

    Parameters (keyword-only)
    -------------------------
    window, channels:
        ``w`` frames of ``D`` channels per window.
    z_dim, hidden:
        Latent size and hidden width of encoder and decoder (two hidden layers each).
    likelihood, obs_scale, learn_obs_scale:
        The observation model ``L`` and its scale ``sigma`` (normalised units).
    name:
        Prefix of the parameters in Pyro's param store.
    """

    def __init__(self, *, window: int, channels: int, z_dim: int, hidden: int = 128,
                 likelihood: str = "normal", obs_scale: float = 0.1, learn_obs_scale: bool = False,
                 name: str = "embedding"):
        super().__init__()
        if likelihood not in LIKELIHOODS:
            raise ValueError(f"likelihood must be one of {LIKELIHOODS}, got {likelihood!r}")
        if not obs_scale > 0:
            raise ValueError(f"obs_scale must be positive, got {obs_scale}")
        self.window, self.channels, self.z_dim = window, channels, z_dim
        self.likelihood, self.name = likelihood, name
        self.encoder_body = mlp([window * channels, hidden, hidden])
        self.encoder_head = GaussianHead(hidden, z_dim)
        self.decoder = mlp([z_dim, hidden, hidden, window * channels])
        log_scale = torch.full((channels,), math.log(obs_scale))
        if learn_obs_scale:
            self.log_obs_scale = nn.Parameter(log_scale)
        else:
            self.register_buffer("log_obs_scale", log_scale)

    # ------------------------------------------------------------ networks
    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``x (..., w, D) -> loc, scale (..., Z)`` of ``q(z | x)``."""
        assert x.shape[-2:] == (self.window, self.channels), x.shape
        h = torch.nn.functional.elu(self.encoder_body(x.flatten(-2)))
        return self.encoder_head(h)

    def obs_dist(self, loc: torch.Tensor) -> dist.Distribution:
        """The likelihood ``L(x | loc, sigma)`` with batch shape of ``loc`` (..., w, D)."""
        if self.likelihood == "normal" and CHANNEL_NORMAL:
            return ChannelNormal(loc, self.log_obs_scale.exp())
        scale = self.log_obs_scale.exp().expand_as(loc)
        if self.likelihood == "normal":
            return dist.Normal(loc, scale)
        if self.likelihood == "laplace":
            return dist.Laplace(loc, scale)
        return dist.StudentT(4.0, loc, scale)

    def window_dist(self, loc: torch.Tensor, frame_mask: torch.Tensor) -> dist.Distribution:
        """The likelihood of windows ``loc (..., w, D)`` of which the frames ``frame_mask (..., w)`` (bool)
        count, event shape ``(w, D)``: ``obs_dist(loc)`` masked per frame, for the normal likelihood as one
        :class:`pgm.window_likelihood.WindowNormal` (the same distribution in fewer passes)."""
        if self.likelihood == "normal" and window_likelihood.ENABLED:
            return window_likelihood.WindowNormal(loc, self.log_obs_scale.exp(), frame_mask)
        return self.obs_dist(loc).mask(frame_mask[..., None].expand(loc.shape)).to_event(2)

    # ------------------------------------------------------- model, guide
    def model(self, x: torch.Tensor, *, batch_size: int | None = None, kl_weight: float = 1.0) -> None:
        """``x (N, w, D)``: normalised windows."""
        pyro.module(self.name, self)
        N = x.shape[0]
        with pyro.plate("windows", N, subsample_size=batch_size) as idx:
            with poutine.scale(scale=kl_weight):
                z = pyro.sample("z", dist.Normal(x.new_zeros(self.z_dim), 1.0).to_event(1))
            pyro.sample("x", self.obs_dist(self.decode(z)).to_event(2), obs=x[idx])

    def guide(self, x: torch.Tensor, *, batch_size: int | None = None, kl_weight: float = 1.0) -> None:
        pyro.module(self.name, self)
        N = x.shape[0]
        with pyro.plate("windows", N, subsample_size=batch_size) as idx:
            loc, scale = self.encode(x[idx])
            with poutine.scale(scale=kl_weight):
                pyro.sample("z", dist.Normal(loc, scale).to_event(1))
