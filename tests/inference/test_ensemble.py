"""inference.ensemble: several runs acting as one method (the members' mean, the mixture predictive)."""
from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from inference.ensemble import EnsemblePredictor, check_compatible, ensemble_of_runs
from inference.trained import load_run


class Constant:
    """A method whose every prediction is one constant (to check the averaging by hand)."""

    samples = True

    def __init__(self, value, window=10):
        self.value, self.window, self.seen = float(value), window, 0

    def reset(self, *, action=None, seed=None):
        self.seen, self.seed = 0, seed

    def observe(self, human, robot):
        self.seen += 1
        return True

    def predict(self, horizon, *, samples=0, human=True):
        out = {"robot": np.full((horizon, 7), self.value), "human": np.full((horizon, 9), -self.value)}
        if samples:
            out["robot_samples"] = np.full((samples, horizon, 7), self.value)
        return out

    def next_window(self, *, samples=0, path=None):
        w = np.full((self.window, 7), self.value + (0.0 if path is None else 0.01 * path))
        return np.repeat(w[None], samples, 0) if samples and path is None else w


def test_mean_and_mixture_by_hand():
    ens = EnsemblePredictor([Constant(1.0), Constant(4.0)])
    ens.reset(seed=3)
    assert [m.seed for m in ens.members] == [3, 1012]
    assert ens.observe(np.zeros(9), np.zeros(7)) and all(m.seen == 1 for m in ens.members)
    out = ens.predict(5, samples=5)
    np.testing.assert_allclose(out["robot"], 2.5)
    np.testing.assert_allclose(out["human"], -2.5)
    assert ens.shares(5) == [3, 2] and out["robot_samples"].shape == (5, 5, 7)
    np.testing.assert_allclose(out["robot_samples"][:, 0, 0], [1, 1, 1, 4, 4])
    np.testing.assert_allclose(ens.next_window(), 2.5)
    np.testing.assert_allclose(ens.next_window(samples=3)[:, 0, 0], [1, 1, 4])
    # path k alone comes from the member it belongs to, as its own path k - (paths of the members before)
    np.testing.assert_allclose([ens.next_window(samples=5, path=k)[0, 0] for k in range(5)],
                               [1.0, 1.01, 1.02, 4.0, 4.01])
    with pytest.raises(ValueError, match="path"):
        ens.next_window(samples=5, path=5)
    assert ens.predict(4, samples=1)["robot_samples"].shape == (1, 4, 7)    # one member draws nothing


def test_members_must_agree():
    with pytest.raises(ValueError, match="at least 2"):
        EnsemblePredictor([Constant(1.0)])
    with pytest.raises(ValueError, match="window"):
        EnsemblePredictor([Constant(1.0, window=10), Constant(1.0, window=5)])
    data = SimpleNamespace(human_frame="shoulder", scale_arm=True, arm_scale_frames=20, canonical_arm=False)
    a = SimpleNamespace(path="a", rate_hz=40.0, variant=SimpleNamespace(window=10, data=data), joint_ranges=np.ones(7))
    b = SimpleNamespace(**{**vars(a), "path": "b", "rate_hz": 30.0})
    with pytest.raises(ValueError, match="run b: rate_hz"):
        check_compatible([a, b])
    c = SimpleNamespace(**{**vars(a), "path": "c", "joint_ranges": 2 * np.ones(7)})
    with pytest.raises(ValueError, match="run c: joint ranges"):
        check_compatible([a, c])
    e = SimpleNamespace(**{**vars(a), "path": "e",
                           "variant": SimpleNamespace(window=10, data=SimpleNamespace(**{**vars(data), "canonical_arm": True}))})
    with pytest.raises(ValueError, match="run e: human representation"):
        check_compatible([a, e])
    check_compatible([a, SimpleNamespace(**{**vars(a), "path": "d"})])


def test_one_run_twice_is_that_run_and_its_draws_are_the_members(smoke_run):
    """Two copies of one run: the mean is the run's own prediction; the mixture's first draws
    are member 0's (seed s), the rest member 1's (seed s + 1009)."""
    run = load_run(smoke_run)
    ens = ensemble_of_runs([run, run])
    single = run.predictor(backend="numpy")
    rec = next(iter(run.training_trials()))
    h, r = rec.streams["human"][:30], rec.streams["robot"][:30]
    for p, seed in ((ens, 5), (single, 5)):
        p.reset(seed=seed)
        for t in range(30):
            p.observe(h[t], r[t])
    a, b = ens.predict(20, samples=4), single.predict(20, samples=2)
    np.testing.assert_allclose(a["robot"], b["robot"], atol=1e-9)
    np.testing.assert_allclose(a["human"], b["human"], atol=1e-9)
    np.testing.assert_allclose(a["robot_samples"][:2], b["robot_samples"], atol=1e-9)
    other = run.predictor(backend="numpy")
    other.reset(seed=5 + 1009)
    for t in range(30):
        other.observe(h[t], r[t])
    np.testing.assert_allclose(a["robot_samples"][2:], other.predict(20, samples=2)["robot_samples"], atol=1e-9)
    np.testing.assert_allclose(ens.next_window(), single.next_window(), atol=1e-9)
    with pytest.raises(ValueError, match="at least 2 runs"):
        ensemble_of_runs([run])


