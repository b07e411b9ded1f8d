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

import contextlib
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


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def _affine_into(x, W, b, y, elu):
    """``y = x @ W[k] + b[k]`` per member block (see the module doc), ELU after if ``elu``."""
    K, _, n_out = W.shape
    m = x.shape[0] // K
    for k in range(K):
        np.dot(x[k * m:(k + 1) * m], W[k], y[k * m:(k + 1) * m])   # BLAS, into y: ~1.3x the plain loops for one
        bk = b[k]                                                      # row, several times for many (samples)
        for r in range(k * m, (k + 1) * m):
            row = y[r]
            for o in range(n_out):
                row[o] += bk[o]
            if elu:                 # both sides computed, then chosen: no branch, so that the loop vectorises
                for o in range(n_out):
                    v = row[o]
                    e = np.float32(_expm1_neg(v))     # (the kernels' arrays are float32: stored as such anyway)
                    row[o] = v if v > 0.0 else e


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def mlp(x, Ws, bs, acts):
    """An MLP of ``len(Ws)`` layers (``acts[l]``: ELU after layer ``l``): ``x (B, in) -> (B, out)`` float64."""
    return _mlp32(x.astype(Ws[0].dtype), Ws, bs, acts).astype(np.float64)


# tanh(x) ~ x P(x^2) / Q(x^2) on |x| <= 7.905 (beyond it tanh is 1 in float32): Eigen's float32 coefficients
_F32 = np.float32
_CLAMP = _F32(7.90531110763549805)
_A1, _A3, _A5, _A7 = _F32(4.89352455891786e-03), _F32(6.37261928875436e-04), _F32(1.48572235717979e-05), \
    _F32(5.12229709037114e-08)
_A9, _A11, _A13 = _F32(-8.60467152213735e-11), _F32(2.00018790482477e-13), _F32(-2.76076847742355e-16)
_B0, _B2, _B4, _B6 = _F32(4.89352518554385e-03), _F32(2.26843463243900e-03), _F32(1.18534705686654e-04), \
    _F32(1.19825839466702e-06)
