"""Stage 4's free-running rollout segments with gradients, forward and backward in compiled loops.

Each stage-4 step rolls the robot chain through every trial in 40-frame segments with gradients
(:meth:`pgm.embodiment.EmbodimentMapping.free_run`, ``segment``): 512 rows a frame of the GRU
cell, the z head and the frozen decoder, frame after frame, then back. In eager torch that is
~40 small operations a frame forward and as many backward. Here one numba loop runs the
segments forward (keeping what the backward needs) and one runs them backward, exactly the
derivative of :meth:`pgm.embodiment.EmbodimentSteps.roll` with ``stride = 1`` and the mean
latent (``z^r = loc``)::

    for i in 0 .. n-1:  win_i = decoder(loc(h_i)) [+ last_i]            (w * R values)
                        last_{i+1} = win_i[frame 0] + noise_i
                        h_{i+1} = GRU([last_{i+1}, u_i], h_i)

Where the segments are a whole rollout's (stage 4's truncated back-propagation, ``segment``), :func:`whole_roll`
runs that rollout once, window after window, writing each window's activations where the segments' own forward
would (:func:`_forward`; the segments' own forward is its one-segment case), and the same backward takes them: one sequential pass over the trial instead of
a pass for the segments' starts (:mod:`pgm.segment_starts`) and one for the segments (:data:`WHOLE`; ~20 % of
a stage-4 step less on this machine, ``benchmarks/train.py --compare-whole``).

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
#: the whole rollout in one pass (:func:`whole_roll`, 2026-12-25) instead of the segment starts' pass
#: (:mod:`pgm.segment_starts`) and the segments' (:func:`segment_roll`); False: those two (the path before)
WHOLE = True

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
def _backward(dwins, relative, R, Wih, Whh, zW1, zW2, D1, D2, D3, hs, xs, rs, zs, ns, ghns, e1s, f1s, f2s,
              dWih, dWhh, dbih, dbhh, dzW1, dzb1, dzW2, dzb2):
    """The derivative of :func:`_forward` (the ``N`` rows as independent segments) for ``dwins (n, N, wR)``; weights in torch's ``(out, in)``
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


