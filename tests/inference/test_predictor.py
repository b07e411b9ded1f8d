"""The online predictor of a trained run: reset / observe / predict / advance, in recording units."""
from __future__ import annotations

import numpy as np
import pytest

from inference.trained import load_run
from recordings.synthetic import synth_human_robot


@pytest.fixture(scope="module")
def run(smoke_run):
    return load_run(smoke_run)


@pytest.fixture(scope="module")
def trial(run):
    rec = synth_human_robot(seed=21, scale=0.1)[0]
    return run.represent(rec.streams["human"]), rec.streams["robot"].astype(float)


@pytest.mark.parametrize("backend", ["torch", "numpy"])
def test_predict_leaves_the_state_and_matches_the_other_library(run, trial, backend):
    H, R = trial
    p = run.predictor(backend=backend, seed=4)
    q = run.predictor(backend="numpy" if backend == "torch" else "torch", seed=4)
    for t in range(30):
        p.observe(H[t], R[t])
        q.observe(H[t], R[t])
    a = p.predict(40, samples=0)
    b = p.predict(40, samples=0)
    np.testing.assert_array_equal(a["robot"], b["robot"])            # predicting does not move the state
    np.testing.assert_allclose(a["robot"], q.predict(40)["robot"], atol=1e-4)
    assert a["robot"].shape == (40, 7) and a["human"].shape == (40, 9)
    s = p.predict(40, samples=6)
    assert s["robot_samples"].shape == (6, 40, 7) and s["human_samples"].shape == (6, 40, 9)
    assert s["robot_samples"].std(0).mean() > 0


def test_paths_keep_their_identity_over_time(run, trial):
    H, R = trial
    p = run.predictor(obs_noise=False)
    p.reset(seed=1)
    first = []
    for t in range(20):
        p.observe(H[t], R[t])
        first.append(p.next_window(samples=4))
    p.reset(seed=1)
    for t in range(20):
        p.observe(H[t], R[t])
        np.testing.assert_allclose(p.next_window(samples=4), first[t])   # same seed, same paths
        np.testing.assert_allclose(p.next_window(samples=4, path=t % 4), first[t][t % 4], atol=1e-6)  # one path alone
    # one path is one draw over time: its latent quantile is kept, so the paths keep their order
    # on the joint they spread most on
    W = np.stack(first)[:, :, 0]                      # (T, S, 7) first frames of each path
    j = int(np.argmax(W.std(1).mean(0)))
    ranks = np.argsort(np.argsort(W[:, :, j], 1), 1)
    assert (ranks == ranks[0]).mean() > 0.8


def test_a_missing_human_frame_never_poisons_the_state(run, trial):
    """One NaN frame used to make every later prediction NaN; now the human state holds."""
    H, R = trial
    p = run.predictor()
    for t in range(80):
        p.observe(np.full(9, np.nan) if t == 50 else H[t], R[t])
        assert np.all(np.isfinite(p.next_window()))
    assert p.missing == 1
    for t in range(80, 95):
        p.observe(None, R[t])          # a burst: the stream delivers nothing
    assert np.all(np.isfinite(p.predict(40)["robot"])) and p.missing == 16


def test_advance_consumes_the_models_own_predictions(run, trial):
    H, R = trial
    p = run.predictor(anchor_frames=0.0, smoothing=0.0)   # the chain's own predictions (anchoring and
    p.observe_many(H[:20], R[:20])                          # smoothing only change the outputs)
    pred = p.predict(10)
    q = run.predictor(anchor_frames=0.0, smoothing=0.0)
    q.observe_many(H[:20], R[:20])
    p.advance(10)
    q.observe_many(pred["human"], pred["robot"])
    np.testing.assert_allclose(p.predict(5)["robot"], q.predict(5)["robot"], atol=1e-5)


def test_python_api_fit_load_predict(tmp_path, smoke_run):
    from ibg import load

    m = load(smoke_run)
    rec = synth_human_robot(seed=5, scale=0.1)[1]
    H, R = rec.streams["human"], rec.streams["robot"]
    mean = m.predict(H, R, anchor=60, horizon=40)
    S = m.predict(H, R, anchor=60, horizon=40, samples=7)
    assert mean.shape == (40, 7) and S.shape == (7, 40, 7)
    # the human representation is applied for the caller, causally: frames after the anchor do not matter
    H2 = H.copy()
    H2[61:] += 1.0
    np.testing.assert_allclose(m.predict(H2, R, anchor=60), mean, atol=1e-6)
    np.testing.assert_allclose(m.predict(m.represent(H), R, anchor=60, represented=True), mean, atol=1e-6)
    with pytest.raises(ValueError, match="anchor"):
        m.predict(H, R, anchor=0)
    with pytest.raises(ValueError, match="same frames"):
        m.predict(H[:10], R, anchor=5)


def test_anchoring_continues_from_the_observed_frame(run, trial):
    """With anchor_frames the first predicted frame moves toward the last observed one by the
    decayed residual; observing frame by frame or all at once leaves the same residual."""
    H, R = trial
    plain, anchored = run.predictor(anchor_frames=0.0, smoothing=0.0), run.predictor(anchor_frames=5.0, smoothing=0.0)
    for t in range(40):
        plain.observe(H[t], R[t])
        anchored.observe(H[t], R[t])
    a, b = plain.predict(10)["robot"], anchored.predict(10)["robot"]
    np.testing.assert_allclose(b - a, anchored.residual * np.exp(-np.arange(1, 11) / 5.0)[:, None], atol=1e-9)
    assert np.abs(anchored.residual).max() > 0
    bulk = run.predictor(anchor_frames=5.0)
    bulk.observe_many(H[:40], R[:40])
    np.testing.assert_allclose(bulk.residual, anchored.residual, atol=1e-6)
    with pytest.raises(ValueError, match="anchor_frames"):
        run.predictor(anchor_frames=-1.0)


def test_smoothing_removes_the_jumps_between_windows(run, trial):
    """Predictive smoothing: the mean and every sample path are the unsmoothed ones filtered
    along the horizon (a Gaussian of `smoothing` frames), so the jumps between decoded windows go."""
    from scipy.ndimage import gaussian_filter1d

    from evaluation.scores import roughness

    H, R = trial
    plain, smooth = run.predictor(smoothing=0.0, seed=2), run.predictor(smoothing=3.0, seed=2)
    for t in range(40):
        plain.observe(H[t], R[t])
        smooth.observe(H[t], R[t])
    a, b = plain.predict(40, samples=5), smooth.predict(40, samples=5)
    np.testing.assert_allclose(b["robot"], gaussian_filter1d(a["robot"], 3.0, axis=0, mode="nearest"), atol=1e-9)
    np.testing.assert_allclose(b["robot_samples"], gaussian_filter1d(a["robot_samples"], 3.0, axis=1, mode="nearest"),
                               atol=1e-9)
    assert roughness(b["robot"][None]) < 0.5 * roughness(a["robot"][None])
    np.testing.assert_array_equal(plain.next_window(), smooth.next_window())     # the loop's commands are not smoothed
    with pytest.raises(ValueError, match="smoothing"):
        run.predictor(smoothing=-1.0)
