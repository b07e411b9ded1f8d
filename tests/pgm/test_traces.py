"""Pyro traces of each model: sample sites, the jsd factor, shapes, pyro.module registration."""
import pyro
import pytest
import torch
from pyro import poutine

from pgm import EmbodimentMapping, MotionEmbedding, TaskDynamics

B, T, Z, D_ = 5, 20, 3, 4


def _seq_batch(two=True):
    g = torch.Generator().manual_seed(0)
    b = {"x1": torch.randn(B, T, 9, generator=g), "q1_loc": torch.randn(B, T, Z, generator=g),
         "q1_scale": torch.rand(B, T, Z, generator=g) + 0.1, "mask": torch.ones(B, T, dtype=torch.bool)}
    if two:
        b.update(x2=torch.randn(B, T, 9, generator=g), q2_loc=torch.randn(B, T, Z, generator=g),
                 q2_scale=torch.rand(B, T, Z, generator=g) + 0.1)
    b["mask"][0, -5:] = False
    return b


def test_embedding_trace_and_registration():
    pyro.clear_param_store()
    m = MotionEmbedding(window=6, channels=9, z_dim=Z, hidden=8)
    x = torch.randn(40, 6, 9)
    tr = poutine.trace(m.model).get_trace(x, batch_size=10)
    assert tr.nodes["z"]["value"].shape == (10, Z)
    assert tr.nodes["x"]["is_observed"] and tr.nodes["x"]["value"].shape == (10, 6, 9)
    assert tr.nodes["x"]["fn"].event_shape == (6, 9)
    gtr = poutine.trace(m.guide).get_trace(x, batch_size=10)
    assert gtr.nodes["z"]["fn"].event_shape == (Z,)
    assert any(k.startswith("embedding$$$encoder_body") for k in pyro.get_param_store().keys())


@pytest.mark.parametrize("direction,expected", [("pq", {"d_1", "d_2", "kl_1", "kl_2", "jsd"}),
                                                ("qp", {"d_1", "d_2", "z_1", "z_2", "jsd"})])
def test_dynamics_trace_has_jsd_factor(direction, expected):
    pyro.clear_param_store()
    m = TaskDynamics(channels=9, z_dim=Z, d_dim=D_, rnn_hidden=8, hidden=8, kl_direction=direction)
    args, kwargs = m.svi_inputs(_seq_batch(), torch.tensor([0, 2, 4]))
    tr = poutine.trace(m.model).get_trace(*args, **kwargs)
    names = {n for n, s in tr.nodes.items() if s["type"] == "sample" and n not in ("trials", "time")}
    assert names == expected
    assert tr.nodes["d_1"]["value"].shape == (3, T, D_)
    assert tr.nodes["jsd"]["fn"].batch_shape == (3, T)
    tr.compute_log_prob()
    # the factor is -weight * (Monte-Carlo JSD); single estimates may dip below 0, their mean not
    assert tr.nodes["jsd"]["log_prob"].mean() < 0
    assert any(k.startswith("task_dynamics$$$rnn") for k in pyro.get_param_store().keys())


def test_model_and_guide_share_one_recurrent_pass():
    """The guide's p(d | h) is the model's own (its KL term is zero), computed once per step."""
    m = TaskDynamics(channels=9, z_dim=Z, d_dim=D_, rnn_hidden=8, hidden=8)
    calls = []
    original = m.dynamics
    m.dynamics = lambda x, at=None: (calls.append(x.shape), original(x, at))[1]
    args, kwargs = m.svi_inputs(_seq_batch(), torch.tensor([1, 3]))
    assert len(calls) == 1 and calls[0][0] == 4          # both humans of 2 trials in one pass
    g = poutine.trace(m.guide).get_trace(*args, **kwargs)
    tr = poutine.trace(poutine.replay(m.model, trace=g)).get_trace(*args, **kwargs)
    assert len(calls) == 1
    for s in (1, 2):
        assert torch.equal(g.nodes[f"d_{s}"]["fn"].base_dist.base_dist.loc, tr.nodes[f"d_{s}"]["fn"].base_dist.base_dist.loc)
    # the subsample scales the likelihood by all trials / trials of this step
    assert tr.nodes["jsd"]["scale"] == 5 / 2
    # called without a precomputed pass, model and guide compute it themselves
    plain = poutine.trace(m.model).get_trace(_seq_batch())
    assert plain.nodes["d_1"]["value"].shape == (B, T, D_)


