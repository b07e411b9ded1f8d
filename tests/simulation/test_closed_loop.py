"""The closed loop: the Gymnasium environment, policies, the sensor guard, the benchmark."""
from __future__ import annotations

import json

import numpy as np
import pytest

from recordings import InteractionDataset, save_hri
from recordings.synthetic import synth_human_robot
from robot import SafetyLimits
from simulation.benchmark import (Episode, ReplayPolicy, aggregate, dtw_lag_s, episode_metrics, mean_jerk, nrmsd,
                                  nrmsd_dtw, run_episode)
from simulation.env import HumanRobotEnv
from simulation.policies import MethodPolicy
from simulation.sensor import HumanGuard, SensorFaults


def test_environment_follows_the_gymnasium_api(run, trials):
    from gymnasium.utils.env_checker import check_env

    env = HumanRobotEnv(trials, home_pose=run.home_pose, ranges=run.joint_ranges)
    check_env(env, skip_render_check=True)
    obs, info = env.reset(options={"trial": 1, "start": "home"})
    np.testing.assert_allclose(obs["robot"], run.home_pose, atol=1e-6)
    obs, info = env.reset(options={"trial": 0})
    np.testing.assert_allclose(obs["robot"], trials[0].streams["robot"][0], atol=1e-6)
    assert set(info) >= {"t", "safety", "tool_wrist_m", "contact", "action", "sent"}
    # replaying the recorded robot tracks it: reward near zero, no position clamps
    rewards, done = [], False
    while not done:
        obs, r, done, trunc, info = env.step(env.recorded[env.t + 1])
        rewards.append(r)
        assert not trunc and info["safety"]["position"] == 0
    assert env.t == len(trials[0].streams["robot"]) - 1 and max(rewards) <= 0 and np.mean(rewards) > -0.01
    with pytest.raises(RuntimeError, match="ended"):
        env.step(env.recorded[0])
    with pytest.raises(ValueError, match="start"):
        env.reset(options={"start": "sideways"})
    with pytest.raises(ValueError, match="home"):
        HumanRobotEnv(trials).reset(options={"start": "home"})


def test_guard_screens_each_fault():
    g = HumanGuard(rate_hz=40.0)
    x = np.zeros(9)
    assert g(x) is not None
    assert g(np.full(9, np.nan)) is None and g.counts["missing"] == 1
    assert g(None) is None and g.counts["missing"] == 2
    step = x + 0.01
    assert g(step) is not None
    assert g(step.copy()) is None and g.counts["duplicate"] == 1          # delivered twice
    jump = step.copy()
    jump[0::3] += 0.5
    assert g(jump) is None and g.counts["outlier"] == 1                    # 0.5 m in a frame: not a person
    assert g(step + 0.02) is not None                                      # the real stream goes on
    assert g((step + 0.02).reshape(3, 3)) is None and g.counts["duplicate"] == 2   # points as rows: the same frame
    # a real fast motion that keeps going is re-acquired, never locked out
    g2 = HumanGuard(rate_hz=40.0, reacquire=3)
    g2(x)
    far = [g2(x + 1.0 + 0.001 * k) for k in range(5)]
    assert far[:3] == [None, None, None] and far[3] is not None


def test_guard_jump_is_the_numpy_formula():
    """The compiled squared jump is ``max over points of sum over xyz of (x - last)^2``, bit for
    bit; a non-finite value is -1; no last frame is 0."""
    from simulation.sensor import _largest_jump2

    rng = np.random.default_rng(0)
    for _ in range(20):
        x, last = rng.normal(size=9), rng.normal(size=9)
        d = (x - last) ** 2
        assert _largest_jump2(x, last) == float(d.reshape(-1, 3).sum(1).max())
    x[5] = np.inf
    assert _largest_jump2(x, last) == -1.0 and _largest_jump2(np.full(9, np.nan), last) == -1.0
    assert _largest_jump2(last, np.empty(0)) == 0.0


