"""The lean generator reproduces the Pyro models' computations and rolls out."""
from __future__ import annotations

import numpy as np
import pytest

from evaluation.generation import Generator
from inference.data import prepare_humans
from inference.staged import human_input, load_models
from inference.run import train_run
from inference.variant import load_variant
from recordings.synthetic import synth_human_robot

ROOT = __import__("pathlib").Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("run")
    train_run(load_variant(ROOT / "configs" / "smoke.toml"), run, hhi="synthetic", hri="synthetic", progress=False)
    return run


@pytest.fixture(scope="module")
def gen_and_trial(smoke_run):
    v, m, n = load_models(smoke_run)
    rec = list(prepare_humans(synth_human_robot(seed=11, scale=0.1), v))[0]
    return Generator(m, v, n), v, m, rec


def test_filtering_matches_the_pyro_models(gen_and_trial):
    g, v, m, rec = gen_and_trial
    xh, xr = g.normalise(rec.streams["human"], rec.streams["robot"])
    z_ref, _ = m.embodiment.prior(xr[None], human_input(v, m, xh[None]))
    d_ref, _ = m.dynamics.dynamics(xh[None])
    fs = g.filtered_streams(rec.streams["human"], rec.streams["robot"])
    np.testing.assert_allclose(fs["z_robot"], z_ref[0].numpy(), atol=1e-5)
    np.testing.assert_allclose(fs["d"], d_ref[0].numpy(), atol=1e-5)


def test_anchor_predictions_start_from_the_filtered_state(gen_and_trial):
    g, v, m, rec = gen_and_trial
    anchors = [10, 30, 50]
    out = g.predict_anchors(rec.streams["human"], rec.streams["robot"], anchors, 40, samples=4, seed=3)
    assert out["robot"].shape == (3, 40, 7) and out["human"].shape == (3, 40, 9)
    assert out["robot_samples"].shape == (4, 3, 40, 7)
    # the first predicted frame is the decoded mean window of p(z^r_a | h^r_a)
    fs = g.filtered_streams(rec.streams["human"], rec.streams["robot"])
    np.testing.assert_allclose(out["robot"][:, 0], fs["robot_one_step"][anchors], atol=1e-4)
    again = g.predict_anchors(rec.streams["human"], rec.streams["robot"], anchors, 40, samples=4, seed=3)
    np.testing.assert_array_equal(again["robot_samples"], out["robot_samples"])
    assert np.std(out["robot_samples"], axis=0).mean() > 0


def test_blocks_cover_the_trial(gen_and_trial):
    g, _, _, rec = gen_and_trial
    b = g.predict_blocks(rec.streams["human"], rec.streams["robot"], observe=10, predict=30)
    T = len(rec.streams["robot"])
    assert b["starts"][:3] == [10, 50, 90] and b["starts"][-1] < T
    assert b["robot"].shape == (len(b["starts"]), 30, 7)


def test_bad_options(gen_and_trial):
    g, *_ = gen_and_trial
    st = g.initial_state(1)
    with pytest.raises(ValueError, match="stride"):
        g.rollout(st, 5, stride=99)
    with pytest.raises(ValueError, match="mode"):
        g.rollout(st, 5, mode="median")
