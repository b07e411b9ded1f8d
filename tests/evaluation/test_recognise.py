"""The online gesture recogniser (open-end DTW) and the baselines that use it."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from evaluation.baselines import InteractionProMP, NearestDemonstration, RecognisedGestureMean
from evaluation.baselines.recognise import GestureRecogniser
from recordings import HUMAN_CHANNELS, ROBOT_CHANNELS, Recording


def _rec(action, human, robot=None, k=0):
    T = len(human)
    robot = np.zeros((T, 7)) if robot is None else robot
    return Recording(streams={"human": np.asarray(human, np.float32), "robot": np.asarray(robot, np.float32)},
                     channels={"human": HUMAN_CHANNELS, "robot": ROBOT_CHANNELS}, units={"human": "m", "robot": "rad"},
                     rate_hz=40.0, action=action, active=np.ones(T, bool), source="test", trial=k)


def _open_end_dtw(x, y):
    """Brute force: the full cumulative-cost matrix, the smallest entry of its last row."""
    n, m = len(x), len(y)
    D = np.full((n, m), np.inf)
    for i in range(n):
        for j in range(m):
            c = np.linalg.norm(x[i] - y[j])
            if i == 0 and j == 0:
                D[i, j] = c
                continue
            prev = [D[i - 1, j] if i else np.inf, D[i, j - 1] if j else np.inf,
                    D[i - 1, j - 1] if i and j else np.inf]
            D[i, j] = c + min(prev)
    return D[-1].min(), int(np.argmin(D[-1]))


def test_incremental_rows_are_open_end_dtw():
    rng = np.random.default_rng(0)
    demos = [_rec(a, rng.standard_normal((int(T), 9)), k=k)
             for k, (a, T) in enumerate(zip(["hand_wave", "rocket", "rocket"], [23, 31, 17]))]
    rec = GestureRecogniser(stride=1).fit(demos)
    x = rng.standard_normal((12, 9))
    for t, frame in enumerate(x):
        rec.observe(frame)
        want = {}
        for d in demos:
            cost, _ = _open_end_dtw(x[:t + 1] / rec.scale, d.streams["human"].astype(float) / rec.scale)
            want[d.action] = min(want.get(d.action, np.inf), cost)
        got = rec.scores()
        assert set(got) == {"hand_wave", "rocket"}
        np.testing.assert_allclose([got[a] for a in sorted(got)], [want[a] for a in sorted(want)], rtol=1e-9)


def test_a_prefix_of_a_demonstration_is_named_and_phased():
    t = np.linspace(0, 1, 200)[:, None]
    wave = np.hstack([np.sin(6 * np.pi * t)] * 9) * 0.2
    bump = np.hstack([t] * 9) * 0.4
    rec = GestureRecogniser(stride=2).fit([_rec("hand_wave", wave), _rec("rocket", bump, k=1)])
    assert rec.estimate() == ("hand_wave", 0.0)          # before any frame: the first gesture, phase 0
    for frame in wave[:100]:
        rec.observe(frame)
    gesture, phase = rec.estimate()
    assert gesture == "hand_wave" and abs(phase - 0.5) < 0.05
    rec.reset()
    for frame in bump[:150]:
        rec.observe(frame)
    gesture, phase = rec.estimate()
    assert gesture == "rocket" and abs(phase - 0.75) < 0.05


def test_missing_frames_are_skipped_and_keep_the_stride():
    rng = np.random.default_rng(1)
    demo = rng.standard_normal((40, 9))
    a = GestureRecogniser(stride=2).fit([_rec("rocket", demo)])
    b = GestureRecogniser(stride=2).fit([_rec("rocket", demo)])
    x = rng.standard_normal((10, 9))
    for k, frame in enumerate(x):
        a.observe(frame)
        if k == 4:
            b.advance(1)                 # frame 4 unobserved: b skips it, a uses it
        elif k == 6:
            b.observe(np.full(9, np.nan))  # a NaN frame is skipped too
        else:
            b.observe(frame)
    assert a._rows == 5 and b._rows == 3     # frames 0, 2, 4, 6, 8 are taken; b lacks 4 and 6: 0, 2, 8
    c = GestureRecogniser(stride=2).fit([_rec("rocket", demo)])
    for frame in x[[0, 1, 2, 3, 8, 9]]:      # the same three frames taken, nothing between them
        c.observe(frame)
    assert c._rows == 3 and b.scores() == c.scores() != a.scores()
    with pytest.raises(ValueError, match="stride"):
        GestureRecogniser(stride=0)
    with pytest.raises(ValueError, match="at least one training trial with an observed person"):
        # (a Recording refuses non-finite frames itself; any object with .action and .streams is fitted)
        GestureRecogniser().fit([SimpleNamespace(action="rocket", streams={"human": np.full((20, 9), np.nan)})])


def test_the_real_trials_are_recognised_from_the_person(hri_path):
    """Fitted on 24 of the YuMi file's trials, the other 8 (2 per gesture) are named from the
    person's first seconds: every one after 4 s but at most one, as the old marginal-likelihood
    recogniser of the ProMP does not (it named one gesture for every trial)."""
    import recordings as R

    ds = list(R.load(hri_path))
    test, train = ds[::4], [r for i, r in enumerate(ds) if i % 4]
    rec = GestureRecogniser().fit(train)
    old = InteractionProMP(recognition="likelihood", refresh=1).fit(train)
    hits, old_named = 0, set()
    for r in test:
        rec.reset()
        old.reset()
        for x, y in zip(r.streams["human"][:160].astype(float), r.streams["robot"][:160].astype(float)):
            rec.observe(x)
            old.observe(x, y)
        hits += rec.estimate()[0] == r.action
        old_named.add(old.estimate()[0])
    assert len({r.action for r in test}) == 4
    assert hits >= len(test) - 1
    assert len(old_named) <= 2       # the reason for the change, measured: it cannot tell the gestures apart


def test_recognised_playback_is_not_told_and_follows_the_person():
    t = np.linspace(0, 1, 120)[:, None]
    wave_h, bump_h = np.hstack([np.sin(6 * np.pi * t)] * 9) * 0.2, np.hstack([t] * 9) * 0.4
    wave_r, bump_r = np.tile(np.linspace(0, 1, 120)[:, None], (1, 7)), np.tile(np.linspace(0, -1, 120)[:, None], (1, 7))
    train = [_rec("hand_wave", wave_h, wave_r), _rec("rocket", bump_h, bump_r, k=1)]
    gm = RecognisedGestureMean().fit(train)
    assert not gm.told_gesture
    gm.reset(action="hand_wave")             # a label handed in is not used
    for x, y in zip(bump_h[:60], bump_r[:60]):
        gm.observe(x, y)
    out = gm.predict(5)
    assert out["gesture"] == "rocket"
    np.testing.assert_allclose(out["robot"], bump_r[60:65], atol=1e-6)


def test_nearest_names_the_demonstrations_and_the_frame_the_person_reached():
    rng = np.random.default_rng(2)
    demos = [_rec(a, rng.standard_normal((int(T), 9)), k=k)
             for k, (a, T) in enumerate(zip(["hand_wave", "rocket", "rocket"], [40, 52, 36]))]
    rec = GestureRecogniser(stride=2).fit(demos)
    assert rec.nearest(2) == []                          # nothing of the person seen yet
    person = demos[1].streams["human"].astype(float)[:21]   # a prefix of demonstration 1 (frames 0..20)
    for frame in person:
        rec.observe(frame)
    near = rec.nearest(3)
    assert [t for t, _ in near][0] == 1 and sorted(t for t, _ in near) == [0, 1, 2]
    assert near[0][1] == 20                              # strided rows at frames 0, 2, .., 20: frame 20 matched
    rec.observe(person[-1])                              # frame 21 is between the strided rows: one frame later
    assert rec.nearest(1) == [(1, 21)]
    rec.advance(3)
    assert rec.nearest(1) == [(1, 24)]
    # the frames are each demonstration's own: brute-force open-end DTW names the same minimiser
    x = person[::2] / rec.scale
    for t, f in near[1:]:
        y = demos[t].streams["human"].astype(float)[::2] / rec.scale
        assert f == 2 * _open_end_dtw(x, y)[1]
    with pytest.raises(ValueError, match="k must be"):
        rec.nearest(0)


def test_nearest_demonstrations_replay_the_robot_from_the_persons_phase():
    t = np.linspace(0, 1, 120)[:, None]
    wave_h, bump_h = np.hstack([np.sin(6 * np.pi * t)] * 9) * 0.2, np.hstack([t] * 9) * 0.4
    wave_r, bump_r = np.tile(np.linspace(0, 1, 120)[:, None], (1, 7)), np.tile(np.linspace(0, -1, 120)[:, None], (1, 7))
    slow_h, slow_r = bump_h[::2].repeat(2, 0), bump_r[::2].repeat(2, 0) * 2      # the same person's path, another robot
    train = [_rec("hand_wave", wave_h, wave_r), _rec("rocket", bump_h, bump_r, k=1), _rec("rocket", slow_h, slow_r, k=2)]
    nd = NearestDemonstration(k=1, stride=1).fit(train)
    assert not nd.told_gesture and nd.name == "nearest_demo"
    nd.reset(action="hand_wave")                         # a label handed in is not used
    start = np.full(7, 0.3)
    nd.observe(None, start)                              # no person yet: hold the robot where it is
    np.testing.assert_array_equal(nd.predict(4)["robot"], np.repeat(start[None], 4, 0))
    nd.reset()
    for x, y in zip(bump_h[:60], bump_r[:60]):
        nd.observe(x, y)
    out = nd.predict(5)
    assert out["gesture"] == "rocket"
    np.testing.assert_allclose(out["robot"], bump_r[60:65], atol=1e-6)    # the nearest one, from frame 60
    end = nd.predict(80)["robot"]
    np.testing.assert_allclose(end[-1], bump_r[-1], atol=1e-6)           # beyond its end it holds its last frame
    both = NearestDemonstration(k=2, stride=1).fit(train)
    both.reset()
    for x, y in zip(bump_h[:60], bump_r[:60]):
        both.observe(x, y)
    near = both.recogniser.nearest(2)
    assert [t for t, _ in near] == [1, 2]
    want = (bump_r[near[0][1] + 1 + np.arange(5)] + slow_r[near[1][1] + 1 + np.arange(5)]) / 2
    np.testing.assert_allclose(both.predict(5)["robot"], want, atol=1e-6)   # the two replays averaged
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="k must be"):
            NearestDemonstration(k=bad)


def test_the_promp_refuses_an_unknown_recognition():
    with pytest.raises(ValueError, match="recognition"):
        InteractionProMP(recognition="oracle")
