"""The interaction clock (``model.stage4_clock_s``): one clock in training and in the chain.

Training computes the clock's features of every frame up front (``human_input``); the chain
counts the frames it consumes. These tests hold the two to each other: filtering, rollouts,
priming frames that do not tick, the numpy mirrors, and a run that trains and drives the loop.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from inference.staged import build_models, human_input, stage4_input_dim
from inference.variant import Variant, VariantError, variant_from_dict
from pgm.chain import Chain, ChainState
from pgm.clock import CLOCK_FRACTIONS, clock_features, clock_taus
from pgm.lean import lean
from pgm.ops import NUMPY, TORCH


def make(inp="dynamics", clock_s=0.5, rate=20.0):
    v = Variant(window=5, rate_hz=rate)
    v = dataclasses.replace(v, model=dataclasses.replace(
        v.model, stage4_input=inp, z_dim=3, d_dim=3, hidden=16, rnn_hidden=12, stage4_clock_s=clock_s))
    m = build_models(v, 9, 7)
    for mod in (m.human, m.dynamics, m.robot, m.embodiment):
        mod.requires_grad_(False)
    taus = clock_taus(clock_s, rate)
    tc = Chain(m.human, m.dynamics, m.robot, m.embodiment, stage4_input=inp, relative=False, ops=TORCH, clock=taus)
    nc = Chain(*(lean(x) for x in (m.human, m.dynamics, m.robot, m.embodiment)), stage4_input=inp, relative=False,
               ops=NUMPY, clock=taus)
    return v, m, tc, nc


def frames(T=30, seed=1):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(1, T, 9, generator=g), torch.randn(1, T, 7, generator=g)


def test_features_by_hand():
    taus = clock_taus(2.0, 40.0)
    assert taus == tuple(2.0 * f * 40.0 for f in CLOCK_FRACTIONS) == (40.0, 80.0, 160.0)
    f = clock_features(np.array([[0.0], [80.0]]), taus, NUMPY)
    np.testing.assert_allclose(f, [[1, 1, 1], [np.exp(-2), np.exp(-1), np.exp(-0.5)]])
    assert clock_taus(0.0, 40.0) == ()
    with pytest.raises(ValueError, match="stage4_clock_s"):
        clock_taus(-1.0, 40.0)


def test_the_variant_field_declares_the_clock_and_its_inputs():
    v = make()[0]
    assert stage4_input_dim(v, 9) == 3 + len(CLOCK_FRACTIONS)
    assert stage4_input_dim(dataclasses.replace(v, model=dataclasses.replace(v.model, stage4_clock_s=0.0)), 9) == 3
    with pytest.raises(VariantError, match="stage4_clock_s"):
        variant_from_dict({"model": {"stage4_clock_s": -1.0}})


def test_more_clock_features_are_slower_ones():
    """``model.stage4_clock_features = K``: the default three, then each further one twice as slow; stage 4's
    input widens by them and training's features match the chain's."""
    assert clock_taus(1.0, 40.0, 3) == clock_taus(1.0, 40.0) == (20.0, 40.0, 80.0)
    assert clock_taus(1.0, 40.0, 5) == (20.0, 40.0, 80.0, 160.0, 320.0)
    assert clock_taus(0.0, 40.0, 5) == ()
    v = make()[0]
    v5 = dataclasses.replace(v, model=dataclasses.replace(v.model, stage4_clock_features=5))
    assert stage4_input_dim(v5, 9) == 3 + 5
    m = build_models(v5, 9, 7)
    xh, _ = frames()
    u = human_input(v5, m, xh)
    taus = clock_taus(v5.model.stage4_clock_s, v5.rate_hz, 5)
    np.testing.assert_allclose(u[0, :, -5:], clock_features(torch.arange(30.0)[:, None], taus, TORCH), atol=1e-6)
    with pytest.raises(VariantError, match="stage4_clock_features"):
        variant_from_dict({"model": {"stage4_clock_features": 0}})
    with pytest.raises(ValueError, match="stage4_clock_features"):
        clock_taus(1.0, 40.0, 0)


@pytest.mark.parametrize("inp", ["dynamics", "human_raw", "none", "dynamics_pose"])
def test_filtering_matches_the_sequence_pass_with_the_clock(inp):
    """The chain's robot cell reads, at frame t, the clock of the t frames before it -- as the
    Pyro model's sequence pass does with ``human_input``'s clock features."""
    v, m, tc, nc = make(inp)
    xh, xr = frames()
    u = human_input(v, m, xh)
    assert u.shape[-1] == stage4_input_dim(v, 9)
    np.testing.assert_allclose(u[0, :, -3:], clock_features(torch.arange(30.0)[:, None], tc.clock, TORCH), atol=1e-6)
    z_seq, _ = m.embodiment.prior(xr, u)
    st_t, st_n = tc.initial_state(1), nc.initial_state(1)
    for t in range(xh.shape[1]):
        np.testing.assert_allclose(m.embodiment.emit(st_t.robot)[0][0], z_seq[0, t], atol=1e-5)
        np.testing.assert_allclose(nc.embodiment.emit(st_n.robot)[0][0], z_seq[0, t].numpy(), atol=1e-5)
        st_t = tc.consume(st_t, xh[:, t], xr[:, t])
        st_n = nc.consume(st_n, xh[:, t].double().numpy(), xr[:, t].double().numpy())
    assert float(st_t.clock[0, 0]) == float(st_n.clock[0, 0]) == 30.0


def test_the_clock_is_read():
    """The clock is read: the same weights fed a different frame count decode another window."""
    v, m, tc, _ = make()
    xh, xr = frames(10)
    st, _ = tc.observe(tc.initial_state(1), xh, xr)
    late = ChainState(st.human, st.robot, st.last_human, st.last_robot, st.clock + 40.0)
    a = tc.consume(st, xh[:, -1], xr[:, -1])
    b = tc.consume(late, xh[:, -1], xr[:, -1])
    assert not torch.allclose(m.embodiment.emit(a.robot)[0], m.embodiment.emit(b.robot)[0], atol=1e-4)


def test_rollout_ticks_as_the_sequence_pass_over_its_own_predictions():
    v, m, tc, _ = make()
    xh, xr = frames(20)
    state, _ = tc.observe(tc.initial_state(1), xh, xr)
    ph, pr, end = tc.rollout(state, 10, stride=1)
    assert float(end.clock[0, 0]) == 30.0 and float(state.clock[0, 0]) == 20.0
    all_h, all_r = torch.cat([xh, ph], 1), torch.cat([xr, pr], 1)
    z_seq, _ = m.embodiment.prior(all_r, human_input(v, m, all_h))
    for n in range(10):
        np.testing.assert_allclose(pr[:, n], m.robot.decode(z_seq[:, 20 + n])[:, 0], atol=1e-4)


def test_priming_frames_do_not_tick():
    """``human_input(prime=P)`` reads the clock at 0 for the first P frames; the chain that
    consumes P priming frames with ``tick=False`` and then the trial is the same chain."""
    v, m, tc, _ = make()
    xh, xr = frames(25)
    P = 5
    u = human_input(v, m, xh, prime=P)
    np.testing.assert_allclose(u[0, :P + 1, -3:], 1.0)
    np.testing.assert_allclose(u[0, P:, -3:], human_input(v, m, xh[:, P:])[0, :, -3:], atol=1e-6)
    st, _ = tc.observe(tc.initial_state(1), xh[:, :P], xr[:, :P], tick=False)
    assert float(st.clock[0, 0]) == 0.0
    z_seq, _ = m.embodiment.prior(xr, u)
    for t in range(P, 25):
        np.testing.assert_allclose(m.embodiment.emit(st.robot)[0][0], z_seq[0, t], atol=1e-5)
        st = tc.consume(st, xh[:, t], xr[:, t])


def test_states_select_and_concatenate_their_clocks():
    _, _, _, nc = make()
    a, b = nc.initial_state(2), nc.initial_state(1)
    a = ChainState(a.human, a.robot, a.last_human, a.last_robot, np.array([[3.0], [4.0]]))
    both = ChainState.cat(NUMPY, [a, b])
    np.testing.assert_array_equal(both.clock[:, 0], [3, 4, 0])
    np.testing.assert_array_equal(both.select(NUMPY, [1, 1]).clock[:, 0], [4, 4])
    plain = ChainState(b.human, b.robot, b.last_human, b.last_robot)
    with pytest.raises(ValueError, match="clock"):
        ChainState.cat(NUMPY, [b, plain])


def test_a_run_with_the_clock_trains_and_its_predictor_counts_frames(tmp_path):
    """End to end: a smoke run with the clock fits, loads, and its predictor (torch and numpy,
    a stacked two-member ensemble included) starts the clock at 0, does not tick on priming
    frames and ticks on every observed or predicted frame."""
    from pathlib import Path

    from inference.run import train_run
    from inference.trained import load_run
    from inference.variant import load_variant

    configs = Path(__file__).resolve().parents[2] / "configs"
    v = load_variant(configs / "smoke.toml")
    few = dict(steps=3, eval_every=3)
    v = dataclasses.replace(v, members=2, model=dataclasses.replace(v.model, stage4_clock_s=1.0, rollout_prime_frames=3),
                            data=dataclasses.replace(v.data, embedding_finetune_steps=2, dynamics_finetune_steps=2),
                            train=dataclasses.replace(v.train, **few),
                            stages={k: dataclasses.replace(st, **few) for k, st in v.stages.items()})
    train_run(v, tmp_path / "run", hhi="synthetic", hri="synthetic", progress=False)
    run = load_run(tmp_path / "run")
    assert run.variant.model.stage4_clock_s == 1.0
    rec = next(iter(run.training_trials()))
    h, r = rec.streams["human"], rec.streams["robot"]
    for backend in ("numpy", "torch"):
        p = run.predictor(backend=backend)
        p.observe_many(h[:4], r[:4], tick=False)
        assert _clocks(p) == [0.0, 0.0]
        p.observe_many(h[:10], r[:10])
        p.observe(h[10], r[10])
        assert _clocks(p) == [11.0, 11.0]
        out = p.predict(6)
        assert np.all(np.isfinite(out["robot"])) and _clocks(p) == [11.0, 11.0]
        p.advance(4)
        assert _clocks(p) == [15.0, 15.0]
        p.reset()
        assert _clocks(p) == [0.0, 0.0]
    # the closed loop's policy primes without ticking: after three commands the clock reads 3
    from simulation.policies import run_policy

    pol = run_policy(run, prime_frames=5)
    pol.reset()
    for t in range(3):
        pol.select_action({"human": h[t].astype(float), "robot": r[t].astype(float)})
    assert _clocks(pol.method) == [3.0, 3.0]


def _clocks(p) -> list[float]:
    """Every member's clock of an ensemble predictor (stacked or member by member)."""
    if getattr(p, "stacked", None) is not None:
        return [float(c) for c in p.stacked.state.clock[:, 0]]
    return [float(m.state.clock[0, 0]) for m in p.members]
