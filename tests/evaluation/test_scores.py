"""Scoring rules against closed forms and known answers (seeded)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from evaluation import scores as SC


def _gaussian_crps(y, mu, sigma):
    """Closed form: sigma (z (2 Phi(z) - 1) + 2 phi(z) - 1 / sqrt(pi)), z = (y - mu) / sigma."""
    z = (y - mu) / sigma
    return sigma * (z * (2 * norm.cdf(z) - 1) + 2 * norm.pdf(z) - 1 / np.sqrt(np.pi))


def test_crps_matches_the_gaussian_closed_form():
    rng = np.random.default_rng(0)
    N, H, J, S = 40, 5, 2, 400
    sigma = np.array([0.5, 2.0])
    truth = rng.normal(size=(N, H, J)) * sigma
    samples = rng.normal(size=(S, N, H, J)) * sigma
    out = SC.crps(samples, truth)
    exact = _gaussian_crps(truth, 0.0, sigma)
    assert out["mean"] == pytest.approx(exact.mean(), rel=0.03)
    assert out["per_joint"] == pytest.approx(exact.mean((0, 1)), rel=0.05)
    assert len(out["per_step"]) == H


def test_crps_of_a_point_ensemble_is_the_absolute_error_and_masks_apply():
    truth = np.zeros((1, 3, 1))
    samples = np.ones((2, 1, 3, 1)) * np.array([1.0, 2.0, 50.0])[None, None, :, None]
    out = SC.crps(samples, truth, np.array([[True, True, False]]))
    assert out["mean"] == pytest.approx(1.5)
    assert out["per_step"][:2] == pytest.approx([1.0, 2.0])


def test_energy_score_is_the_crps_in_one_dimension_and_sees_dependence():
    rng = np.random.default_rng(1)
    truth = rng.normal(size=(30, 1, 1))
    samples = rng.normal(size=(200, 30, 1, 1))
    assert SC.energy_score(samples, truth)["mean"] == pytest.approx(SC.crps(samples, truth)["mean"], rel=1e-6)
    # futures that move together over the horizon: samples with the right dependence score
    # better than samples with the same marginals drawn independently per step
    N, H, S = 300, 10, 100
    truth = np.repeat(rng.normal(size=(N, 1, 1)), H, axis=1)
    joint = np.repeat(rng.normal(size=(S, N, 1, 1)), H, axis=2)
    indep = rng.normal(size=(S, N, H, 1))
    assert SC.energy_score(joint, truth)["mean"] < 0.9 * SC.energy_score(indep, truth)["mean"]
    assert SC.crps(joint, truth)["mean"] == pytest.approx(SC.crps(indep, truth)["mean"], rel=0.1)


def test_crps_is_the_fair_estimator_and_the_energy_score_in_chunks_is_the_whole(monkeypatch):
    """The CRPS (scoringrules' sorted "pwm" form) is the fair estimator written out with all
    S x S differences; the energy score computed a few futures at a time (a small memory bound)
    is the one computed at once."""
    rng = np.random.default_rng(4)
    S, N, H, J = 7, 5, 4, 3
    samples, truth = rng.normal(size=(S, N, H, J)), rng.normal(size=(N, H, J))
    e1 = np.abs(samples - truth[None]).mean(0)
    e2 = np.abs(samples[:, None] - samples[None]).sum((0, 1)) / (S * (S - 1))
    assert SC.crps(samples, truth)["mean"] == pytest.approx(float((e1 - 0.5 * e2).mean()), rel=1e-12)
    whole = SC.energy_score(samples, truth)
    monkeypatch.setattr(SC, "ES_CHUNK_BYTES", 8 * S * S * H * J * 2)          # two futures per chunk
    assert SC.energy_score(samples, truth) == pytest.approx(whole, rel=1e-12)
    v = samples.reshape(S, N, H * J)
    by_hand = (np.linalg.norm(v - truth.reshape(N, -1)[None], axis=-1).mean(0)
               - 0.5 * np.linalg.norm(v[:, None] - v[None], axis=-1).sum((0, 1)) / (S * (S - 1)))
    assert whole["mean"] == pytest.approx(float(by_hand.mean()), rel=1e-12)


def test_roughness_ratio_tells_white_noise_from_trajectories():
    t = np.linspace(0, 1, 40)
    truth = np.sin(2 * np.pi * t)[None, :, None] * np.ones((5, 1, 2))
    rng = np.random.default_rng(2)
    smooth = truth[None] + rng.normal(size=(20, 5, 1, 2)) * 0.1 * t[None, None, :, None]
    noisy = truth[None] + rng.normal(size=(20, 5, 40, 2)) * 0.05
    assert SC.roughness_ratio(truth[None].repeat(2, 0), truth) == pytest.approx(1.0)
    assert SC.roughness_ratio(smooth, truth) < 1.5
    assert SC.roughness_ratio(noisy, truth) > 4


def test_bad_shapes_are_named():
    with pytest.raises(ValueError, match="samples must be"):
        SC.crps(np.zeros((2, 3, 4)), np.zeros((3, 4)))
    with pytest.raises(ValueError, match="at least 2 samples"):
        SC.crps(np.zeros((1, 1, 2, 1)), np.zeros((1, 2, 1)))