def test_policy_limits_are_np_clip_and_count_nan():
    from simulation.policies import _within

    rng = np.random.default_rng(1)
    lo, hi = -np.ones(7), np.ones(7)
    for _ in range(20):
        c = 2 * rng.normal(size=7)
        out, beyond = _within(c, lo, hi)
        np.testing.assert_array_equal(out, np.clip(c, lo, hi))
        assert beyond == bool((np.clip(c, lo, hi) != c).any())
    out, beyond = _within(np.zeros(7), lo, hi)
    assert not beyond and not out.any()
    c = np.zeros(7)
    c[3] = np.nan
    out, beyond = _within(c, lo, hi)
    assert beyond and np.isnan(out[3]) and not np.isnan(np.delete(out, 3)).any()


def test_guard_accepts_every_frame_of_the_real_trials(hri_path):
    """The outlier bound is above what the real people do: no real frame is screened out."""
    from recordings import load

    for rec in load(hri_path):
        g = HumanGuard(rate_hz=rec.rate_hz)
        for frame in rec.streams["human"]:
            g(frame)
        assert g.counts["outlier"] == 0, rec.trial


def test_the_loop_survives_its_sensor(run, trials, tmp_path):
    """A NaN frame, a burst of 10, a repeated frame, a 0.5 m jump and the stream ending early:
    the predictor is never poisoned, the robot keeps within its limits, the imputed frames are counted."""
    from simulation.interact import interact

    rec = InteractionDataset([trials[0]]).resample(run.rate_hz)[0]
    T = rec.n_frames
    faults = SensorFaults.all_of_them(T)
    stream = faults.apply(rec.streams["human"])
    res = interact(run, rec, sensor_stream=stream, out_dir=tmp_path, render="none")
    traj = np.load(tmp_path / "trajectory.npz")
    assert np.all(np.isfinite(traj["commands"])) and np.all(np.isfinite(traj["executed"]))
    lim = SafetyLimits.default()
    assert np.all(traj["sent"] >= lim.lower - 1e-9) and np.all(traj["sent"] <= lim.upper + 1e-9)
    imp = res["imputed"]
    assert imp["missing"] == 1 + 10 + (T - int(0.8 * T)) - (1 if T - 1 >= int(0.8 * T) else 0)
    assert imp["duplicate"] == 1 and imp["outlier"] >= 1
    assert json.loads((tmp_path / "interact.json").read_text())["imputed"]["imputed"] == imp["imputed"]
    assert res["reach_assist"] is None                       # paper.toml: off
    # the gated assist reads the same faulty stream (NaN, missing, repeated, jumping frames) without failing
    assisted = interact(run, rec, sensor_stream=stream, render="none", reach_radius_m=0.15)
    ra = assisted["reach_assist"]
    assert ra["gate"] == "recognised" and ra["radius_m"] == 0.15 and ra["assisted_steps"] >= 0 and ra["gated_steps"] >= 0
    assert assisted["commands_within_limits"] and np.isfinite(assisted["nrmsd_mean"])
    # the model was driven from the frames it accepted: without faults the commands differ
    clean = interact(run, rec, render="none")
    assert clean["imputed"]["imputed"] == 0 and clean["nrmsd_mean"] != res["nrmsd_mean"]
    # averaged with itself (``average_with``: the mean of the runs' predictions) it is the same robot
    twice = interact(run, rec, render="none", average_with=[run])
    assert twice["nrmsd_mean"] == pytest.approx(clean["nrmsd_mean"], abs=1e-9)


class _Const:
    """A fake method predicting a known window: frame k of the window predicted at step s is 100 s + k."""

    name, samples, told_gesture, window = "const", False, False, 3

    def reset(self, *, action=None, seed=0):
        self.s, self.action = 0, action

    def observe(self, human, robot):
        self.s += 1

    def predict(self, horizon, *, samples=0):
        return {"robot": np.tile((100.0 * self.s + np.arange(horizon))[:, None], (1, 7))}


