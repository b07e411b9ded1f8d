"""pgm.segment_roll: the rollout segments' compiled forward and backward against the torch roll."""
import pytest
import torch

from pgm import kernels, segment_roll as compiled
from pgm.embedding import MotionEmbedding
from pgm.embodiment import EmbodimentMapping

pytestmark = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba is not installed: no compiled kernels")


def _modules(seed=0, R=7, U=8, Z=5, w=6):
    torch.manual_seed(seed)
    emb = EmbodimentMapping(robot_channels=R, input_dim=U, z_dim=Z, rnn_hidden=16, hidden=32)
    dec = MotionEmbedding(window=w, channels=R, z_dim=Z, hidden=32)
    with torch.no_grad():
        for p in list(emb.parameters()) + list(dec.parameters()):
            p.normal_(0.0, 0.3)
    dec.requires_grad_(False)            # frozen, as in stage 4
    return emb, dec


@pytest.mark.parametrize("relative,noisy,n", [(False, True, 9), (True, True, 9), (False, False, 1), (True, False, 2)])
def test_segment_roll_is_the_torch_roll_values_and_gradients(relative, noisy, n):
    emb, dec = _modules()
    torch.manual_seed(1)
    N = 11
    h0 = (0.5 * torch.randn(N, 16)).requires_grad_()
    last0 = torch.randn(N, 7)
    u = torch.randn(N, max(n - 1, 0) + 2, 8)       # longer than needed, as the segments' inputs are
    noise = 0.1 * torch.randn(N, u.shape[1], 7) if noisy else None
    g = torch.randn(N, n, 6, 7)
    assert compiled.applies(emb, dec, h0, last0, u, noise, stride=1, eps=None)
    params = list(emb.parameters())

    def grads(wins):
        return torch.autograd.grad((wins * g).sum(), [h0] + params, allow_unused=True)

    ref = emb.roll(h0, last0, u, dec, n, relative=relative, noise=noise)[0]
    g_ref = grads(ref)
    got = compiled.segment_roll(emb, dec, h0, last0, u, n, relative=relative, noise=noise)
    g_got = grads(got)
    assert got.shape == ref.shape == (N, n, 6, 7)
    assert torch.allclose(got, ref, atol=2e-5), (got - ref).abs().max()
    names = ["h0"] + [name for name, _ in emb.named_parameters()]
    for name, a, b in zip(names, g_got, g_ref):
        b = torch.zeros_like(a) if b is None else b
        assert torch.allclose(a, b, atol=1e-4 * max(1.0, float(b.abs().max())), rtol=1e-4), (name, (a - b).abs().max())


def test_applies_only_where_it_computes_the_roll():
    emb, dec = _modules()
    h0, last0, u = torch.randn(4, 16), torch.randn(4, 7), torch.randn(4, 3, 8)
    assert compiled.applies(emb, dec, h0, last0, u, None, stride=1, eps=None)
    assert not compiled.applies(emb, dec, h0, last0, u, None, stride=2, eps=None)
    assert not compiled.applies(emb, dec, h0, last0, u, None, stride=1, eps=torch.zeros(4, 3, 5))
    assert not compiled.applies(emb, dec, h0, last0, u.requires_grad_(), None, stride=1, eps=None)
    dec.requires_grad_(True)
    assert not compiled.applies(emb, dec, h0, last0, torch.randn(4, 3, 8), None, stride=1, eps=None)


def test_segmented_free_run_uses_it_and_keeps_the_windows_and_gradients():
    emb, dec = _modules(seed=3)
    torch.manual_seed(4)
    B, T = 5, 41
    xr0, u, noise = torch.randn(B, 7), torch.randn(B, T, 8), torch.randn(B, T, 7) * 0.1
    params = list(emb.parameters())
    out = {}
    for flag in (True, False):
        compiled.ENABLED = flag
        try:
            wins = emb.free_run(xr0, u, dec, relative=False, segment=8, noise=noise)
            out[flag] = (wins, torch.autograd.grad(wins.square().sum(), params))
        finally:
            compiled.ENABLED = True
    assert torch.allclose(out[True][0], out[False][0], atol=1e-4)
    for a, b in zip(out[True][1], out[False][1]):
        assert torch.allclose(a, b, atol=1e-3 * max(1.0, float(b.abs().max())), rtol=1e-3)


