"""``closed_loop``: the benchmark of :mod:`simulation.benchmark` over runs, methods, starts and trials.

Writes ``DIR/closed_loop.json`` (schema ``ibg.closed_loop/1``, documented in
``docs/evaluation.md``), ``DIR/table.md``, ``DIR/closed_loop.png`` (executed vs recorded
joints, one trial per gesture) and one video per gesture of the paper's method
(``DIR/videos/<gesture>.mp4``). The same test trials and seeds for every method; test
trials that are training trials of the run are refused, as ``ibg evaluate`` refuses them.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from evaluation.baselines import (DTWGaussian, GestureMean, HoldFirstPose, InteractionProMP, NearestDemonstration,
                                  RecognisedGestureMean)
from evaluation.evaluate import MODEL_ROLES, averaged_members, fit_comparison_runs, load_runs, load_test_trials
from recordings import InteractionDataset
from recordings.atomic import write_text
from recordings.errors import DataError

from .benchmark import METHODS, SCHEMA, ReplayPolicy, WaitingReplayPolicy, aggregate, episode_metrics, run_episode
from .env import STARTS, HumanRobotEnv
from .policies import MethodPolicy, loop_calibration, run_policy
from .predictive import LoopPredictive
from .render import FrameWriter, frame_stride

LABELS = {"hme": "paper's method (hme)", "raw_hr": "Raw HR", "raw_r": "Raw R", "promp": "interaction ProMP",
          "gaussian": "DTW Gaussian", "hold_first": "hold the first pose (floor)",
          "gesture_mean": "per-gesture mean (floor)",
          "gesture_recognised": "per-gesture mean of the recognised gesture",
          "nearest_demo": "nearest 3 demonstrations, replayed from the person's phase", "recorded": "recorded robot, replayed",
          "waiting": "recorded robot, replayed once the person moves (told the answer)"}


def select_trials(tests: InteractionDataset, spec: str | None) -> list[int]:
    """Trial indices from ``--trials`` (``"0,3,5"`` indices or trial ids; ``None``: all)."""
    if not spec:
        return list(range(len(tests)))
    ids = [str(r.trial) for r in tests]
    out = []
    for tok in spec.split(","):
        tok = tok.strip()
        if tok in ids:
            out.append(ids.index(tok))
        elif tok.isdigit() and int(tok) < len(tests):
            out.append(int(tok))
        else:
            raise DataError(f"no test trial {tok!r} (ids: {ids})", field="--trials")
    return out


def build_policies(runs: dict, main, train, *, rate_hz: float, execution: str | None, ensemble_m: float | None,
                   samples: int, sample_index: int, methods=METHODS, chunk_frames: int | None = None,
                   prime_frames: int | None = None, reach_radius_m: float | None = None, reach_gate: str | None = None,
                   placement=None, feedback: str | None = None) -> dict:
    """``{name: MethodPolicy}`` for the benchmark's methods (baselines fitted on ``train``)."""
    out = {}
    rep = main.online_representation
    for role in MODEL_ROLES:
        if role in runs and role in methods:
            out[role] = run_policy(runs[role], rate_hz=rate_hz, execution=execution, ensemble_m=ensemble_m,
                                   chunk_frames=chunk_frames, samples=samples, sample_index=sample_index,
                                   prime_frames=prime_frames, reach_radius_m=reach_radius_m, reach_gate=reach_gate,
                                   placement=placement, feedback=feedback)
    # the ProMP is conditioned on the person alone: its robot channels would read the robot's own executed past, which
    # in closed loop is no demonstration (validation splits 100-102: 0.225 / 0.225 / 0.211 -> 0.177 / 0.155 / 0.158)
    baselines = {"promp": lambda: InteractionProMP(refresh=5, condition_robot=False),
                 "gaussian": lambda: DTWGaussian(told_gesture=False),
                 "hold_first": HoldFirstPose, "gesture_mean": GestureMean,
                 "gesture_recognised": RecognisedGestureMean, "nearest_demo": NearestDemonstration}
    for name, make in baselines.items():
        if name in methods:
            out[name] = MethodPolicy(make().fit(train), representation=rep(), rate_hz=rate_hz,
                                     execution="receding", feedback=feedback or "readings")
    return out