def test_single_human_dynamics_has_no_jsd():
    m = TaskDynamics(channels=9, z_dim=Z, d_dim=D_, rnn_hidden=8, hidden=8)
    tr = poutine.trace(m.model).get_trace(_seq_batch(two=False))
    assert "jsd" not in tr.nodes and "d_1" in tr.nodes and "d_2" not in tr.nodes


@pytest.mark.parametrize("direction,site", [("pq", "kl_r"), ("qp", "z_r")])
def test_embodiment_trace(direction, site):
    m = EmbodimentMapping(robot_channels=7, input_dim=D_, z_dim=Z, rnn_hidden=8, hidden=8, kl_direction=direction)
    b = {"xr": torch.randn(B, T, 7), "u": torch.randn(B, T, D_), "qr_loc": torch.randn(B, T, Z),
         "qr_scale": torch.ones(B, T, Z), "mask": torch.ones(B, T, dtype=torch.bool)}
    tr = poutine.trace(m.model).get_trace(b)
    assert site in tr.nodes and tr.nodes[site]["fn"].batch_shape == (B, T)
    with pytest.raises(AssertionError):
        m.prior(b["xr"], torch.randn(B, T, D_ + 1))


@pytest.mark.parametrize("latent", ["mean", "sample"])
@pytest.mark.parametrize("relative", [False, True])
def test_free_running_program(latent, relative):
    """The robot chain generates its own past; every decoded window is scored against the recorded one."""
    emb = MotionEmbedding(window=4, channels=7, z_dim=Z, hidden=8)
    emb.requires_grad_(False)
    m = EmbodimentMapping(robot_channels=7, input_dim=D_, z_dim=Z, rnn_hidden=8, hidden=8)
    xr = torch.randn(B, T, 7)
    target = torch.randn(B, T, 4, 7)
    tmask = torch.ones(B, T, 4, dtype=torch.bool)
    tmask[0, -3:] = False
    b = {"xr": xr, "u": torch.randn(B, T, D_), "target": target, "target_mask": tmask,
         "mask": torch.ones(B, T, dtype=torch.bool)}
    kw = dict(decoder=emb, relative=relative, latent=latent)
    g = poutine.trace(m.free_running_guide).get_trace(b, **kw)
    tr = poutine.trace(poutine.replay(m.free_running_model, trace=g)).get_trace(b, **kw)
    assert tr.nodes["x_r"]["is_observed"] and tr.nodes["x_r"]["fn"].event_shape == (4, 7)
    assert tr.nodes["x_r"]["fn"].batch_shape == (B, T - 1)
    assert ("eps_r" in tr.nodes) == (latent == "sample") and ("eps_r" in g.nodes) == (latent == "sample")
    # the windows are the closed loop's: the state consumed the start pose, then its own first frames
    if latent == "mean":
        wins = m.free_run(xr[:, 0], b["u"], emb, relative=relative)
        state = m.step(m.initial_state(B), xr[:, 0], b["u"][:, 0])
        last = xr[:, 0]
        for t in range(3):
            w = m.next_window(state, emb, last, relative=relative)
            assert torch.allclose(w, wins[:, t], atol=1e-6)
            last = w[:, 0]
            state = m.step(state, last, b["u"][:, t + 1])
    # the recorded robot past is never read after the first frame: changing it changes nothing
    b2 = dict(b, xr=torch.cat([xr[:, :1], torch.randn(B, T - 1, 7)], 1))
    tr2 = poutine.trace(poutine.replay(m.free_running_model, trace=g)).get_trace(b2, **kw)
    tr.compute_log_prob()
    tr2.compute_log_prob()
    assert torch.equal(tr.nodes["x_r"]["log_prob"], tr2.nodes["x_r"]["log_prob"])
    # masked frames do not count
    b3 = dict(b, target=target.clone())
    b3["target"][0, -3:] += 100.0
    tr3 = poutine.trace(poutine.replay(m.free_running_model, trace=g)).get_trace(b3, **kw)
    tr3.compute_log_prob()
    assert torch.allclose(tr.nodes["x_r"]["log_prob_sum"], tr3.nodes["x_r"]["log_prob_sum"])


