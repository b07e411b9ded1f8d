"""A GRU over whole sequences, forward and backward in compiled kernels, for training on the CPU.

Stages 2 and 4 run their recurrent networks over chunks of 60-160 frames with gradients. On this
project's 2-core machines PyTorch's CPU GRU (``torch.nn.GRU``) spends most of such a pass on the
per-time-step cost of its small operations (~100 us forward and ~300 us backward per frame for 64
sequences of 64 units) rather than on arithmetic. Here the recurrence runs in one compiled call
(`numba <https://numba.pydata.org>`_) for the whole sequence, forward and backward:

    gi_t = W_ih u_t + b_ih                       (one matrix product for all frames, in torch)
    r_t = sigmoid(gi^r_t + W_hr h_{t-1} + b_hr)
    z_t = sigmoid(gi^z_t + W_hz h_{t-1} + b_hz)
    n_t = tanh(gi^n_t + r_t * (W_hn h_{t-1} + b_hn))
    h_t = (1 - z_t) * n_t + z_t * h_{t-1}

PyTorch's equations and gate layout (``r, z, n``), so that the module's parameters are those of its
``nn.GRU``. The kernels evaluate ``tanh`` by :func:`pgm.kernels.tanh32`, a rational function (the form
Eigen uses for float32; absolute error <= 3e-7, tested) that the compiler vectorises, and ``sigmoid(v) = (1 + tanh(v / 2)) / 2`` (:func:`pgm.kernels.sigmoid32`);
the backward pass is the exact derivative of the equations above at the stored gates. What it computes
agrees with ``nn.GRU`` to float32 rounding, outputs and every gradient (``tests/pgm/test_fused_gru.py``).

:func:`gru_sequence` is used by :class:`pgm.nets.Recurrent` for GRU cells where it applies
(:func:`applies`: float32 tensors on the CPU, the kernels importable, ``IBG_NO_KERNELS`` unset);
elsewhere (a GPU, float64, an LSTM) ``nn.GRU`` runs as before. Shapes: ``u (B, T, in)``,
``h0 (B, H)``, output ``(B, T, H)``. Double backward is not supported.
"""
from __future__ import annotations

import numpy as np
import torch

from .kernels import AVAILABLE, njit, sigmoid32, tanh32, training_blas
from .linear import linear

#: set False to run ``nn.GRU`` everywhere (the code path before these kernels:
#: ``python benchmarks/train.py --compare-previous`` times both in one run)
ENABLED = True

_ONE = np.float32(1.0)

# "numpy" error model: a division is not checked for zero (Python's rule), so that the loops vectorise
_OPTS = dict(cache=True, nogil=True, fastmath={"contract"}, error_model="numpy")


@njit(**_OPTS)
def gates_forward(g, gh, b_hh, h, out, rt, zt, nt, ct):
    """One GRU step for ``B`` rows: ``g (B, 3H)`` the gates' input part (``W_ih x + b_ih``), ``gh (B, 3H)``
    ``W_hh h`` (without ``b_hh``), ``h (B, H)`` the state. Writes ``out (B, H)`` the next state (an array of
    its own: with ``out`` the same as ``h`` the loop does not vectorise, ~1.5x slower) and, for
    :func:`gates_backward`, ``r, z, n`` and ``W_hn h + b_hn`` (each ``(B, H)``)."""
    B, H = h.shape
    for b in range(B):
        for j in range(H):
            r = sigmoid32(g[b, j] + gh[b, j] + b_hh[j])
            z = sigmoid32(g[b, H + j] + gh[b, H + j] + b_hh[H + j])
            c = gh[b, 2 * H + j] + b_hh[2 * H + j]
            n = tanh32(g[b, 2 * H + j] + r * c)
            rt[b, j], zt[b, j], nt[b, j], ct[b, j] = r, z, n, c
            out[b, j] = (_ONE - z) * n + z * h[b, j]


@njit(**_OPTS)
def gates_backward(dh, hp, rt, zt, nt, ct, dgi, dgh):
    """The derivative of :func:`gates_forward` at its stored gates: ``dh (B, H)`` the gradient of the
    next state in, the part that flows straight to ``h`` (``z * dh``) out (in place); ``hp (B, H)`` the
    state the step started from. Writes ``dgi, dgh (B, 3H)``, the gradients of ``g`` and of
    ``W_hh h + b_hh``; the caller adds ``dgh @ W_hh`` to ``dh``."""
    B, H = dh.shape
    for b in range(B):
        for j in range(H):
            g = dh[b, j]
            r, z, n = rt[b, j], zt[b, j], nt[b, j]
            da_n = g * (_ONE - z) * (_ONE - n * n)
            da_r = da_n * ct[b, j] * r * (_ONE - r)
            da_z = g * (hp[b, j] - n) * z * (_ONE - z)
            dgh[b, j], dgh[b, H + j], dgh[b, 2 * H + j] = da_r, da_z, da_n * r
            dgi[b, j], dgi[b, H + j], dgi[b, 2 * H + j] = da_r, da_z, da_n
            dh[b, j] = g * z