def closed_loop(runs: list, hri: str, out, *, starts=STARTS, trials: str | None = None, execution: str | None = None,
                ensemble_m: float | None = None, samples: int = 0, sample_index: int = 0, videos: bool = True,
                figures: bool = True, fit_missing: bool = True, methods=METHODS, seed: int = 0,
                progress: bool = True, sensor=None, video_fps: float = 20.0, predictive_samples: int = 50,
                predictive_every: int = 10, chunk_frames: int | None = None, average_runs: bool = False,
                prime_frames: int | None = None, reach_radius_m: float | None = None,
                reach_gate: str | None = None, feedback: str | None = None, actuation_delay: int = 0) -> dict:
    """Run the benchmark and write its outputs; returns ``closed_loop.json``'s content.

    ``average_runs``: every run given in the main run's part (its role: the paper's method,
    or Raw HR / Raw R when only those are given) acts as one method, the mean of their predictions (:class:`~inference.ensemble.EnsemblePredictor`;
    e.g. the seeds of one configuration); the test trials are refused if any is a training
    trial of any of them.

    ``execution``/``ensemble_m``/``chunk_frames``/``prime_frames``/``reach_radius_m``/``reach_gate`` (``None``: each run's
    ``[loop]`` declaration) apply to the trained runs; baselines command the first frame of their newest prediction.
    ``feedback`` (``None``: each run's ``[loop] feedback``; the baselines read the readings unless it is given)
    and ``actuation_delay`` (steps before a command reaches the simulated controller, for every method and the
    replayed references alike) as :mod:`simulation.policies` and :class:`~simulation.env.HumanRobotEnv` state them.
    ``predictive_samples`` (0: off) draws per probe of the closed-loop posterior predictive
    (:class:`~simulation.predictive.LoopPredictive`, every ``predictive_every`` frames, over
    the run's horizon) for every method that samples: ``predictive.<method>.<start>``.
    """
    if predictive_samples and predictive_samples < 2:
        raise DataError(f"predictive samples must be 0 (off) or >= 2, got {predictive_samples}",
                        field="--predictive-samples")
    from .policies import FEEDBACKS

    if feedback is not None and feedback not in FEEDBACKS:
        raise DataError(f"feedback must be one of {FEEDBACKS}, got {feedback!r}", field="--feedback")
    if isinstance(actuation_delay, bool) or not isinstance(actuation_delay, (int, np.integer)) or actuation_delay < 0:
        raise DataError(f"actuation delay must be a whole number of steps >= 0, got {actuation_delay!r}",
                        field="--actuation-delay")
    if predictive_every < 1:
        raise DataError(f"predictive_every must be >= 1, got {predictive_every}", field="--predictive-every")
    t_start = time.perf_counter()
    say = print if progress else (lambda *a, **k: None)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    bad = [s for s in starts if s not in STARTS]
    if bad:
        raise DataError(f"unknown start condition(s) {bad}; allowed: {STARTS}", field="--start")
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise DataError(f"unknown method(s) {bad}; allowed: {METHODS}", field="--methods")
    loaded, main, by_role = load_runs(runs)
    if main.role not in MODEL_ROLES:          # a variant under study plays the paper's method's part
        by_role["hme"] = main
    members = averaged_members(loaded, main, hri) if average_runs else main.member_runs   # an ensemble run: its fits
    part = main.role if main.role in MODEL_ROLES else "hme"     # the method the averaged runs play
    wanted = [m for m in ("raw_hr", "raw_r") if m in methods]
    fitted = fit_comparison_runs(main, by_role, out, progress=progress, roles=wanted,
                                 calibrate=False) if fit_missing and wanted else {}
    _, raw = load_test_trials(hri, main.variant, run=main)
    tests = raw.resample(main.rate_hz)
    picks = select_trials(tests, trials)
    train = main.training_trials()
    ranges = main.joint_ranges
    env = HumanRobotEnv(list(tests), home_pose=main.home_pose, ranges=ranges, sensor=sensor,
                        actuation_delay=int(actuation_delay))
    policies = build_policies({**by_role, part: members} if len(members) > 1 else by_role, main, train,
                              rate_hz=main.rate_hz, execution=execution,
                              ensemble_m=ensemble_m, samples=samples, sample_index=sample_index, methods=methods,
                              chunk_frames=chunk_frames, prime_frames=prime_frames, reach_radius_m=reach_radius_m,
                              reach_gate=reach_gate, placement=env.placement, feedback=feedback)
    say(f"closed loop: {len(policies)} methods x {len(starts)} starts x {len(picks)} trials")
    replays = {k: run_episode(env, ReplayPolicy(env), k, "recorded") for k in picks}
    result = {"schema": SCHEMA, "methods": {}, "told_gesture": {}, "reference": {}, "predictive": {}}
    ref_rows = [episode_metrics(replays[k], tests[k].streams["robot"], ranges, main.rate_hz, replays[k]) for k in picks]
    result["reference"]["recorded"] = aggregate(ref_rows)
    waiting = WaitingReplayPolicy(env)          # told the answer, nothing before the person moves
    result["reference"]["waiting"] = {
        s: aggregate([episode_metrics(run_episode(env, waiting, k, s), tests[k].streams["robot"], ranges, main.rate_hz,
                                      replays[k]) for k in picks]) for s in starts}
    shown = {}
    for k in picks:
        shown.setdefault(tests[k].action, k)
    stride = frame_stride(main.rate_hz, video_fps)
    episodes: dict = {}
    for name, pol in policies.items():
        result["told_gesture"][name] = bool(getattr(pol.method, "told_gesture", False))
        result["methods"][name] = {}
        probing = bool(predictive_samples) and bool(getattr(pol.method, "samples", False))
        for start in starts:
            rows = []
            t0 = time.perf_counter()
            probe = (LoopPredictive(horizon=main.variant.horizon, samples=predictive_samples, every=predictive_every)
                     if probing else None)
            for k in picks:
                keep = videos and name == "hme" and start == starts[0] and shown.get(tests[k].action) == k
                ep = run_episode(env, pol, k, start, seed=seed + k, snapshot_every=stride if keep else 0,
                                 warmup=20 if name == "hme" and k == picks[0] else 0, probe=probe)
                episodes[(name, start, k)] = ep
                rows.append(episode_metrics(ep, tests[k].streams["robot"], ranges, main.rate_hz, replays[k]))
            result["methods"][name][start] = aggregate(rows)
            if probe is not None and (e := probe.entry()) is not None:
                result["predictive"].setdefault(name, {})[start] = e
            a = result["methods"][name][start]
            say(f"  {name:<18} {start:<9} NRMSD {a['nrmsd_mean']:.3f} (DTW {a['nrmsd_dtw_mean']:.3f}, wrist turns "
                f"{a['nrmsd_wrapped_mean']:.3f}), "
                f"clamps {a['position_clamps']}, contact {a['contact_rate']}, {time.perf_counter() - t0:.1f} s")
    if "hme" in policies:
        eps = [episodes[("hme", s, k)] for s in starts for k in picks]
        lat = np.concatenate([e.latency_ms for e in eps])
        after = np.concatenate([e.after_probe for e in eps])
        result["latency_ms"] = {"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
                                "max": float(lat.max()), "steps": int(len(lat)), "samples": int(samples),
                                "execution": policies["hme"].execution, "note": "the paper's method's select_action per step "
                                "(screen, representation, filtering update, prediction, ensembling), one thread"}
        if after.any():     # a probe's draws leave the caches cold for the step after it: both sides reported
            result["latency_ms"].update(
                steps_after_probe=int(after.sum()), p99_steps_after_probe=float(np.percentile(lat[after], 99)),
                p99_other_steps=float(np.percentile(lat[~after], 99)) if (~after).any() else None)
    result["test_trials"] = {"source": hri, "trials": [str(tests[k].trial) for k in picks],
                             "actions": [tests[k].action for k in picks], "count": len(picks)}
    result["runs"] = {role: str(r.path) for role, r in by_role.items()}
    if len(members) > 1:
        result["runs"][part] = [str(r.path) for r in members]
        result["ensemble"] = {part: len(members), "note": f"{part} is the mean of these runs' predictions "
                              "(inference.ensemble.EnsemblePredictor)"}
    result["runs_fitted_here"] = fitted
    result["options"] = {"starts": list(starts),
                         "execution": {n: p.execution for n, p in policies.items()},
                         "ensemble_m": {n: p.m for n, p in policies.items() if p.execution == "ensemble"},
                         "chunk_frames": {n: p.chunk for n, p in policies.items() if p.execution == "chunk"},
                         "prime_frames": {n: p.prime for n, p in policies.items() if p.prime},
                         "feedback": {n: p.feedback for n, p in policies.items()},
                         "anchor_frames": {role: float(r.variant.loop_anchor_frames) for role, r in by_role.items()
                                           if role in policies},
                         "actuation_delay_steps": int(actuation_delay),
                         "reach_assist": {n: p.assist.settings() for n, p in policies.items() if p.assist is not None},
                         "samples": samples, "sample_index": sample_index, "seed": seed,
                         "predictive_samples": predictive_samples, "predictive_every": predictive_every,
                         "calibration": {role: loop_calibration(r)[1] for role, r in by_role.items()
                                         if role in policies},
                         "home_pose_rad": main.home_pose.tolist(), "joint_ranges_rad": ranges.tolist(),
                         "contact_m": 0.10, "dtw_window_s": 1.0}
    if videos and "hme" in policies:
        result["videos"] = write_videos(env, episodes, shown, starts[0], out / "videos", fps=video_fps)
    if figures:
        result["figures"] = [write_figure(out / "closed_loop.png", episodes, tests, shown, starts[0], main.rate_hz)]
    result["seconds"] = round(time.perf_counter() - t_start, 1)
    write_text(out / "table.md", table(result))
    write_text(out / "closed_loop.json", json.dumps(result, indent=1))
    return result


