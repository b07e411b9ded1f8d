"""The compiled sequence GRU computes what ``torch.nn.GRU`` computes: outputs and every gradient."""
import pytest
import torch

from pgm import fused_gru
from pgm.fused_gru import gru_sequence
from pgm.nets import Recurrent

pytestmark = pytest.mark.skipif(not fused_gru.AVAILABLE, reason="numba is not importable: the kernels are off")


def _grads(f, params, inputs):
    for p in params + inputs:
        p.grad = None
    out = f()
    torch.manual_seed(1)
    (out * torch.randn(out.shape)).sum().backward()      # not randn_like: nn.GRU's output is strided
    return out.detach(), [p.grad.clone() for p in params + inputs]


@pytest.mark.parametrize("B,T,D,H,with_h0", [(5, 37, 6, 16, True), (3, 1, 4, 8, False), (64, 160, 12, 64, True)])
def test_outputs_and_gradients_match_nn_gru(B, T, D, H, with_h0):
    torch.manual_seed(0)
    rnn = torch.nn.GRU(D, H, batch_first=True)
    with torch.no_grad():                      # biases away from zero, so that every term is exercised
        for p in rnn.parameters():
            p.mul_(3.0)
    u = torch.randn(B, T, D, requires_grad=True)
    h0 = (0.5 * torch.randn(B, H)).requires_grad_(True) if with_h0 else None
    params = list(rnn.parameters())
    inputs = [u] + ([h0] if with_h0 else [])
    ref, g_ref = _grads(lambda: rnn(u, None if h0 is None else h0[None])[0], params, inputs)
    out, g = _grads(lambda: gru_sequence(u, h0, rnn.weight_ih_l0, rnn.bias_ih_l0, rnn.weight_hh_l0,
                                         rnn.bias_hh_l0), params, inputs)
    assert out.shape == ref.shape == (B, T, H)
    assert torch.allclose(out, ref, atol=2e-6, rtol=0)
    names = ["weight_ih", "weight_hh", "bias_ih", "bias_hh", "u", "h0"]
    for name, a, b in zip(names, g, g_ref):
        assert torch.allclose(a, b, atol=2e-5 * float(b.abs().max()), rtol=0), name


def test_gradient_matches_finite_differences_of_its_own_forward():
    """The backward pass is the derivative of the forward pass (not only close to torch's)."""
    torch.manual_seed(2)
    rnn = torch.nn.GRU(3, 4, batch_first=True)
    u = torch.randn(2, 6, 3, requires_grad=True)
    w = torch.randn(2, 6, 4)

    def loss():
        return (gru_sequence(u, None, rnn.weight_ih_l0, rnn.bias_ih_l0, rnn.weight_hh_l0, rnn.bias_hh_l0) * w).sum()
    loss().backward()
    eps, k = 1e-2, (1, 3, 2)
    with torch.no_grad():
        u[k] += eps
        up = float(loss())
        u[k] -= 2 * eps
        down = float(loss())
        u[k] += eps
    assert abs((up - down) / (2 * eps) - float(u.grad[k])) < 1e-3


def test_recurrent_uses_it_on_cpu_float32_and_falls_back_elsewhere(monkeypatch):
    torch.manual_seed(3)
    rec = Recurrent(5, 8, "gru")
    u = torch.randn(4, 12, 5)
    calls = []
    real = fused_gru.gru_sequence
    monkeypatch.setattr("pgm.nets.gru_sequence", lambda *a: calls.append(1) or real(*a))
    out, last = rec.run(u)
    assert calls and out.shape == (4, 12, 8) and torch.equal(last, out[:, -1])
    ref, _ = rec.rnn(u)
    assert torch.allclose(out, ref, atol=2e-6)
    n = len(calls)
    out64 = rec.double().run(u.double())[0]                    # float64: nn.GRU, not the kernels
    assert len(calls) == n and out64.dtype == torch.float64
    assert torch.allclose(out64.float(), out, atol=2e-6)


def test_bad_shapes_are_refused():
    rnn = torch.nn.GRU(3, 4, batch_first=True)
    with pytest.raises(ValueError, match=r"u must be \(B, T, 3\)"):
        gru_sequence(torch.zeros(2, 5, 4), None, rnn.weight_ih_l0, rnn.bias_ih_l0, rnn.weight_hh_l0, rnn.bias_hh_l0)


def test_switched_off_recurrent_runs_nn_gru(monkeypatch):
    monkeypatch.setattr(fused_gru, "ENABLED", False)
    rec = Recurrent(3, 4, "gru")
    out = rec(torch.randn(2, 5, 3))
    assert out.grad_fn is not None and "Recurrence" not in type(out.grad_fn).__name__



def test_the_passes_run_under_one_blas_thread_and_compute_what_blas_threads_compute(monkeypatch):
    """``pgm.kernels.TRAINING_ONE_BLAS``: the kernels' np.dot runs with BLAS held to one thread (beside torch's
    pool two BLAS threads halved the fit's speed); the outputs and gradients are those of the unlimited path."""
    from threadpoolctl import threadpool_info, threadpool_limits

    from pgm import kernels
    seen = []

    def spy(real):
        def call(*args):
            seen.append(max(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"))
            return real(*args)
        return call
    monkeypatch.setattr(fused_gru, "_forward", spy(fused_gru._forward))
    monkeypatch.setattr(fused_gru, "_backward", spy(fused_gru._backward))
    torch.manual_seed(3)
    rnn = torch.nn.GRU(7, 32, batch_first=True)
    u = torch.randn(48, 50, 7, requires_grad=True)
    params, inputs = list(rnn.parameters()), [u]

    def f():
        return gru_sequence(u, None, rnn.weight_ih_l0, rnn.bias_ih_l0, rnn.weight_hh_l0, rnn.bias_hh_l0)
    with threadpool_limits(limits=2, user_api="blas"):      # as on a 2-core machine, whatever this one has
        one, g_one = _grads(f, params, inputs)
        assert seen == [1, 1]                               # forward and backward, each under one BLAS thread
        seen.clear()
        monkeypatch.setattr(kernels, "TRAINING_ONE_BLAS", False)
        free, g_free = _grads(f, params, inputs)
        assert seen == [2, 2]                               # the switch off: BLAS's own thread count
    assert torch.allclose(one, free, atol=1e-6, rtol=0)
    for name, a, b in zip(["weight_ih", "weight_hh", "bias_ih", "bias_hh", "u"], g_one, g_free):
        assert torch.allclose(a, b, atol=1e-5 * float(b.abs().max()), rtol=0), name
