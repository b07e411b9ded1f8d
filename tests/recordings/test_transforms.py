"""The human representation is causal: no frame is transformed by what comes after it."""
import numpy as np

from recordings import HUMAN_CHANNELS, Recording
from recordings.transforms import OnlineHumanFrame, causal_arm_scale, scale_arm, shoulder_frame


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
