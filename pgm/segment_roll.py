"""Stage 4's free-running rollout segments with gradients, forward and backward in compiled loops.

Each stage-4 step rolls the robot chain through every trial in 40-frame segments with gradients
(:meth:`pgm.embodiment.EmbodimentMapping.free_run`, ``segment``): 512 rows a frame of the GRU
cell, the z head and the frozen decoder, frame after frame, then back. In eager torch that is
~40 small operations a frame forward and as many backward. Here one numba loop runs the
segment forward (keeping what the backward needs) and one runs it backward, exactly the
derivative of :meth:`pgm.embodiment.EmbodimentSteps.roll` with ``stride = 1`` and the mean
latent (``z^r = loc``)::

    for i in 0 .. n-1:  win_i = decoder(loc(h_i)) [+ last_i]            (w * R values)
                        last_{i+1} = win_i[frame 0] + noise_i
                        h_{i+1} = GRU([last_{i+1}, u_i], h_i)

Gradients flow to the GRU cell's and the z head's parameters and to the segments' start states;
the decoder is frozen (stage 3) and the inputs ``u`` and ``noise`` are data, so neither gets one
(:func:`applies` checks that nothing asks for them). float32, as the torch modules compute; outputs
and gradients agree with the torch roll to float32 rounding (``tests/pgm/test_segment_roll.py``).
"""
from __future__ import annotations

import numpy as np
import torch

from .fused_gru import gates_backward, gates_forward
from .kernels import AVAILABLE, _affine_into, njit, one_blas_thread, run_split, split_rows

#: set False for the torch roll (the code path before; ``benchmarks/train.py --compare-previous``)
ENABLED = True

_OPTS = dict(cache=True, nogil=True, fastmath={"contract"}, error_model="numpy")
_ONE = np.float32(1.0)


@njit(**_OPTS)
def _elu_back(g, post):
    """``g`` times ELU's derivative, in place, from the ELU's output ``post``: 1 where ``post > 0``
    (there the input was positive), else ``exp(input) = post + 1``; returns ``g``."""
    for r in range(g.shape[0]):
        for j in range(g.shape[1]):
            if post[r, j] <= 0:
                g[r, j] *= post[r, j] + _ONE
    return g


@njit(**_OPTS)
def _add_column_sums(acc, g):
    """``acc += g.sum(0)`` (a bias's gradient)."""
    for r in range(g.shape[0]):
        for k in range(g.shape[1]):
            acc[k] += g[r, k]


@njit(**_OPTS)
def _forward(h0, last0, u, noise, relative, Wih, bih, Whh_t, bhh, zW1, zb1, zW2, zb2, D1, d1, D2, d2, D3, d3,
             wins, hs, xs, rs, zs, ns, ghns, e1s, f1s, f2s):
    """The forward loop (module doc). ``Wih, zW1, zW2, D1, D2, D3``: layers as :func:`pgm.kernels.pack`
    packs them (``(1, in, out)``, biases ``(1, out)``; ``zW2``/``zb2`` the z head's loc part only);
    ``Whh_t (H, 3H)`` and ``bhh (3H,)`` the GRU's recurrent part. Writes ``wins (n, N, wR)`` and the
    stored activations (time-major): the states, the GRU's inputs and gates, the ELUs' outputs."""
    n = wins.shape[0]
    N, H = h0.shape
    R = last0.shape[1]
    U = u.shape[2]
    h = h0.copy()
    last = last0.copy()
    x = np.empty((N, R + U), dtype=h0.dtype)
    z = np.empty((N, zW2.shape[2]), dtype=h0.dtype)
    gi = np.empty((N, 3 * H), dtype=h0.dtype)
    h2 = np.empty_like(h)
    for i in range(n):
        hs[i] = h
        _affine_into(h, zW1, zb1, e1s[i], True)            # the z head's hidden layer
        _affine_into(e1s[i], zW2, zb2, z, False)            # its loc
        _affine_into(z, D1, d1, f1s[i], True)               # the frozen decoder
        _affine_into(f1s[i], D2, d2, f2s[i], True)
        win = wins[i]
        _affine_into(f2s[i], D3, d3, win, False)
        if relative:
            for r in range(N):
                for j in range(win.shape[1]):
                    win[r, j] += last[r, j % R]
        if i == n - 1:
            break
        for r in range(N):
            for j in range(R):
                v = win[r, j] + noise[r, i, j]
                last[r, j] = v
                x[r, j] = v
            for j in range(U):
                x[r, R + j] = u[r, i, j]
        xs[i] = x
        _affine_into(x, Wih, bih, gi, False)
        gates_forward(gi, np.dot(h, Whh_t), bhh, h, h2, rs[i], zs[i], ns[i], ghns[i])
        h[:] = h2


