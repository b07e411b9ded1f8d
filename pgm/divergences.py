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
from torch.distributions.utils import _standard_normal
from torch.nn import functional as F


def diag_normal(loc: torch.Tensor, scale: torch.Tensor) -> Independent:
    """A diagonal Gaussian whose last dimension is the event."""
    return Independent(Normal(loc, scale), 1)


def kl_diag(p: Independent, q: Independent) -> torch.Tensor:
    """Closed-form KL(p || q) of diagonal Gaussians; shape = batch shape."""
    return kl_divergence(p, q)


#: set False to estimate the JSD through ``log_prob`` (:func:`jsd_mc_reference`, the code path before
#: 2026-12-21's third session; ``benchmarks/train.py --compare-previous``)
FAST_JSD = True


def jsd_mc(p: Independent, q: Independent, num_samples: int) -> torch.Tensor:
    """Monte-Carlo JSD(p || q) in nats, shape = batch shape, bounded by log 2 in expectation.

    Parameters
    ----------
    p, q:
        Distributions with equal batch and event shapes (``Independent(Normal)``).
    num_samples:
        Reparameterised samples drawn from each of ``p`` and ``q``.

    With ``x = mu_a + sigma_a * eps`` (the samples ``a.rsample`` draws, from the same random
    stream), each half is computed through ``log a(x) - log m(x) = log 2 - softplus(log b(x) - log a(x))``
    and ``log b(x) - log a(x) = sum_d [ (eps^2 - ((x - mu_b) / sigma_b)^2) / 2 + log(sigma_a / sigma_b) ]``:
    the estimator above, in a third of the tensor operations (stage 2 evaluates it on every
    scored frame of every step); :func:`jsd_mc_reference` is the same estimator written with
    ``log_prob`` and ``logaddexp``, and the two agree to float rounding (tested).
    """
    if num_samples < 1:
        raise ValueError(f"num_samples must be >= 1, got {num_samples}")
    if not (FAST_JSD and _diag_normal_parts(p) and _diag_normal_parts(q)):
        return jsd_mc_reference(p, q, num_samples)
    (mp, sp), (mq, sq) = _diag_normal_parts(p), _diag_normal_parts(q)
    log2 = math.log(2.0)
    log_ratio = torch.log(sp / sq).sum(-1)          # log sigma_p / sigma_q, summed over the event

    def half_kl_to_mixture(ma, sa, mb, sb, shift):
        eps = _standard_normal((num_samples,) + ma.shape, dtype=ma.dtype, device=ma.device)
        x = ma + eps * sa                            # = Normal(ma, sa).rsample((S,))
        lb_minus_la = 0.5 * (eps.square() - ((x - mb) / sb).square()).sum(-1) + shift
        return (log2 - F.softplus(lb_minus_la)).mean(0)

    return 0.5 * half_kl_to_mixture(mp, sp, mq, sq, log_ratio) + 0.5 * half_kl_to_mixture(mq, sq, mp, sp, -log_ratio)


def jsd_mc_reference(p, q, num_samples: int) -> torch.Tensor:
    """:func:`jsd_mc` written with the distributions' ``rsample`` / ``log_prob`` (any reparameterisable
    ``p, q`` of equal shapes): the reference the fast form is tested against."""
    if num_samples < 1:
        raise ValueError(f"num_samples must be >= 1, got {num_samples}")
    log2 = math.log(2.0)

    def half_kl_to_mixture(a, b):
        x = a.rsample((num_samples,))          # (S, *batch, event)
        la, lb = a.log_prob(x), b.log_prob(x)  # (S, *batch)
        lm = torch.logaddexp(la, lb) - log2
        return (la - lm).mean(0)

    return 0.5 * half_kl_to_mixture(p, q) + 0.5 * half_kl_to_mixture(q, p)


def _diag_normal_parts(d):
    """``(loc, scale)`` of an ``Independent(Normal)`` over one event dimension, else ``None``."""
    base = getattr(d, "base_dist", None)
    if isinstance(base, Normal) and getattr(d, "reinterpreted_batch_ndims", None) == 1:
        return base.loc, base.scale
    return None