def test_ensemble_execution_by_hand():
    pol = MethodPolicy(_Const(), execution="ensemble", ensemble_m=0.5, window=3)
    pol.reset(action="hand_wave")
    obs = {"human": np.zeros(9), "robot": np.zeros(7)}
    a1 = pol._command(obs)[0]
    assert a1 == 100.0
    a2 = pol._command(obs)[0]
    w = np.exp(-0.5 * np.arange(2))          # newest (age 0) predicts 200, the window of step 1 predicts 101
    assert a2 == pytest.approx((w[0] * 200 + w[1] * 101) / w.sum())
    pol._command(obs)
    a4 = pol._command(obs)[0]                # windows of steps 2..4 cover step 4; step 1's has run out
    w = np.exp(-0.5 * np.arange(3))
    assert a4 == pytest.approx((w[0] * 400 + w[1] * 301 + w[2] * 202) / w.sum())
    rec = MethodPolicy(_Const(), execution="receding")
    rec.reset()
    assert rec._command(obs)[0] == 100.0 and rec._command(obs)[0] == 200.0
    assert pol.method.action is None          # not told the gesture
    # commands beyond the position limits are clipped to them by the policy, and counted
    lim = SafetyLimits.default()
    clip = MethodPolicy(_Const(), execution="receding")
    clip.reset()
    for _ in range(3):
        np.testing.assert_array_equal(clip.select_action(obs), lim.upper)
    assert clip.beyond_limits == 3
    # chunk: the window's first chunk_frames frames one by one, observing every frame, then a new window
    ch = MethodPolicy(_Const(), execution="chunk", chunk_frames=2)
    ch.reset()
    assert [ch._command(obs)[0] for _ in range(5)] == [100.0, 101.0, 300.0, 301.0, 500.0]
    assert ch.method.s == 5
    full = MethodPolicy(_Const(), execution="chunk")          # default: the whole window
    full.reset()
    assert [full._command(obs)[0] for _ in range(4)] == [100.0, 101.0, 102.0, 400.0]
    with pytest.raises(ValueError, match="chunk_frames"):
        MethodPolicy(_Const(), execution="chunk", chunk_frames=4)
    with pytest.raises(ValueError, match="execution"):
        MethodPolicy(_Const(), execution="chunked")
    with pytest.raises(ValueError, match="samples"):
        MethodPolicy(_Const(), samples=3)


class _Recorder(_Const):
    """A fake method that keeps what it observed."""

    def reset(self, *, action=None, seed=0):
        super().reset(action=action, seed=seed)
        self.seen = []

    def observe(self, human, robot):
        super().observe(human, robot)
        self.seen.append((None if human is None else np.array(human), np.array(robot)))


