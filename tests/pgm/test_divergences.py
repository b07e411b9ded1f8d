"""The Monte-Carlo JSD estimator and the closed-form KL."""
import math

import numpy as np
import pytest
import torch
from scipy import integrate, stats

from pgm.divergences import diag_normal, jsd_mc, kl_diag


def _jsd_numeric(m1, s1, m2, s2):
    p, q = stats.norm(m1, s1), stats.norm(m2, s2)

    def integrand(x):
        a, b = p.pdf(x), q.pdf(x)
        m = 0.5 * (a + b)
        out = 0.0
        if a > 0:
            out += 0.5 * a * math.log(a / m)
        if b > 0:
            out += 0.5 * b * math.log(b / m)
        return out
    lo, hi = min(m1 - 12 * s1, m2 - 12 * s2), max(m1 + 12 * s1, m2 + 12 * s2)
    return integrate.quad(integrand, lo, hi, limit=200)[0]


def test_jsd_is_zero_for_identical_distributions():
    torch.manual_seed(0)
    p = diag_normal(torch.randn(4, 3), torch.rand(4, 3) + 0.1)
    assert torch.allclose(jsd_mc(p, p, 16), torch.zeros(4), atol=1e-6)


@pytest.mark.parametrize("m1,s1,m2,s2", [(0.0, 1.0, 1.0, 1.0), (0.0, 1.0, 0.0, 3.0), (-1.0, 0.5, 2.0, 0.7)])
def test_jsd_matches_numerical_integration_in_1d(m1, s1, m2, s2):
    torch.manual_seed(1)
    p = diag_normal(torch.tensor([[m1]]), torch.tensor([[s1]]))
    q = diag_normal(torch.tensor([[m2]]), torch.tensor([[s2]]))
    est = jsd_mc(p, q, 200_000).item()
    ref = _jsd_numeric(m1, s1, m2, s2)
    assert est == pytest.approx(ref, abs=4e-3)
    assert 0.0 < ref < math.log(2)


def test_jsd_is_symmetric_bounded_and_differentiable():
    torch.manual_seed(2)
    loc = torch.zeros(1, 2, requires_grad=True)
    p = diag_normal(loc, torch.ones(1, 2))
    q = diag_normal(torch.full((1, 2), 50.0), torch.ones(1, 2))
    j = jsd_mc(p, q, 64)
    assert j.item() == pytest.approx(math.log(2), abs=1e-3)
    torch.manual_seed(3)
    a = jsd_mc(diag_normal(torch.zeros(1, 1), torch.ones(1, 1)), diag_normal(torch.ones(1, 1), torch.ones(1, 1)), 50_000)
    b = jsd_mc(diag_normal(torch.ones(1, 1), torch.ones(1, 1)), diag_normal(torch.zeros(1, 1), torch.ones(1, 1)), 50_000)
    assert a.item() == pytest.approx(b.item(), abs=5e-3)
    q2 = diag_normal(torch.ones(1, 2), torch.ones(1, 2))
    jsd_mc(p, q2, 20_000).sum().backward()
    assert loc.grad is not None and torch.all(loc.grad < 0)  # moving p toward q lowers the JSD
    with pytest.raises(ValueError, match="num_samples"):
        jsd_mc(p, q, 0)


def test_kl_closed_form():
    p = diag_normal(torch.tensor([0.0, 1.0]), torch.tensor([1.0, 2.0]))
    q = diag_normal(torch.tensor([1.0, 1.0]), torch.tensor([1.0, 1.0]))
    expected = 0.5 + (np.log(1 / 2) + (4 + 0) / 2 - 0.5)
    assert kl_diag(p, q).item() == pytest.approx(expected, rel=1e-5)


def test_jsd_fast_form_is_the_log_prob_estimator_on_the_same_draws():
    import pyro.distributions as dist

    from pgm.divergences import jsd_mc_reference

    torch.manual_seed(0)
    loc = torch.randn(6, 20, 5, requires_grad=True)
    scale = (torch.rand(6, 20, 5) + 0.05).requires_grad_()
    p = dist.Normal(loc, scale).to_event(1)
    q = dist.Normal(torch.randn(6, 20, 5) * 2.0, torch.rand(6, 20, 5) + 0.05).to_event(1)
    torch.manual_seed(7)
    fast = jsd_mc(p, q, 8)
    g_fast = torch.autograd.grad(fast.sum(), [loc, scale])
    torch.manual_seed(7)
    ref = jsd_mc_reference(p, q, 8)
    g_ref = torch.autograd.grad(ref.sum(), [loc, scale])
    assert fast.shape == ref.shape == (6, 20)
    assert torch.allclose(fast, ref, atol=2e-6)
    for a, b in zip(g_fast, g_ref):
        assert torch.allclose(a, b, atol=2e-5, rtol=1e-4)
    # another distribution family goes through the reference estimator
    lap = torch.distributions.Independent(torch.distributions.Laplace(torch.zeros(3, 2), torch.ones(3, 2)), 1)
    torch.manual_seed(1)
    a = jsd_mc(lap, diag_normal(torch.ones(3, 2), torch.ones(3, 2)), 4)
    torch.manual_seed(1)
    b = jsd_mc_reference(lap, diag_normal(torch.ones(3, 2), torch.ones(3, 2)), 4)
    assert torch.equal(a, b)
