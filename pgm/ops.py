"""The few array operations the step definitions need, for two array libraries.

The stages' one-step definitions (``initial_state``, ``step``, ``emit``, ``decode``,
``obs_noise``) and the generative chain (:mod:`pgm.chain`) are written once against this
small interface; :data:`TORCH` runs them on the trained ``torch`` modules (training,
evaluation), :data:`NUMPY` on their numpy mirrors (:mod:`pgm.lean`, the 40 Hz loop).
Random draws take the library's own generator (``torch.Generator`` or
``numpy.random.Generator``); ``None`` means the global one (torch) or a fresh default
generator (numpy).
"""
from __future__ import annotations

import numpy as np
import torch


class TorchOps:
    name = "torch"

    @staticmethod
    def cat(xs):
        return torch.cat(list(xs), dim=-1)

    @staticmethod
    def stack(xs, axis: int):
        return torch.stack(list(xs), dim=axis)

    @staticmethod
    def zeros(*shape, like=None):
        return torch.zeros(*shape) if like is None else like.new_zeros(*shape)

    @staticmethod
    def normal(shape, gen=None, like=None):
        dev = None if like is None else like.device
        return torch.randn(tuple(shape), generator=gen, device=dev)

    @staticmethod
    def uniform(shape, gen=None, like=None):
        dev = None if like is None else like.device
        return torch.rand(tuple(shape), generator=gen, device=dev)

    @staticmethod
    def exp(x):
        return torch.exp(x)

    @staticmethod
    def log1p(x):
        return torch.log1p(x)

    @staticmethod
    def sign(x):
        return torch.sign(x)

    @staticmethod
    def sqrt(x):
        return torch.sqrt(x)

    @staticmethod
    def take(x, idx):
        return x[torch.as_tensor(idx, dtype=torch.long)]

    @staticmethod
    def concat0(xs):
        return torch.cat(list(xs), dim=0)

    @staticmethod
    def asarray(x, like=None):
        t = torch.as_tensor(np.asarray(x, dtype=np.float32) if not torch.is_tensor(x) else x, dtype=torch.float32)
        return t if like is None else t.to(like.device)

    @staticmethod
    def to_numpy(x) -> np.ndarray:
        return x.detach().cpu().numpy()

    @staticmethod
    def where(c, a, b):
        return torch.where(c, a, b)

    @staticmethod
    def isfinite(x):
        return torch.isfinite(x)


class NumpyOps:
    name = "numpy"

    @staticmethod
    def cat(xs):
        return np.concatenate(list(xs), axis=-1)

    @staticmethod
    def stack(xs, axis: int):
        return np.stack(list(xs), axis=axis)

    @staticmethod
    def zeros(*shape, like=None):
        return np.zeros(shape)

    @staticmethod
    def _gen(gen):
        return gen if gen is not None else np.random.default_rng()

    @staticmethod
    def normal(shape, gen=None, like=None):
        return NumpyOps._gen(gen).standard_normal(tuple(shape))

    @staticmethod
    def uniform(shape, gen=None, like=None):
        return NumpyOps._gen(gen).random(tuple(shape))

    exp = staticmethod(np.exp)
    log1p = staticmethod(np.log1p)
    sign = staticmethod(np.sign)
    sqrt = staticmethod(np.sqrt)
    where = staticmethod(np.where)
    isfinite = staticmethod(np.isfinite)

    @staticmethod
    def take(x, idx):
        return x[np.asarray(idx, dtype=np.int64)]

    @staticmethod
    def concat0(xs):
        return np.concatenate(list(xs), axis=0)

    @staticmethod
    def asarray(x, like=None):
        return np.asarray(x, dtype=np.float64)

    @staticmethod
    def to_numpy(x) -> np.ndarray:
        return np.asarray(x)


TORCH = TorchOps()
NUMPY = NumpyOps()


def standard_noise(ops, likelihood: str, shape, gen=None, like=None):
    """Draws of the likelihood's standard form (location 0, scale 1), ``shape``.

    ``normal``: N(0, 1); ``laplace``: Laplace(0, 1) by the inverse CDF of a uniform;
    ``student_t``: Student-t with 4 degrees of freedom, ``n / sqrt(chi2_4 / 4)`` with the
    chi-square drawn as a sum of four squared normals.
    """
    if likelihood == "normal":
        return ops.normal(shape, gen, like)
    if likelihood == "laplace":
        u = ops.uniform(shape, gen, like) - 0.5
        return -ops.sign(u) * ops.log1p(-2.0 * (1.0 - 1e-7) * abs(u))
    if likelihood == "student_t":
        n = ops.normal(shape, gen, like)
        chi2 = sum(ops.normal(shape, gen, like) ** 2 for _ in range(4))
        return n / ops.sqrt(chi2 / 4.0)
    raise ValueError(f"unknown likelihood {likelihood!r}")