def test_priming_observes_the_first_present_frame_again(run, trials):
    """``prime_frames = P``: before the first command the method consumes the first present frame
    P extra times (a missing first frame is not primed with); later steps observe once; and a
    trained run's policy primed equals its predictor fed the first frame P + 1 times by hand."""
    pol = MethodPolicy(_Recorder(), prime_frames=4, window=3)
    pol.reset()
    miss = {"human": np.full(9, np.nan), "robot": np.zeros(7)}
    first = {"human": np.arange(9.0) * 0.01, "robot": np.full(7, 0.2)}
    pol._command(miss)          # no present frame yet: observed once (as missing), nothing primed
    assert len(pol.method.seen) == 1 and pol.method.seen[0][0] is None and not pol.primed
    pol._command(first)
    assert len(pol.method.seen) == 1 + 4 + 1 and pol.primed
    assert all(np.array_equal(h, pol.method.seen[-1][0]) and np.array_equal(r, first["robot"])
               for h, r in pol.method.seen[1:])
    pol._command(first)
    assert len(pol.method.seen) == 7
    pol.reset()                 # a new episode primes again
    assert not pol.primed
    pol._command(first)
    assert len(pol.method.seen) == 5
    with pytest.raises(ValueError, match="prime_frames"):
        MethodPolicy(_Const(), prime_frames=-1)
    # a trained run: the [loop] declaration (or the override) reaches the policy; the command after
    # priming equals the predictor's window after observing the first frame P + 1 times
    from simulation.policies import run_policy

    assert run_policy(run).prime == run.variant.loop.prime_frames
    # the reach assist from [loop]: the budget in steps at the run's rate; a tiny positive budget is one step
    import dataclasses

    loop = run.variant.loop                                       # paper.toml's: off, gated by the recogniser when on
    assert run_policy(run).assist is None and loop.reach_radius_m == 0 and loop.reach_gate == "recognised"
    assert run_policy(run, reach_radius_m=0.15).assist.radius == 0.15
    with pytest.raises(ValueError, match="reach_radius_m"):
        run_policy(run, reach_radius_m=-0.1)
    assert run_policy(run, reach_radius_m=0.25).assist.budget == round(run.variant.loop.reach_budget_s * run.rate_hz)
    from evaluation.baselines.recognise import GestureRecogniser

    assert run_policy(run, reach_radius_m=0.25, reach_gate="none").assist.gate is None
    gated = run_policy(run, reach_radius_m=0.25).assist
    assert isinstance(gated.gate, GestureRecogniser) and set(gated.gate.actions) == {r.action for r in run.training_trials()}
    with pytest.raises(ValueError, match="reach_gate"):
        run_policy(run, reach_radius_m=0.25, reach_gate="told")
    tiny = dataclasses.replace(run.variant, loop=dataclasses.replace(run.variant.loop, reach_budget_s=0.001))
    orig = run.variant
    try:
        run.variant = tiny
        assert run_policy(run, reach_radius_m=0.25).assist.budget == 1
    finally:
        run.variant = orig
    primed = run_policy(run, prime_frames=6)
    rec = InteractionDataset([trials[0]]).resample(run.rate_hz)[0]
    obs = {"human": rec.streams["human"][0].astype(float), "robot": rec.streams["robot"][0].astype(float)}
    primed.reset()
    cmd = primed._command(obs)
    anchored = {"anchor_frames": run.variant.loop_anchor_frames}     # the loop's anchoring (paper.toml sets it apart)
    by_hand, rep = run.predictor(backend="numpy", **anchored), run.online_representation()
    by_hand.reset()
    h = rep(obs["human"])
    # the 6 priming frames stand for the time before the interaction: the interaction clock (paper.toml's
    # model.stage4_clock_s) does not tick on them; the first real frame then reads t = 0
    by_hand.observe_many(np.repeat(h[None], 6, 0), np.repeat(obs["robot"][None], 6, 0), tick=False)
    by_hand.observe(h, obs["robot"])
    np.testing.assert_allclose(cmd, by_hand.next_window()[0], atol=1e-9)
    if run.variant.model.stage4_clock_s:       # with the clock, ticking on the priming frames would differ
        ticked = run.predictor(backend="numpy", **anchored)
        ticked.reset()
        for _ in range(7):
            ticked.observe(h, obs["robot"])
        assert not np.allclose(ticked.next_window()[0], cmd, atol=1e-9)
    plain = run_policy(run, prime_frames=0)
    plain.reset()
    assert not np.allclose(plain._command(obs), cmd)


