"""Simulated kinesthetic teaching: limits, the paper's statistics, meeting the hand."""
from __future__ import annotations

import numpy as np
import pytest

from recordings import ACTIONS, load
from recordings.synthetic import PAPER_HRI_STATS, synth_human_robot, teach
from robot import HumanPlacement, SafetyLimits, Yumi


@pytest.fixture(scope="module")
def synth():
    return synth_human_robot(seed=3)


def test_matches_the_paper_statistics_and_the_hri_format(synth):
    for a in ACTIONS:
        recs = [r for r in synth if r.action == a]
        n, lo, hi = PAPER_HRI_STATS[a]
        assert len(recs) == n
        for r in recs:
            assert lo - 0.05 <= len(r.streams["robot"]) / 40.0 <= hi + 0.05
            assert r.streams["human"].shape[1] == 9 and r.streams["robot"].shape[1] == 7
            assert r.rate_hz == 40.0 and r.units["robot"] == "rad"
            np.testing.assert_allclose(r.streams["human"][0, 0:3], 0, atol=1e-6)


def test_joints_respect_limits_and_speeds(synth):
    lim = SafetyLimits.default()
    for r in synth:
        q = r.streams["robot"].astype(float)
        assert np.all(q >= lim.lower - 1e-6) and np.all(q <= lim.upper + 1e-6)
        assert np.all(np.abs(np.diff(q, axis=0)) * 40 <= lim.max_speed + 1e-4)


def test_the_robot_meets_the_hand_in_contact_gestures(synth):
    yumi = Yumi()
    for r in synth:
        if r.action == "hand_wave":
            continue
        tool = yumi.tool_path(r.streams["robot"].astype(float))
        stand = r.meta["teaching"]["stand_off_m"]
        wrist = HumanPlacement(shoulder_m=(stand, -0.05, 0.59)).to_base(r.streams["human"])[:, 2]
        assert np.min(np.linalg.norm(tool - wrist, axis=1)) < 0.12, r.trial


def test_the_robot_rests_while_the_human_rests():
    human = np.zeros((120, 9))
    human[:, 3:6] = [0.05, 0, -0.28]
    human[:, 6:9] = [0.1, 0, -0.5]
    q, facts = teach(human, "hand_shake")
    assert np.ptp(q, axis=0).max() < 0.05


def test_deterministic_per_seed():
    a = synth_human_robot(seed=1, scale=0.1)
    b = synth_human_robot(seed=1, scale=0.1)
    for ra, rb in zip(a, b):
        np.testing.assert_array_equal(ra.streams["robot"], rb.streams["robot"])


@pytest.mark.realdata
def test_synthetic_ranges_resemble_the_real_trials(synth, hri_path, capsys):
    real = load(hri_path)
    with capsys.disabled():
        print("\njoint ranges (rad, chain order): synthetic vs real")
    for a in ACTIONS:
        s = np.concatenate([r.streams["robot"] for r in synth if r.action == a])
        t = np.concatenate([r.streams["robot"] for r in real if r.action == a])
        rs, rt = np.ptp(s, 0), np.ptp(t, 0)
        with capsys.disabled():
            print(f"  {a:<10} synthetic {np.round(rs, 2)}\n  {'':<10} real      {np.round(rt, 2)}")
        assert 0.3 < rs.sum() / rt.sum() < 3.0          # the same order of motion overall
        if a != "hand_wave":
            assert np.median(np.abs(rs - rt)) < 0.6