@njit(**_OPTS)
def _backward(dwins, relative, R, Wih, Whh, zW1, zW2, D1, D2, D3, hs, xs, rs, zs, ns, ghns, e1s, f1s, f2s,
              dWih, dWhh, dbih, dbhh, dzW1, dzb1, dzW2, dzb2):
    """The derivative of :func:`_forward` for ``dwins (n, N, wR)``; weights in torch's ``(out, in)``
    layout. Accumulates into the ``d*`` arrays (zeroed by the caller); returns ``d h0 (N, H)``."""
    n, N, W = dwins.shape
    H = hs.shape[2]
    dh = np.zeros((N, H), dtype=dwins.dtype)
    dlast_next = np.zeros((N, R), dtype=dwins.dtype)     # d last_{i+1} (its feedback and its windows' base)
    dgi = np.empty((N, 3 * H), dtype=dwins.dtype)
    dgh = np.empty((N, 3 * H), dtype=dwins.dtype)
    dwin = np.empty((N, W), dtype=dwins.dtype)
    for i in range(n - 1, -1, -1):
        dwin[:] = dwins[i]
        if i < n - 1:          # the GRU step that consumed last_{i+1} (frame 0 of window i): h_i -> h_{i+1}
            gates_backward(dh, hs[i], rs[i], zs[i], ns[i], ghns[i], dgi, dgh)
            dx = np.dot(dgi, Wih)                       # (N, R + U)
            dh += np.dot(dgh, Whh)
            dWih += np.dot(dgi.T, xs[i])
            dWhh += np.dot(dgh.T, hs[i])
            _add_column_sums(dbih, dgi)
            _add_column_sums(dbhh, dgh)
            for r in range(N):
                for j in range(R):
                    dwin[r, j] += dx[r, j] + dlast_next[r, j]
        dlast_next[:] = 0
        if relative:           # window i is measured from last_i
            for r in range(N):
                for j in range(W):
                    dlast_next[r, j % R] += dwin[r, j]
        # the frozen decoder: gradients through it only
        df2 = _elu_back(np.dot(dwin, D3), f2s[i])
        df1 = _elu_back(np.dot(df2, D2), f1s[i])
        dz = np.dot(df1, D1)                            # (N, Z)
        # the z head (loc part of its last layer)
        dzW2 += np.dot(dz.T, e1s[i])
        _add_column_sums(dzb2, dz)
        de1 = _elu_back(np.dot(dz, zW2), e1s[i])
        dzW1 += np.dot(de1.T, hs[i])
        _add_column_sums(dzb1, de1)
        dh += np.dot(de1, zW1)
    return dh


