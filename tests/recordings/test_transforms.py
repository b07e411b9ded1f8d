"""The human representation is causal: no frame is transformed by what comes after it."""
import numpy as np
import pytest

from recordings import HUMAN_CHANNELS, Recording
from recordings.errors import DataError
from recordings.transforms import (CANONICAL_SEGMENTS_M, OnlineHumanFrame, canonical_arm, causal_arm_scale, held_still,
                                   reduced_reach, reproportion_arm, scale_arm, shoulder_frame, turn_about_origin)


def _arm(T=120, seed=0, length=0.4):
    rng = np.random.default_rng(seed)
    sh = np.array([0.1, -0.2, 1.3]) + 0.01 * rng.standard_normal((T, 3))
    el = sh + np.array([0, 0, -length / 2])
    wr = el + length / 2 * np.stack([np.cos(np.linspace(0, 3, T)), np.zeros(T), np.sin(np.linspace(0, 3, T))], 1)
    return np.concatenate([sh, el, wr], 1).astype(np.float32)


def _rec(x):
    return Recording(streams={"human": x}, channels={"human": HUMAN_CHANNELS}, units={"human": "m"}, rate_hz=40.0,
                     action="hand_wave", active=np.ones(len(x), bool), source="t", trial=0)


def test_offline_representation_does_not_look_ahead():
    x = _arm()
    y = x.copy()
    y[60:] *= 3.0                     # the person changes completely after frame 59
    a = scale_arm(shoulder_frame(_rec(x))).streams["human"]
    b = scale_arm(shoulder_frame(_rec(y))).streams["human"]
    np.testing.assert_allclose(a[:60], b[:60])      # (the old median over the whole trial would differ)


def test_online_equals_offline_frame_by_frame():
    x = _arm(seed=3)
    off = scale_arm(shoulder_frame(_rec(x)), frames=20).streams["human"]
    rep = OnlineHumanFrame(frames=20)
    on = np.stack([rep(f) for f in x])
    np.testing.assert_allclose(on, off, atol=1e-5)
    s = causal_arm_scale(x, 20)
    assert np.all(s[20:] == s[19]) and abs(np.median(np.linalg.norm(off[40:, 6:9] - off[40:, 3:6], axis=1)
                                                 + np.linalg.norm(off[40:, 3:6] - off[40:, 0:3], axis=1)) - 0.55) < 0.02
    assert np.all(np.isnan(rep(np.full(9, np.nan))))
    one_inf = x[50].copy()
    one_inf[7] = -np.inf
    assert np.all(np.isnan(rep(one_inf)))
    huge = np.full(9, 1e308)     # every value finite, their sum is not: still a frame
    assert np.isfinite(OnlineHumanFrame(shoulder=False, scale=False)(huge)).all()


def test_turning_about_the_shoulder_keeps_the_arm_and_turns_it_as_stated():
    x = shoulder_frame(_rec(_arm(seed=1))).streams["human"]
    pts = x.reshape(-1, 3, 3)
    y = turn_about_origin(_rec(x), "human", yaw=0.3, pitch=-0.5).streams["human"].reshape(-1, 3, 3)
    np.testing.assert_allclose(np.linalg.norm(y, axis=-1), np.linalg.norm(pts, axis=-1), atol=1e-5)  # about the origin
    np.testing.assert_allclose(np.linalg.norm(y[:, 2] - y[:, 1], axis=-1),
                               np.linalg.norm(pts[:, 2] - pts[:, 1], axis=-1), atol=1e-5)           # the forearm's length
    point = np.tile(np.array([1.0, 0.0, 0.0], np.float32), 3)[None].repeat(2, 0)
    down = turn_about_origin(_rec(point), "human", pitch=np.pi / 2).streams["human"][0, :3]
    left = turn_about_origin(_rec(point), "human", yaw=np.pi / 2).streams["human"][0, :3]
    np.testing.assert_allclose(down, [0, 0, -1], atol=1e-6)    # a point in front goes down
    np.testing.assert_allclose(left, [0, 1, 0], atol=1e-6)     # ... or to the left (y)


def test_reproportioning_scales_each_segment_and_keeps_the_joint_directions():
    x = _arm(seed=2)
    y = reproportion_arm(_rec(x), "human", upper=1.2, fore=0.8).streams["human"]
    sh, el, wr = x[:, 0:3], x[:, 3:6], x[:, 6:9]
    sh2, el2, wr2 = y[:, 0:3], y[:, 3:6], y[:, 6:9]
    np.testing.assert_allclose(sh2, sh)
    np.testing.assert_allclose(np.linalg.norm(el2 - sh2, axis=1), 1.2 * np.linalg.norm(el - sh, axis=1), rtol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(wr2 - el2, axis=1), 0.8 * np.linalg.norm(wr - el, axis=1), rtol=1e-5)
    unit = lambda v: v / np.linalg.norm(v, axis=1, keepdims=True)
    np.testing.assert_allclose(unit(wr2 - el2), unit(wr - el), atol=1e-5)


def test_standing_still_holds_the_first_and_last_pose_and_keeps_the_motion():
    import pytest

    x = _arm(T=50)
    r = _rec(x)
    y = held_still(r, lead=7, tail=3)
    h = y.streams["human"]
    assert h.shape == (60, 9) and y.active.shape == (60,) and y.active.all()
    np.testing.assert_array_equal(h[:7], np.repeat(x[:1], 7, 0))       # the first pose, held
    np.testing.assert_array_equal(h[7:57], x)                          # the motion itself, unchanged
    np.testing.assert_array_equal(h[57:], np.repeat(x[-1:], 3, 0))     # the last pose, held
    assert held_still(r) is r
    with pytest.raises(ValueError, match="lead"):
        held_still(r, lead=-1)