_HALF = _F32(0.5)


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy", inline="always")
def tanh32(x):
    """``tanh`` as a rational function (absolute error <= 3e-7 in float32, tested): unlike a call of
    ``exp`` it vectorises, four to eight gates per instruction."""
    x = min(max(x, -_CLAMP), _CLAMP)
    x2 = x * x
    p = x2 * _A13 + _A11
    p = x2 * p + _A9
    p = x2 * p + _A7
    p = x2 * p + _A5
    p = x2 * p + _A3
    p = x2 * p + _A1
    q = x2 * _B6 + _B4
    q = x2 * q + _B2
    q = x2 * q + _B0
    return x * p / q


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy", inline="always")
def sigmoid32(v):
    """``sigmoid(v) = (1 + tanh(v / 2)) / 2`` by :func:`tanh32` (vectorisable)."""
    return _HALF + _HALF * tanh32(_HALF * v)


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def tanh_array(x):
    """:func:`tanh32` of every element of a 1-d float32 array (for the tests)."""
    out = np.empty_like(x)
    for i in range(x.shape[0]):
        out[i] = tanh32(x[i])
    return out


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy", inline="always")
def _expm1_neg(v):
    """``exp(v) - 1`` for ``v <= 0``, vectorisable: ``exp(v / 64)`` by its Taylor series (degree 13,
    float64, Horner), squared six times (relative error ~1e-12; below -40 it is -1 in float32 anyway)."""
    x = min(max(float(v), -40.0), 0.0) * 0.015625
    p = 1.0 + x * (1.0 / 13.0)
    p = 1.0 + x * (1.0 / 12.0) * p
    p = 1.0 + x * (1.0 / 11.0) * p
    p = 1.0 + x * (1.0 / 10.0) * p
    p = 1.0 + x * (1.0 / 9.0) * p
    p = 1.0 + x * (1.0 / 8.0) * p
    p = 1.0 + x * (1.0 / 7.0) * p
    p = 1.0 + x * (1.0 / 6.0) * p
    p = 1.0 + x * (1.0 / 5.0) * p
    p = 1.0 + x * 0.25 * p
    p = 1.0 + x * (1.0 / 3.0) * p
    p = 1.0 + x * 0.5 * p
    p = 1.0 + x * p
    p = p * p
    p = p * p
    p = p * p
    p = p * p
    p = p * p
    p = p * p
    return p - 1.0


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def gru(x, h, W_ih, W_hh, b_ih, b_hh):
    """One GRU step (PyTorch's ``r, z, n`` layout): ``x (B, in), h (B, H) -> h' (B, H)`` float64."""
    out = np.empty(h.shape, dtype=W_ih.dtype)
    _gru_into(x.astype(W_ih.dtype), h.astype(W_ih.dtype), W_ih, W_hh, b_ih, b_hh, out)
    return out.astype(np.float64)


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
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
            ig = sigmoid32(gi[r, j] + gh[r, j])
            fg = sigmoid32(gi[r, H + j] + gh[r, H + j])
            g = tanh32(gi[r, 2 * H + j] + gh[r, 2 * H + j])
            og = sigmoid32(gi[r, 3 * H + j] + gh[r, 3 * H + j])
            c2[r, j] = fg * c[r, j] + ig * g
            h2[r, j] = og * tanh32(c2[r, j])
    return h2, c2


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def _gru_into(x, h, W_ih, W_hh, b_ih, b_hh, out):
    """:func:`gru` on float32 arrays, into ``out``."""
    B, H = h.shape
    gi = np.empty((B, 3 * H), dtype=W_ih.dtype)
    gh = np.empty((B, 3 * H), dtype=W_ih.dtype)
    _affine_into(x, W_ih, b_ih, gi, False)
    _affine_into(h, W_hh, b_hh, gh, False)
    for r in range(B):
        for j in range(H):
            rg = sigmoid32(gi[r, j] + gh[r, j])
            zg = sigmoid32(gi[r, H + j] + gh[r, H + j])
            n = tanh32(gi[r, 2 * H + j] + rg * gh[r, 2 * H + j])
            out[r, j] = (1.0 - zg) * n + zg * h[r, j]


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def _mlp32(x, Ws, bs, acts):
    h = x
    for layer in range(len(Ws)):
        W = Ws[layer]
        y = np.empty((h.shape[0], W.shape[2]), dtype=W.dtype)
        _affine_into(h, W, bs[layer], y, acts[layer])
        h = y
    return h


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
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


# The arithmetic around an anchored predictor's loop step (:class:`inference.predictor.ChainPredictor`,
# ``K = 1``, and :class:`inference.ensemble.StackedMembers`), float64 and in numpy's order of
# operations (no fast-math: the same values as the numpy lines they replace, bit for bit). Seven and
# six small array operations, each a few microseconds of call overhead in the 40 Hz loop, become one
# call each.
@njit(cache=True, nogil=True, error_model="numpy")
def anchored_inputs(human, robot, hm, hs, rm, rs, expected):
    """One frame's inputs to ``K`` stacked members: ``human (Dh,)``, ``robot (Dr,)`` as recorded;
    ``hm, hs (K, Dh)``, ``rm, rs (K, Dr)`` the members' normalisers; ``expected (K, w, Dr)`` the
    members' last mean windows (rad; frame 0 is read). Returns ``xh (K, Dh)`` (``(human - hm) / hs``;
    not filled when ``ok`` is False), ``xr (K, Dr)``, the residual ``robot - expected[:, 0]``
    ``(K, Dr)`` and ``ok``: every value of ``human`` finite."""
    K, Dr = rm.shape
    Dh = hm.shape[1]
    xr = np.empty((K, Dr))
    res = np.empty((K, Dr))
    for k in range(K):
        for j in range(Dr):
            xr[k, j] = (robot[j] - rm[k, j]) / rs[k, j]
            res[k, j] = robot[j] - expected[k, 0, j]
    ok = True
    for j in range(Dh):
        if not np.isfinite(human[j]):
            ok = False
    xh = np.empty((K, Dh))
    if ok:
        for k in range(K):
            for j in range(Dh):
                xh[k, j] = (human[j] - hm[k, j]) / hs[k, j]
    return xh, xr, res, ok


