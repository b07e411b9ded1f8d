"""One winding of the wrist for the models (``data.robot_turns = "home"``, inference/winding.py)."""
from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from inference.trained import load_run
from inference.winding import WindingPredictor, winding_of, wound
from recordings import InteractionDataset
from recordings.synthetic import synth_human_robot
from robot.model import TURN, full_turn_joints, turn_difference

J4 = 4      # chain index of ABB axis 4, the wrist joint the recorded waves hold a turn away


def _turned(rec, k: int):
    """The trial with axis 4 ``k`` turns round: the same motion in another winding."""
    r = rec.streams["robot"].astype(float).copy()
    r[:, J4] += k * TURN
    return rec.with_streams({**rec.streams, "robot": r})


def test_wound_puts_every_trial_in_the_winding_nearest_home():
    recs = list(synth_human_robot(seed=5, scale=0.1))[:4]
    home = np.array([0.9, -1.5, -2.2, 0.05, 1.37, 0.2, 1.4])
    ds = InteractionDataset([recs[0], _turned(recs[1], -1), _turned(recs[2], 1), recs[3]])
    out = wound(ds, home)
    for a, b in zip(out, ds):
        ra, rb = a.streams["robot"], b.streams["robot"]
        assert abs(ra[0, J4] - home[J4]) <= np.pi                       # starts in home's winding
        np.testing.assert_allclose(turn_difference(ra, rb), 0.0, atol=1e-4)   # the same motion
        np.testing.assert_allclose(np.delete(ra, J4, 1), np.delete(rb, J4, 1))
        assert np.array_equal(a.streams["human"], b.streams["human"])
        if abs(rb[0, J4] - home[J4]) <= np.pi:
            assert a is b                                               # already there: untouched


class _Echo:
    """A stand-in predictor: predicts the last robot frame it observed, for every step."""

    name, samples, window = "echo", True, 10

    def reset(self, **kw):
        self.seen = []

    def observe(self, human, robot, **kw):
        self.seen.append(np.asarray(robot, float).copy())
        return True

    def observe_many(self, human, robot, **kw):
        for r in robot:
            self.observe(None, r)

    def advance(self, n):
        pass

    def predict(self, horizon, *, samples=0, human=True):
        out = {"robot": np.repeat(self.seen[-1][None], horizon, 0)}
        if samples:
            out["robot_samples"] = np.repeat(out["robot"][None], samples, 0)
        return out

    def next_window(self, **kw):
        return np.repeat(self.seen[-1][None], self.window, 0)


def test_the_predictor_reads_one_winding_and_answers_in_the_robots():
    home = np.array([0.9, -1.5, -2.2, 0.05, 1.37, 0.2, 1.4])
    wave = home.copy()
    wave[J4] -= TURN                                            # a wave's start: the same wrist, a turn away
    p = WindingPredictor(_Echo(), home)
    p.reset()
    p.observe(None, wave)
    p.observe(None, wave + 0.01)
    np.testing.assert_allclose(p.inner.seen[0], home, atol=1e-12)        # the model sees home's winding
    out = p.predict(5, samples=3)
    np.testing.assert_allclose(out["robot"][-1], wave + 0.01, atol=1e-12)   # ... and answers in the robot's
    np.testing.assert_allclose(out["robot_samples"][0, 0], wave + 0.01, atol=1e-12)
    np.testing.assert_allclose(p.next_window()[0], wave + 0.01, atol=1e-12)
    assert p.name == "echo" and p.window == 10                           # everything else is the inner one's
    p.reset()                                                            # a new episode from home: no offset
    p.observe_many(None, np.stack([home, home]))
    np.testing.assert_allclose(p.predict(2)["robot"][0], home)
    np.testing.assert_array_equal(p.offset, 0.0)


def test_an_ensemble_refuses_members_that_disagree_on_the_winding():
    from inference.ensemble import EnsemblePredictor

    home = np.array([0.9, -1.5, -2.2, 0.05, 1.37, 0.2, 1.4])
    with pytest.raises(ValueError, match="robot_turns"):
        EnsemblePredictor([WindingPredictor(_Echo(), home), _Echo()])
    other = home.copy()
    other[J4] -= TURN
    with pytest.raises(ValueError, match="different windings"):
        EnsemblePredictor([WindingPredictor(_Echo(), home), WindingPredictor(_Echo(), other)])
    with pytest.raises(ValueError, match="joint flags"):
        WindingPredictor(_Echo(), home, np.zeros(6, bool))
    ens = EnsemblePredictor([WindingPredictor(_Echo(), home), WindingPredictor(_Echo(), home)])
    ens.reset()
    wave = home.copy()
    wave[J4] -= TURN
    ens.observe_many(None, np.stack([wave, wave + 0.01]))       # one winding for the members, the robot's back
    np.testing.assert_allclose(ens.members[0].seen[0], home, atol=1e-12)
    np.testing.assert_allclose(ens.predict(3)["robot"][-1], wave + 0.01, atol=1e-12)


@pytest.fixture(scope="module")
def run(smoke_run):
    return load_run(smoke_run)


def test_a_run_fitted_in_one_winding_answers_a_turned_robot_a_turn_round(run):
    """The real chain behind the wrapper: a trial and its copy with the wrist a turn round get the same
    predictions, a turn apart on that joint; a run fitted as recorded gets the wrapper nowhere."""
    def as_fitted(turns):
        tr = copy.copy(run)
        tr.variant = dataclasses.replace(run.variant, data=dataclasses.replace(run.variant.data, robot_turns=turns))
        return tr

    plain = as_fitted("recorded")
    assert not isinstance(plain.predictor(), WindingPredictor) and winding_of("x", plain) == "x"
    tr = as_fitted("home")
    rec = synth_human_robot(seed=21, scale=0.1)[0]
    H, R = run.represent(rec.streams["human"]), rec.streams["robot"].astype(float)
    outs = []
    for k in (0, -1):
        p = tr.predictor(seed=3)
        assert isinstance(p, WindingPredictor)
        p.reset(seed=3)
        Rk = R.copy()
        Rk[:, J4] += k * TURN
        for t in range(30):
            p.observe(H[t], Rk[t])
        outs.append(p.predict(20, samples=4)["robot"])
    np.testing.assert_allclose(turn_difference(outs[1], outs[0]), 0.0, atol=1e-9)
    np.testing.assert_allclose(outs[0][:, J4] - outs[1][:, J4], TURN, atol=1e-9)


def test_the_real_trials_in_one_winding(hri_path):
    """The YuMi file: stages 3-4 see axis 4 within one turn (the waves a turn round), the stored
    trials stay as recorded, and every wound trial is its recording up to whole turns."""
    from inference.data import load_source, prepare
    from inference.variant import Variant

    v = Variant()
    v = dataclasses.replace(v, data=dataclasses.replace(v.data, hri=str(hri_path), dynamics_data="hri",
                                                        robot_turns="home", hri_augment_copies=0))
    d = prepare(v, None, load_source(v.data.hri, "hri", seed=0))
    fit = np.concatenate([r.streams["robot"] for r in d.hri_fit])
    rec = np.concatenate([r.streams["robot"] for r in d.hri_train])
    assert np.ptp(rec[:, J4]) > TURN and np.ptp(fit[:, J4]) < np.pi
    np.testing.assert_allclose(turn_difference(fit, rec, full_turn_joints()), 0.0, atol=1e-4)
    assert np.abs(fit - rec).max() == pytest.approx(TURN, abs=1e-3)          # whole turns, nothing else
    assert d.robot_norm.std["robot"][J4] < 1.0                                 # one winding: a wrist's spread