def test_metrics_by_hand():
    t = np.linspace(0, 4 * np.pi, 200)
    rec = np.stack([np.sin(t + k) for k in range(7)], 1)
    late = np.concatenate([np.repeat(rec[:1], 8, 0), rec[:-8]])          # the same motion, 0.2 s late
    ranges = np.full(7, 2.0)
    assert nrmsd(rec, rec, ranges) == 0.0
    assert nrmsd_dtw(late, rec, ranges, window=40) < 0.3 * nrmsd(late, rec, ranges)
    assert mean_jerk(np.zeros((10, 7))) == 0.0 and mean_jerk(rec) > 0
    d = np.full(200, 0.3)
    d[50:] = 0.05
    ep = Episode("m", "recorded", "0", "hand_shake", late, late[1:], late[1:], d, {"position": 0, "velocity": 2},
                 np.ones(199))
    ref = Episode("recorded", "recorded", "0", "hand_shake", rec, rec[1:], rec[1:], np.where(np.arange(200) < 40, 0.3, 0.05),
                  {}, np.ones(199))
    m = episode_metrics(ep, rec, ranges, 40.0, ref)
    assert m["contact"] and m["contact_time_error_s"] == pytest.approx(10 / 40)
    assert m["contact_delay_s"] == pytest.approx(10 / 40)          # signed: the method touches late
    assert m["dtw_lag_s"] == pytest.approx(dtw_lag_s(late, rec, ranges, 40, 40.0))
    early = Episode("m", "recorded", "0", "hand_shake", rec, rec[1:], rec[1:], d, {}, np.ones(199))
    ref_late = Episode("recorded", "recorded", "0", "hand_shake", rec, rec[1:], rec[1:],
                       np.where(np.arange(200) < 60, 0.3, 0.05), {}, np.ones(199))
    e = episode_metrics(early, rec, ranges, 40.0, ref_late)
    assert e["contact_delay_s"] == pytest.approx(-10 / 40) and e["contact_time_error_s"] == pytest.approx(10 / 40)
    agg = aggregate([m, e])
    assert agg["contact_delay_median_s"] == pytest.approx(0.0) and agg["contact_time_error_median_s"] == pytest.approx(0.25)
    assert agg["dtw_lag_mean_s"] == pytest.approx((m["dtw_lag_s"] + e["dtw_lag_s"]) / 2)
    assert m["safety_interventions"] == 2 and m["position_clamps"] == 0
    # the DTW lag: the same motion 0.2 s late reads about +0.2 s, 0.2 s ahead about -0.2 s, itself 0
    ahead = np.concatenate([rec[8:], np.repeat(rec[-1:], 8, 0)])
    assert dtw_lag_s(rec, rec, ranges, 40, 40.0) == 0.0
    assert 0.15 < dtw_lag_s(late, rec, ranges, 40, 40.0) <= 0.2 + 1e-9
    assert -0.2 - 1e-9 <= dtw_lag_s(ahead, rec, ranges, 40, 40.0) < -0.15
    wave = Episode("m", "recorded", "0", "hand_wave", late, late[1:], late[1:], d, {}, np.ones(199))
    assert episode_metrics(wave, rec, ranges, 40.0, ref)["contact"] is None      # not a contact gesture


def test_person_onset_and_the_waiting_replay_by_hand(run, trials):
    from simulation.benchmark import WaitingReplayPolicy, person_onset

    h = np.zeros((50, 9))
    h[20:, 3] = np.linspace(0.0, 0.2, 30)              # the elbow leaves its place from frame 20 on
    first = 20 + int(np.flatnonzero(np.linspace(0.0, 0.2, 30) > 0.05)[0])
    assert person_onset(h) == first and person_onset(h, 0.5) is None
    gap = h.copy()
    gap[5] = np.nan                                     # a dropped frame is not a movement
    assert person_onset(gap) == first
    with pytest.raises(ValueError, match="points"):
        person_onset(np.zeros((10, 7)))
    env = HumanRobotEnv(trials, home_pose=run.home_pose, ranges=run.joint_ranges)
    for start in ("home", "recorded"):
        ep = run_episode(env, WaitingReplayPolicy(env), 0, start)
        on = person_onset(env.human)
        assert on is not None and 1 < on < len(ep.commands)
        # held where the episode started until the onset, then the recording at its own time
        np.testing.assert_array_equal(ep.commands[:on - 1], np.repeat(ep.executed[:1], on - 1, 0))
        np.testing.assert_array_equal(ep.commands[on - 1:], env.recorded[on:])
    late = run_episode(env, WaitingReplayPolicy(env, react_frames=3), 0, "home")
    np.testing.assert_array_equal(late.commands[on + 2:], env.recorded[on + 3:])
    assert not np.array_equal(late.commands[on - 1], env.recorded[on])
    with pytest.raises(ValueError, match="react_frames"):
        WaitingReplayPolicy(env, react_frames=-1)