def write_videos(env: HumanRobotEnv, episodes: dict, shown: dict, start: str, folder: Path, fps: float = 20.0) -> dict:
    """One MP4 per gesture of the paper's method, replayed from recorded simulator states."""
    import mujoco

    videos = {}
    for action, k in shown.items():
        ep = episodes.get(("hme", start, k))
        if ep is None or not ep.snapshots:
            continue
        w = FrameWriter(env.scene, folder, fmt="mp4", camera="side", fps=fps, name=action)
        d = env.scene.data
        for qpos, mpos, mquat in ep.snapshots:
            d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = qpos, mpos, mquat
            mujoco.mj_forward(env.scene.model, d)
            w.capture()
        videos[action] = w.close()
    return videos


def figure(episodes: dict, tests, shown: dict, start: str, rate_hz: float):
    """Executed vs recorded joints (the 3 most varying), one trial per gesture, every method."""
    import matplotlib.pyplot as plt

    names = list(dict.fromkeys(n for n, s, _ in episodes if s == start))
    fig, axes = plt.subplots(len(shown), 3, figsize=(12, 2.6 * len(shown)), squeeze=False)
    for row, (action, k) in enumerate(shown.items()):
        R = tests[k].streams["robot"]
        t = np.arange(len(R)) / rate_hz
        for col, j in enumerate(np.argsort(R.var(0))[::-1][:3]):
            ax = axes[row, col]
            ax.plot(t, R[:, j], "k", lw=1.6, label="recorded")
            for c, n in enumerate(names):
                ep = episodes[(n, start, k)]
                ax.plot(t[:len(ep.executed)], ep.executed[:, j], lw=0.9, color=f"C{c}", label=n)
            ax.set_title(f"{action} (trial {tests[k].trial}), joint {j + 1}", fontsize=8)
    axes[0, 0].legend(fontsize=6, ncol=2)
    fig.suptitle(f"closed loop from the {start} start: executed joints (rad) vs the recorded robot", fontsize=9)
    return fig