@njit(**_OPTS)
def _forward(h0, last0, u, noise, relative, per, Wih, bih, Whh_t, bhh, zW1, zb1, zW2, zb2, D1, d1, D2, d2, D3,
                   d3, wins, hs, xs, rs, zs, ns, ghns, e1s, f1s, f2s):
    """The forward loop (module doc) of ``k`` segments of ``per`` windows, run as one rollout: ``h0 (M, H)``,
    ``last0 (M, R)`` its start, ``u, noise (M, >= k * per - 1, .)`` the inputs of every fed-back frame, ``k`` read
    from ``wins (per, k * M, wR)``. Window ``g`` of the rollout is window ``j = g % per`` of segment ``s = g // per``;
    its activations are stored at row ``s * M + r`` (segment-major), where a forward of each segment from its own
    start would store them, so that :func:`_backward` takes the ``k * M`` rows as independent segments. The frame fed
    back after a segment's last window continues the rollout and is not stored: the gradient stops there. ``k = 1``
    (``per = n``): the segments' own forward, ``M`` of them from their starts (:func:`segment_roll`).
    ``Wih, zW1, zW2, D1, D2, D3``: layers as :func:`pgm.kernels.pack` packs them (``(1, in, out)``, biases
    ``(1, out)``; ``zW2``/``zb2`` the z head's loc part only); ``Whh_t (H, 3H)`` and ``bhh (3H,)`` the GRU's
    recurrent part. Writes ``wins`` and the stored activations (time-major): the states, the GRU's inputs and
    gates, the ELUs' outputs."""
    M, H = h0.shape
    R = last0.shape[1]
    U = u.shape[2]
    n_all = wins.shape[1] // M * per
    h = h0.copy()
    last = last0.copy()
    x = np.empty((M, R + U), dtype=h0.dtype)
    z = np.empty((M, zW2.shape[2]), dtype=h0.dtype)
    gi = np.empty((M, 3 * H), dtype=h0.dtype)
    h2 = np.empty_like(h)
    sr, sz, sn, sg = np.empty_like(h), np.empty_like(h), np.empty_like(h), np.empty_like(h)
    for g in range(n_all):
        j = g % per
        lo = (g // per) * M
        hs[j, lo:lo + M] = h
        e1, f1, f2, win = e1s[j, lo:lo + M], f1s[j, lo:lo + M], f2s[j, lo:lo + M], wins[j, lo:lo + M]
        _affine_into(h, zW1, zb1, e1, True)
        _affine_into(e1, zW2, zb2, z, False)
        _affine_into(z, D1, d1, f1, True)
        _affine_into(f1, D2, d2, f2, True)
        _affine_into(f2, D3, d3, win, False)
        if relative:
            for r in range(M):
                for c in range(win.shape[1]):
                    win[r, c] += last[r, c % R]
        if g == n_all - 1:
            break
        for r in range(M):
            for c in range(R):
                v = win[r, c] + noise[r, g, c]
                last[r, c] = v
                x[r, c] = v
            for c in range(U):
                x[r, R + c] = u[r, g, c]
        _affine_into(x, Wih, bih, gi, False)
        if j < per - 1:          # a step inside the segment: kept for the backward
            xs[j, lo:lo + M] = x
            gates_forward(gi, np.dot(h, Whh_t), bhh, h, h2, rs[j, lo:lo + M], zs[j, lo:lo + M], ns[j, lo:lo + M],
                          ghns[j, lo:lo + M])
        else:                    # the next segment's start: computed, not kept
            gates_forward(gi, np.dot(h, Whh_t), bhh, h, h2, sr, sz, sn, sg)
        h[:] = h2


def _c(t: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(t.detach().numpy())


#: the fewest rollouts a thread takes (below this the split costs more than it saves)
MIN_ROWS_PER_THREAD = 32
#: the same for a whole rollout's pass, whose rows are ``k`` segments each (as the segment starts' pass splits them)
WHOLE_MIN_ROWS = 4


def _pack(w_ih, w_hh, b_ih, b_hh, zw1, zb1, zw2, zb2, dw1, db1, dw2, db2, dw3, db3):
    """The torch parameters as the kernels take them: ``(saved, weights)``, ``saved`` the backward's
    ``(Wih, Whh, zW1, zW2, D1, D2, D3)`` in torch's ``(out, in)`` layout (``zW2`` its loc rows), ``weights``
    :func:`_forward`'s ``(1, in, out)`` layers and biases."""
    Z = zw2.shape[0] // 2
    Wih, Whh, zW1, zW2 = _c(w_ih), _c(w_hh), _c(zw1), _c(zw2)[:Z].copy()
    D1, D2, D3 = _c(dw1), _c(dw2), _c(dw3)

    def layer(w, b):                            # torch's (out, in) -> the kernels' (1, in, out), (1, out)
        return np.ascontiguousarray(w.T)[None], np.ascontiguousarray(b)[None]

    weights = (*layer(Wih, _c(b_ih)), np.ascontiguousarray(Whh.T), _c(b_hh), *layer(zW1, _c(zb1)),
               *layer(zW2, _c(zb2)[:Z]), *layer(D1, _c(db1)), *layer(D2, _c(db2)), *layer(D3, _c(db3)))
    return (Wih, Whh, zW1, zW2, D1, D2, D3), weights


def _activations(n: int, rows: int, H: int, R: int, U: int, Hz: int, Hd: int) -> tuple:
    """:func:`_forward`'s stored activations for ``n`` windows of ``rows`` rollouts (float32, time-major)."""
    f32, steps = np.float32, max(n - 1, 1)
    return (np.empty((n, rows, H), f32), np.empty((steps, rows, R + U), f32),
            *(np.empty((steps, rows, H), f32) for _ in range(4)), np.empty((n, rows, Hz), f32),
            np.empty((n, rows, Hd), f32), np.empty((n, rows, Hd), f32))


def _inputs(u, noise, N: int, steps: int, U: int, R: int):
    f32 = np.float32
    uu = _c(u) if u.shape[1] else np.zeros((N, steps, U), f32)
    nn_ = _c(noise) if noise is not None and noise.shape[1] else np.zeros((N, steps, R), f32)
    return uu, nn_


class _Roll(torch.autograd.Function):
    """``k`` segments of ``per`` windows of a rollout in one forward pass: ``h0 (B, H), last0 (B, R)`` its start,
    ``u, noise (B, k * per - 1, .)`` and the weights -> ``wins (k * B, per, wR)``, segment-major (:func:`_forward`):
    the windows of the ``k * B`` segments run from the rollout's own states at their starts, and the truncated
    gradient -- to the parameters from every segment, to ``h0`` from the first only. ``k = 1``: ``B`` independent
    segments of ``per`` windows from their starts ``h0`` (:func:`segment_roll`).

    The rollouts (rows) are independent: with ``torch.get_num_threads() > 1`` they are split into contiguous parts
    of at least ``min_rows`` rows, each run forward and backward in a thread of its own (the loops release the
    GIL); the parts' weight gradients are summed."""

    @staticmethod
    def forward(ctx, h0, last0, u, noise, relative, per, k, min_rows, w_ih, w_hh, b_ih, b_hh, zw1, zb1, zw2, zb2,
                dw1, db1, dw2, db2, dw3, db3):
        f32 = np.float32
        B, H = h0.shape
        R, U, W = last0.shape[1], u.shape[2], dw3.shape[0]
        uu, nn_ = _inputs(u, noise, B, max(k * per - 1, 1), U, R)
        saved, weights = _pack(w_ih, w_hh, b_ih, b_hh, zw1, zb1, zw2, zb2, dw1, db1, dw2, db2, dw3, db3)
        hh0, ll0 = _c(h0), _c(last0)

        def run(lo, hi):
            rows = k * (hi - lo)
            wins = np.empty((per, rows, W), f32)
            acts = _activations(per, rows, H, R, U, zw1.shape[0], dw1.shape[0])
            _forward(hh0[lo:hi], ll0[lo:hi], uu[lo:hi], nn_[lo:hi], bool(relative), int(per), *weights, wins, *acts)
            return wins, acts

        parts = split_rows(B, torch.get_num_threads(), min_rows=min_rows)
        with one_blas_thread():      # a second OpenBLAS thread fights torch's pool (and was slower alone)
            done = run_split(run, parts)
        _keep(ctx, relative, R, saved, parts, done, w_ih, w_hh, zw1, zw2)
        ctx.k, ctx.B = k, B
        if len(done) == 1:
            out = done[0][0]
        else:   # each part's rows are its rollouts segment by segment: to the global segment-major order s * B + b
            out = np.empty((per, k * B, W), f32)
            for (lo, hi), (wins, _) in zip(parts, done):
                m = hi - lo
                for s in range(k):
                    out[:, s * B + lo:s * B + hi] = wins[:, s * m:(s + 1) * m]
        return torch.from_numpy(out).transpose(0, 1)

    @staticmethod
    def backward(ctx, dwins):
        k, B = ctx.k, ctx.B
        dw = dwins.detach().transpose(0, 1).numpy()         # (per, k * B, W)

        def part_rows(lo, hi):          # the part's rows in its own order (segment s, rollout lo..hi)
            return np.ascontiguousarray(np.concatenate([dw[:, s * B + lo:s * B + hi] for s in range(k)], axis=1))

        dh0, grads = _backward_parts(ctx, part_rows)
        first = [d[:hi - lo] for d, (lo, hi) in zip(dh0, ctx.acts)]     # segment 0's rows: the start's gradient
        dh = first[0] if len(first) == 1 else np.concatenate(first, axis=0)
        return (torch.from_numpy(np.ascontiguousarray(dh)), None, None, None, None, None, None, None, *grads,
                None, None, None, None, None, None)


def _keep(ctx, relative, R, saved, parts, done, w_ih, w_hh, zw1, zw2):
    """What the backward needs: the weights, each part's activations, the parameters' shapes."""
    ctx.saved = (bool(relative), R, *saved)
    ctx.acts = {part: acts for part, (_, acts) in zip(parts, done)}       # (lo, hi) -> the part's activations
    ctx.shapes = (w_ih.shape, w_hh.shape, zw1.shape, zw2.shape, zw2.shape[0] // 2)


def _backward_parts(ctx, rows_of):
    """:func:`_backward` on every part (threads), ``rows_of(lo, hi)`` the part's ``dwins (n, rows, W)``:
    ``([d h0 of each part], the eight parameter gradients as tensors)``, the parts' sums in order."""
    relative, R, Wih, Whh, zW1, zW2, D1, D2, D3 = ctx.saved
    s_ih, s_hh, s_z1, s_z2, Z = ctx.shapes
    f32 = np.float32

    def run(lo, hi):
        grads = (np.zeros(s_ih, f32), np.zeros(s_hh, f32), np.zeros(s_ih[0], f32), np.zeros(s_hh[0], f32),
                 np.zeros(s_z1, f32), np.zeros(s_z1[0], f32), np.zeros((Z, s_z2[1]), f32), np.zeros(Z, f32))
        dh0 = _backward(rows_of(lo, hi), relative, R, Wih, Whh, zW1, zW2, D1, D2, D3, *ctx.acts[lo, hi], *grads)
        return dh0, grads

    with one_blas_thread():
        done = run_split(run, list(ctx.acts))
    dWih, dWhh, dbih, dbhh, dzW1, dzb1, dzW2, dzb2 = done[0][1]
    for _, more in done[1:]:                # the parts' sums, in order
        for acc, g in zip(done[0][1], more):
            acc += g
    gzw2 = torch.cat([torch.from_numpy(dzW2), torch.zeros(s_z2[0] - Z, s_z2[1])], 0)
    gzb2 = torch.cat([torch.from_numpy(dzb2), torch.zeros(s_z2[0] - Z)], 0)
    grads = (torch.from_numpy(dWih), torch.from_numpy(dWhh), torch.from_numpy(dbih), torch.from_numpy(dbhh),
             torch.from_numpy(dzW1), torch.from_numpy(dzb1), gzw2, gzb2)
    return [d for d, _ in done], grads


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


def whole_applies(emb, decoder, h0, last0, u, noise, *, stride: int, eps) -> bool:
    """Whether :func:`whole_roll` runs the free-running rollout from ``h0 (B, H)``, ``last0 (B, R)``: :data:`WHOLE`
    on and where :func:`segment_roll` applies (the kernels' compiled path; the segment starts' pass would be the
    numpy mirrors')."""
    from . import kernels

    return WHOLE and kernels.enabled and applies(emb, decoder, h0, last0, u, noise, stride=stride, eps=eps)


def _parameters(emb, decoder) -> tuple:
    """The GRU cell's, the z head's and the frozen decoder's weights and biases, in :class:`_Roll`'s order."""
    r = emb.rnn.rnn
    (z1, _, z2), (l1, _, l2, _, l3) = emb.z_head.net, decoder.decoder
    return (r.weight_ih_l0, r.weight_hh_l0, r.bias_ih_l0, r.bias_hh_l0, z1.weight, z1.bias, z2.weight, z2.bias,
            l1.weight, l1.bias, l2.weight, l2.bias, l3.weight, l3.bias)


def segment_roll(emb, decoder, h0, last0, u, n: int, *, relative: bool, noise=None) -> torch.Tensor:
    """``emb.roll(h0, last0, u, decoder, n, relative=..., noise=noise)[0]`` (stride 1, mean latent):
    ``h0 (N, H)``, ``last0 (N, R)``, ``u (N, >= n - 1, U)``, ``noise`` like ``u`` with ``R`` channels ->
    the windows ``(N, n, w, R)``, differentiable in ``h0`` and the GRU cell's and z head's parameters."""
    m = max(n - 1, 0)
    wins = _Roll.apply(h0.contiguous(), last0.contiguous(), u[:, :m], None if noise is None else noise[:, :m],
                       relative, int(n), 1, MIN_ROWS_PER_THREAD, *_parameters(emb, decoder))
    return wins.reshape(wins.shape[0], n, decoder.window, decoder.channels)


def whole_roll(emb, decoder, h0, last0, u, per: int, k: int, *, relative: bool, noise=None) -> torch.Tensor:
    """What :func:`segment_roll` gives for the ``k`` segments of ``per`` windows of the rollout from ``h0 (B, H)``,
    ``last0 (B, R)`` started at the rollout's own states (segment-major, ``(k * B, per, w, R)``), in one forward
    pass over the rollout instead of a pass for the segments' starts and one for the segments (``u``, ``noise``
    ``(B, >= k * per - 1, .)``, the inputs of every fed-back frame); the gradient stops at the segments'
    boundaries, and reaches ``h0`` from the first segment only (as where the later starts are detached)."""
    m = max(k * per - 1, 0)
    wins = _Roll.apply(h0.contiguous(), last0.contiguous(), u[:, :m], None if noise is None else noise[:, :m],
                       relative, int(per), int(k), WHOLE_MIN_ROWS, *_parameters(emb, decoder))
    return wins.reshape(wins.shape[0], per, decoder.window, decoder.channels)
