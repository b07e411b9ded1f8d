"""Baselines on synthetic data with known structure, driven through the one method interface."""
from __future__ import annotations

import numpy as np
import pytest

from evaluation.baselines import (ConstantVelocity, DTWGaussian, GestureMean, HoldFirstPose, HoldLastPose,
                                  InteractionProMP, dtw_align)
from evaluation.protocol import predict_at_anchors
from recordings import HUMAN_CHANNELS, ROBOT_CHANNELS, InteractionDataset, Recording


def _trial(k, T, rng, action="hand_shake", warp=1.0):
    s = np.linspace(0, 1, T) ** warp
    f = {"hand_shake": 1.0, "hand_wave": 3.0}[action]
    base = np.sin(2 * np.pi * f * s)[:, None]
    robot = base * np.linspace(0.5, 1.5, 7) + 0.01 * rng.standard_normal((T, 7))
    human = np.repeat(base, 9, 1) * 0.2 + 0.005 * rng.standard_normal((T, 9))
    return Recording(streams={"human": human.astype(np.float32), "robot": robot.astype(np.float32)},
                     channels={"human": HUMAN_CHANNELS, "robot": ROBOT_CHANNELS}, units={"human": "m", "robot": "rad"},
                     rate_hz=40.0, action=action, active=np.ones(T, bool), source="test", trial=k)


@pytest.fixture(scope="module")
def demos():
    rng = np.random.default_rng(0)
    return InteractionDataset([_trial(k, int(T), rng, warp=w) for k, (T, w) in
                               enumerate(zip(rng.integers(160, 240, 8), rng.uniform(0.8, 1.25, 8)))])


def drive(method, rec, anchor, horizon=40, action=None, samples=0):
    """Reset, observe the frames before ``anchor``, predict."""
    method.reset(action=action or rec.action)
    H, R = rec.streams["human"].astype(float), rec.streams["robot"].astype(float)
    for t in range(anchor):
        method.observe(H[t], R[t])
    return method.predict(horizon, samples=samples)


def test_dtw_alignment_undoes_a_time_warp():
    t = np.linspace(0, 1, 200)
    ref = np.sin(2 * np.pi * t)
    warped = np.sin(2 * np.pi * np.linspace(0, 1, 260) ** 1.3)
    aligned = dtw_align(ref, warped)
    assert aligned.shape == ref.shape
    assert np.abs(aligned - ref).max() < 0.1 < np.abs(np.interp(t, np.linspace(0, 1, 260), warped) - ref).max()


