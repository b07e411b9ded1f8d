"""An affine layer whose backward pass multiplies its matrices the way the CPU BLAS is fast.

``y = x W^T + b`` with ``x (..., in)``, ``W (out, in)``, ``b (out,)``: :func:`linear` computes
what ``torch.nn.functional.linear`` computes, forward and backward, to float32 rounding. Its
reason to exist is one shape. The heads and recurrent input projections of stages 2 and 4 have
narrow inputs (``in`` of 5-16: ``d``, ``z``, a pose) and thousands of rows, and for those the
products of autograd's ``linear`` backward,

    dW = dy^T x        (out, N) @ (N, in)
    dx = dy W          (N, out) @ (out, in)

take the MKL build of torch on this project's machines (AMD EPYC, 2 threads) 4-8x longer than
the same products written the other way round,

    dW = (x^T dy)^T    (in, N) @ (N, out)
    dx = dy (W^T)^T    with W^T stored contiguously

(``benchmarks/train.py`` and the session notes in docs/evaluation.md "Fit speed" have the
figures: for ``N = 10240``, ``in = 9``, ``out = 192``, 4.4 ms against 0.74 ms for ``dW``).
Wide inputs keep torch's own backward, which is as fast or faster there.

:func:`linear` takes the rewritten backward only where it pays (:func:`narrow`: CPU, at least
:data:`MIN_ROWS` rows, ``in <= MAX_IN``, gradients recorded); elsewhere, including every one-row
step of a rollout, where a Python ``autograd.Function`` costs more than it saves, it is
``F.linear`` itself. ``ENABLED = False`` turns it off (``benchmarks/train.py --compare-previous``).
"""
from __future__ import annotations

import torch
from torch.nn import functional as F

#: set False to use ``F.linear`` everywhere (the code path before 2026-12-21's third session)
ENABLED = True
#: the widest input that takes the rewritten backward (measured: 5-16 gain 2-8x, 64 and 128 do not)
MAX_IN = 16
#: the fewest rows (all leading dimensions together) that take it (below, the Function's own
#: overhead, ~10-30 us, is comparable with the products; measured break-even ~512 rows)
MIN_ROWS = 512


class _NarrowLinear(torch.autograd.Function):
    """``x (N, in), W (out, in), b (out,) or None -> (N, out)`` with the backward described above."""

    @staticmethod
    def forward(ctx, x, weight, bias):
        ctx.save_for_backward(x, weight)
        ctx.has_bias = bias is not None
        return F.linear(x, weight, bias)

    @staticmethod
    def backward(ctx, dy):
        x, weight = ctx.saved_tensors
        dx = dw = db = None
        if ctx.needs_input_grad[0]:
            dx = dy @ weight.t().contiguous().t()
        if ctx.needs_input_grad[1]:
            dw = (x.t() @ dy).t()
        if ctx.has_bias and ctx.needs_input_grad[2]:
            db = dy.sum(0)
        return dx, dw, db


def narrow(x: torch.Tensor, weight: torch.Tensor) -> bool:
    """Whether :func:`linear` takes the rewritten backward for ``x (..., in)`` and ``weight``."""
    return (ENABLED and x.device.type == "cpu" and weight.shape[1] <= MAX_IN and x.dim() >= 2
            and x.numel() >= MIN_ROWS * weight.shape[1] and torch.is_grad_enabled()
            and (x.requires_grad or weight.requires_grad))


def linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    """``F.linear(x, weight, bias)``: ``x (..., in) -> (..., out)``, the same values and gradients."""
    if not narrow(x, weight):
        return F.linear(x, weight, bias)
    lead = x.shape[:-1]
    y = _NarrowLinear.apply(x.reshape(-1, x.shape[-1]), weight, bias)
    return y.reshape(*lead, weight.shape[0])