def _c(t: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(t.detach().numpy())


#: the fewest rollouts a thread takes (below this the split costs more than it saves)
MIN_ROWS_PER_THREAD = 32


class _SegmentRoll(torch.autograd.Function):
    """``h0 (N, H), last0 (N, R), u (N, n-1, U), noise (N, n-1, R)`` and the weights -> ``wins (N, n, wR)``.

    The rollouts (rows) are independent: with ``torch.get_num_threads() > 1`` they are split into
    contiguous parts of at least :data:`MIN_ROWS_PER_THREAD` rows, each run forward and backward in a
    thread of its own (the loops release the GIL); the parts' weight gradients are summed."""

    @staticmethod
    def forward(ctx, h0, last0, u, noise, relative, n, w_ih, w_hh, b_ih, b_hh, zw1, zb1, zw2, zb2,
                dw1, db1, dw2, db2, dw3, db3):
        f32 = np.float32
        Z = zw2.shape[0] // 2
        N, H = h0.shape
        R, U, W = last0.shape[1], u.shape[2], dw3.shape[0]
        Hz, Hd = zw1.shape[0], dw1.shape[0]
        steps = max(n - 1, 1)
        uu = _c(u) if u.shape[1] else np.zeros((N, steps, U), f32)
        nn_ = _c(noise) if noise is not None and noise.shape[1] else np.zeros((N, steps, R), f32)
        Wih, Whh, zW1, zW2 = _c(w_ih), _c(w_hh), _c(zw1), _c(zw2)[:Z].copy()
        D1, D2, D3 = _c(dw1), _c(dw2), _c(dw3)
        hh0, ll0 = _c(h0), _c(last0)

        def layer(w, b):                            # torch's (out, in) -> the kernels' (1, in, out), (1, out)
            return np.ascontiguousarray(w.T)[None], np.ascontiguousarray(b)[None]

        weights = (*layer(Wih, _c(b_ih)), np.ascontiguousarray(Whh.T), _c(b_hh), *layer(zW1, _c(zb1)),
                   *layer(zW2, _c(zb2)[:Z]), *layer(D1, _c(db1)), *layer(D2, _c(db2)), *layer(D3, _c(db3)))

        def run(lo, hi):
            m = hi - lo
            wins = np.empty((n, m, W), f32)
            acts = (np.empty((n, m, H), f32), np.empty((steps, m, R + U), f32),
                    *(np.empty((steps, m, H), f32) for _ in range(4)), np.empty((n, m, Hz), f32),
                    np.empty((n, m, Hd), f32), np.empty((n, m, Hd), f32))
            _forward(hh0[lo:hi], ll0[lo:hi], uu[lo:hi], nn_[lo:hi], bool(relative), *weights, wins, *acts)
            return wins, acts

        parts = split_rows(N, torch.get_num_threads(), min_rows=MIN_ROWS_PER_THREAD)
        with one_blas_thread():      # a second OpenBLAS thread fights torch's pool (and was slower alone)
            done = run_split(run, parts)
        ctx.saved = (bool(relative), R, Wih, Whh, zW1, zW2, D1, D2, D3)
        ctx.acts = {part: acts for part, (_, acts) in zip(parts, done)}       # (lo, hi) -> the part's activations
        ctx.shapes = (w_ih.shape, w_hh.shape, zw1.shape, zw2.shape, Z)
        wins = done[0][0] if len(done) == 1 else np.concatenate([w for w, _ in done], axis=1)
        return torch.from_numpy(wins).transpose(0, 1)

    @staticmethod
    def backward(ctx, dwins):
        relative, R, Wih, Whh, zW1, zW2, D1, D2, D3 = ctx.saved
        s_ih, s_hh, s_z1, s_z2, Z = ctx.shapes
        f32 = np.float32
        dw = dwins.detach()

        def run(lo, hi):
            grads = (np.zeros(s_ih, f32), np.zeros(s_hh, f32), np.zeros(s_ih[0], f32), np.zeros(s_hh[0], f32),
                     np.zeros(s_z1, f32), np.zeros(s_z1[0], f32), np.zeros((Z, s_z2[1]), f32), np.zeros(Z, f32))
            dh0 = _backward(np.ascontiguousarray(dw[lo:hi].transpose(0, 1).numpy()), relative, R, Wih, Whh, zW1,
                            zW2, D1, D2, D3, *ctx.acts[lo, hi], *grads)
            return dh0, grads

        with one_blas_thread():
            done = run_split(run, list(ctx.acts))
        dh0 = done[0][0] if len(done) == 1 else np.concatenate([d for d, _ in done], axis=0)
        dWih, dWhh, dbih, dbhh, dzW1, dzb1, dzW2, dzb2 = done[0][1]
        for _, more in done[1:]:                # the parts' sums, in order
            for acc, g in zip(done[0][1], more):
                acc += g
        gzw2 = torch.cat([torch.from_numpy(dzW2), torch.zeros(s_z2[0] - Z, s_z2[1])], 0)
        gzb2 = torch.cat([torch.from_numpy(dzb2), torch.zeros(s_z2[0] - Z)], 0)
        return (torch.from_numpy(dh0), None, None, None, None, None, torch.from_numpy(dWih), torch.from_numpy(dWhh),
                torch.from_numpy(dbih), torch.from_numpy(dbhh), torch.from_numpy(dzW1), torch.from_numpy(dzb1), gzw2, gzb2,
                None, None, None, None, None, None)


def _decoder_layers(decoder):
    """The frozen decoder's three ``nn.Linear`` (ELU between), or None where it is not that MLP."""
    seq = getattr(decoder, "decoder", None)
    if not isinstance(seq, torch.nn.Sequential):
        return None
    lin = [m for m in seq if isinstance(m, torch.nn.Linear)]
    elu = [m for m in seq if isinstance(m, torch.nn.ELU)]
    if len(lin) != 3 or len(elu) != 2 or len(seq) != 5 or any(e.alpha != 1.0 for e in elu):
        return None
    return lin


def applies(emb, decoder, *tensors, stride: int, eps) -> bool:
    """Whether :func:`segment_roll` computes ``emb.roll`` here for ``tensors = (h0, last0, u, noise)``: the
    kernels on, float32 CPU tensors, a GRU cell, stride 1, the mean latent, a 3-layer ELU decoder and a z
    head of one hidden layer, and no gradient wanted for the decoder, ``last0``, the inputs or the noise."""
    if not (ENABLED and AVAILABLE and stride == 1 and eps is None and emb.rnn.cell == "gru"):
        return False
    lin = _decoder_layers(decoder)
    zl = [m for m in emb.z_head.net if isinstance(m, torch.nn.Linear)]
    if lin is None or len(zl) != 2 or len(emb.z_head.net) != 3:
        return False
    if any(p.requires_grad for m in lin for p in m.parameters()):
        return False
    ts = [t for t in tensors if t is not None]
    return all(t.device.type == "cpu" and t.dtype == torch.float32 for t in ts) and \
        not any(t.requires_grad for t in tensors[1:] if t is not None)


def segment_roll(emb, decoder, h0, last0, u, n: int, *, relative: bool, noise=None) -> torch.Tensor:
    """``emb.roll(h0, last0, u, decoder, n, relative=..., noise=noise)[0]`` (stride 1, mean latent):
    ``h0 (N, H)``, ``last0 (N, R)``, ``u (N, >= n - 1, U)``, ``noise`` like ``u`` with ``R`` channels ->
    the windows ``(N, n, w, R)``, differentiable in ``h0`` and the GRU cell's and z head's parameters."""
    r = emb.rnn.rnn
    (z1, _, z2), (l1, _, l2, _, l3) = emb.z_head.net, decoder.decoder
    m = max(n - 1, 0)
    wins = _SegmentRoll.apply(h0.contiguous(), last0.contiguous(), u[:, :m], None if noise is None else noise[:, :m],
                              relative, n, r.weight_ih_l0, r.weight_hh_l0, r.bias_ih_l0, r.bias_hh_l0,
                              z1.weight, z1.bias, z2.weight, z2.bias, l1.weight, l1.bias, l2.weight, l2.bias,
                              l3.weight, l3.bias)
    return wins.reshape(wins.shape[0], n, decoder.window, decoder.channels)
