"""Divergences between diagonal Gaussians: closed-form KL and a Monte-Carlo JSD.

The Jensen-Shannon divergence between two Gaussians has no closed form. With
``M = (P + Q) / 2``::

    JSD(P || Q) = 1/2 KL(P || M) + 1/2 KL(Q || M)
               ~= 1/2 mean_{x~P}[log p(x) - log m(x)] + 1/2 mean_{y~Q}[log q(y) - log m(y)]

estimated with reparameterised samples (``rsample``) so gradients flow into both
distributions' parameters.
"""
from __future__ import annotations

import math

import torch
from torch.distributions import Independent, Normal, kl_divergence


def diag_normal(loc: torch.Tensor, scale: torch.Tensor) -> Independent:
    """A diagonal Gaussian whose last dimension is the event."""
    return Independent(Normal(loc, scale), 1)


def kl_diag(p: Independent, q: Independent) -> torch.Tensor:
    """Closed-form KL(p || q) of diagonal Gaussians; shape = batch shape."""
    return kl_divergence(p, q)


def jsd_mc(p: Independent, q: Independent, num_samples: int) -> torch.Tensor:
    """Monte-Carlo JSD(p || q) in nats, shape = batch shape, bounded by log 2 in expectation.

    Parameters
    ----------
    p, q:
        Distributions with equal batch and event shapes (``Independent(Normal)``).
    num_samples:
        Reparameterised samples drawn from each of ``p`` and ``q``.
    """
    if num_samples < 1:
        raise ValueError(f"num_samples must be >= 1, got {num_samples}")
    log2 = math.log(2.0)

    def half_kl_to_mixture(a, b):
        x = a.rsample((num_samples,))          # (S, *batch, event)
        la, lb = a.log_prob(x), b.log_prob(x)  # (S, *batch)
        lm = torch.logaddexp(la, lb) - log2
        return (la - lm).mean(0)

    return 0.5 * half_kl_to_mixture(p, q) + 0.5 * half_kl_to_mixture(q, p)
