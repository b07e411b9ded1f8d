"""The actuation delay of the environment and what a policy reads as the robot's past (feedback)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from recordings import InteractionDataset, save_hri
from recordings.synthetic import synth_human_robot
from simulation.env import HumanRobotEnv
from simulation.policies import FEEDBACKS, MethodPolicy, run_policy


def _replay(env, trial, steps):
    """The recorded robot sent frame by frame: (readings (steps + 1, 7), sent (steps, 7))."""
    obs, info = env.reset(options={"trial": trial, "start": "recorded"})
    readings, sent = [obs["robot"]], []
    for _ in range(steps):
        obs, _, _, _, info = env.step(env.recorded[env.t + 1])
        readings.append(obs["robot"])
        sent.append(info["sent"])
    return np.asarray(readings), np.asarray(sent)


def test_a_delayed_command_reaches_the_controller_d_steps_later(run, trials):
    """With ``actuation_delay = D`` the controller executes at step t what was sent at t - D (the start
    pose before that): the readings are those of the undelayed arm, D steps late."""
    now = HumanRobotEnv(trials, home_pose=run.home_pose, ranges=run.joint_ranges)
    late = HumanRobotEnv(trials, home_pose=run.home_pose, ranges=run.joint_ranges, actuation_delay=3)
    steps = len(trials[0].streams["robot"]) - 1
    r0, s0 = _replay(now, 0, steps)
    r3, s3 = _replay(late, 0, steps)
    q0 = trials[0].streams["robot"][0]
    np.testing.assert_allclose(s3[:3], np.repeat(q0[None], 3, 0), atol=1e-6)     # the start pose held
    np.testing.assert_allclose(s3[3:], s0[:-3], atol=1e-9)                       # then the same commands, late
    np.testing.assert_allclose(r3[3:], r0[:-3], atol=1e-6)
    assert np.abs(r3 - r0).max() > 1e-2                                          # the arm is where it was 3 steps ago
    # a new episode starts with an empty pipe: nothing of the last episode's commands arrives
    r3b, _ = _replay(late, 0, steps)
    np.testing.assert_allclose(r3b, r3, atol=1e-9)
    for bad in (-1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="actuation_delay"):
            HumanRobotEnv(trials, actuation_delay=bad)


class _Recorder:
    """A fake method predicting a constant window (frame k: 0.01 * (s + k)) and keeping the robot frames it saw."""

    name, samples, told_gesture, window = "recorder", False, False, 3

    def reset(self, *, action=None, seed=0):
        self.s, self.seen = 0, []

    def observe(self, human, robot):
        self.s += 1
        self.seen.append(np.array(robot))

    def predict(self, horizon, *, samples=0):
        return {"robot": np.tile(0.01 * (self.s + np.arange(horizon))[:, None], (1, 7))}


def test_feedback_commands_observes_the_previous_command():
    """``feedback = "commands"``: the method reads the readings at the first step, then the policy's own previous
    command (after its limits) whatever the readings say; ``"readings"`` reads the readings."""
    readings = [np.full(7, 5.0 + t) for t in range(4)]          # beyond every limit: never a command
    pol = MethodPolicy(_Recorder(), feedback="commands")
    pol.reset()
    sent = [pol.select_action({"human": np.zeros(9), "robot": r}) for r in readings]
    seen = pol.method.seen
    np.testing.assert_array_equal(seen[0], readings[0])
    for t in range(1, 4):
        np.testing.assert_array_equal(seen[t], sent[t - 1])
    assert pol.beyond_limits == 0 and np.all(sent[1] == 0.02)
    pol.reset()                                                # a new episode reads the readings first again
    pol.select_action({"human": np.zeros(9), "robot": readings[2]})
    np.testing.assert_array_equal(pol.method.seen[0], readings[2])
    plain = MethodPolicy(_Recorder())
    plain.reset()
    for r in readings:
        plain.select_action({"human": np.zeros(9), "robot": r})
    assert plain.feedback == "readings" and all(np.array_equal(a, b) for a, b in zip(plain.method.seen, readings))
    with pytest.raises(ValueError, match="feedback"):
        MethodPolicy(_Recorder(), feedback="both")
    assert FEEDBACKS == ("readings", "commands")


def _commands(run, rec, steps, *, delay=0, **policy_kw):
    """The commands ``(steps, 7)`` of ``run``'s policy (``run_policy(run, **policy_kw)``) answering the first trial
    of ``rec`` from its recorded start, the arm ``delay`` steps late; and the policy."""
    env = HumanRobotEnv(list(rec), home_pose=run.home_pose, ranges=run.joint_ranges, actuation_delay=delay)
    pol = run_policy(run, placement=env.placement, **policy_kw)
    obs, info = env.reset(options={"trial": 0, "start": "recorded"})
    pol.reset(action=info["action"])
    out = []
    for _ in range(steps):
        a = pol.select_action(obs)
        out.append(a)
        obs, *_ = env.step(a)
    return np.asarray(out), pol


def test_a_trained_run_fed_its_commands_ignores_a_late_arm(run, trials):
    """A trained run's policy: the run's ``[loop] feedback`` unless overridden; fed its commands its commands are the
    same whatever the actuation delay (the arm's readings never reach it after the first step); fed the readings
    they differ."""
    assert run_policy(run).feedback == run.variant.loop.feedback
    rec = InteractionDataset([trials[0]]).resample(run.rate_hz)

    def commands(feedback, delay):
        return _commands(run, rec, 60, delay=delay, feedback=feedback)[0]

    np.testing.assert_allclose(commands("commands", 0), commands("commands", 2), atol=1e-12)
    assert not np.allclose(commands("readings", 0), commands("readings", 2), atol=1e-6)
    with pytest.raises(ValueError, match="feedback"):
        run_policy(run, feedback="efference")


def test_benchmark_records_feedback_and_delay(smoke_run, run, tmp_path):
    from recordings.errors import DataError
    from simulation.closed_loop import closed_loop

    test = save_hri(InteractionDataset(list(synth_human_robot(seed=31, scale=0.1))[:1]), tmp_path / "test.npz")
    res = closed_loop([smoke_run], str(test), tmp_path / "cl", methods=("hme", "hold_first"), starts=("recorded",),
                      fit_missing=False, progress=False, videos=False, figures=False, predictive_samples=0,
                      feedback="commands", actuation_delay=2)
    data = json.loads((tmp_path / "cl" / "closed_loop.json").read_text())
    assert data["options"]["feedback"] == {"hme": "commands", "hold_first": "commands"}
    assert data["options"]["actuation_delay_steps"] == 2 == res["options"]["actuation_delay_steps"]
    # the trained run's loop anchoring is recorded (a floor has none)
    assert data["options"]["anchor_frames"] == {"hme": float(run.variant.loop_anchor_frames)}
    with pytest.raises(DataError, match="--feedback"):
        closed_loop([smoke_run], str(test), tmp_path / "x", methods=("hold_first",), progress=False, feedback="later")
    with pytest.raises(DataError, match="--actuation-delay"):
        closed_loop([smoke_run], str(test), tmp_path / "x", methods=("hold_first",), progress=False, actuation_delay=-1)


def test_loop_anchor_frames_anchors_the_loop_alone(smoke_run, trials):
    """``[loop] anchor_frames`` replaces ``model.anchor_frames`` in the loop and nowhere else: a run whose loop
    anchors over 7 frames commands exactly what the same run with ``model.anchor_frames = 7`` commands, and
    something else than with the model's own anchoring; its open-loop predictor keeps the model's. -1 (the default)
    is the model's; any other negative value is refused naming the field."""
    import dataclasses

    from inference.trained import load_run
    from inference.variant import VariantError, variant_from_dict

    def with_(model=None, loop=None):
        r = load_run(smoke_run)
        v = r.variant
        if model is not None:
            v = dataclasses.replace(v, model=dataclasses.replace(v.model, anchor_frames=model))
        if loop is not None:
            v = dataclasses.replace(v, loop=dataclasses.replace(v.loop, anchor_frames=loop))
        r.variant = v
        return r

    rec = InteractionDataset([trials[0]]).resample(load_run(smoke_run).rate_hz)

    def commands(r):
        out, pol = _commands(r, rec, 40)
        return out, pol.method.anchor

    base = with_(loop=-1.0)                  # the loop takes the model's anchoring
    assert base.variant.model.anchor_frames != 7.0
    loop7, a_loop = commands(with_(loop=7.0))
    model7, a_model = commands(with_(model=7.0, loop=-1.0))
    own, a_own = commands(base)
    assert a_loop == a_model == 7.0 and a_own == base.variant.model.anchor_frames
    np.testing.assert_allclose(loop7, model7, atol=1e-12)
    assert not np.allclose(loop7, own, atol=1e-6)
    assert with_(loop=7.0).predictor().anchor == base.variant.model.anchor_frames
    assert with_(loop=7.0).variant.loop_anchor_frames == 7.0 == with_(model=7.0, loop=-1.0).variant.loop_anchor_frames
    assert variant_from_dict({}).loop.anchor_frames == -1.0
    with pytest.raises(VariantError, match="loop.anchor_frames"):
        variant_from_dict({"loop": {"anchor_frames": -0.5}})