def test_benchmark_end_to_end(smoke_run, tmp_path):
    from simulation.closed_loop import closed_loop

    test = save_hri(InteractionDataset(list(synth_human_robot(seed=31, scale=0.1))[:2]), tmp_path / "test.npz")
    res = closed_loop([smoke_run], str(test), tmp_path / "cl",
                      methods=("hme", "hold_first", "gesture_mean", "gesture_recognised", "nearest_demo"),
                      fit_missing=False, progress=False, video_fps=4.0)
    data = json.loads((tmp_path / "cl" / "closed_loop.json").read_text())
    assert data["schema"] == "ibg.closed_loop/1"
    for m in ("hme", "hold_first", "gesture_mean", "gesture_recognised", "nearest_demo"):
        for s in ("recorded", "home"):
            e = data["methods"][m][s]
            assert {"nrmsd_mean", "nrmsd_dtw_mean", "nrmsd_wrapped_mean", "position_clamps", "safety_interventions", "contact_rate",
                    "contact_time_error_median_s", "contact_delay_median_s", "dtw_lag_mean_s", "jerk_ratio",
                    "per_trial"} <= set(e)
            assert isinstance(e["position_clamps"], int) and len(e["per_trial"]) == 2
    assert data["told_gesture"] == {"hme": False, "hold_first": False, "gesture_mean": True,
                                    "gesture_recognised": False, "nearest_demo": False}
    assert data["latency_ms"]["p50"] <= data["latency_ms"]["p99"]
    # the floor is what it says: the first pose held, scored against the recorded robot
    rec = InteractionDataset(list(synth_human_robot(seed=31, scale=0.1))[:2]).resample(40.0)
    ranges = np.asarray(data["options"]["joint_ranges_rad"])
    R = rec[0].streams["robot"].astype(float)
    assert data["methods"]["hold_first"]["recorded"]["per_trial"][0]["nrmsd"] == pytest.approx(
        nrmsd(np.repeat(R[:1], len(R), 0), R, ranges), abs=1e-4)
    assert data["reference"]["recorded"]["nrmsd_mean"] < 0.01
    # the recorded robot once its person moves, from each start (told the answer, nothing before the onset)
    assert set(data["reference"]["waiting"]) == {"recorded", "home"}
    assert len(data["reference"]["waiting"]["home"]["per_trial"]) == 2
    assert "replayed once the person moves" in (tmp_path / "cl" / "table.md").read_text()
    assert (tmp_path / "cl" / "closed_loop.png").stat().st_size > 1000
    assert all(json.loads((tmp_path / "cl" / "closed_loop.json").read_text())["videos"].values())
    assert "told the gesture" in (tmp_path / "cl" / "table.md").read_text()
    # the posterior predictive in the loop: for the sampling method only, one entry per start
    assert set(data["predictive"]) == {"hme"} and set(data["predictive"]["hme"]) == {"recorded", "home"}
    e = data["predictive"]["hme"]["home"]
    assert {"coverage_50", "coverage_90", "per_step_90", "crps_mean", "energy_score_mean", "roughness_ratio"} <= set(e)
    assert len(e["per_step_90"]) == data["predictive"]["hme"]["home"]["horizon"] and e["samples"] == 50
    assert "Posterior predictive in the loop" in (tmp_path / "cl" / "table.md").read_text()
    # every probe is followed by one marked step (the latency of those steps reported apart)
    lat = data["latency_ms"]
    assert lat["steps_after_probe"] == sum(data["predictive"]["hme"][s]["predictions"] for s in ("recorded", "home"))
    assert lat["p99_steps_after_probe"] > 0 and lat["p99_other_steps"] > 0