def test_gaussian_model_fits_the_aligned_mean_and_samples(demos):
    g = DTWGaussian().fit(demos)
    assert g.told_gesture
    ref_len = len(g.models["hand_shake"][0].mean)
    mean = g.trajectory("hand_shake", np.arange(ref_len))
    ref = sorted((r.streams["robot"] for r in demos), key=len)[len(demos) // 2]
    assert len(ref) == ref_len
    np.testing.assert_allclose(mean, ref, atol=0.15)      # warped copies of one shape align onto the reference
    S = g.sample_trajectories("hand_shake", 200, np.random.default_rng(1))
    assert S.shape == (200, ref_len, 7)
    assert np.abs(S.mean(0) - mean).max() < 0.1
    # non-adaptive: the prediction ignores the observed trial
    rec = demos[0]
    m1 = drive(g, rec, 50)["robot"]
    zero = Recording(streams={k: v * 0 for k, v in rec.streams.items()}, channels=rec.channels, units=rec.units,
                     rate_hz=40.0, action="hand_shake", active=rec.active, source="t", trial=0)
    np.testing.assert_array_equal(m1, drive(g, zero, 50)["robot"])
    with pytest.raises(KeyError, match="rocket"):
        g.trajectory("rocket", np.arange(3))
    g.reset()
    g.observe(rec.streams["human"][0], rec.streams["robot"][0])
    with pytest.raises(ValueError, match="told the gesture"):
        g.predict(5)


def test_promp_conditioning_beats_its_prior(demos):
    rng = np.random.default_rng(5)
    train = InteractionDataset(list(demos)[:7])
    test = _trial(99, 230, rng, warp=1.2)
    p = InteractionProMP().fit(train)
    g = DTWGaussian().fit(train)
    R = test.streams["robot"].astype(float)
    e_p, e_g = [], []
    for a in range(40, 190, 10):
        e_p.append(((drive(p, test, a)["robot"] - R[a:a + 40]) ** 2).mean())
        e_g.append(((drive(g, test, a)["robot"] - R[a:a + 40]) ** 2).mean())
    assert np.mean(e_p) < np.mean(e_g)          # phase estimation and conditioning adapt to the warp
    out = drive(p, test, 100, samples=50)
    assert out["robot_samples"].shape == (50, 40, 7) and np.all(np.isfinite(out["robot_samples"]))


def _dense_design(P, chans, C, nb):
    """The interaction ProMP's design matrix written out: row (phase i, channel c) holds P[i]
    in channel c's block of the stacked weights."""
    Psi = np.zeros((len(P) * len(chans), C * nb))
    for k, c in enumerate(chans):
        Psi[k::len(chans), c * nb:(c + 1) * nb] = P
    return Psi


def test_promp_block_products_are_the_dense_design_products():
    from evaluation.baselines.promp import basis

    rng = np.random.default_rng(3)
    p = InteractionProMP(n_basis=6)
    C, nb = 5, 6
    A = rng.normal(size=(C * nb, C * nb))
    cov, w = A @ A.T, rng.normal(size=(3, C * nb))
    for chans in (np.arange(C), np.array([1, 3, 4])):
        P = basis(rng.uniform(0, 1, 7), nb)
        Psi = _dense_design(P, chans, C, nb)
        G = p._gain(P, cov, chans, C)
        np.testing.assert_allclose(G, Psi @ cov, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(p._innovation_cov(G, P, chans, C), Psi @ cov @ Psi.T, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(p._mean_at(P, w, chans, C).reshape(3, -1), w @ Psi.T, rtol=1e-12, atol=1e-12)
        Pk = np.stack([P, basis(rng.uniform(0, 1, 7), nb)])          # a batch of designs (the durations)
        Gk = p._gain(Pk, cov, chans, C)
        for k in range(2):
            Psi = _dense_design(Pk[k], chans, C, nb)
            np.testing.assert_allclose(Gk[k], Psi @ cov, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(p._innovation_cov(Gk, Pk, chans, C)[k], Psi @ cov @ Psi.T, rtol=1e-12,
                                       atol=1e-12)


def test_promp_mean_alone_is_the_conditioned_mean_of_the_samples_path(demos):
    """Without samples the mean comes from one right-hand side; with them from the gain matrix:
    the same conditioned mean."""
    rng = np.random.default_rng(5)
    p = InteractionProMP().fit(InteractionDataset(list(demos)[:7]))
    test = _trial(99, 230, rng, warp=1.2)
    a = drive(p, test, 100)["robot"]
    b = drive(p, test, 100, samples=4)["robot"]
    np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-10)


def test_promp_and_online_gaussian_infer_the_gesture_from_the_human(demos):
    rng = np.random.default_rng(7)
    waves = [_trial(20 + k, int(T), rng, action="hand_wave") for k, T in enumerate(rng.integers(160, 240, 6))]
    train = InteractionDataset(list(demos) + waves)
    p = InteractionProMP().fit(train)
    g = DTWGaussian(told_gesture=False).fit(train)
    assert not p.told_gesture and not g.told_gesture
    for action in ("hand_shake", "hand_wave"):
        test = _trial(99, 200, rng, action=action)
        assert drive(p, test, 60, action="hand_shake")["gesture"] == action      # the label given is not used
        assert drive(g, test, 60, action="hand_shake")["gesture"] == action


def test_anchor_protocol_refuses_unsorted_anchors(demos):
    with pytest.raises(ValueError, match="increasing"):
        predict_at_anchors(HoldLastPose(), demos[0], [30, 10], 5)
    with pytest.raises(ValueError, match="increasing"):
        predict_at_anchors(HoldLastPose(), demos[0], [10, 10], 5)


def test_floors_by_hand(demos):
    R = np.cumsum(np.ones((20, 7)), 0)
    rec = Recording(streams={"human": np.zeros((20, 9), np.float32), "robot": R.astype(np.float32)},
                    channels={"human": HUMAN_CHANNELS, "robot": ROBOT_CHANNELS}, units={"human": "m", "robot": "rad"},
                    rate_hz=40.0, action="hand_wave", active=np.ones(20, bool), source="t", trial=0)
    np.testing.assert_array_equal(drive(HoldLastPose().fit(None), rec, 10, 3)["robot"], np.tile(R[9], (3, 1)))
    np.testing.assert_array_equal(drive(HoldFirstPose().fit(None), rec, 10, 3)["robot"], np.tile(R[0], (3, 1)))
    cv = ConstantVelocity(lower=np.full(7, -100.0), upper=np.full(7, 100.0)).fit(None)
    np.testing.assert_array_equal(drive(cv, rec, 10, 3)["robot"], R[10:13])
    gm = GestureMean().fit(demos)
    assert gm.told_gesture
    shake = [r.streams["robot"].astype(float) for r in demos]
    T = max(len(x) for x in shake)
    padded = np.stack([np.concatenate([x, np.repeat(x[-1:], T - len(x), 0)]) for x in shake])
    out = drive(gm, demos[0], 30, 5, action="hand_shake")["robot"]
    np.testing.assert_allclose(out, padded.mean(0)[30:35])


def test_gaussian_sample_paths_belong_to_the_trial_not_to_an_array_id(demos):
    """Sample paths are drawn at reset (seeded): the same trial and seed give the same paths,
    another seed other paths, whatever arrays the frames arrive in (no id-keyed cache)."""
    g = DTWGaussian().fit(demos)
    rec = demos[0]
    a = drive(g, rec, 50, samples=5)["robot_samples"]
    g.reset(action="hand_shake", seed=0)
    for t in range(50):
        g.observe(rec.streams["human"][t].copy(), rec.streams["robot"][t].copy())
    np.testing.assert_array_equal(g.predict(40, samples=5)["robot_samples"], a)
    g.reset(action="hand_shake", seed=1)
    for t in range(50):
        g.observe(rec.streams["human"][t], rec.streams["robot"][t])
    assert not np.allclose(g.predict(40, samples=5)["robot_samples"], a)
    # within a trial the paths are whole trajectories: later predictions continue them
    later = g.predict(40, samples=5)["robot_samples"]
    g.observe(rec.streams["human"][50], rec.streams["robot"][50])
    np.testing.assert_array_equal(g.predict(39, samples=5)["robot_samples"], later[:, 1:])
