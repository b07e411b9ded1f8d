"""Compiled kernels of the numpy mirrors (:mod:`pgm.lean`), for the 40 Hz loop.

A policy step of the closed loop runs a few small layers (an MLP of 128 units, a GRU of
64) on one frame, for each member of an ensemble. In numpy every one of the ~100 array
operations of such a step costs a few microseconds of call overhead, far more than its
arithmetic: the step took ~0.5 ms for a three-member ensemble on this project's 2-core
machine. These kernels (compiled by `numba <https://numba.pydata.org>`_, cached on disk)
compute a whole MLP or one recurrent step in one call.

They compute what :class:`pgm.lean.LeanMLP` and :class:`pgm.lean.LeanRecurrent` compute
with numpy (PyTorch's gate layout), in float32 as the trained torch modules do (the numpy
path is float64; the two agree to ~1e-6, tested), on the mirrors' stacked layout: weights ``W (K, in, out)``, biases ``b (K, out)``, inputs
``x (B, in)`` member-major (``B = K * m``: rows ``i*m .. (i+1)*m`` through member ``i``; an
unstacked mirror is ``K = 1``).

:data:`AVAILABLE` is False where numba cannot be imported; the mirrors then use numpy
(``IBG_NO_KERNELS=1`` forces that, e.g. to compare the two).
"""
from __future__ import annotations

import os

import numpy as np

try:                                   # pragma: no cover - depends on the installation
    if os.environ.get("IBG_NO_KERNELS"):
        raise ImportError("IBG_NO_KERNELS is set")
    from numba import njit
    AVAILABLE = True
except ImportError:                    # pragma: no cover
    AVAILABLE = False

    def njit(*args, **kwargs):
        return (lambda f: f) if not args or not callable(args[0]) else args[0]


#: FMA contraction only: no assumptions about NaN or infinity (an overflowing exp stays inf)
_FAST = {"contract"}


@njit(cache=True, nogil=True, fastmath=_FAST)
def _affine_into(x, W, b, y, elu):
    """``y = x @ W[k] + b[k]`` per member block (see the module doc), ELU after if ``elu``."""
    K, _, n_out = W.shape
    m = x.shape[0] // K
    for k in range(K):
        y[k * m:(k + 1) * m] = np.dot(x[k * m:(k + 1) * m], W[k])     # BLAS: ~1.3x the plain loops for one
        for r in range(k * m, (k + 1) * m):                            # row, several times for many (samples)
            for o in range(n_out):
                y[r, o] += b[k, o]
            if elu:
                for o in range(n_out):
                    if y[r, o] <= 0.0:
                        y[r, o] = np.exp(y[r, o]) - 1.0     # expm1 is ~3x dearer; float32 absolute error ~1e-7


@njit(cache=True, nogil=True, fastmath=_FAST)
def mlp(x, Ws, bs, acts):
    """An MLP of ``len(Ws)`` layers (``acts[l]``: ELU after layer ``l``): ``x (B, in) -> (B, out)`` float64."""
    return _mlp32(x.astype(Ws[0].dtype), Ws, bs, acts).astype(np.float64)


@njit(cache=True, nogil=True, fastmath=_FAST)
def _sigmoid(v):
    return 1.0 / (1.0 + np.exp(-v))


@njit(cache=True, nogil=True, fastmath=_FAST)
def _tanh(v):
    # 1 - 2 / (exp(2v) + 1): one exp, ~3x faster than libm's tanh here; agrees with it to ~1e-16 in float64
    return 1.0 - 2.0 / (np.exp(2.0 * v) + 1.0)


@njit(cache=True, nogil=True, fastmath=_FAST)
def gru(x, h, W_ih, W_hh, b_ih, b_hh):
    """One GRU step (PyTorch's ``r, z, n`` layout): ``x (B, in), h (B, H) -> h' (B, H)`` float64."""
    out = np.empty(h.shape, dtype=W_ih.dtype)
    _gru_into(x.astype(W_ih.dtype), h.astype(W_ih.dtype), W_ih, W_hh, b_ih, b_hh, out)
    return out.astype(np.float64)