@njit(cache=True, nogil=True, error_model="numpy")
def anchored_outputs(win, rs, rm, residual, wdecay):
    """The members' windows in rad and their mean command window: ``win (K, w, Dr)`` normalised,
    ``rs, rm (K, Dr)``, ``residual (K, Dr)``, ``wdecay (w,)`` the residual's weights. Returns
    ``den = win * rs + rm`` ``(K, w, Dr)`` and ``sum_k (den[k] + residual[k] * wdecay) / K``
    ``(w, Dr)``, summed over ``k`` in order."""
    K, w, Dr = win.shape
    den = np.empty((K, w, Dr))
    mean = np.zeros((w, Dr))
    for k in range(K):
        for t in range(w):
            for j in range(Dr):
                v = win[k, t, j] * rs[k, j] + rm[k, j]
                den[k, t, j] = v
                mean[t, j] += v + residual[k, j] * wdecay[t]
    for t in range(w):
        for j in range(Dr):
            mean[t, j] /= K
    return den, mean

_POOL = None
_CONTROLLER = None


def one_blas_thread():
    """A context manager limiting the BLAS libraries (the one numba's ``np.dot`` calls) to one thread,
    for kernels that run in several threads of their own. ``threadpoolctl.threadpool_limits`` finds
    the libraries anew on every call (~1.3 ms here); the controller found once costs ~30 us."""
    global _CONTROLLER
    if _CONTROLLER is None:
        from threadpoolctl import ThreadpoolController

        _CONTROLLER = ThreadpoolController()
    return _CONTROLLER.limit(limits=1, user_api="blas")


#: the training kernels of :mod:`pgm.fused_gru` and :mod:`pgm.segment_starts` run under one BLAS thread
#: (:func:`training_blas`). Their per-frame ``np.dot`` (e.g. a (64, 64) x (64, 192) product) calls the BLAS library
#: numba links (scipy's OpenBLAS), which by default runs as many threads as there are cores; beside torch's own
#: OpenMP pool, whose threads keep spinning between operations, they contend for this project's two cores. Measured
#: 2026-12-24 (``python benchmarks/train.py --compare-blas``, one paper.toml fit, two threads): stage 2 37-38 s
#: -> 17 s, the fit 73 s -> 52 s. The products and their order per element are the same; only where BLAS had more
#: than one thread (a process with two or more torch threads) do the results move, by float32 rounding. Worker
#: processes of an ensemble fit already run one BLAS thread (``OPENBLAS_NUM_THREADS=1``, :mod:`inference.workers`):
#: there nothing changes. False: BLAS's own thread count, the code path before 2026-12-24.
TRAINING_ONE_BLAS = True


def training_blas():
    """:func:`one_blas_thread` where :data:`TRAINING_ONE_BLAS`, else a context that changes nothing."""
    return one_blas_thread() if TRAINING_ONE_BLAS else contextlib.nullcontext()


def thread_pool(threads: int):
    """A process-wide ``ThreadPoolExecutor`` of at least ``threads`` workers, for kernels that split
    their batch between threads (they release the GIL: ``nogil=True``)."""
    global _POOL
    from concurrent.futures import ThreadPoolExecutor

    if _POOL is None or _POOL._max_workers < threads:
        _POOL = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="ibg-kernels")
    return _POOL


def split_rows(B: int, threads: int, *, min_rows: int = 4) -> list[tuple[int, int]]:
    """``[(lo, hi)]``: ``B`` rows in at most ``threads`` contiguous parts of at least ``min_rows`` each."""
    parts = max(1, min(int(threads), B // min_rows))
    bounds = [round(B * p / parts) for p in range(parts + 1)]
    return list(zip(bounds[:-1], bounds[1:]))


def run_split(fn, parts: list[tuple[int, int]]) -> list:
    """``[fn(lo, hi) for (lo, hi) in parts]``, the parts in :func:`thread_pool`'s threads (one: inline)."""
    if len(parts) == 1:
        return [fn(*parts[0])]
    return [f.result() for f in [thread_pool(len(parts)).submit(fn, lo, hi) for lo, hi in parts]]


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
