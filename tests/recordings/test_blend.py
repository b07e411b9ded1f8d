"""A blend of two trials of one gesture lies between them in timing as well as in pose (recordings.blend),
and the stage 3-4 augmentation built on it (inference.data.hri_blends)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from recordings import HUMAN_CHANNELS, InteractionDataset, Recording
from recordings.blend import aligned_blend

ROBOT = tuple(f"j{k}" for k in range(7))


def _trial(onset: int, T: int, *, action="hand_shake", trial=0, height=1.0):
    """A person who reaches at ``onset + 10`` and a robot that answers at ``onset`` (smooth steps)."""
    t = np.arange(T, dtype=float)
    step = lambda at: 1.0 / (1.0 + np.exp(-(t - at) / 4.0))
    human = np.zeros((T, 9))
    human[:, 6] = 0.3 * height * step(onset + 10)       # the wrist moves forward
    human[:, 3:6] = [0.0, 0.0, -0.25]
    robot = np.outer(step(onset), np.linspace(0.2, 1.0, 7)) * height
    active = t < T - 20
    return Recording(streams={"human": human.astype(np.float32), "robot": robot.astype(np.float32)},
                     channels={"human": HUMAN_CHANNELS, "robot": ROBOT}, units={"human": "m", "robot": "rad"},
                     rate_hz=40.0, action=action, active=active, source="test", trial=trial)


def _onset(x):
    return int(np.argmax(x[:, -1] > 0.5 * x[:, -1].max()))


def test_the_blend_lies_between_the_two_in_time_and_length():
    a, b = _trial(40, 200), _trial(80, 240, trial=1)
    half = aligned_blend(a, b, 0.5)
    assert half.n_frames == 220
    assert _onset(half.streams["robot"]) == pytest.approx(60, abs=2)
    assert _onset(half.streams["human"][:, 6:7]) == pytest.approx(70, abs=2)     # the partners' lag is kept
    quarter = aligned_blend(a, b, 0.25)
    assert _onset(quarter.streams["robot"]) == pytest.approx(50, abs=2) and quarter.n_frames == 210
    assert half.active.sum() == pytest.approx(200, abs=2)
    assert half.action == a.action and half.streams["robot"].dtype == np.float32


def test_the_ends_and_a_trial_with_itself_give_the_trials():
    a, b = _trial(40, 200), _trial(80, 240, trial=1)
    np.testing.assert_allclose(aligned_blend(a, b, 0.0).streams["robot"], a.streams["robot"], atol=1e-6)
    np.testing.assert_allclose(aligned_blend(a, b, 1.0).streams["robot"], b.streams["robot"], atol=1e-6)
    np.testing.assert_allclose(aligned_blend(a, a, 0.3).streams["human"], a.streams["human"], atol=1e-6)


def test_poses_are_averaged_along_the_alignment():
    a = _trial(40, 200)
    b = a.with_streams({"human": a.streams["human"], "robot": a.streams["robot"] + 0.2}, trial=1)  # held 0.2 rad on
    d = aligned_blend(a, b, 0.5).streams["robot"] - a.streams["robot"]
    # where the robot holds still the blend is half way; on the reach DTW may pair a frame of one with a
    # nearby frame of the other (it is not offset-invariant), so only within the reach's slope there
    assert np.median(d) == pytest.approx(0.1, abs=1e-4) and np.abs(d - 0.1).max() < 0.06


def test_bad_blends_are_refused_by_name():
    a = _trial(40, 200)
    with pytest.raises(ValueError, match="not of one gesture"):
        aligned_blend(a, _trial(40, 200, action="rocket", trial=7), 0.5)
    with pytest.raises(ValueError, match="weight"):
        aligned_blend(a, a, 1.5)


def test_hri_blends_pair_trials_of_one_gesture_only():
    from inference.data import augmented_hri, hri_blends
    from inference.variant import load_variant
    from tests.conftest import ROOT

    ds = InteractionDataset([_trial(40, 200, trial=0), _trial(60, 220, trial=1), _trial(80, 240, trial=2),
                             _trial(50, 210, action="rocket", trial=3), _trial(70, 230, action="rocket", trial=4),
                             _trial(50, 210, action="hand_wave", trial=5)])
    v = load_variant(ROOT / "configs" / "paper.toml")
    v = dataclasses.replace(v, data=dataclasses.replace(v.data, hri_blend_copies=2, hri_blend_weight=0.5,
                                                        hri_augment_copies=0))
    blends = hri_blends(ds, v)
    assert len(blends) == 2 * 5          # the lone wave has no partner
    by_id = {str(r.trial): r for r in ds}
    for r in blends:
        first, rest = str(r.trial).split("+")
        mate, w = rest.split("@")
        assert by_id[first].action == by_id[mate].action == r.action and first != mate
        assert 0.0 <= float(w) <= 0.5
    again = hri_blends(ds, v)              # seeded by the variant's seed
    assert [r.trial for r in again] == [r.trial for r in blends]
    aug = augmented_hri(ds, v)
    assert len(aug) == len(ds) + len(blends) and list(aug)[:len(ds)] == list(ds)
    other = hri_blends(ds, dataclasses.replace(v, seed=1))   # another seed draws other partners and weights
    assert [r.trial for r in other] != [r.trial for r in blends]


def test_a_partner_a_wrist_turn_away_is_blended_in_the_trials_winding():
    """The YuMi's axes 4 and 6 turn more than once: a partner recorded a full turn away is the same
    motion, and its blend must not average the two windings into a third."""
    from inference.data import hri_blends
    from inference.winding import in_winding
    from inference.variant import load_variant
    from robot.model import RIGHT_ARM_JOINTS, TURN, full_turn_joints
    from tests.conftest import ROOT

    def yumi(rec):
        return dataclasses.replace(rec, channels={**rec.channels, "robot": RIGHT_ARM_JOINTS})

    a, b = yumi(_trial(40, 200, trial=0)), yumi(_trial(60, 220, trial=1))
    turned = b.with_streams({**b.streams, "robot": b.streams["robot"] + TURN * full_turn_joints()})
    np.testing.assert_allclose(in_winding(turned, a.streams["robot"][0]).streams["robot"], b.streams["robot"], atol=1e-5)
    assert in_winding(b, a.streams["robot"][0]) is b                      # already in a's winding: untouched
    v = load_variant(ROOT / "configs" / "paper.toml")
    v = dataclasses.replace(v, data=dataclasses.replace(v.data, hri_blend_copies=1, hri_augment_copies=0))
    plain, wound = hri_blends(InteractionDataset([a, b]), v), hri_blends(InteractionDataset([a, turned]), v)
    np.testing.assert_allclose(wound[0].streams["robot"], plain[0].streams["robot"], atol=1e-4)