@njit(cache=True, nogil=True, fastmath=_FAST)
def lstm(x, h, c, W_ih, W_hh, b_ih, b_hh):
    """One LSTM step (PyTorch's ``i, f, g, o`` layout): returns ``h', c' (B, H)`` float64."""
    B, H = h.shape
    gi = np.empty((B, 4 * H), dtype=W_ih.dtype)
    gh = np.empty((B, 4 * H), dtype=W_ih.dtype)
    _affine_into(x.astype(W_ih.dtype), W_ih, b_ih, gi, False)
    _affine_into(h.astype(W_ih.dtype), W_hh, b_hh, gh, False)
    h2 = np.empty((B, H))
    c2 = np.empty((B, H))
    for r in range(B):
        for j in range(H):
            ig = _sigmoid(gi[r, j] + gh[r, j])
            fg = _sigmoid(gi[r, H + j] + gh[r, H + j])
            g = _tanh(gi[r, 2 * H + j] + gh[r, 2 * H + j])
            og = _sigmoid(gi[r, 3 * H + j] + gh[r, 3 * H + j])
            c2[r, j] = fg * c[r, j] + ig * g
            h2[r, j] = og * _tanh(c2[r, j])
    return h2, c2


@njit(cache=True, nogil=True, fastmath=_FAST)
def _gru_into(x, h, W_ih, W_hh, b_ih, b_hh, out):
    """:func:`gru` on float32 arrays, into ``out``."""
    B, H = h.shape
    gi = np.empty((B, 3 * H), dtype=W_ih.dtype)
    gh = np.empty((B, 3 * H), dtype=W_ih.dtype)
    _affine_into(x, W_ih, b_ih, gi, False)
    _affine_into(h, W_hh, b_hh, gh, False)
    for r in range(B):
        for j in range(H):
            rg = _sigmoid(gi[r, j] + gh[r, j])
            zg = _sigmoid(gi[r, H + j] + gh[r, H + j])
            n = _tanh(gi[r, 2 * H + j] + rg * gh[r, 2 * H + j])
            out[r, j] = (1.0 - zg) * n + zg * h[r, j]


@njit(cache=True, nogil=True, fastmath=_FAST)
def _mlp32(x, Ws, bs, acts):
    h = x
    for layer in range(len(Ws)):
        W = Ws[layer]
        y = np.empty((h.shape[0], W.shape[2]), dtype=W.dtype)
        _affine_into(h, W, bs[layer], y, acts[layer])
        h = y
    return h


