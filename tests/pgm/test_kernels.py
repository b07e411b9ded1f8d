"""The compiled kernels of the numpy mirrors against the mirrors' numpy path and the torch modules."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from inference.staged import build_models
from inference.variant import Variant
from pgm import kernels
from pgm.chain import Chain, Draws
from pgm.lean import LeanMLP, LeanRecurrent, lean, stack
from pgm.nets import Recurrent, mlp
from pgm.ops import NUMPY

pytestmark = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba is not installed: the mirrors run on numpy")


def _both(f):
    """``f()`` with the kernels, then with numpy."""
    assert kernels.enabled
    fast = f()
    with kernels.disabled():
        assert not kernels.enabled
        slow = f()
    assert kernels.enabled
    return fast, slow


def test_tanh_and_elu_of_the_kernels_hold_at_the_extremes():
    torch.manual_seed(0)
    net = mlp([3, 8, 4])
    m = LeanMLP(net)
    x = np.array([[-800.0, 0.0, 800.0], [1e-9, -1e-9, 30.0]])
    fast, slow = _both(lambda: m(x))
    assert np.all(np.isfinite(fast))
    np.testing.assert_allclose(fast, slow, rtol=1e-5, atol=1e-4)
    rec = LeanRecurrent(Recurrent(3, 5, "gru"))
    h = np.zeros((2, 5))
    fast, slow = _both(lambda: rec.step(x, h))
    assert np.all(np.isfinite(fast)) and np.all(np.abs(fast) <= 1.0)
    np.testing.assert_allclose(fast, slow, atol=1e-6)


@pytest.mark.parametrize("cell", ["gru", "lstm"])
def test_cells_and_mlps_match_numpy_and_torch_stacked_or_not(cell):
    torch.manual_seed(1)
    nets = [mlp([6, 16, 16, 4]) for _ in range(3)]
    cells = [Recurrent(6, 12, cell) for _ in range(3)]
    rng = np.random.default_rng(0)
    x = rng.standard_normal((3 * 2, 6))          # member-major: 2 rows per member
    one = LeanMLP(nets[0])
    fast, slow = _both(lambda: one(x[:2]))
    np.testing.assert_allclose(fast, slow, atol=1e-5)
    np.testing.assert_allclose(fast, nets[0](torch.as_tensor(x[:2], dtype=torch.float32)).detach().numpy(), atol=1e-5)
    many = LeanMLP.__new__(LeanMLP)
    many.layers = [(np.stack([LeanMLP(n).layers[i][0] for n in nets]), np.stack([LeanMLP(n).layers[i][1] for n in nets])[:, None],
                    one.layers[i][2]) for i in range(len(one.layers))]
    fast, slow = _both(lambda: many(x))
    np.testing.assert_allclose(fast, slow, atol=1e-5)
    for k in range(3):      # row block k went through member k
        np.testing.assert_allclose(fast[2 * k:2 * k + 2], LeanMLP(nets[k])(x[2 * k:2 * k + 2]), atol=1e-5)
    lc = [LeanRecurrent(c) for c in cells]
    st = lc[0].zero_state(2)
    for t in range(20):      # a recurrence: the differences must not grow
        st_fast = lc[0].step(x[:2] * np.sin(t), st)
        with kernels.disabled():
            st_slow = lc[0].step(x[:2] * np.sin(t), st)
        for a, b in zip(st_fast if cell == "lstm" else [st_fast], st_slow if cell == "lstm" else [st_slow]):
            np.testing.assert_allclose(a, b, atol=1e-6)
        st = st_fast
    torch_state = cells[0].rnn(torch.as_tensor(x[:2, None], dtype=torch.float32))[1]
    h_torch = (torch_state[0] if cell == "lstm" else torch_state)[0].detach().numpy()
    h = lc[0].step(x[:2], lc[0].zero_state(2))
    np.testing.assert_allclose(h[0] if cell == "lstm" else h, h_torch, atol=1e-5)


def test_a_stacked_chain_rollout_is_the_same_with_and_without_kernels():
    v = Variant(window=5)
    v = dataclasses.replace(v, model=dataclasses.replace(v.model, z_dim=3, d_dim=3, hidden=16, rnn_hidden=12))
    chains = []
    for seed in range(2):
        torch.manual_seed(seed)
        m = build_models(v, 9, 7)
        chains.append([lean(x) for x in (m.human, m.dynamics, m.robot, m.embodiment)])
    chain = Chain(*(stack([c[i] for c in chains]) for i in range(4)), stage4_input="dynamics", relative=False,
                  ops=NUMPY)
    rng = np.random.default_rng(2)
    xh, xr = rng.standard_normal((2, 30, 9)), rng.standard_normal((2, 30, 7))

    def run():
        state, _ = chain.observe(chain.initial_state(2), xh, xr)
        ph, pr, _ = chain.rollout(state, 25, stride=1)
        return np.concatenate([ph, pr], -1), chain.robot_window(state, Draws(NUMPY, "mean"))

    (a, wa), (b, wb) = _both(run)
    np.testing.assert_allclose(a, b, atol=1e-5)
    np.testing.assert_allclose(wa, wb, atol=1e-5)


@pytest.mark.parametrize("inp", ["dynamics", "human_raw", "none", "dynamics_pose"])
@pytest.mark.parametrize("origin,clock_s", [("absolute", 0.0), ("previous_frame", 0.0), ("absolute", 0.5)])
def test_the_fused_loop_step_is_consume_then_the_mean_window(inp, origin, clock_s):
    """The one-call step equals consume + the mean window, an interaction clock (ticking, and not
    on priming frames) included."""
    from pgm.clock import clock_taus

    v = Variant(window=5)
    v = dataclasses.replace(v, model=dataclasses.replace(v.model, z_dim=3, d_dim=3, hidden=16, rnn_hidden=12,
                                                         stage4_input=inp, window_origin=origin,
                                                         stage4_clock_s=clock_s))
    torch.manual_seed(3)
    m = build_models(v, 9, 7)
    chain = Chain(*(lean(x) for x in (m.human, m.dynamics, m.robot, m.embodiment)), stage4_input=inp,
                  relative=origin == "previous_frame", ops=NUMPY, clock=clock_taus(clock_s, v.rate_hz))
    from pgm.lean import fused_step

    assert fused_step(chain) is not None          # the compiled step is the one under test
    rng = np.random.default_rng(5)
    state = chain.initial_state(1)
    fused_state = state
    for t in range(40):
        xh, xr = rng.standard_normal((1, 9)), rng.standard_normal((1, 7))
        hold = t % 7 == 3                      # a missing human frame now and then
        tick = t >= 3                          # the first three: priming frames
        fused_state, fused_win = chain.consume_window(fused_state, fused_state.last_human if hold else xh, xr,
                                                      hold_human=hold, tick=tick)
        with kernels.disabled():
            state, win = chain.consume_window(state, state.last_human if hold else xh, xr, hold_human=hold,
                                              tick=tick)
        np.testing.assert_allclose(fused_win, win, atol=1e-5)
        np.testing.assert_allclose(fused_state.human, state.human, atol=1e-5)
        np.testing.assert_allclose(fused_state.robot, state.robot, atol=1e-5)
        np.testing.assert_allclose(fused_state.last_human, state.last_human)
        if clock_s:
            assert float(fused_state.clock[0, 0]) == float(state.clock[0, 0]) == max(0, t - 2)
    assert chain._fused is not None and fused_win.shape == (1, 5, 7)
    lstm = dataclasses.replace(v, model=dataclasses.replace(v.model, cell="lstm"))
    ml = build_models(lstm, 9, 7)
    other = Chain(*(lean(x) for x in (ml.human, ml.dynamics, ml.robot, ml.embodiment)), stage4_input=inp,
                  relative=False, ops=NUMPY, clock=chain.clock)
    other.consume_window(other.initial_state(1), xh, xr)          # LSTM chains take the two calls
    assert other._fused is None


def test_vectorised_transcendentals_are_within_float32_rounding():
    """The kernels' ``tanh`` (rational) and ELU's ``exp(v) - 1`` (Taylor series, squared) against libm's."""
    if not kernels.AVAILABLE:
        pytest.skip("numba is not importable: the kernels are off")
    x = np.linspace(-30.0, 30.0, 400_001).astype(np.float32)
    assert np.abs(kernels.tanh_array(x).astype(np.float64) - np.tanh(x.astype(np.float64))).max() <= 3e-7
    assert np.abs(kernels.tanh_array(np.array([100.0, -100.0, 7.9, -7.9], np.float32))).max() <= 1.0  # gates bounded
    neg = np.concatenate([np.linspace(-50.0, 0.0, 100_001), -np.logspace(-12, 0, 1000)])
    got = np.array([kernels._expm1_neg(v) for v in neg[::97]])
    np.testing.assert_allclose(got, np.expm1(neg[::97]), rtol=1e-9, atol=1e-14)   # near 0: exp(v) - 1 cancels to ~1e-15


def test_split_rows_and_run_split_cover_every_row_in_order():
    from pgm.kernels import run_split, split_rows

    for B, threads, min_rows in [(32, 2, 4), (9, 3, 4), (3, 4, 4), (100, 7, 8), (1, 1, 1)]:
        parts = split_rows(B, threads, min_rows=min_rows)
        assert parts[0][0] == 0 and parts[-1][1] == B
        assert all(a[1] == b[0] for a, b in zip(parts[:-1], parts[1:]))      # contiguous, no gap, no overlap
        assert len(parts) == max(1, min(threads, B // min_rows))
        assert all(hi - lo >= min(min_rows, B) for lo, hi in parts)
        assert run_split(lambda lo, hi: list(range(lo, hi)), parts) == [list(range(lo, hi)) for lo, hi in parts]


def test_one_blas_thread_limits_and_restores():
    from threadpoolctl import threadpool_info

    from pgm.kernels import one_blas_thread

    def blas():
        return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]

    before = blas()
    with one_blas_thread():
        assert all(n == 1 for n in blas())
    assert blas() == before