def test_primed_free_run_consumes_the_start_pose_first():
    """``prime (B, P, U)``: the state consumes the start pose P times with those inputs, then
    with ``u_0``, before the rollout -- the primed closed loop; the program passes ``u_prime``."""
    torch.manual_seed(0)
    P = 3
    emb = MotionEmbedding(window=4, channels=7, z_dim=Z, hidden=8)
    emb.requires_grad_(False)
    m = EmbodimentMapping(robot_channels=7, input_dim=D_, z_dim=Z, rnn_hidden=8, hidden=8)
    xr, u, prime = torch.randn(B, T, 7), torch.randn(B, T, D_), torch.randn(B, P, D_)
    wins = m.free_run(xr[:, 0], u, emb, relative=False, prime=prime)
    state = m.initial_state(B)
    for p in range(P):
        state = m.step(state, xr[:, 0], prime[:, p])
    state, last = m.step(state, xr[:, 0], u[:, 0]), xr[:, 0]
    for t in range(3):
        w = m.next_window(state, emb, last, relative=False)
        assert torch.allclose(w, wins[:, t], atol=1e-6)
        last = w[:, 0]
        state = m.step(state, last, u[:, t + 1])
    assert not torch.allclose(wins, m.free_run(xr[:, 0], u, emb, relative=False))
    b = {"xr": xr, "u": u, "target": torch.randn(B, T, 4, 7), "target_mask": torch.ones(B, T, 4, dtype=torch.bool),
         "mask": torch.ones(B, T, dtype=torch.bool)}
    kw = dict(decoder=emb, relative=False, latent="mean")
    tr = poutine.trace(m.free_running_model).get_trace(dict(b, u_prime=prime), **kw)
    tr.compute_log_prob()
    by_hand = emb.obs_dist(wins).to_event(2).log_prob(b["target"][:, 1:]).sum()
    assert torch.allclose(tr.nodes["x_r"]["log_prob_sum"], by_hand, rtol=1e-5)