def test_rows_split_over_threads_agree_with_one_part(monkeypatch):
    """The rollouts split between two threads: the same windows and gradients as one part and as the torch roll,
    to float32 rounding (BLAS blocks a part's products differently; the parts' weight gradients are summed)."""
    emb, dec = _modules(seed=3)
    torch.manual_seed(4)
    N, n = 70, 7
    h0 = (0.5 * torch.randn(N, 16)).requires_grad_()
    last0, u = torch.randn(N, 7), torch.randn(N, n, 8)
    noise = 0.1 * torch.randn(N, n, 7)
    g = torch.randn(N, n, 6, 7)
    params = [h0] + list(emb.parameters())
    before = torch.get_num_threads()
    out = {}
    try:
        for threads, min_rows in ((1, 32), (2, 32), (2, 10)):
            torch.set_num_threads(threads)
            monkeypatch.setattr(compiled, "MIN_ROWS_PER_THREAD", min_rows)
            wins = compiled.segment_roll(emb, dec, h0, last0, u, n, relative=True, noise=noise)
            out[threads, min_rows] = (wins.detach(), torch.autograd.grad((wins * g).sum(), params, allow_unused=True))
    finally:
        torch.set_num_threads(before)
    assert kernels.split_rows(N, 2, min_rows=32) == [(0, 35), (35, 70)]
    ref = emb.roll(h0, last0, u, dec, n, relative=True, noise=noise)[0]
    g_ref = torch.autograd.grad((ref * g).sum(), params, allow_unused=True)
    one = out[1, 32]
    for key in ((2, 32), (2, 10)):
        wins, grads = out[key]
        assert torch.allclose(wins, one[0], atol=2e-5), key   # BLAS rounds a part's products a little differently
        for a, b, r in zip(grads, one[1], g_ref):
            r = torch.zeros_like(a) if r is None else r
            tol = 1e-4 * max(1.0, float(r.abs().max()))
            assert torch.allclose(a, b, atol=tol, rtol=1e-4), key
            assert torch.allclose(a, r, atol=tol, rtol=1e-4), key


@pytest.mark.parametrize("relative,threads,T", [(False, 1, 41), (True, 1, 38), (True, 2, 53), (False, 2, 12)])
def test_whole_rollout_in_one_pass_is_the_segments(relative, threads, T):
    """``segment_roll.WHOLE``: the free-running rollout in one compiled pass kept as its segments gives the windows
    and the truncated gradient of the segment starts' pass and the segments' (the path before), and of the torch
    roll, to float32 rounding -- the last segment short of its length, the rollouts split over threads or not."""
    emb, dec = _modules(seed=5)
    torch.manual_seed(6)
    B = 40
    xr0, u, noise = torch.randn(B, 7), torch.randn(B, T, 8), torch.randn(B, T, 7) * 0.1
    params = list(emb.parameters())
    g = None
    out = {}
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(threads)
        for key, whole, enabled in (("whole", True, True), ("segments", False, True), ("torch", False, False)):
            compiled.WHOLE, compiled.ENABLED = whole, enabled
            assert compiled.whole_applies(emb, dec, xr0.new_zeros(B, 16), xr0, u, noise, stride=1, eps=None) == whole
            wins = emb.free_run(xr0, u, dec, relative=relative, segment=8, noise=noise)
            if g is None:
                g = torch.randn_like(wins)
            out[key] = (wins.detach(), torch.autograd.grad((wins * g).sum(), params))
    finally:
        compiled.WHOLE, compiled.ENABLED = True, True
        torch.set_num_threads(before)
    ref_wins, ref_grads = out["torch"]
    for key in ("whole", "segments"):
        wins, grads = out[key]
        assert wins.shape == ref_wins.shape
        assert torch.allclose(wins, ref_wins, atol=1e-4), (key, (wins - ref_wins).abs().max())
        for name, a, b in zip([n for n, _ in emb.named_parameters()], grads, ref_grads):
            assert torch.allclose(a, b, atol=1e-3 * max(1.0, float(b.abs().max())), rtol=1e-3), (key, name)
    # the truncation is real: a whole-trial gradient differs
    full = emb.free_run(xr0, u, dec, relative=relative, segment=0, noise=noise)
    g_full = torch.autograd.grad((full * g).sum(), params)
    assert any(not torch.allclose(a, b, atol=1e-3 * max(1.0, float(b.abs().max())), rtol=1e-3)
               for a, b in zip(out["whole"][1], g_full))
