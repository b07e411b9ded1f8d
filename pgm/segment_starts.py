"""The free-running rollout's segment starts, without gradients: one compiled call per thread.

Stage 4's free-running objective back-propagates through segments of its rollouts
(:meth:`pgm.embodiment.EmbodimentMapping.free_run`, ``segment``); where each segment starts --
the robot chain's state and last frame every ``K`` frames of the whole rollout -- is computed
first, without gradients, by running the chain over the whole trial. That pass is sequential
over ~600 frames and was a third of a stage-4 step on the numpy mirrors, one kernel call per
layer and frame from Python, on one of the machine's two cores.

Here the whole pass is one compiled loop (`numba <https://numba.pydata.org>`_, float32 as the
torch modules compute; the same steps as :meth:`pgm.embodiment.EmbodimentSteps.roll`):

    for every window i:   (state, last) kept where i % every == 0
                          z = loc(state) [+ scale(state) * eps_i]
                          the window's first ``stride`` frames decoded from z (only those: the
                          rest of a window is never fed back), [+ last if relative]
                          each fed back (+ noise) with its input u, through the GRU cell

and the trials are split between threads (the kernel releases the GIL), as many as torch
may use (``torch.get_num_threads()``). GRU cells only (:func:`applies`); the numpy mirrors
cover the rest. What it computes agrees with the mirrors' ``roll`` to float32 rounding (tested).
"""
from __future__ import annotations

import math
import numpy as np

from .kernels import AVAILABLE, _affine_into, _gru_into, _mlp32, njit, run_split, split_rows, training_blas
from .nets import MIN_SCALE

#: set False for the numpy mirrors' ``roll`` (the code path before 2026-12-21's third session;
#: ``benchmarks/train.py --compare-previous``)
ENABLED = True

_OPTS = dict(cache=True, nogil=True, fastmath={"contract"}, error_model="numpy")
_MIN_SCALE32 = np.float32(MIN_SCALE)


@njit(**_OPTS)
def _roll_marks(h, last, u_next, noise, eps, W_ih, W_hh, b_ih, b_hh, zWs, zbs, zacts, dWs, dbs, dacts, dW_last,
                db_last, z_dim, n, stride, every, relative, use_noise, use_eps, out_h, out_last):
    """The loop of the module doc for ``h (B, H)``, ``last (B, R)``, ``u_next (B, >= (n-1)*stride, U)``,
    ``noise`` (like ``u_next`` with ``R`` channels; read where ``use_noise``), ``eps (B, n, Z)`` (read
    where ``use_eps``); ``z*`` the z head's packed layers, ``d*`` the decoder's but its last layer,
    ``dW_last (1, in, stride * R)``, ``db_last (1, stride * R)`` that layer's first ``stride`` frames.
    Writes ``out_h (k, B, H)``, ``out_last (k, B, R)``, ``k = ceil(n / every)``."""
    B, R = last.shape
    U = u_next.shape[2]
    h = h.copy()
    last = last.copy()
    h2 = np.empty_like(h)
    inp = np.empty((B, R + U), dtype=h.dtype)
    frames = np.empty((B, stride * R), dtype=h.dtype)
    base = np.empty_like(last)
    z = np.empty((B, z_dim), dtype=h.dtype)
    k = 0
    for i in range(n):
        if i % every == 0:
            out_h[k] = h
            out_last[k] = last
            k += 1
        if i == n - 1:          # the last window's frames are never consumed
            break
        y = _mlp32(h, zWs, zbs, zacts)                    # (B, 2Z): loc, raw scale
        for r in range(B):
            for j in range(z_dim):
                v = y[r, j]
                if use_eps:
                    raw = y[r, z_dim + j]
                    sp = max(raw, 0.0) + math.log1p(math.exp(-abs(raw)))
                    v = v + (sp + _MIN_SCALE32) * eps[r, i, j]
                z[r, j] = v
        a = _mlp32(z, dWs, dbs, dacts)
        _affine_into(a, dW_last, db_last, frames, False)
        base[:] = last          # relative windows are measured from the frame consumed before the window
        for s in range(stride):
            t = i * stride + s
            for r in range(B):
                for j in range(R):
                    v = frames[r, s * R + j]
                    if relative:
                        v += base[r, j]
                    if use_noise:
                        v += noise[r, t, j]
                    inp[r, j] = v
                for j in range(U):
                    inp[r, R + j] = u_next[r, t, j]
            _gru_into(inp, h, W_ih, W_hh, b_ih, b_hh, h2)
            h[:] = h2
            last[:] = inp[:, :R]


