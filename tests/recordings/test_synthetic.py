"""The synthetic human-human generator: statistics, oscillations, roles, determinism."""
import numpy as np
import pytest
from scipy import signal

import recordings as R
from recordings.synthetic import PAPER_HHI_STATS, SynthConfig, synth_human_human

WRIST = slice(6, 9)


@pytest.fixture(scope="module")
def synth():
    return synth_human_human(seed=7)


def test_counts_and_duration_ranges_match_the_paper(synth):
    assert dict(synth.actions) == {a: n for a, (n, _, _) in PAPER_HHI_STATS.items()}
    for action, (_, lo, hi) in PAPER_HHI_STATS.items():
        d = [r.duration_s for r in synth.filter(action=action)]
        assert lo - 0.05 <= min(d) and max(d) <= hi + 0.05
        assert max(d) - min(d) > 0.5 * (hi - lo)  # durations really vary
    assert synth.rate_hz == 40.0


def _oscillation_signal(rec, who):
    """The gesture's oscillating coordinate of the wrist (own frame), lightly smoothed."""
    x = rec[who]
    if rec.action == "hand_wave":  # sideways motion of the wrist relative to the elbow
        s = x[:, 7] - x[:, 4]
    else:  # shake: up and down; parachute: sideways
        s = x[:, {"hand_shake": 8, "parachute": 7}[rec.action]]
    return signal.savgol_filter(s, 9, 2)


def _count_cycles(sig, rate=40.0):
    """Oscillation peaks counted from the signal alone.

    The dominant frequency f0 comes from the periodogram of the signal's derivative
    (which favours the oscillation over the slow reach and lowering). Peak prominence is
    measured within one period (``wlen``), so the reach and lowering do not count, and a
    peak counts where its prominence exceeds half that of the strongest three.
    """
    freqs, pxx = signal.periodogram(np.diff(sig), fs=rate)
    band = (freqs > 0.4) & (freqs < 3.0)
    f0 = freqs[band][np.argmax(pxx[band])]
    _, props = signal.find_peaks(sig, prominence=0.0, wlen=int(rate / f0) | 1)
    prom = props["prominences"]
    return int(np.sum(prom > 0.5 * np.sort(prom)[-3:].mean()))


@pytest.mark.parametrize("action", ["hand_wave", "hand_shake", "parachute"])
def test_oscillation_cycles_counted_from_the_signal(synth, action):
    counted = []
    for rec in synth.filter(action=action):
        who = rec.meta["leader"] or "human"
        n = _count_cycles(_oscillation_signal(rec, who))
        counted.append(n)
        assert abs(n - rec.meta["cycles"]) <= 1, (rec.trial, n, rec.meta["cycles"])
    counted = np.array(counted)
    assert np.mean((counted >= 3) & (counted <= 6)) >= 0.9
    assert len(set(counted)) >= 3  # the count varies over trials


def _pair_frame_wrist(rec, who):
    """The wrist in the leader-follower pair frame's vertical/lateral axes (own-frame z, y)."""
    return rec[who][:, WRIST]


@pytest.mark.parametrize("action", ["hand_wave", "parachute"])
def test_follower_lags_behind_leader(synth, action):
    lags = []
    for rec in synth.filter(action=action):
        leader = rec.meta["leader"]
        follower = "partner" if leader == "human" else "human"
        col = 2 if action == "parachute" else 1
        a = np.diff(rec[leader][:, 6 + col])
        b = np.diff(rec[follower][:, 6 + col])
        if action == "hand_wave":  # mirrored: the follower's left-right is the leader's right-left
            a = np.diff(rec[leader][:, 7] - rec[leader][:, 4])
            b = np.diff(rec[follower][:, 7] - rec[follower][:, 4])
        cc = signal.correlate(b - b.mean(), a - a.mean(), mode="full")
        lag = signal.correlation_lags(len(b), len(a), mode="full")[np.argmax(cc)]
        lags.append(lag / rec.rate_hz)
        assert lag > 0, (rec.trial, lag)
    assert 0.05 < np.median(lags) < 0.5


def test_equal_role_gestures_share_frequency(synth):
    for rec in synth.filter(action="hand_shake")[:10]:
        f = []
        for who in ("human", "partner"):
            s = _oscillation_signal(rec, who)
            freqs, pxx = signal.periodogram(s, fs=rec.rate_hz)
            f.append(freqs[np.argmax(pxx)])
        assert abs(f[0] - f[1]) < 0.15


def test_same_seed_same_data_other_seed_differs():
    a = synth_human_human(seed=3, scale=0.05)
    b = synth_human_human(seed=3, scale=0.05)
    c = synth_human_human(seed=4, scale=0.05)
    for ra, rb in zip(a, b):
        np.testing.assert_array_equal(ra["human"], rb["human"])
        np.testing.assert_array_equal(ra["partner"], rb["partner"])
    assert not np.array_equal(a[0]["human"][:10], c[0]["human"][:10])


def test_geometry_is_plausible(synth):
    for rec in synth[::10]:
        for who in ("human", "partner"):
            x = rec[who]
            upper = np.linalg.norm(x[:, 3:6] - x[:, 0:3], axis=1)
            fore = np.linalg.norm(x[:, 6:9] - x[:, 3:6], axis=1)
            assert 0.22 < np.median(upper) < 0.36 and 0.2 < np.median(fore) < 0.32
            assert np.all(x[:, 1] < -0.1)  # right shoulder on the right
            assert x[rec.active, 6].max() > 0.3 or rec.action == "hand_wave"  # reaches forward
        assert not rec.active[-1] and rec.active[0]


def test_round_trip_through_the_hhi_writer(tmp_path):
    ds = synth_human_human(seed=1, scale=0.05)
    path = R.save_hhi(ds, tmp_path / "syn.npz")
    back = R.load(path)
    assert R.detect_format(path) == "hhi"
    assert len(back) == len(ds) and [r.action for r in back] == [r.action for r in ds]
    np.testing.assert_array_equal(back[0]["partner"], ds[0]["partner"])
    np.testing.assert_array_equal(back[0].active, ds[0].active)
    assert back[0].split is None


def test_bad_config():
    with pytest.raises(ValueError, match="unknown action"):
        SynthConfig(stats={"fist_bump": (3, 1.0, 2.0)})
