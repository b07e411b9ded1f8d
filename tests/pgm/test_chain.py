"""The one generative core: the chain on torch and on numpy, against the Pyro models' sequence pass.

The grid of the issue: {GRU, LSTM} x {dynamics, human_raw, none} x {absolute, previous_frame}
x {mean, sampled with injected draws} x multi-step rollouts (stride 1 and the window).
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from scipy import stats

from inference.staged import build_models, human_input
from inference.variant import Variant
from pgm.chain import Chain, Draws
from pgm.lean import lean
from pgm.ops import NUMPY, TORCH, standard_noise

GRID = [(cell, inp, origin) for cell in ("gru", "lstm") for inp in ("dynamics", "human_raw", "none", "dynamics_pose")
        for origin in ("absolute", "previous_frame")]


def make(cell="gru", inp="dynamics", origin="absolute", likelihood="normal", seed=0):
    v = Variant(window=5)
    v = dataclasses.replace(v, seed=seed, model=dataclasses.replace(
        v.model, cell=cell, stage4_input=inp, window_origin=origin, z_dim=3, d_dim=3, hidden=16, rnn_hidden=12,
        likelihood=likelihood))
    m = build_models(v, 9, 7)
    for mod in (m.human, m.dynamics, m.robot, m.embodiment):
        mod.requires_grad_(False)
    rel = origin == "previous_frame"
    tc = Chain(m.human, m.dynamics, m.robot, m.embodiment, stage4_input=inp, relative=rel, ops=TORCH)
    nc = Chain(*(lean(x) for x in (m.human, m.dynamics, m.robot, m.embodiment)), stage4_input=inp, relative=rel,
               ops=NUMPY)
    return v, m, tc, nc


def frames(T=30, seed=1):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(1, T, 9, generator=g), torch.randn(1, T, 7, generator=g)


@pytest.mark.parametrize("cell,inp,origin", GRID)
def test_filtering_matches_the_sequence_pass_of_the_pyro_models(cell, inp, origin):
    v, m, tc, _ = make(cell, inp, origin)
    xh, xr = frames()
    state = tc.initial_state(1)
    d_seq, _ = m.dynamics.dynamics(xh)
    z_seq, _ = m.embodiment.prior(xr, human_input(v, m, xh))
    for t in range(xh.shape[1]):
        np.testing.assert_allclose(m.dynamics.emit(state.human)[0][0], d_seq[0, t], atol=1e-5)
        np.testing.assert_allclose(m.embodiment.emit(state.robot)[0][0], z_seq[0, t], atol=1e-5)
        state = tc.consume(state, xh[:, t], xr[:, t])


@pytest.mark.parametrize("cell,inp,origin", GRID)
@pytest.mark.parametrize("stride,robot_stride", [(1, None), (5, None), (5, 1), (2, 3)])
def test_rollout_is_the_sequence_pass_over_its_own_predictions(cell, inp, origin, stride, robot_stride):
    """A rollout's robot windows are what the Pyro model's sequence pass decodes when its
    input is the observed frames followed by the rollout's own (mean) predictions; the
    human's future does not depend on how often the robot's windows are decoded."""
    v, m, tc, _ = make(cell, inp, origin)
    xh, xr = frames(20)
    state, _ = tc.observe(tc.initial_state(1), xh, xr)
    ph, pr, _ = tc.rollout(state, 12, stride=stride, robot_stride=robot_stride)
    if robot_stride is not None:
        np.testing.assert_allclose(ph, tc.rollout(state, 12, stride=stride)[0], atol=1e-6)
    stride = robot_stride or stride
    hold = inp not in ("dynamics", "dynamics_pose")
    all_h = torch.cat([xh, ph], 1)
    all_r = torch.cat([xr, pr], 1)
    z_seq, _ = m.embodiment.prior(all_r, human_input(v, m, all_h))
    for n in range(0, 12, stride):
        t = 20 + n
        win = m.robot.decode(z_seq[:, t])
        if origin == "previous_frame":
            win = win + all_r[:, t - 1, None]
        k = min(stride, 12 - n)
        np.testing.assert_allclose(pr[:, n:n + k], win[:, :k], atol=1e-4)
    if hold:   # Raw HR / Raw R hold the last observed human pose
        np.testing.assert_allclose(ph, xh[:, -1:].expand(-1, 12, -1))


@pytest.mark.parametrize("cell,inp,origin", GRID)
@pytest.mark.parametrize("mode", ["mean", "paths", "sample"])
def test_numpy_mirror_equals_torch_over_multistep_rollouts(cell, inp, origin, mode):
    v, m, tc, nc = make(cell, inp, origin)
    xh, xr = frames(25)
    st_t, _ = tc.observe(tc.initial_state(1), xh, xr)
    st_n, _ = nc.observe(nc.initial_state(1), xh.double().numpy(), xr.double().numpy())
    B = 4
    st_t, st_n = st_t.select(TORCH, [0] * B), st_n.select(NUMPY, [0] * B)
    dt, dn = Draws(TORCH, mode if mode != "sample" else "paths"), Draws(NUMPY, mode if mode != "sample" else "paths")
    if mode != "mean":   # inject the same draws into both libraries
        rng = np.random.default_rng(3)
        for kind, dim in (("d", 3), ("z", 3), ("zr", 3)):
            e = rng.standard_normal((B, dim))
            dt.fixed[kind], dn.fixed[kind] = torch.as_tensor(e, dtype=torch.float32), e
    for stride in (1, 5):
        ht, rt, _ = tc.rollout(st_t, 17, draws=dt, stride=stride)
        hn, rn, _ = nc.rollout(st_n, 17, draws=dn, stride=stride)
        np.testing.assert_allclose(rn, rt.numpy(), atol=2e-4)
        np.testing.assert_allclose(hn, ht.numpy(), atol=2e-4)
    if mode != "mean":
        _, r_mean, _ = tc.rollout(st_t, 17)
        assert not torch.allclose(rt, r_mean)


def test_paths_keep_their_draws_and_samples_redraw():
    _, m, tc, _ = make()
    xh, xr = frames(10)
    st, _ = tc.observe(tc.initial_state(1), xh, xr)
    st = st.select(TORCH, [0, 0, 0])
    paths = Draws(TORCH, "paths", torch.Generator().manual_seed(0))
    a = tc.robot_window(st, paths)
    b = tc.robot_window(st, paths)
    torch.testing.assert_close(a, b)                # the same path: the same draw
    fresh = Draws(TORCH, "sample", torch.Generator().manual_seed(0))
    assert not torch.allclose(tc.robot_window(st, fresh), tc.robot_window(st, fresh))
    assert not torch.allclose(a[0], a[1])           # different paths differ


@pytest.mark.parametrize("likelihood,dist", [("normal", stats.norm), ("laplace", stats.laplace),
                                             ("student_t", stats.t(4))])
def test_observation_noise_follows_the_declared_likelihood(likelihood, dist):
    """The predictive adds the decoder's own noise (the old generator added Gaussian noise
    whatever the likelihood said)."""
    _, m, tc, nc = make(likelihood=likelihood)
    xh, xr = frames(10)
    for chain, gen, ops in ((tc, torch.Generator().manual_seed(1), TORCH), (nc, np.random.default_rng(1), NUMPY)):
        st, _ = chain.observe(chain.initial_state(1), *((xh, xr) if ops is TORCH else
                                                         (xh.double().numpy(), xr.double().numpy())))
        st = st.select(ops, [0] * 400)
        _, mean, _ = chain.rollout(st, 5)
        _, noisy, _ = chain.rollout(st, 5, obs_noise=True, gen=gen)
        sigma = ops.to_numpy(chain.robot.obs_scale())
        resid = (ops.to_numpy(noisy) - ops.to_numpy(mean)) / sigma
        assert stats.kstest(resid.reshape(-1), dist.cdf).pvalue > 1e-3, likelihood
        if likelihood != "normal":   # and it is distinguishable from Gaussian noise
            assert stats.kstest(resid.reshape(-1), stats.norm.cdf).pvalue < 1e-3


def test_standard_noise_is_standard():
    z = standard_noise(NUMPY, "laplace", (20000,), np.random.default_rng(0))
    assert abs(np.median(np.abs(z)) - np.log(2)) < 0.03
    with pytest.raises(ValueError, match="likelihood"):
        standard_noise(NUMPY, "poisson", (3,))


def test_bad_options_and_anchor_order():
    _, _, tc, _ = make()
    st = tc.initial_state(1)
    with pytest.raises(ValueError, match="stride"):
        tc.rollout(st, 5, stride=99)
    with pytest.raises(ValueError, match="mode"):
        Draws(TORCH, "median")
    xh, xr = frames(12)
    _, kept = tc.observe(st, xh, xr, keep=[8, 3, 8])     # the caller's order, repeats allowed
    ref3, _ = tc.observe(st, xh[:, :3], xr[:, :3])
    ref8, _ = tc.observe(st, xh[:, :8], xr[:, :8])
    torch.testing.assert_close(kept[1].robot, ref3.robot)
    torch.testing.assert_close(kept[0].robot, ref8.robot)
    torch.testing.assert_close(kept[2].robot, ref8.robot)
    with pytest.raises(ValueError, match="keep"):
        tc.observe(st, xh, xr, keep=[13])


def test_human_windows_can_be_relative_while_the_robots_stay_absolute():
    """``human_relative`` (``model.human_window_origin``): the human's decoded window is a
    displacement from their last frame, the robot's window is unchanged."""
    v, m, _, _ = make("gru", "dynamics", "absolute")
    xh, xr = frames()
    both_abs = Chain(m.human, m.dynamics, m.robot, m.embodiment, stage4_input="dynamics", relative=False, ops=TORCH)
    human_rel = Chain(m.human, m.dynamics, m.robot, m.embodiment, stage4_input="dynamics", relative=False,
                      human_relative=True, ops=TORCH)
    state = both_abs.initial_state(1)
    for t in range(12):
        state = both_abs.consume(state, xh[:, t], xr[:, t])
    mean = Draws(TORCH, "mean")
    a, b = both_abs.human_window(state, mean), human_rel.human_window(state, mean)
    torch.testing.assert_close(b - a, state.last_human[:, None].expand_as(a))
    assert torch.allclose(state.last_human, xh[:, 11])
    torch.testing.assert_close(both_abs.robot_window(state, mean), human_rel.robot_window(state, mean))


