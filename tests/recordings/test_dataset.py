"""Split, resampling, normalisation and windowing."""
import numpy as np
import pytest

import recordings as R
from recordings.resample import resample_array

from .helpers import make_dataset, make_rec


def test_split_is_trial_level_stratified_and_seeded():
    ds = make_dataset(per_action=10)
    a = ds.split(test=0.2, val=0.1, seed=3)
    b = ds.split(test=0.2, val=0.1, seed=3)
    assert [r.trial for r in a.test] == [r.trial for r in b.test]
    ids = [set(r.trial for r in part) for part in a]
    assert not (ids[0] & ids[1]) and not (ids[0] & ids[2]) and not (ids[1] & ids[2])
    assert sum(map(len, ids)) == len(ds)
    for action in R.ACTIONS:  # stratified: 2 test and 1 validation trial per gesture
        assert a.test.actions[action] == 2 and a.val.actions[action] == 1
    c = ds.split(test=0.2, val=0.1, seed=4)
    assert [r.trial for r in c.test] != [r.trial for r in a.test]


def test_no_window_of_a_test_trial_leaks_into_training():
    ds = make_dataset(per_action=5)
    sp = ds.split(test=0.4, seed=0)
    train_windows = sp.train.windows("human", 8).complete().reshape(-1, 8 * 9)
    test_windows = sp.test.windows("human", 8).complete().reshape(-1, 8 * 9)
    train_set = {w.tobytes() for w in train_windows}
    assert not any(w.tobytes() in train_set for w in test_windows)


def test_split_keeps_a_training_trial_for_tiny_gestures():
    ds = R.InteractionDataset([make_rec(action="rocket", trial=0), make_rec(action="rocket", trial=1)])
    sp = ds.split(test=0.5, val=0.5 - 1e-9, seed=0)
    assert len(sp.train) >= 1
    with pytest.raises(R.DataError, match="test"):
        ds.split(test=0.6, val=0.5)


def test_resample_round_trip_smooth_signal():
    t = np.arange(0, 10, 1 / 30)
    x = np.stack([np.sin(2 * np.pi * 0.7 * t), np.cos(2 * np.pi * 1.1 * t)], 1)
    up = resample_array(x, 30, 40)
    t40 = np.arange(up.shape[0]) / 40
    np.testing.assert_allclose(up[:, 0], np.sin(2 * np.pi * 0.7 * t40), atol=2e-3)
    back = resample_array(up, 40, 30)
    # the output never extrapolates past the last input frame, so at most one end frame is lost
    assert x.shape[0] - 1 <= back.shape[0] <= x.shape[0]
    n = back.shape[0]
    np.testing.assert_allclose(back[10:n - 10], x[10:n - 10], atol=5e-3)


def test_resample_dataset_rate_and_mask():
    ds = make_dataset(per_action=1).resample(30.0)
    assert ds.rate_hz == 30.0
    r0 = make_dataset(per_action=1)[0]
    r = ds[0]
    assert r.n_frames == int(np.floor((r0.n_frames - 1) * 30 / 40)) + 1
    assert r.active.shape == (r.n_frames,) and r.active[0] and not r.active[-1]


def test_normaliser_fitted_on_train_only_and_round_trips():
    ds = make_dataset(per_action=4)
    sp = ds.split(test=0.25, seed=0)
    norm = sp.train.fit_normaliser(["human", "partner"], share={"partner": "human"})
    cat = np.concatenate([r["human"] for r in sp.train] + [r["partner"] for r in sp.train])
    np.testing.assert_allclose(norm.mean["human"], cat.mean(0), atol=1e-5)
    np.testing.assert_array_equal(norm.mean["human"], norm.mean["partner"])
    r = sp.test[0]
    z = norm.transform("human", r["human"])
    np.testing.assert_allclose(norm.inverse("human", z), r["human"], atol=1e-5)
    again = R.Normaliser.from_state_dict(norm.state_dict())
    np.testing.assert_array_equal(again.std["partner"], norm.std["partner"])
    with pytest.raises(R.DataError, match="channels"):
        norm.transform("human", np.zeros((3, 4)))


def test_windows_shapes_and_masks_at_trial_ends():
    recs = [make_rec(T=12, trial=0), make_rec(T=7, trial=1, seed=1)]
    w = R.make_windows(recs, "human", 5)
    assert w.x.shape == (2, 12, 5, 9) and w.lengths.tolist() == [12, 7]
    np.testing.assert_array_equal(w.x[1, 2], recs[1]["human"][2:7])
    # complete windows: t <= length - w
    assert w.step_mask[0].sum() == 8 and w.step_mask[1].sum() == 3
    assert w.step_mask[1, 2] and not w.step_mask[1, 3]
    # the partial window at t=4 of trial 1 holds frames 4..6 and 2 padded frames
    assert w.frame_mask[1, 4].tolist() == [True, True, True, False, False]
    assert np.all(w.x[1, 4, 3:] == 0)
    assert not w.frame_mask[1, 7:].any()
    assert w.complete().shape == (11, 5, 9)
    with pytest.raises(R.DataError, match="window"):
        R.make_windows(recs, "human", 0)


def test_pad_sequences():
    recs = [make_rec(T=4), make_rec(T=6, seed=2)]
    x, mask, lengths = R.pad_sequences(recs, "human")
    assert x.shape == (2, 6, 9) and mask.sum() == 10 and lengths.tolist() == [4, 6]
    assert np.all(x[0, 4:] == 0)