def applies(embodiment_mirror, decoder_mirror) -> bool:
    """Whether :func:`segment_starts` runs for these numpy mirrors (:func:`pgm.lean.lean`): switched on,
    numba importable, a GRU cell and a decoder of at least two layers."""
    return ENABLED and AVAILABLE and embodiment_mirror.rnn.cell == "gru" and len(decoder_mirror.decoder.layers) >= 2


def segment_starts(emb, dec, h, last, u_next, n: int, *, relative: bool, stride: int, every: int,
                   noise=None, eps=None, threads: int = 1) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(state (B, H), last (B, R))`` float32 before every ``every``-th of ``n`` windows of the
    rollout from ``h (B, H)``, ``last (B, R)``: what ``emb.roll(..., keep_every=every)[1]``
    returns, for the mirrors ``emb`` (:class:`pgm.lean.LeanEmbodiment`, GRU) and ``dec``
    (:class:`pgm.lean.LeanEmbedding`). ``u_next (B, >= (n - 1) * stride, U)``, ``noise`` (its shape
    with ``R`` channels) and ``eps (B, n, Z)`` as :meth:`~pgm.embodiment.EmbodimentSteps.roll`
    takes them; ``threads`` splits the trials."""
    f32 = np.float32
    B, R = last.shape
    T_need = max((n - 1) * stride, 1)
    u_next = np.ascontiguousarray(u_next[:, :T_need], f32)
    if u_next.shape[1] < T_need:                 # n == 1 or a short input: never read beyond it
        u_next = np.concatenate([u_next, np.zeros((B, T_need - u_next.shape[1], u_next.shape[2]), f32)], 1)
    use_noise, use_eps = noise is not None, eps is not None
    noise = np.ascontiguousarray(noise[:, :T_need], f32) if use_noise else np.zeros((B, 1, R), f32)
    eps = np.ascontiguousarray(eps, f32) if use_eps else np.zeros((B, 1, 1), f32)
    cell = emb.rnn.packed
    zWs, zbs, zacts = emb.z_head.net.packed
    dWs, dbs, dacts = dec.decoder.packed
    w_last = np.ascontiguousarray(dWs[-1][:, :, :stride * R])
    b_last = np.ascontiguousarray(dbs[-1][:, :stride * R])
    k = -(-n // every)
    out_h = np.empty((k, B, h.shape[1]), f32)
    out_last = np.empty((k, B, R), f32)
    h = np.ascontiguousarray(h, f32)
    last = np.ascontiguousarray(last, f32)

    def run(lo, hi):
        oh, ol = np.empty((k, hi - lo, h.shape[1]), f32), np.empty((k, hi - lo, R), f32)
        _roll_marks(h[lo:hi], last[lo:hi], u_next[lo:hi], noise[lo:hi] if use_noise else noise,
                    eps[lo:hi] if use_eps else eps, *cell, zWs, zbs, zacts, dWs[:-1], dbs[:-1], dacts[:-1], w_last,
                    b_last, int(emb.z_head.out_dim), int(n), int(stride), int(every), bool(relative), use_noise,
                    use_eps, oh, ol)
        out_h[:, lo:hi], out_last[:, lo:hi] = oh, ol

    with training_blas():            # the kernels' np.dot under one BLAS thread (pgm.kernels.TRAINING_ONE_BLAS)
        run_split(run, split_rows(B, threads))
    return [(out_h[i], out_last[i]) for i in range(k)]