def test_benchmark_refuses_training_trials(tmp_path, capsys):
    from ibg.cli import main
    from inference.run import train_run
    from inference.variant import load_variant
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    path = save_hri(synth_human_robot(seed=0, scale=0.1), tmp_path / "train.npz")
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(f'base = "{root / "configs" / "smoke.toml"}"\n[train]\nsteps = 2\neval_every = 2\n'
                   "[train.stage2]\nsteps = 2\neval_every = 2\n[train.stage4]\nsteps = 2\neval_every = 2\n")
    train_run(load_variant(cfg), tmp_path / "run", hhi="synthetic", hri=str(path), progress=False)
    assert main(["closed-loop", str(tmp_path / "run"), "--hri", str(path), "--out", str(tmp_path / "o"),
                 "--no-fit", "--quiet"]) == 2
    # averaged with a run that never saw them, they are refused as long as any member trained on them
    other = save_hri(synth_human_robot(seed=5, scale=0.1), tmp_path / "other.npz")
    train_run(load_variant(cfg), tmp_path / "run_b", hhi="synthetic", hri=str(other), progress=False)
    assert main(["closed-loop", str(tmp_path / "run_b"), str(tmp_path / "run"), "--average-runs", "--hri", str(path),
                 "--out", str(tmp_path / "o2"), "--no-fit", "--quiet"]) == 2
    assert "also training trials" in capsys.readouterr().err
    assert not (tmp_path / "o2" / "closed_loop.json").exists()


class _Gauss:
    """A fake sampling method whose predictive is exactly N(recorded future, sigma^2): calibrated."""

    name, samples, told_gesture, window = "gauss", True, False, 3

    def __init__(self, env, sigma=0.05):
        self.env, self.sigma = env, sigma

    def reset(self, *, action=None, seed=0):
        self.rng = np.random.default_rng(seed)

    def observe(self, human, robot):
        pass

    def predict(self, horizon, *, samples=0):
        t = self.env.t
        mean = self.env.recorded[t + 1:t + 1 + horizon]
        mean = np.concatenate([mean, np.repeat(mean[-1:], horizon - len(mean), 0)]) if len(mean) < horizon else mean
        centre = mean + self.sigma * self.rng.standard_normal(mean.shape)   # the truth is one more draw
        out = {"robot": centre}
        if samples:
            out["robot_samples"] = centre[None] + self.sigma * self.rng.standard_normal((samples,) + mean.shape)
        return out


def test_loop_predictive_by_hand(run, trials):
    from simulation.predictive import LoopPredictive

    env = HumanRobotEnv(trials, home_pose=run.home_pose, ranges=run.joint_ranges)
    pol = MethodPolicy(_Gauss(env), execution="receding")
    probe = LoopPredictive(horizon=20, samples=200, every=5)
    run_episode(env, pol, 0, "recorded", probe=probe)
    T = len(trials[0].streams["robot"])
    assert len(probe.collected.index) == len([t for t in range(1, T) if t % 5 == 0 and t + 20 < T])
    e = probe.entry()
    # truth and samples come from one Gaussian each step: the truth is N(c, s^2) and the samples
    # N(c, s^2) around the same centre c, so the truth's quantile is uniform
    assert e["coverage_90"] == pytest.approx(e["expected_if_calibrated_90"], abs=0.03)
    assert e["coverage_50"] == pytest.approx(e["expected_if_calibrated_50"], abs=0.04)
    assert len(e["per_step_90"]) == 20 and e["horizon"] == 20 and e["predictions"] == len(probe.collected.index)
    # overconfident samples are caught
    env.reset(options={"trial": 0})
    narrow = MethodPolicy(_Gauss(env), execution="receding")
    narrow.method.predict = (lambda f: lambda h, samples=0: {k: (v if k == "robot" else
                             v.mean(0, keepdims=True) + 0.2 * (v - v.mean(0, keepdims=True)))
                             for k, v in f(h, samples=samples).items()})(narrow.method.predict)
    probe2 = LoopPredictive(horizon=20, samples=200, every=5)
    run_episode(env, narrow, 0, "recorded", probe=probe2)
    assert probe2.entry()["coverage_90"] < 0.6
    with pytest.raises(ValueError, match="samples"):
        LoopPredictive(samples=1)


