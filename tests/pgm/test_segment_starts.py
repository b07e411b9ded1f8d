"""pgm.segment_starts: the free-running rollout's segment starts in one compiled loop."""
import numpy as np
import pytest
import torch

from pgm import kernels, segment_starts as compiled
from pgm.embedding import MotionEmbedding
from pgm.embodiment import EmbodimentMapping
from pgm.lean import lean

pytestmark = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba is not installed: no compiled kernels")


def _mirrors(seed=0, R=7, U=8, Z=5, w=6):
    torch.manual_seed(seed)
    emb = EmbodimentMapping(robot_channels=R, input_dim=U, z_dim=Z, rnn_hidden=16, hidden=32)
    dec = MotionEmbedding(window=w, channels=R, z_dim=Z, hidden=32)
    for p in list(emb.parameters()) + list(dec.parameters()):     # weights of a trained net's size, not ~0
        p.data.normal_(0.0, 0.3)
    return emb, dec, lean(emb), lean(dec)


@pytest.mark.parametrize("stride,relative,noisy,sampled,threads", [
    (1, False, False, False, 1), (1, False, True, True, 2), (2, True, True, False, 2), (3, True, False, True, 3)])
def test_segment_starts_are_the_mirrors_roll(stride, relative, noisy, sampled, threads):
    emb, dec, m_emb, m_dec = _mirrors()
    rng = np.random.default_rng(1)
    B, n, every = 9, 23, 4
    T = (n - 1) * stride
    h = rng.normal(size=(B, 16)) * 0.5
    last = rng.normal(size=(B, 7))
    u = rng.normal(size=(B, T, 8))
    noise = rng.normal(size=(B, T, 7)) * 0.1 if noisy else None
    eps = rng.normal(size=(B, n, 5)) if sampled else None
    with kernels.disabled():               # the float64 numpy mirrors: the reference
        ref = m_emb.roll(h, last, u, m_dec, n, relative=relative, eps=eps, stride=stride, keep_every=every,
                         noise=noise)[1]
    got = compiled.segment_starts(m_emb, m_dec, h, last, u, n, relative=relative, stride=stride, every=every,
                                  noise=noise, eps=eps, threads=threads)
    assert len(got) == len(ref) == -(-n // every)
    for (gh, gl), (rh, rl) in zip(got, ref):
        assert gh.shape == (B, 16) and gl.shape == (B, 7)
        np.testing.assert_allclose(gh, rh, atol=2e-4)
        np.testing.assert_allclose(gl, rl, atol=2e-4)


def test_free_run_segments_use_it_and_keep_the_windows():
    """A segmented free run computes the whole rollout's windows with the compiled starts as without."""
    emb, dec, _, _ = _mirrors(seed=3)
    torch.manual_seed(4)
    B, T = 5, 41
    xr0, u = torch.randn(B, 7), torch.randn(B, T, 8)
    noise = torch.randn(B, T, 7) * 0.1
    whole = emb.free_run(xr0, u, dec, relative=False, noise=noise)
    seg = emb.free_run(xr0, u, dec, relative=False, segment=8, noise=noise)
    compiled.ENABLED = False
    try:
        seg_mirror = emb.free_run(xr0, u, dec, relative=False, segment=8, noise=noise)
    finally:
        compiled.ENABLED = True
    assert seg.shape == whole.shape == (B, T - 1, 6, 7)
    assert torch.allclose(seg, whole, atol=1e-4)
    assert torch.allclose(seg, seg_mirror, atol=1e-4)
