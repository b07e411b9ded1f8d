"""Baselines on synthetic data with known structure."""
from __future__ import annotations

import numpy as np
import pytest

from evaluation.baselines import ConstantVelocity, DTWGaussian, HoldLastPose, InteractionProMP, dtw_align
from recordings import HUMAN_CHANNELS, ROBOT_CHANNELS, InteractionDataset, Recording


def _trial(k, T, rng, action="hand_shake", warp=1.0):
    s = np.linspace(0, 1, T) ** warp
    base = np.sin(2 * np.pi * s)[:, None]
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


def test_dtw_alignment_undoes_a_time_warp():
    t = np.linspace(0, 1, 200)
    ref = np.sin(2 * np.pi * t)
    warped = np.sin(2 * np.pi * np.linspace(0, 1, 260) ** 1.3)
    aligned = dtw_align(ref, warped)
    assert aligned.shape == ref.shape
    assert np.abs(aligned - ref).max() < 0.1 < np.abs(np.interp(t, np.linspace(0, 1, 260), warped) - ref).max()


def test_gaussian_model_fits_the_aligned_mean_and_samples(demos):
    g = DTWGaussian().fit(demos)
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
    m1, _ = g.predict(rec.streams["human"], rec.streams["robot"], "hand_shake", 50, 40, np.arange(200) < 50)
    m2, _ = g.predict(rec.streams["human"] * 0, rec.streams["robot"] * 0, "hand_shake", 50, 40, np.arange(200) < 50)
    np.testing.assert_array_equal(m1, m2)
    with pytest.raises(KeyError, match="rocket"):
        g.trajectory("rocket", np.arange(3))


def test_promp_conditioning_beats_its_prior(demos):
    rng = np.random.default_rng(5)
    train = InteractionDataset(list(demos)[:7])
    test = _trial(99, 230, rng, warp=1.2)
    p = InteractionProMP().fit(train)
    g = DTWGaussian().fit(train)
    H, R = test.streams["human"].astype(float), test.streams["robot"].astype(float)
    e_p, e_g = [], []
    for a in range(40, 190, 10):
        obs = np.arange(len(R)) < a
        e_p.append(((p.predict(H, R, "hand_shake", a, 40, obs)[0] - R[a:a + 40]) ** 2).mean())
        e_g.append(((g.predict(H, R, "hand_shake", a, 40, obs)[0] - R[a:a + 40]) ** 2).mean())
    assert np.mean(e_p) < np.mean(e_g)          # phase estimation and conditioning adapt to the warp
    mean, S = p.predict(H, R, "hand_shake", 100, 40, np.arange(len(R)) < 100, n_samples=50)
    assert S.shape == (50, 40, 7) and np.all(np.isfinite(S))


def test_floors_by_hand():
    R = np.cumsum(np.ones((20, 7)), 0)
    H = np.zeros((20, 9))
    obs = np.arange(20) < 10
    hold, _ = HoldLastPose().fit(None).predict(H, R, "hand_wave", 10, 3, obs)
    np.testing.assert_array_equal(hold, np.tile(R[9], (3, 1)))
    cv = ConstantVelocity(lower=np.full(7, -100.0), upper=np.full(7, 100.0)).fit(None)
    pred, _ = cv.predict(H, R, "hand_wave", 10, 3, obs)
    np.testing.assert_array_equal(pred, R[10:13])
