"""The reach assist: a task-space pull onto the person's wrist, only near it."""
from __future__ import annotations

import numpy as np
import pytest

from robot import HumanPlacement, Yumi, facts
from simulation.assist import ReachAssist
from simulation.policies import MethodPolicy


def _frame(wrist_base, placement=HumanPlacement(), shoulder=np.zeros(3)):
    """A tracker frame (shoulder, elbow, wrist) whose wrist lands on ``wrist_base`` (robot base)."""
    w = (np.asarray(wrist_base) - np.asarray(placement.shoulder_m)) @ placement.rotation() + shoulder
    return np.concatenate([shoulder, (shoulder + w) / 2, w])


def test_assist_pulls_near_the_wrist_and_nowhere_else():
    yumi, q = Yumi(), facts().home.copy()
    tool = yumi.tool_position(q)
    a = ReachAssist(radius_m=0.25, gain=0.5, full_m=0.10, max_step_rad=1.0)     # no cap here
    near = tool + np.array([0.0, 0.06, 0.0])
    out = a(_frame(near), q)
    d0, d1 = np.linalg.norm(near - tool), np.linalg.norm(near - yumi.tool_position(out))
    assert d1 == pytest.approx(0.5 * d0, rel=0.05)        # half the offset at full gain (within 0.10 m)
    assert a.steps == 1
    mid = tool + np.array([0.0, 0.0, 0.175])             # halfway along the ramp: w = 0.5
    assert a.weight(0.175) == pytest.approx(0.5)
    out = a(_frame(mid), q)
    assert np.linalg.norm(mid - yumi.tool_position(out)) == pytest.approx(0.175 * (1 - 0.25), rel=0.05)
    far = tool + np.array([0.3, 0.0, 0.0])
    np.testing.assert_array_equal(a(_frame(far), q), q)  # beyond the radius: untouched
    nan = _frame(near)
    nan[7] = np.nan
    np.testing.assert_array_equal(a(nan, q), q)          # a missing frame: untouched
    assert a.steps == 2
    a.reset()
    assert a.steps == 0


def test_assist_caps_the_step_and_reads_the_shoulder_causally():
    yumi, q = Yumi(), facts().home.copy()
    tool = yumi.tool_position(q)
    a = ReachAssist(radius_m=0.3, gain=1.0, full_m=0.2, max_step_rad=0.01)
    out = a(_frame(tool + np.array([0.0, 0.15, 0.0])), q)
    assert np.abs(out - q).max() == pytest.approx(0.01)
    # the wrist is placed relative to the shoulder of the first frame received, not of each frame
    b = ReachAssist(radius_m=0.25)
    first = _frame(tool, shoulder=np.array([0.1, 0.0, 0.0]))
    np.testing.assert_allclose(b.wrist(first), tool, atol=1e-12)
    moved = first.copy()
    moved[0:3] += 0.05                                    # the shoulder moves, the wrist does not
    np.testing.assert_allclose(b.wrist(moved), tool, atol=1e-12)
    # a budget of 2 steps: the third call leaves the command alone
    c = ReachAssist(radius_m=0.25, budget_steps=2)
    near = _frame(tool + np.array([0.0, 0.05, 0.0]))
    assert [not np.array_equal(c(near, q), q) for _ in range(3)] == [True, True, False] and c.steps == 2
    for kw, field in (({"radius_m": 0.0}, "radius_m"), ({"radius_m": 0.2, "budget_steps": 0}, "budget_steps"),
                      ({"radius_m": 0.2, "gain": 1.5}, "gain"),
                      ({"radius_m": 0.2, "full_m": 0.2}, "full_m"), ({"radius_m": 0.2, "max_step_rad": 0}, "max_step")):
        with pytest.raises(ValueError, match=field):
            ReachAssist(**kw)


class _Hold:
    """A fake method commanding a fixed pose."""

    name, samples, told_gesture, window = "hold", False, False, 3

    def __init__(self, q):
        self.q = q

    def reset(self, *, action=None, seed=0):
        pass

    def observe(self, human, robot):
        pass

    def predict(self, horizon, *, samples=0):
        return {"robot": np.tile(self.q, (horizon, 1))}