def test_reduced_reach_turns_each_segment_part_of_the_way_and_keeps_the_arm():
    import pytest

    x = _arm(T=80, seed=4)
    x[:, 3:6] += np.stack([0.1 * np.sin(np.linspace(0, 2, 80)), np.zeros(80), np.zeros(80)], 1)  # the elbow moves too
    r = _rec(x)
    assert reduced_reach(r, "human", fraction=1.0) is r
    sh, el, wr = x[:, 0:3], x[:, 3:6], x[:, 6:9]
    unit = lambda v: v / np.linalg.norm(v, axis=1, keepdims=True)
    angle = lambda a, b: np.arccos(np.clip(np.sum(unit(a) * unit(b), axis=1), -1, 1))
    reaches = []
    for f in (0.0, 0.4, 0.75):
        y = reduced_reach(r, "human", fraction=f).streams["human"]
        sh2, el2, wr2 = y[:, 0:3], y[:, 3:6], y[:, 6:9]
        np.testing.assert_allclose(sh2, sh)                                                   # the shoulder's path
        np.testing.assert_allclose(np.linalg.norm(el2 - sh2, axis=1), np.linalg.norm(el - sh, axis=1), rtol=1e-5)
        np.testing.assert_allclose(np.linalg.norm(wr2 - el2, axis=1), np.linalg.norm(wr - el, axis=1), rtol=1e-5)
        for a, a2 in ((el - sh, el2 - sh2), (wr - el, wr2 - el2)):       # each segment turned f of the way from rest
            np.testing.assert_allclose(angle(a[:1], a2), f * angle(a[:1], a), atol=1e-4)
            np.testing.assert_allclose(angle(a2, a), (1 - f) * angle(a[:1], a), atol=1e-4)
        np.testing.assert_allclose(y[0], x[0], atol=1e-6)                                    # the rest pose itself
        reaches.append(np.linalg.norm(wr2 - wr2[0], axis=1).max())
    reach = np.linalg.norm(wr - wr[0], axis=1).max()
    assert reaches[0] < reaches[1] < reaches[2] < reach                                      # it reaches less far
    with pytest.raises(ValueError, match="fraction"):
        reduced_reach(r, "human", fraction=1.5)


def test_slerp_stays_on_the_sphere_at_the_stated_angle_even_between_opposite_directions():
    """``_slerp``: a fraction f of the way from a to b is a unit vector at angle f * angle(a, b)
    from a; for opposite a and b (no unique great circle) still a unit vector at f * pi."""
    from recordings.transforms import _slerp

    rng = np.random.default_rng(0)
    a = rng.normal(size=(6, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = rng.normal(size=(6, 3))
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    b[:2] = -a[:2]                                   # opposite
    b[2] = a[2]                                      # the same
    for f in (0.0, 0.25, 0.5, 0.9):
        out = _slerp(a, b, f)
        assert np.allclose(np.linalg.norm(out, axis=1), 1.0)
        full = np.arccos(np.clip(np.sum(a * b, 1), -1, 1))
        got = np.arccos(np.clip(np.sum(a * out, 1), -1, 1))
        assert np.allclose(got, f * full, atol=1e-6)
    assert np.allclose(_slerp(a, b, 1.0)[:2], b[:2])


def test_the_canonical_arm_keeps_the_directions_and_sets_the_segments():
    """``canonical_arm``: every frame's segments have the canonical lengths and the recorded
    directions; two arms of other proportions pointing the same way become the same arm; frame
    by frame online it equals the offline transform (after the shoulder frame and the scale);
    a zero-length segment is an error naming the stream and frame (online: the frame is dropped)."""
    x = scale_arm(shoulder_frame(_rec(_arm(seed=4))), frames=20).streams["human"]
    y = canonical_arm(_rec(x)).streams["human"]
    up, fo = y[:, 3:6] - y[:, 0:3], y[:, 6:9] - y[:, 3:6]
    np.testing.assert_allclose(np.linalg.norm(up, axis=1), CANONICAL_SEGMENTS_M[0], atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(fo, axis=1), CANONICAL_SEGMENTS_M[1], atol=1e-5)
    x_up, x_fo = x[:, 3:6] - x[:, 0:3], x[:, 6:9] - x[:, 3:6]
    np.testing.assert_allclose(np.sum(up * x_up, 1), np.linalg.norm(up, axis=1) * np.linalg.norm(x_up, axis=1),
                               rtol=1e-4)                                    # parallel: the same direction
    np.testing.assert_allclose(np.sum(fo * x_fo, 1), np.linalg.norm(fo, axis=1) * np.linalg.norm(x_fo, axis=1),
                               rtol=1e-4)
    np.testing.assert_allclose(y[:, :3], x[:, :3])                           # the shoulder stays
    other = reproportion_arm(_rec(x), "human", upper=1.3, fore=0.7)
    np.testing.assert_allclose(canonical_arm(other).streams["human"], y, atol=1e-5)
    assert not np.allclose(other.streams["human"], x, atol=1e-3)
    raw = _arm(seed=4)
    rep = OnlineHumanFrame(frames=20, canonical=True)
    np.testing.assert_allclose(np.stack([rep(f) for f in raw]), y, atol=1e-5)
    assert np.all(np.isnan(rep(np.full(9, np.nan))))
    flat = raw.copy()
    flat[5, 3:6] = flat[5, 0:3]
    assert np.all(np.isnan(rep(flat[5])))                                    # online: a degenerate frame is dropped
    with pytest.raises(DataError, match="zero length.*frame 5"):
        canonical_arm(_rec(flat))