@njit(**_OPTS)
def _forward(gi, h0, w_hh_t, b_hh, out, r_s, z_s, n_s, ghn_s):
    """The recurrence over ``gi (T, B, 3H)`` (time-major) from ``h0 (B, H)``; ``w_hh_t (H, 3H)`` is
    ``W_hh`` transposed. Writes ``out (T, B, H)`` and, for the backward pass, the gates ``r, z, n``
    and ``W_hn h + b_hn`` (each ``(T, B, H)``)."""
    h = h0.copy()
    for t in range(gi.shape[0]):
        gates_forward(gi[t], np.dot(h, w_hh_t), b_hh, h, out[t], r_s[t], z_s[t], n_s[t], ghn_s[t])
        h[:] = out[t]


@njit(**_OPTS)
def _backward(d_out, h_prev, w_hh, r_s, z_s, n_s, ghn_s, d_gi, d_gh):
    """Back-propagate ``d_out (T, B, H)`` through the stored pass (time-major; ``h_prev (T, B, H)``:
    the state each frame started from): writes ``d_gi (T, B, 3H)`` (the gradient of the gates'
    input part) and ``d_gh (T, B, 3H)`` (that of ``W_hh h_{t-1} + b_hh``); returns that of ``h0``."""
    T, B, H = d_out.shape
    dh = np.zeros((B, H), dtype=d_out.dtype)
    for t in range(T - 1, -1, -1):
        dh += d_out[t]
        gates_backward(dh, h_prev[t], r_s[t], z_s[t], n_s[t], ghn_s[t], d_gi[t], d_gh[t])
        dh += np.dot(d_gh[t], w_hh)
    return dh


class _GRURecurrence(torch.autograd.Function):
    """``gi (T, B, 3H)`` time-major (as the kernels run), ``h0 (B, H), W_hh (3H, H), b_hh (3H) -> h (B, T, H)``."""

    @staticmethod
    def forward(ctx, gi, h0, w_hh, b_hh):
        g = gi.detach().contiguous().numpy()
        h = h0.detach().contiguous().numpy()
        w = w_hh.detach().contiguous().numpy()
        T, B, G = g.shape
        H = G // 3
        out, r_s, z_s, n_s, ghn_s = (np.empty((T, B, H), np.float32) for _ in range(5))
        with training_blas():      # the kernel's np.dot under one BLAS thread (pgm.kernels.TRAINING_ONE_BLAS)
            _forward(g, h, np.ascontiguousarray(w.T), b_hh.detach().contiguous().numpy(), out, r_s, z_s, n_s, ghn_s)
        ctx.saved = (h, out, w, r_s, z_s, n_s, ghn_s)
        return torch.from_numpy(out).transpose(0, 1).contiguous()

    @staticmethod
    def backward(ctx, d_out):
        h0, out, w, r_s, z_s, n_s, ghn_s = ctx.saved
        T, B, H = out.shape
        h_prev = np.concatenate([h0[None], out[:-1]], 0)
        d_gi, d_gh = np.empty((T, B, 3 * H), np.float32), np.empty((T, B, 3 * H), np.float32)
        with training_blas():
            d_h0 = _backward(d_out.detach().transpose(0, 1).contiguous().numpy(), h_prev, w, r_s, z_s, n_s, ghn_s,
                             d_gi, d_gh)
        dgh = torch.from_numpy(d_gh).reshape(T * B, 3 * H)
        return (torch.from_numpy(d_gi), torch.from_numpy(d_h0),
                dgh.T @ torch.from_numpy(h_prev).reshape(T * B, H), dgh.sum(0))


def applies(*tensors: torch.Tensor) -> bool:
    """Whether :func:`gru_sequence` runs on these tensors (float32, CPU, kernels available)."""
    return ENABLED and AVAILABLE and all(t.device.type == "cpu" and t.dtype == torch.float32 for t in tensors)


def gru_sequence(u: torch.Tensor, h0: torch.Tensor | None, weight_ih: torch.Tensor, bias_ih: torch.Tensor,
                 weight_hh: torch.Tensor, bias_hh: torch.Tensor) -> torch.Tensor:
    """``u (B, T, in)`` from ``h0 (B, H)`` (zeros for ``None``) -> ``h (B, T, H)``, as ``nn.GRU``
    (batch first, one layer) computes it, differentiable in every argument."""
    if u.dim() != 3 or u.shape[-1] != weight_ih.shape[1]:
        raise ValueError(f"u must be (B, T, {weight_ih.shape[1]}), got {tuple(u.shape)}")
    B, H = u.shape[0], weight_hh.shape[1]
    if h0 is None:
        h0 = u.new_zeros(B, H)
    if not applies(u, h0, weight_ih, weight_hh):
        raise ValueError("gru_sequence needs float32 CPU tensors and the numba kernels (see applies())")
    if u.shape[1] == 0:
        return u.new_zeros(B, 0, H)
    # the input projection computed time-major (the small input transposed, not the 3H-wide product)
    gi = linear(u.transpose(0, 1), weight_ih, bias_ih)
    return _GRURecurrence.apply(gi, h0, weight_hh, bias_hh)