def test_policy_applies_the_assist_before_the_limits():
    yumi, q = Yumi(), facts().home.copy()
    near = yumi.tool_position(q) + np.array([0.0, 0.05, 0.0])
    pol = MethodPolicy(_Hold(q), assist=ReachAssist(radius_m=0.25), window=3)
    pol.reset()
    cmd = pol.select_action({"human": _frame(near), "robot": q})
    assert np.linalg.norm(yumi.tool_position(cmd) - near) < 0.05
    assert pol.assist.steps == 1
    plain = MethodPolicy(_Hold(q), window=3)
    plain.reset()
    np.testing.assert_allclose(plain.select_action({"human": _frame(near), "robot": q}), q)


class _Gate:
    """A fake recogniser naming a fixed gesture; remembers what it was shown."""

    actions = ("hand_shake", "hand_wave")

    def __init__(self, gesture):
        self.gesture, self.seen, self.resets = gesture, [], 0

    def reset(self):
        self.resets += 1
        self.seen = []

    def observe(self, frame):
        self.seen.append(frame)

    def estimate(self):
        return self.gesture, 0.5


def test_gate_holds_the_pull_back_unless_the_recognised_gesture_touches():
    yumi, q = Yumi(), facts().home.copy()
    near = _frame(yumi.tool_position(q) + np.array([0.0, 0.05, 0.0]))
    wave = ReachAssist(radius_m=0.25, gate=_Gate("hand_wave"))
    np.testing.assert_array_equal(wave(near, q), q)       # a waving hand is never reached into
    assert wave.steps == 0 and wave.gated == 1 and not wave.open()
    assert wave.settings()["gate"] == "recognised" and ReachAssist(radius_m=0.25).settings() == {
        "radius_m": 0.25, "gain": 0.2, "max_step_rad": 0.02, "budget_steps": None, "target_m": 0.0, "gate": "none"}
    shake = ReachAssist(radius_m=0.25, gate=_Gate("hand_shake"))
    assert not np.array_equal(shake(near, q), q) and shake.steps == 1 and shake.gated == 0
    # out of reach the gate is not consulted: nothing is counted as held back
    far = _frame(yumi.tool_position(q) + np.array([0.4, 0.0, 0.0]))
    wave(far, q)
    assert wave.gated == 1
    # the gate reads what the policy hands it (the method's representation), and a new episode resets it
    class Double:                  # a stand-in representation: the gate must see its output, not the raw frame
        def reset(self):
            pass

        def __call__(self, f):
            return f * 2.0

    pol = MethodPolicy(_Hold(q), assist=ReachAssist(radius_m=0.25, gate=_Gate("hand_shake")), window=3,
                       representation=Double())
    pol.reset()
    pol.select_action({"human": near, "robot": q})
    np.testing.assert_allclose(pol.assist.gate.seen[-1], near * 2.0)
    pol.reset()
    assert pol.assist.gate.seen == [] and pol.assist.gate.resets >= 2
    with pytest.raises(ValueError, match="contact gestures"):
        ReachAssist(radius_m=0.25, gate=_Gate("hand_wave"), contact_gestures=("rocket",))


def test_recogniser_gate_on_real_people(hri_path):
    """The real recogniser as the gate: from a held-back wave trial's person it keeps the pull off at
    the end of the trial, from a held-back shake's it lets it act (fitted on the other trials)."""
    import recordings as R
    from evaluation.baselines.recognise import GestureRecogniser

    recs = list(R.load(hri_path))
    test = {a: next(r for r in recs if r.action == a) for a in ("hand_wave", "hand_shake")}
    rest = [r for r in recs if all(r is not t for t in test.values())]
    for action, rec in test.items():
        a = ReachAssist(radius_m=0.25, gate=GestureRecogniser().fit(rest))
        for frame in rec.streams["human"]:
            a.observe(frame)
        assert a.open() == (action == "hand_shake"), action


def test_target_distance_stops_the_pull_short_of_the_wrist():
    yumi, q = Yumi(), facts().home.copy()
    tool = yumi.tool_position(q)
    a = ReachAssist(radius_m=0.25, gain=0.5, max_step_rad=1.0, target_m=0.05)
    near = tool + np.array([0.0, 0.08, 0.0])
    out = a(_frame(near), q)       # half of the 0.03 m beyond the target: 0.065 m from the wrist
    assert np.linalg.norm(near - yumi.tool_position(out)) == pytest.approx(0.065, rel=0.05)
    inside = tool + np.array([0.0, 0.04, 0.0])
    np.testing.assert_array_equal(a(_frame(inside), q), q)          # already within the target: left alone
    assert a.steps == 1
    for bad in (-0.01, 0.10, 0.2):
        with pytest.raises(ValueError, match="target_m"):
            ReachAssist(radius_m=0.25, target_m=bad)
