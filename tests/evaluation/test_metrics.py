"""Metric functions against hand-computed values and known answers."""
from __future__ import annotations

import numpy as np
import pytest

from evaluation import metrics as M


def test_nrmsd_by_hand():
    err2 = np.zeros((2, 2, 2))
    err2[..., 0] = [[1.0, 1.0], [1.0, 1.0]]      # joint 0: RMSD 1
    err2[..., 1] = [[4.0, 0.0], [4.0, 0.0]]      # joint 1: MSE 2, step 0 MSE 4, step 1 MSE 0
    ranges = np.array([2.0, 4.0])
    out = M.nrmsd(err2, ranges)
    assert out["per_joint"] == pytest.approx([0.5, np.sqrt(2) / 4])
    assert out["mean"] == pytest.approx((0.5 + np.sqrt(2) / 4) / 2)
    assert out["per_step"] == pytest.approx([(0.5 + 0.5) / 2, (0.5 + 0.0) / 2])
    assert out["paper_formula_mean"] == pytest.approx((np.sqrt(1 / 2) + np.sqrt(2 / 4)) / 2)


def test_nrmsd_mask_ignores_padding():
    err2 = np.ones((1, 3, 1))
    err2[0, 2] = 100.0
    out = M.nrmsd(err2, np.array([1.0]), np.array([[True, True, False]]))
    assert out["mean"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="err2"):
        M.nrmsd(np.ones((2, 3)), np.ones(3))


def test_mspe_by_hand():
    truth = np.zeros((1, 2, 9))
    pred = truth.copy()
    pred[0, 0, 0:3] = [3.0, 4.0, 0.0]      # shoulder off by 5 m at step 0 -> 25 m^2
    out = M.mspe(pred, truth)
    assert out["per_step"] == pytest.approx([25.0 / 3, 0.0])
    assert out["mean"] == pytest.approx(25.0 / 6)


def test_coverage_of_samples_from_the_true_distribution_is_nominal():
    rng = np.random.default_rng(0)
    S, N, H, J = 400, 300, 4, 3
    loc = rng.normal(size=(N, H, J))
    samples = loc + rng.normal(size=(S, N, H, J))
    truth = loc + rng.normal(size=(N, H, J))
    for level in (0.5, 0.9):
        c = M.central_interval_coverage(samples, truth, level)
        se = np.sqrt(level * (1 - level) / (N * H * J))
        assert abs(c["overall"] - level) < 4 * se + 0.01     # sampling error of the truths and the quantiles
        assert len(c["per_step"]) == H and len(c["per_joint"]) == J
    narrow = M.central_interval_coverage(loc + 0.2 * rng.normal(size=(S, N, H, J)), truth, 0.9)
    assert narrow["overall"] < 0.5                           # over-confident samples under-cover


def test_xcorr_finds_a_known_lag():
    t = np.arange(400) / 40.0
    a = np.sin(2 * np.pi * 1.0 * t)
    b = np.roll(a, 6)                                   # b follows a by 6 frames
    peak, lag = M.normalised_xcorr(a, b, 15)
    assert lag == 6 and peak > 0.95
    peak, lag = M.normalised_xcorr(a, -b, 15)
    assert peak < -0.95


def test_joint_ranges_refuse_constant_channels():
    class R:
        streams = {"robot": np.zeros((5, 2))}
    with pytest.raises(ValueError, match="constant"):
        M.joint_ranges([R()])


def test_table_orders_every_known_method_and_unknown_ones_last():
    from evaluation.report import write_table

    e = {"nrmsd_mean": 0.1, "nrmsd_paper_formula_mean": 0.2, "paper_blocks": {"nrmsd_mean": 0.1}}
    result = {"paper": {"nrmsd_mean": {"hme": 0.16}}, "test_trials": {"count": 1, "source": "x"},
              "protocols": {"anchors": {"horizon": 40}}, "methods": {"mystery": e, "hold": e, "hri_only": e}}
    rows = [ln for ln in write_table(result).splitlines() if ln.startswith("| ") and "NRMSD" not in ln]
    assert [r.split("|")[1].strip() for r in rows] == ["HRI-only dynamics", "hold last pose (floor)", "mystery"]