@pytest.mark.parametrize("origin", ["absolute", "previous_frame"])
@pytest.mark.parametrize("backend", ["torch", "numpy"])
def test_window_paths_from_one_state_are_the_repeated_state_s_windows(origin, backend):
    """``robot_window_paths`` (``p(z^r | h^r)`` once, S draws) is ``robot_window`` of the state
    repeated S times with the same draws; with mean draws every path is the mean window."""
    _, _, tc, nc = make(origin=origin)
    chain, ops = (tc, TORCH) if backend == "torch" else (nc, NUMPY)
    xh, xr = frames(15)
    if backend == "numpy":
        xh, xr = xh.numpy().astype(np.float64), xr.numpy().astype(np.float64)
    state, _ = chain.observe(chain.initial_state(1), xh, xr)
    gen = (lambda: torch.Generator().manual_seed(4)) if backend == "torch" else (lambda: np.random.default_rng(4))
    many = state.select(ops, np.zeros(6, dtype=np.int64))
    a = chain.robot_window_paths(state, Draws(ops, "paths", gen()), 6)
    b = chain.robot_window(many, Draws(ops, "paths", gen()))
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-6)
    assert np.asarray(a).shape == (6, 5, 7) and not np.allclose(np.asarray(a)[0], np.asarray(a)[1])
    mean = chain.robot_window_paths(state, Draws(ops, "mean"), 3)
    np.testing.assert_allclose(np.asarray(mean), np.repeat(np.asarray(chain.robot_window(state, Draws(ops, "mean"))), 3, 0),
                               atol=1e-6)
    with pytest.raises(ValueError, match="batch 1"):
        chain.robot_window_paths(many, Draws(ops, "mean"), 2)