def write_figure(path: Path, episodes, tests, shown, start, rate_hz) -> str:
    import matplotlib

    matplotlib.use("Agg")
    from evaluation.report import save_png

    return save_png(figure(episodes, tests, shown, start, rate_hz), path)


def _f(x, nd=3):
    return "-" if x is None else f"{x:.{nd}f}"


def _signed(x, nd=2):
    return "-" if x is None else f"{x:+.{nd}f}"


def _row(label: str, told: str, start: str, a: dict, beyond) -> str:
    """One table row of an aggregate (``aggregate``'s keys)."""
    return (f"| {label} | {told} | {start} | {_f(a['nrmsd_mean'])} | {_f(a['nrmsd_dtw_mean'])} | "
            f"{_f(a.get('nrmsd_wrapped_mean'))} | {a['position_clamps']} | {a['safety_interventions']} | {beyond} | {_f(a['contact_rate'], 2)} | "
            f"{_f(a['contact_time_error_median_s'], 2)} | {_signed(a['dtw_lag_mean_s'])} \\| "
            f"{_signed(a['contact_delay_median_s'])} | {_f(a['jerk_ratio'], 2)} |")


def table(result: dict) -> str:
    """Markdown: one row per method and start."""
    starts = result["options"]["starts"]
    lines = ["# Closed loop: the simulated YuMi answers held-out people", "",
             f"Test trials: {result['test_trials']['count']} ({result['test_trials']['source']}). NRMSD of the "
             "executed against the recorded joints over the whole trial (RMSD / joint range, mean over joints); DTW: "
             "after alignment within 1 s; wrist turns: with the differences of ABB axes 4 and 6 taken modulo a full turn "
             "(the recorded waves hold axis 4 one turn away from the other gestures, the same wrist). Contact: tool within 0.10 m of the wrist, over the shake and fist-bump "
             "trials where the replayed recorded robot makes contact. *Told the gesture*: only the gesture_mean floor.",
             "", "| method | told the gesture | start | NRMSD | NRMSD (DTW) | NRMSD (wrist turns) | position clamps | "
             "interventions | "
             "commands beyond limits (clipped by the policy) | contact | contact time error (median, s) | "
             "late by (DTW lag, mean s \\| contact delay, median s) | jerk ratio |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    ref = result["reference"]["recorded"]
    labels = dict(LABELS)
    for name, k in (result.get("ensemble") or {}).items():
        if name in labels:
            labels[name] = f"{labels[name]}, mean of {k} runs"
    for name, a in (result.get("options", {}).get("reach_assist") or {}).items():
        if name in labels:      # an engineering layer, not the method itself: say so in the row
            gate = ", gesture-gated" if a.get("gate", "none") != "none" else ""
            labels[name] = f"{labels[name]} + reach assist ({a['radius_m']:.2f} m{gate})"
    lines.append(f"| {LABELS['recorded']} | - | recorded | {_f(ref['nrmsd_mean'])} | {_f(ref['nrmsd_dtw_mean'])} | "
                 f"{_f(ref.get('nrmsd_wrapped_mean'))} | {ref['position_clamps']} | {ref['safety_interventions']} | - | {_f(ref['contact_rate'], 2)} | - | - | 1.00 |")
    for s, a in (result["reference"].get("waiting") or {}).items():    # what waiting for the person costs
        lines.append(_row(LABELS["waiting"], "-", s, a, "-"))
    for name, by_start in result["methods"].items():
        for s in starts:
            a = by_start.get(s)
            if not a:
                continue
            told = "yes" if result["told_gesture"].get(name) else "no"
            lines.append(_row(labels.get(name, name), told, s, a, a["commands_beyond_limits"]))
    if result.get("predictive"):
        lines += ["", "## Posterior predictive in the loop", "",
                  "Every few frames each sampling method draws futures of the robot from its closed-loop state (its "
                  "own executed past) and they are scored against what the recorded robot did next. Calibrated: "
                  "coverage near the expected value (quantiles of S draws); CRPS and energy score lower is better.",
                  "", "| method | start | probes | coverage 50 % | coverage 90 % (expected) | 90 % at step 1 / last | "
                  "CRPS | energy score | roughness ratio |", "|---|---|---|---|---|---|---|---|---|"]
        def row(label, s, e, expected):
            ps = e["per_step_90"]
            exp = f" ({_f(e['expected_if_calibrated_90'], 2)})" if expected else ""
            return (f"| {label} | {s} | {e['predictions']} | {_f(e['coverage_50'], 2)} | "
                    f"{_f(e['coverage_90'], 2)}{exp} | {_f(ps[0], 2)} / {_f(ps[-1], 2)} | {_f(e.get('crps_mean'))} | "
                    f"{_f(e.get('energy_score_mean'), 2)} | {_f(e.get('roughness_ratio'), 1)} |")

        for name, by_start in result["predictive"].items():
            for s in starts:
                e = by_start.get(s)
                if not e:
                    continue
                lines.append(row(LABELS.get(name, name), s, e, True))
                if isinstance(e.get("raw"), dict):
                    lines.append(row(f"{LABELS.get(name, name)}, uncalibrated", s, e["raw"], False))
    if "latency_ms" in result:
        lat = result["latency_ms"]
        lines += ["", f"Latency of the paper's method per step (one thread): p50 {lat['p50']:.3f} ms, "
                      f"p99 {lat['p99']:.3f} ms ({lat['samples']} samples, {lat['execution']})."]
        if lat.get("steps_after_probe") and lat.get("p99_other_steps") is not None:
            lines[-1] += (f" The {lat['steps_after_probe']} steps right after a predictive probe (its draws leave the "
                          f"caches cold): p99 {lat['p99_steps_after_probe']:.3f} ms; the others p99 "
                          f"{lat['p99_other_steps']:.3f} ms.")
    return "\n".join(lines) + "\n"