@pytest.mark.parametrize("relative", [False, True])
def test_free_running_with_a_stride_is_the_chunk_execution(relative):
    """With ``stride = k`` a window is decoded every k frames and its first k frames are fed
    back (the closed loop's chunk execution); each scored window counts k times."""
    k = 3
    emb = MotionEmbedding(window=4, channels=7, z_dim=Z, hidden=8)
    emb.requires_grad_(False)
    m = EmbodimentMapping(robot_channels=7, input_dim=D_, z_dim=Z, rnn_hidden=8, hidden=8)
    xr, u = torch.randn(B, T, 7), torch.randn(B, T, D_)
    b = {"xr": xr, "u": u, "target": torch.randn(B, T, 4, 7), "target_mask": torch.ones(B, T, 4, dtype=torch.bool),
         "mask": torch.ones(B, T, dtype=torch.bool)}
    wins = m.free_run(xr[:, 0], u, emb, relative=relative, stride=k)
    n = -(-(T - 1) // k)
    assert wins.shape == (B, n, 4, 7)
    state, last, t = m.step(m.initial_state(B), xr[:, 0], u[:, 0]), xr[:, 0], 0
    for i in range(n):
        w = m.next_window(state, emb, last, relative=relative)
        assert torch.allclose(w, wins[:, i], atol=1e-6)
        for j in range(min(k, T - 1 - t)):
            last = w[:, j]
            if t + 1 < T - 1:
                state = m.step(state, last, u[:, t + 1])
            t += 1
    kw = dict(decoder=emb, relative=relative, latent="mean", stride=k)
    tr = poutine.trace(m.free_running_model).get_trace(b, **kw)
    tr.compute_log_prob()
    assert tr.nodes["x_r"]["fn"].batch_shape == (B, n)
    at = torch.arange(n) * k + 1
    by_hand = emb.obs_dist(wins).to_event(2).log_prob(b["target"][:, at]).sum() * k
    assert torch.allclose(tr.nodes["x_r"]["log_prob_sum"], by_hand, rtol=1e-5)
    with pytest.raises(ValueError, match="stride"):
        m.free_run(xr[:, 0], u, emb, relative=relative, stride=5)


def test_causality_of_the_recurrent_prior():
    """h_t depends only on x_{<t}: changing frame t leaves p(d_t | h_t) unchanged."""
    m = TaskDynamics(channels=9, z_dim=Z, d_dim=D_, rnn_hidden=8, hidden=8)
    x = torch.randn(1, T, 9)
    loc1, _ = m.dynamics(x)
    x2 = x.clone()
    x2[0, 10] += 5.0
    loc2, _ = m.dynamics(x2)
    assert torch.equal(loc1[0, :11], loc2[0, :11])
    assert not torch.allclose(loc1[0, 11], loc2[0, 11])


def test_bad_options():
    with pytest.raises(ValueError, match="kl_direction"):
        TaskDynamics(channels=9, z_dim=Z, d_dim=D_, kl_direction="both")
    with pytest.raises(ValueError, match="likelihood"):
        MotionEmbedding(window=4, channels=9, z_dim=Z, likelihood="poisson")


def test_mixed_sources_score_no_jsd_or_partner_kl_for_single_humans_and_weight_them():
    """dynamics_data = "both": pairs and single humans in one batch; a single human's copy in
    x2 is never scored, and its own terms carry the declared weight."""
    from inference.staged import mixed_sources

    pyro.clear_param_store()
    m = TaskDynamics(channels=9, z_dim=Z, d_dim=D_, rnn_hidden=8, hidden=8)
    pairs, singles = _seq_batch(), _seq_batch(two=False)
    batch = mixed_sources(pairs, singles, 0.25)
    nb_p, nb_s = pairs["mask"].shape[0], singles["mask"].shape[0]
    assert batch["pair"].tolist() == [True] * nb_p + [False] * nb_s
    assert torch.equal(batch["x2"][nb_p:], batch["x1"][nb_p:])
    # the singles' copies are not run through the recurrence again, and the pass is the same
    calls = []
    original = m.dynamics
    m.dynamics = lambda x, at=None: (calls.append(x.shape[0]), original(x, at))[1]
    fast = m.recurrent_pass(batch)
    full = m.recurrent_pass({k: v for k, v in batch.items() if k not in ("pair", "weight")})
    m.dynamics = original
    assert calls == [2 * nb_p + nb_s, 2 * (nb_p + nb_s)]
    for s in (1, 2):
        assert torch.allclose(fast[s][0], full[s][0]) and torch.allclose(fast[s][1], full[s][1])
    pyro.set_rng_seed(0)
    tr = poutine.trace(m.model).get_trace(batch)
    tr.compute_log_prob()
    jsd, kl1, kl2 = (tr.nodes[k]["log_prob"] for k in ("jsd", "kl_1", "kl_2"))
    assert bool((jsd[nb_p:] == 0).all()) and bool((kl2[nb_p:] == 0).all())
    assert bool((kl1[nb_p:] != 0).any()) and bool((jsd[:nb_p] != 0).any())
    # the same batch unweighted, the same draws: the singles' KL is 4x the weighted one, the pairs' equal
    pyro.set_rng_seed(0)
    unw = poutine.trace(m.model).get_trace(mixed_sources(pairs, singles, 1.0))
    unw.compute_log_prob()
    assert torch.allclose(kl1[nb_p:], 0.25 * unw.nodes["kl_1"]["log_prob"][nb_p:], atol=1e-5)
    assert torch.allclose(kl1[:nb_p], unw.nodes["kl_1"]["log_prob"][:nb_p], atol=1e-5)


@pytest.mark.parametrize("stride,latent,cell", [(1, "mean", "gru"), (2, "sample", "gru"), (1, "mean", "lstm")])
def test_segmented_free_run_has_the_whole_rollouts_windows_and_a_truncated_gradient(stride, latent, cell):
    """``segment = K``: the same windows as the whole rollout, with gradients that stop at
    the segment boundaries (checked against a rollout detached there by hand)."""
    torch.manual_seed(0)
    T_ = 23
    emb = MotionEmbedding(window=4, channels=7, z_dim=Z, hidden=8)
    emb.requires_grad_(False)
    m = EmbodimentMapping(robot_channels=7, input_dim=D_, z_dim=Z, rnn_hidden=8, hidden=8, cell=cell)
    xr0, u = torch.randn(B, 7), torch.randn(B, T_, D_)
    n = -(-(T_ - 1) // stride)
    eps = torch.randn(B, n, Z) if latent == "sample" else None
    K = 3 * stride * 2                      # six windows of stride 1, or three of stride 2 ... per segment
    whole = m.free_run(xr0, u, emb, relative=False, eps=eps, stride=stride)
    seg = m.free_run(xr0, u, emb, relative=False, eps=eps, stride=stride, segment=K)
    assert seg.shape == whole.shape == (B, n, 4, 7)
    assert torch.allclose(seg, whole, atol=1e-5)
    # the gradient: as a rollout whose state and last frame are detached every K frames
    per = K // stride
    g_seg = torch.autograd.grad((seg * torch.linspace(0, 1, n)[None, :, None, None]).sum(), list(m.parameters()))
    state, last, wins = m.step(m.initial_state(B), xr0, u[:, 0]), xr0, []
    for i in range(n):
        if i and i % per == 0:
            state = tuple(s.detach() for s in state) if isinstance(state, tuple) else state.detach()
            last = last.detach()
        w = m.next_window(state, emb, last, eps=None if eps is None else eps[:, i])
        wins.append(w)
        for j in range(stride):
            last = w[:, j]
            state = m.step(state, last, u[:, min(i * stride + j + 1, T_ - 1)])
    by_hand = torch.stack(wins, 1)
    g_hand = torch.autograd.grad((by_hand * torch.linspace(0, 1, n)[None, :, None, None]).sum(), list(m.parameters()))
    for a, b_ in zip(g_seg, g_hand):
        assert torch.allclose(a, b_, atol=1e-5)
    g_whole = torch.autograd.grad((whole * torch.linspace(0, 1, n)[None, :, None, None]).sum(), list(m.parameters()))
    assert not all(torch.allclose(a, b_, atol=1e-5) for a, b_ in zip(g_seg, g_whole))   # truncated: not the same
    # without gradients (validation) a segmented rollout is the whole one
    with torch.no_grad():
        assert torch.allclose(m.free_run(xr0, u, emb, relative=False, eps=eps, stride=stride, segment=K), whole, atol=1e-5)
    with pytest.raises(ValueError, match="segment"):
        m.free_run(xr0, u, emb, relative=False, stride=2, segment=3)


@pytest.mark.parametrize("cell,relative", [("gru", False), ("lstm", True)])
def test_segment_starts_by_the_compiled_mirrors_are_torchs(cell, relative, monkeypatch):
    """The no-gradient pass that finds the segments' start states runs on the numpy mirrors
    (compiled kernels) where they are on: the same states and last frames as torch's own
    rollout, to float32 rounding, with noise and sampled latents."""
    from pgm import kernels

    if not kernels.AVAILABLE:
        pytest.skip("numba is not installed: the mirrors' kernels are off, torch computes the starts")
    torch.manual_seed(3)
    T_ = 29
    emb = MotionEmbedding(window=4, channels=7, z_dim=Z, hidden=8)
    m = EmbodimentMapping(robot_channels=7, input_dim=D_, z_dim=Z, rnn_hidden=8, hidden=8, cell=cell)
    xr0, u, noise = torch.randn(B, 7), torch.randn(B, T_, D_), 0.3 * torch.randn(B, T_ - 1, 7)
    eps = torch.randn(B, T_ - 1, Z)
    state = m.step(m.initial_state(B), xr0, u[:, 0])
    kw = dict(relative=relative, eps=eps, stride=1, every=5, noise=noise)
    calls = []
    mirrors = EmbodimentMapping._segment_starts_lean
    monkeypatch.setattr(EmbodimentMapping, "_segment_starts_lean",
                        lambda self, *a, **k: calls.append(1) or mirrors(self, *a, **k))
    fast = m._segment_starts(state, xr0, u, emb, T_ - 1, **kw)
    with kernels.disabled():
        slow = m._segment_starts(state, xr0, u, emb, T_ - 1, **kw)
    assert calls == [1]                    # the mirrors computed the first, torch the second
    assert len(fast) == len(slow) == 6
    flat = (lambda s: s if isinstance(s, tuple) else (s,))
    for (sf, lf), (ss, ls) in zip(fast, slow):
        assert lf.dtype == ls.dtype == torch.float32 and not lf.requires_grad
        assert torch.allclose(lf, ls, atol=1e-5)
        assert all(torch.allclose(a, b_, atol=1e-5) for a, b_ in zip(flat(sf), flat(ss)))


def test_feedback_noise_perturbs_only_the_fed_back_frames_and_segments_see_the_same_noise():
    """``noise``: the frames the rollout consumes are perturbed (so later windows change, the
    first one does not); the segmented rollout draws nothing itself and sees the same noise."""
    torch.manual_seed(1)
    T_ = 19
    emb = MotionEmbedding(window=4, channels=7, z_dim=Z, hidden=8)
    emb.requires_grad_(False)
    m = EmbodimentMapping(robot_channels=7, input_dim=D_, z_dim=Z, rnn_hidden=8, hidden=8)
    xr0, u = torch.randn(B, 7), torch.randn(B, T_, D_)
    noise = 0.5 * torch.randn(B, T_, 7)
    clean = m.free_run(xr0, u, emb, relative=False)
    noisy = m.free_run(xr0, u, emb, relative=False, noise=noise)
    assert torch.allclose(noisy[:, 0], clean[:, 0])               # decoded before any frame is fed back
    assert not torch.allclose(noisy[:, 1:], clean[:, 1:], atol=1e-4)
    # by hand: frame t fed back as the window's first frame plus noise[:, t]
    state, last, wins = m.step(m.initial_state(B), xr0, u[:, 0]), xr0, []
    for i in range(T_ - 1):
        w = m.next_window(state, emb, last)
        wins.append(w)
        last = w[:, 0] + noise[:, i + 1]
        state = m.step(state, last, u[:, i + 1])
    assert torch.allclose(noisy, torch.stack(wins, 1), atol=1e-5)
    seg = m.free_run(xr0, u, emb, relative=False, noise=noise, segment=6)
    assert torch.allclose(seg, noisy, atol=1e-5)


def test_functional_mlp_and_loc_only_heads_compute_the_modules_numbers():
    """``run_mlp`` and the heads' ``loc`` (the fast paths of rollouts) give the modules' own
    numbers and gradients exactly; the numpy mirror's ``loc`` is its head's ``loc`` too."""
    import numpy as np

    from pgm.lean import LeanHead
    from pgm.nets import GaussianHead, mlp, run_mlp

    torch.manual_seed(0)
    seq, head = mlp([6, 8, 8, 5]), GaussianHead(6, 3, 8)
    x = torch.randn(4, 6, requires_grad=True)
    a, b = seq(x), run_mlp(seq, x)
    assert torch.equal(a, b)
    ga = torch.autograd.grad(a.sum(), [x, *seq.parameters()])
    gb = torch.autograd.grad(b.sum(), [x, *seq.parameters()])
    assert all(torch.equal(p, q) for p, q in zip(ga, gb))
    assert torch.equal(head.loc(x), head(x)[0])
    lean = LeanHead(head)
    xn = x.detach().double().numpy()
    np.testing.assert_array_equal(lean.loc(xn), lean(xn)[0])
    emb = MotionEmbedding(window=4, channels=7, z_dim=Z, hidden=8)
    m = EmbodimentMapping(robot_channels=7, input_dim=D_, z_dim=Z, rnn_hidden=8, hidden=8)
    state, last = m.step(m.initial_state(2), torch.randn(2, 7), torch.randn(2, D_)), torch.randn(2, 7)
    mean = m.next_window(state, emb, last)
    assert torch.equal(mean, emb.decoder(m.emit(state)[0]).reshape(2, 4, 7))
    assert torch.equal(m.next_window(state, emb, last, loc=m.emit_loc(state)), mean)


def test_tool_factor_scores_the_commanded_frames_tool_point():
    """``tool``/``tool_scale`` add a custom factor ``tool``: the first frame of every decoded window,
    mapped to a tool point, scored as a Gaussian at the recorded frame's point, masked past the end."""
    emb = MotionEmbedding(window=4, channels=7, z_dim=Z, hidden=8)
    emb.requires_grad_(False)
    m = EmbodimentMapping(robot_channels=7, input_dim=D_, z_dim=Z, rnn_hidden=8, hidden=8)
    xr = torch.randn(B, T, 7)
    tmask = torch.ones(B, T, 4, dtype=torch.bool)
    tmask[0, -3:] = False
    tool = lambda x: torch.stack([x[..., 0] + x[..., 1], x[..., 2] * 2, torch.sin(x[..., 3])], -1)  # noqa: E731
    b = {"xr": xr, "u": torch.randn(B, T, D_), "target": torch.randn(B, T, 4, 7), "target_mask": tmask,
         "mask": torch.ones(B, T, dtype=torch.bool), "target_tool": torch.randn(B, T, 3)}
    kw = dict(decoder=emb, relative=False)
    plain = poutine.trace(m.free_running_model).get_trace(b, **kw)
    assert "tool" not in plain.nodes
    tr = poutine.trace(m.free_running_model).get_trace(b, **kw, tool=tool, tool_scale=0.05)
    tr.compute_log_prob()
    wins = m.free_run(xr[:, 0], b["u"], emb, relative=False)
    expected = torch.distributions.Normal(tool(wins[:, :, 0]), 0.05).log_prob(b["target_tool"][:, 1:]).sum(-1)
    expected = expected * tmask[:, 1:, 0]
    assert torch.allclose(tr.nodes["tool"]["log_prob"], expected, atol=1e-5)
    # the joint-space likelihood is untouched, and a tool point past a trial's end does not count
    assert torch.allclose(tr.nodes["x_r"]["log_prob_sum"], plain.nodes["x_r"]["fn"].log_prob(
        plain.nodes["x_r"]["value"]).sum())
    b2 = dict(b, target_tool=b["target_tool"].clone())
    b2["target_tool"][0, -2:] += 100.0
    tr2 = poutine.trace(m.free_running_model).get_trace(b2, **kw, tool=tool, tool_scale=0.05)
    tr2.compute_log_prob()
    assert torch.allclose(tr.nodes["tool"]["log_prob_sum"], tr2.nodes["tool"]["log_prob_sum"])
