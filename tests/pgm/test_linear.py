"""pgm.linear: F.linear's values and gradients, with the backward rewritten for narrow inputs."""
import pytest
import torch
from torch.nn import functional as F

from pgm import linear as L


@pytest.mark.parametrize("bias", [True, False])
@pytest.mark.parametrize("shape", [(1024, 5), (8, 160, 9)])
def test_linear_matches_f_linear_values_and_gradients(shape, bias):
    torch.manual_seed(0)
    W = torch.randn(128, shape[-1], requires_grad=True)
    b = torch.randn(128, requires_grad=True) if bias else None
    x = torch.randn(*shape, requires_grad=True)
    g = torch.randn(*shape[:-1], 128)
    assert L.narrow(x, W)                      # the rewritten backward is the one under test
    y = L.linear(x, W, b)
    grads = torch.autograd.grad(y, [x, W] + ([b] if bias else []), g)
    y0 = F.linear(x, W, b)
    grads0 = torch.autograd.grad(y0, [x, W] + ([b] if bias else []), g)
    assert y.shape == y0.shape == (*shape[:-1], 128)
    assert torch.allclose(y, y0)
    for a, c in zip(grads, grads0):
        assert a.shape == c.shape
        assert torch.allclose(a, c, atol=1e-4, rtol=1e-5)


def test_linear_gradient_only_where_asked():
    torch.manual_seed(1)
    W = torch.randn(64, 7, requires_grad=True)
    x = torch.randn(2048, 7)                   # a data input: no gradient wanted for it
    L.linear(x, W).square().sum().backward()
    ref = torch.autograd.grad(F.linear(x, W).square().sum(), W)[0]
    assert x.grad is None and torch.allclose(W.grad, ref, atol=1e-3, rtol=1e-5)


def test_narrow_applies_only_where_it_pays(monkeypatch):
    W = torch.randn(128, 5, requires_grad=True)
    assert not L.narrow(torch.randn(32, 5), W)                                   # a rollout step's rows
    assert not L.narrow(torch.randn(4096, 64), torch.randn(128, 64, requires_grad=True))   # wide input
    assert not L.narrow(torch.randn(4096, 5), torch.randn(128, 5))               # nothing needs a gradient
    with torch.no_grad():
        assert not L.narrow(torch.randn(4096, 5), W)
    assert L.narrow(torch.randn(4096, 5), W)
    monkeypatch.setattr(L, "ENABLED", False)
    assert not L.narrow(torch.randn(4096, 5), W)