@njit(cache=True, nogil=True, fastmath=_FAST)
def gru_chain_step(hh, hr, xh, xr, last_h, hold, mode, relative,
                   dyn_cell, emb_cell, d_head, z_head, decoder, d_dim, z_dim, clock, rates):
    """One frame of :meth:`pgm.chain.Chain.consume` and the robot's mean window of the new
    state (:meth:`pgm.chain.Chain.robot_window`, ``Draws("mean")``) in one call, for GRU
    chains: ``hh, hr (B, H)`` the human and robot cells' states, ``xh (B, Dh)``, ``xr (B, Dr)``
    the frame (normalised), ``last_h (B, Dh)`` the last human frame consumed, ``hold``: the
    human frame is not new; ``mode`` the robot's input (0 ``dynamics``: the mean ``d`` of the
    human state before the frame, 1 ``human_raw``, 2 ``none``, 3 ``dynamics_pose``: the
    mean ``d`` and the human frame side by side); ``relative``: the window is a
    displacement from ``xr``. ``*_cell``: ``(W_ih, W_hh, b_ih, b_hh)``; heads and decoder:
    ``(Ws, bs, acts)`` (:func:`pack`); the interaction clock (:mod:`pgm.clock`) enters as the
    robot cell's inputs after ``u``, ``exp(clock[r] * rates[e])`` for ``clock (B, 1)`` frames and
    ``rates (E,) = -1 / tau`` (``E = 0``: no clock; ``clock`` is then not read). Returns
    ``hh', hr' (B, H)`` and the window ``(B, w * Dr)``, float64."""
    B = xr.shape[0]
    dt = decoder[0][0].dtype
    hh32 = hh.astype(dt)
    hr32 = hr.astype(dt)
    xh32 = xh.astype(dt)
    Dr = xr.shape[1]
    if mode == 0:
        u = _mlp32(hh32, d_head[0], d_head[1], d_head[2])[:, :d_dim]
    elif mode == 1:
        u = last_h.astype(dt) if hold else xh32
    elif mode == 3:
        d = _mlp32(hh32, d_head[0], d_head[1], d_head[2])
        pose = last_h.astype(dt) if hold else xh32
        Dh = pose.shape[1]
        u = np.empty((B, d_dim + Dh), dtype=dt)
        for r in range(B):
            for j in range(d_dim):
                u[r, j] = d[r, j]
            for j in range(Dh):
                u[r, d_dim + j] = pose[r, j]
    else:
        u = np.empty((B, 0), dtype=dt)
    U = u.shape[1]
    E = rates.shape[0]
    inp = np.empty((B, Dr + U + E), dtype=dt)
    for r in range(B):
        for j in range(Dr):
            inp[r, j] = xr[r, j]
        for j in range(U):
            inp[r, Dr + j] = u[r, j]
        for j in range(E):      # float64, as pgm.clock.clock_features computes them, then the cell's dtype
            inp[r, Dr + U + j] = np.exp(clock[r, 0] * rates[j])
    hr2 = np.empty(hr32.shape, dtype=dt)
    _gru_into(inp, hr32, emb_cell[0], emb_cell[1], emb_cell[2], emb_cell[3], hr2)
    if hold:
        hh2 = hh32
    else:
        hh2 = np.empty(hh32.shape, dtype=dt)
        _gru_into(xh32, hh32, dyn_cell[0], dyn_cell[1], dyn_cell[2], dyn_cell[3], hh2)
    zr = _mlp32(hr2, z_head[0], z_head[1], z_head[2])[:, :z_dim].copy()
    win = _mlp32(zr, decoder[0], decoder[1], decoder[2]).astype(np.float64)
    if relative:
        w = win.shape[1] // Dr
        for r in range(B):
            for k in range(w):
                for j in range(Dr):
                    win[r, k * Dr + j] += xr[r, j]
    return hh2.astype(np.float64), hr2.astype(np.float64), win

#: the kernels' arithmetic: float32, as the torch modules compute (half the bytes of float64 to read per step)
DTYPE = np.float32

#: the mirrors call the kernels (where :data:`AVAILABLE`); :func:`disabled` turns them off
enabled = AVAILABLE


class disabled:
    """``with kernels.disabled():`` the mirrors compute with numpy (to compare the two)."""

    def __enter__(self):
        global enabled
        self._was, enabled = enabled, False
        return self

    def __exit__(self, *exc):
        global enabled
        enabled = self._was
        return False


def pack(layers):
    """An MLP's ``[(W, b, act)]`` layers (``W (in, out)`` / ``b (out,)``, or stacked ``W (K, in, out)``
    / ``b (K, 1, out)``) as the kernels' ``(Ws, bs, acts)`` tuples (``W (K, in, out)``, ``b (K, out)``)."""
    Ws = tuple(np.ascontiguousarray(W[None] if W.ndim == 2 else W, dtype=DTYPE) for W, _, _ in layers)
    bs = tuple(np.ascontiguousarray(b[None] if b.ndim == 1 else b[:, 0, :], dtype=DTYPE) for _, b, _ in layers)
    return Ws, bs, tuple(bool(a) for _, _, a in layers)


def pack_cell(W_ih, W_hh, b_ih, b_hh):
    """A recurrent cell's weights (unstacked or stacked, as :func:`pack`) as the kernels'."""
    (Wi, Wh), (bi, bh), _ = pack([(W_ih, b_ih, False), (W_hh, b_hh, False)])
    return Wi, Wh, bi, bh