def _two_members(smoke_run, **kwargs):
    """Two different members of one architecture: the smoke run, and a copy with perturbed
    parameters and its own normalisers (so that a wrong row would show)."""
    import torch

    from inference.predictor import ChainPredictor
    from inference.winding import winding_of

    a, b = load_run(smoke_run), load_run(smoke_run)
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for s in ("stage1", "stage2", "stage3", "stage4"):
            for p in b.models.module(int(s[-1])).parameters():
                p.add_(0.1 * torch.randn(p.shape, generator=g))
    pa = a.predictor(backend="numpy", **kwargs)
    pb = b.predictor(backend="numpy", **kwargs)
    pb = ChainPredictor(pb.chain, (pb.hm + 0.05, pb.hs * 1.1), (pb.rm - 0.1, pb.rs * 0.9), stride=pb.stride,
                        robot_stride=pb.robot_stride, obs_noise=pb.obs_noise, draws=pb.draw_mode, seed=pb.seed,
                        anchor_frames=pb.anchor, smoothing=pb.smoothing, calibration=pb.calibration)
    return a, [pa, winding_of(pb, b)]      # as the run's own predictor sees the robot (data.robot_turns)


@pytest.mark.parametrize("anchor", [0.0, 20.0])
def test_stacked_members_predict_as_the_members_one_by_one(smoke_run, anchor):
    run, members = _two_members(smoke_run, anchor_frames=anchor, smoothing=3.0)
    _, copies = _two_members(smoke_run, anchor_frames=anchor, smoothing=3.0)
    fast, slow = EnsemblePredictor(members, stacked=True), EnsemblePredictor(copies, stacked=False)
    assert fast.stacked is not None and slow.stacked is None
    rec = next(iter(run.training_trials()))
    h, r = rec.streams["human"], rec.streams["robot"]
    for p in (fast, slow):
        p.reset(seed=2)
        p.observe_many(h[:15], r[:15])
        for t in range(15, 40):
            p.observe(None if t in (20, 21) else h[t], r[t])      # two missing human frames
    np.testing.assert_allclose(fast.next_window(), slow.next_window(), atol=1e-9)
    a, b = fast.predict(25, samples=5), slow.predict(25, samples=5)
    assert set(a) == set(b)
    for key in a:
        np.testing.assert_allclose(a[key], b[key], atol=1e-9, err_msg=key)
    assert not np.allclose(members[0].predict(25)["robot"], members[1].predict(25)["robot"])  # they differ
    for p in (fast, slow):
        p.advance(7)
        p.observe(h[40], r[40])
    np.testing.assert_allclose(fast.predict(10)["robot"], slow.predict(10)["robot"], atol=1e-9)
    np.testing.assert_allclose(fast.next_window(samples=3), slow.next_window(samples=3), atol=1e-9)
    fast.observe(h[41], r[41])      # the stacked state moves on; path k alone syncs only its member
    slow.observe(h[41], r[41])
    all_paths = slow.next_window(samples=3)
    for k in (2, 0, 1):
        np.testing.assert_allclose(fast.next_window(samples=3, path=k), all_paths[k], atol=1e-6)


def test_stacking_is_refused_with_the_reason(smoke_run):
    run = load_run(smoke_run)
    members = [run.predictor(backend="numpy", anchor_frames=0.0), run.predictor(backend="numpy", anchor_frames=5.0)]
    assert EnsemblePredictor(members).stacked is None
    with pytest.raises(ValueError, match="anchor"):
        EnsemblePredictor(members, stacked=True)
    assert EnsemblePredictor([run.predictor(backend="numpy"), run.predictor(backend="torch")]).stacked is None


@pytest.mark.parametrize("anchor,stacked", [(0.0, True), (20.0, True), (20.0, False)])
def test_compiled_io_gives_the_numpy_lines_values(smoke_run, anchor, stacked, monkeypatch):
    """A frame's normalisation, anchoring and mean window in the compiled helpers
    (``COMPILED_IO``; stacked members, or one predictor alone) are the numpy lines' values bit
    for bit, through missing and NaN frames."""
    import inference.predictor as pred
    from pgm import kernels

    if not kernels.enabled:
        pytest.skip("numba kernels unavailable")
    run, members = _two_members(smoke_run, anchor_frames=anchor)
    rec = next(iter(run.training_trials()))
    h, r = rec.streams["human"], rec.streams["robot"]
    bad = h[22].copy()
    bad[4] = np.nan
    out = {}
    for compiled in (True, False):
        monkeypatch.setattr(pred, "COMPILED_IO", compiled)
        p = EnsemblePredictor(members, stacked=True) if stacked else members[0]
        p.reset(seed=0)
        p.observe_many(h[:10], r[:10])
        wins, oks = [], []
        for t in range(10, 40):
            frame = None if t in (20, 21) else bad if t == 22 else h[t]
            oks.append(p.observe(frame, r[t]))
            wins.append(p.next_window())
        out[compiled] = (np.array(wins), oks, (p.stacked if stacked else p).residual.copy(), p.predict(15)["robot"])
    assert out[True][1] == out[False][1] and out[True][1].count(False) == 3
    for k in (0, 2, 3):      # the windows, the last residual, a prediction from the final state
        np.testing.assert_array_equal(out[True][k], out[False][k])