def test_probing_does_not_change_the_episode(run, trials):
    from simulation.predictive import LoopPredictive

    env = HumanRobotEnv(trials, home_pose=run.home_pose, ranges=run.joint_ranges)
    pol = MethodPolicy(run.predictor(backend="numpy"), representation=run.online_representation(), execution="receding")
    plain = run_episode(env, pol, 1, "home", seed=3)
    probe = LoopPredictive(horizon=run.variant.horizon, samples=8, every=7)
    probed = run_episode(env, pol, 1, "home", seed=3, probe=probe)
    np.testing.assert_array_equal(plain.executed, probed.executed)
    assert probe.collected.robot_samples and probe.entry()["samples"] == 8


def test_average_runs_acts_as_one_method(smoke_run, tmp_path):
    """``average_runs``: the runs of the paper's method's role act as one ``hme``, the mean of
    their predictions; one run twice drives the robot exactly as that run alone."""
    from recordings.errors import DataError
    from simulation.closed_loop import closed_loop

    test = save_hri(InteractionDataset(list(synth_human_robot(seed=31, scale=0.1))[:2]), tmp_path / "test.npz")
    kw = dict(methods=("hme",), fit_missing=False, progress=False, videos=False, figures=False, predictive_samples=0,
              starts=("home",))
    one = closed_loop([smoke_run], str(test), tmp_path / "one", **kw)
    two = closed_loop([smoke_run, smoke_run], str(test), tmp_path / "two", average_runs=True, **kw)
    assert two["ensemble"]["hme"] == 2 and two["runs"]["hme"] == [str(smoke_run)] * 2
    assert "mean of 2 runs" in (tmp_path / "two" / "table.md").read_text()
    a, b = one["methods"]["hme"]["home"], two["methods"]["hme"]["home"]
    assert [t["nrmsd"] for t in a["per_trial"]] == pytest.approx([t["nrmsd"] for t in b["per_trial"]], abs=1e-9)
    with pytest.raises(DataError, match="at least 2 runs"):
        closed_loop([smoke_run], str(test), tmp_path / "bad", average_runs=True, **kw)


def test_nrmsd_with_wrist_turns_scores_two_windings_of_one_motion_alike():
    from robot.model import TURN, full_turn_joints
    from simulation.benchmark import nrmsd

    rng = np.random.default_rng(0)
    rec = np.cumsum(rng.normal(0, 0.01, (200, 7)), 0)
    ranges = np.full(7, 2.0)
    twin = rec.copy()
    twin[:, 4] += TURN                      # the same wrist, one turn round
    assert nrmsd(twin, rec, ranges) == pytest.approx(TURN / 2.0 / 7)
    assert nrmsd(twin, rec, ranges, turns=full_turn_joints()) == pytest.approx(0.0, abs=1e-12)
    near = rec + 0.05                       # no difference beyond half a turn: the plain NRMSD
    assert nrmsd(near, rec, ranges, turns=full_turn_joints()) == pytest.approx(nrmsd(near, rec, ranges))
