"""One closed-loop interaction: a trained run answers one recorded person in the simulator.

``ibg interact`` and notebook 05 call :func:`interact`: the person's frames stream at the
trial's rate into :class:`~simulation.env.HumanRobotEnv`; the run acts through
:class:`~simulation.policies.MethodPolicy` (screening the stream, the causal human
representation, the numpy chain, the execution mode); every command passes the safety
filter. The latency measured is the policy's per step, after a warm-up. The video is
rendered afterwards from simulator states recorded every few steps, so the renderer's
threads never compete with the loop.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from recordings.atomic import atomic_path, write_text

from .benchmark import ReplayPolicy, episode_metrics, run_episode
from .env import CONTACT_M, HumanRobotEnv
from .policies import run_policy
from .render import FrameWriter, frame_stride


def interact(run, rec, *, start: str = "recorded", samples: int = 0, sample_index: int = 0,
             execution: str | None = None, ensemble_m: float | None = None, sensor_stream: np.ndarray | None = None,
             out_dir: str | Path | None = None, render: str = "mp4", camera: str = "side", fps: float = 20.0,
             warmup: int = 20, meta: dict | None = None, chunk_frames: int | None = None,
             average_with=(), prime_frames: int | None = None, reach_radius_m: float | None = None,
             reach_gate: str | None = None, feedback: str | None = None, actuation_delay: int = 0) -> dict:
    """Run the closed loop over one recorded trial; returns (and writes) ``interact.json``.

    Args:
        run: a :class:`~inference.trained.TrainedRun`.
        rec: the trial as recorded (``human``; ``robot`` for the start pose and the scores),
            at the run's rate.
        sensor_stream: ``(T, Dh)`` what the tracker delivers, if not the recording itself
            (faults injected, :class:`~simulation.sensor.SensorFaults`).
        samples, sample_index: ``0``: command the predictive mean; else path ``k`` of ``S``.
        execution, ensemble_m, chunk_frames, prime_frames, reach_radius_m, reach_gate: how the windows become commands
            (default: the run's ``[loop]``).
        feedback: what the run reads as the robot's past, ``"readings"`` or ``"commands"`` (default: the run's
            ``[loop] feedback``; :mod:`simulation.policies`).
        actuation_delay: steps before a command reaches the simulated controller (:class:`~simulation.env.HumanRobotEnv`).
        average_with: further trained runs; with them the robot is commanded the mean of every
            run's prediction (:class:`~inference.ensemble.EnsemblePredictor`).
    """
    env = HumanRobotEnv([rec], home_pose=run.home_pose, ranges=run.joint_ranges,
                        sensor=None if sensor_stream is None else (lambda k: sensor_stream),
                        actuation_delay=actuation_delay)
    policy = run_policy([run, *average_with] if average_with else run, rate_hz=rec.rate_hz, execution=execution,
                        ensemble_m=ensemble_m, chunk_frames=chunk_frames, samples=samples, sample_index=sample_index,
                        prime_frames=prime_frames, reach_radius_m=reach_radius_m, reach_gate=reach_gate,
                        placement=env.placement, feedback=feedback)
    stride = frame_stride(rec.rate_hz, fps) if out_dir is not None and render != "none" else 0
    ep = run_episode(env, policy, 0, start, snapshot_every=stride, warmup=warmup)
    replay = run_episode(env, ReplayPolicy(env), 0, "recorded")
    m = episode_metrics(ep, rec.streams["robot"].astype(float), run.joint_ranges, rec.rate_hz, replay)
    video = None
    if stride:
        import mujoco

        w = FrameWriter(env.scene, Path(out_dir), fmt=render, camera=camera, fps=fps, name="interact")
        d = env.scene.data
        for qpos, mpos, mquat in ep.snapshots:
            d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = qpos, mpos, mquat
            mujoco.mj_forward(env.scene.model, d)
            w.capture()
        video = w.close()
    lim = env.sim.safety.limits
    lat = ep.latency_ms
    dist = ep.tool_wrist_m
    result = {
        "steps": int(len(ep.commands)), "rate_hz": float(rec.rate_hz), "action": rec.action, "start": start,
        "execution": policy.execution, "feedback": policy.feedback, "actuation_delay_steps": env.actuation_delay,
        "latency_ms": {"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
                       "max": float(lat.max()), "mean": float(lat.mean())},
        "samples": int(samples), "sample_index": int(sample_index) if samples else None,
        "safety_interventions": int(env.sim.safety.report.total), "safety": env.sim.safety.report.to_dict(),
        "commands_within_limits": bool(np.all(ep.sent >= lim.lower - 1e-9) and np.all(ep.sent <= lim.upper + 1e-9)),
        "tracking_error_rad": {"mean": float(np.abs(ep.executed[1:] - ep.sent).mean()),
                               "max": float(np.abs(ep.executed[1:] - ep.sent).max())},
        "min_tool_wrist_distance_m": float(dist.min()), "min_distance_time_s": float(np.argmin(dist) / rec.rate_hz),
        "contact_time_s": m["contact_time_s"], "reference_contact_time_s": m["reference_contact_time_s"],
        "contact_threshold_m": CONTACT_M, "tool_wrist_distance_m": dist.round(4).tolist(),
        "nrmsd_mean": m["nrmsd"], "nrmsd_dtw": m["nrmsd_dtw"], "nrmsd_wrapped": m["nrmsd_wrapped"], "dtw_lag_s": m["dtw_lag_s"],
        "contact_delay_s": m["contact_delay_s"], "jerk_ratio": m["jerk_ratio"],
        "imputed": ep.imputed, "video": video,
        "reach_assist": None if policy.assist is None else {      # ours, not the paper's method: say when it acted
            **policy.assist.settings(), "assisted_steps": ep.assisted, "gated_steps": ep.gated},
        **(meta or {}),
    }
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        with atomic_path(Path(out_dir) / "trajectory.npz") as tmp:
            np.savez(tmp, commands=ep.commands, sent=ep.sent, executed=ep.executed,
                     tool_wrist_m=dist, recorded=rec.streams["robot"])
        write_text(Path(out_dir) / "interact.json", json.dumps(result, indent=1))
    return result
