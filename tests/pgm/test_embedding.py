"""pgm.embedding: the likelihood with one observation scale per channel."""
import pyro.distributions as dist
import pytest
import torch

from pgm.embedding import ChannelNormal, MotionEmbedding


def test_channel_normal_is_the_broadcast_normal():
    torch.manual_seed(0)
    loc = torch.randn(4, 9, 6, 7, requires_grad=True)
    log_s = torch.randn(7, requires_grad=True)
    x = torch.randn(4, 9, 6, 7)
    fast = ChannelNormal(loc, log_s.exp()).log_prob(x)
    ref = dist.Normal(loc, log_s.exp().expand_as(loc)).log_prob(x)
    assert fast.shape == ref.shape == x.shape
    assert torch.allclose(fast, ref, atol=1e-5)
    g = torch.autograd.grad(fast.sum(), [loc, log_s])
    g0 = torch.autograd.grad(ref.sum(), [loc, log_s])
    for a, b in zip(g, g0):
        assert torch.allclose(a, b, rtol=1e-5, atol=1e-3)
    # masked, as an event and expanded inside plates, as the Pyro programs use it
    d = ChannelNormal(loc[0], log_s.exp())
    m = torch.rand(9, 6, 7) > 0.3
    assert torch.allclose(d.mask(m).to_event(2).log_prob(x[0]), (ref[0] * m).sum((-1, -2)), atol=1e-4)
    e = d.expand((2, 9, 6, 7))
    assert isinstance(e, ChannelNormal) and e.batch_shape == (2, 9, 6, 7)
    assert torch.allclose(e.log_prob(x[:2]), dist.Normal(loc[0], log_s.exp()).log_prob(x[:2]), atol=1e-5)
    with pytest.raises(ValueError, match="channel_scale"):
        ChannelNormal(loc, torch.ones(3))


def test_obs_dist_uses_it_for_the_normal_likelihood_only():
    for lik, kind in (("normal", ChannelNormal), ("laplace", dist.Laplace), ("student_t", dist.StudentT)):
        m = MotionEmbedding(window=4, channels=7, z_dim=3, hidden=8, likelihood=lik)
        d = m.obs_dist(torch.zeros(5, 4, 7))
        assert isinstance(d, kind) and d.batch_shape == (5, 4, 7)
        assert torch.allclose(d.scale, torch.full((5, 4, 7), 0.1))
