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

from .nets import GaussianHead, mlp, run_mlp
from .ops import TORCH, standard_noise

LIKELIHOODS = ("normal", "laplace", "student_t")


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
        scale = self.log_obs_scale.exp().expand_as(loc)
        if self.likelihood == "normal":
            return dist.Normal(loc, scale)
        if self.likelihood == "laplace":
            return dist.Laplace(loc, scale)
        return dist.StudentT(4.0, loc, scale)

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
