"""pgm.window_likelihood: the masked windows' normal likelihood against Normal(...).mask(...).to_event(2)."""
import pyro
import pyro.distributions as dist
import pytest
import torch
from pyro.infer import Trace_ELBO

from pgm import window_likelihood
from pgm.embedding import MotionEmbedding
from pgm.window_likelihood import WindowNormal


def _case(dtype, seed=0, shape=(3, 11, 6, 7)):
    g = torch.Generator().manual_seed(seed)
    loc = torch.randn(shape, generator=g, dtype=dtype).requires_grad_()
    scale = (0.05 + torch.rand(shape[-1], generator=g, dtype=dtype)).requires_grad_()
    x = torch.randn(shape, generator=g, dtype=dtype)
    mask = torch.rand(shape[:-1], generator=g) > 0.3
    mask[0, 0] = False                      # one window with no frame that counts
    return loc, scale, x, mask


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-10), (torch.float32, 2e-4)])
def test_log_prob_and_gradients_are_the_masked_normals(dtype, tol):
    loc, scale, x, mask = _case(dtype)
    ref = dist.Normal(loc, scale.expand_as(loc)).mask(mask[..., None].expand(loc.shape)).to_event(2)
    got = WindowNormal(loc, scale, mask)
    assert got.batch_shape == ref.batch_shape == (3, 11) and got.event_shape == ref.event_shape == (6, 7)
    a, b = got.log_prob(x), ref.log_prob(x)
    assert a.shape == b.shape == (3, 11)
    assert a[0, 0] == 0
    assert torch.allclose(a, b, rtol=tol, atol=tol * float(b.detach().abs().max())), (a - b).abs().max()
    w = torch.randn(a.shape, dtype=dtype)
    ga = torch.autograd.grad((a * w).sum(), [loc, scale])
    gb = torch.autograd.grad((b * w).sum(), [loc, scale])
    for u, v in zip(ga, gb):
        assert torch.allclose(u, v, rtol=tol, atol=tol * float(v.detach().abs().max()))
    assert (ga[0][~mask] == 0).all()        # frames that do not count get no gradient


def test_in_a_pyro_program_the_same_elbo_as_the_masked_normal():
    loc, scale, x, mask = _case(torch.float64, seed=1)
    loc, scale = loc.detach(), scale.detach()

    def model(fused):
        with pyro.plate("rollouts", 3, dim=-2), pyro.plate("steps", 11, dim=-1):
            d = WindowNormal(loc, scale, mask) if fused else \
                dist.Normal(loc, scale.expand_as(loc)).mask(mask[..., None].expand(loc.shape)).to_event(2)
            pyro.sample("x", d, obs=x)

    losses = [Trace_ELBO().loss(lambda: model(f), lambda: None) for f in (True, False)]
    assert losses[0] == pytest.approx(losses[1], rel=1e-12)


def test_samples_expand_and_moments():
    loc, scale, _, mask = _case(torch.float64, seed=2)
    loc, scale = loc.detach(), scale.detach()
    d = WindowNormal(loc, scale, mask)
    torch.manual_seed(0)
    s = d.rsample((4000,))
    assert s.shape == (4000, 3, 11, 6, 7)
    assert torch.allclose(s.mean(0), d.mean, atol=0.15 * float(scale.max()))
    assert torch.allclose(s.std(0).mean((0, 1, 2)), scale, rtol=0.05)
    e = d.expand((5, 3, 11))
    assert e.batch_shape == (5, 3, 11) and e.frame_mask.shape == (5, 3, 11, 6)
    assert torch.equal(e.log_prob(s[:5]), d.log_prob(s[:5]))
    assert torch.allclose(d.variance, scale.square().expand(loc.shape))


def test_bad_arguments_are_named():
    loc, scale, _, mask = _case(torch.float32)
    with pytest.raises(ValueError, match="channel_scale"):
        WindowNormal(loc, torch.ones(3), mask)
    with pytest.raises(ValueError, match="bool"):
        WindowNormal(loc, scale, mask.float())
    with pytest.raises(ValueError, match="frame_mask"):
        WindowNormal(loc, scale, mask[:, :4])
    with pytest.raises(ValueError, match="loc"):
        WindowNormal(loc[0, 0, 0], scale, mask)


def test_window_dist_is_the_fused_form_for_the_normal_likelihood_only(monkeypatch):
    loc, _, x, mask = _case(torch.float32, shape=(2, 5, 6, 7))
    for lik in ("normal", "laplace", "student_t"):
        emb = MotionEmbedding(window=6, channels=7, z_dim=3, hidden=8, likelihood=lik)
        d = emb.window_dist(loc, mask)
        assert isinstance(d, WindowNormal) == (lik == "normal")
        ref = emb.obs_dist(loc).mask(mask[..., None].expand(loc.shape)).to_event(2)
        assert torch.allclose(d.log_prob(x), ref.log_prob(x), rtol=1e-5, atol=1e-3)
    monkeypatch.setattr(window_likelihood, "ENABLED", False)
    assert not isinstance(MotionEmbedding(window=6, channels=7, z_dim=3, hidden=8).window_dist(loc, mask), WindowNormal)
