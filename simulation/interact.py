"""The posterior predictive drives the simulated YuMi online, in closed loop, at 40 Hz.

Per control step ``t`` (25 ms):

1. the human partner's frame ``t`` (from a recording, streamed one frame at a time) and
   the simulated robot's measured joints ``q_t`` are consumed by the
   :class:`~evaluation.online.LeanPredictor` (filtering update);
2. it predicts the robot's next window from the posterior predictive (the means, or
   posterior-predictive sample ``k`` of ``S``); its first frame is the command for ``t+1``;
3. the command goes through the safety filter to the MuJoCo YuMi (:class:`YumiSim`),
   whose state is the robot's observed past at the next step.

The latency measured is that of steps 1-2 (the model), per step, after a warm-up. The
video is rendered afterwards from the simulator states recorded every few steps, so the
renderer's threads never compete with the loop.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from recordings.atomic import write_text

from .render import FrameWriter, frame_stride
from .scene import HumanPlacement, build_scene, human_half_lengths, set_human
from .sim import YumiSim

CONTACT_GESTURES = ("hand_shake", "rocket", "parachute")


def _render(scene, snapshots, out_dir, render: str, camera: str, fps: float):
    """Replay the recorded simulator states into a video (after the loop, off the clock)."""
    import mujoco

    writer = FrameWriter(scene, Path(out_dir) if out_dir else Path("."), fmt=render if out_dir else "none",
                         camera=camera, fps=fps, name="interact")
    for qpos, mpos, mquat in snapshots:
        scene.data.qpos[:] = qpos
        scene.data.mocap_pos[:] = mpos
        scene.data.mocap_quat[:] = mquat
        mujoco.mj_forward(scene.model, scene.data)
        writer.capture()
    return writer.close()
CONTACT_M = 0.10


def interact(predictor, human_model: np.ndarray, human_scene: np.ndarray, *, action: str,
             rate_hz: float = 40.0, robot_recorded: np.ndarray | None = None, ranges: np.ndarray | None = None,
             q0: np.ndarray | None = None, n_samples: int = 0, sample_index: int = 0,
             out_dir: str | Path | None = None, render: str = "mp4", camera: str = "side", fps: float = 20.0,
             placement: HumanPlacement | None = None, warmup: int = 20, meta: dict | None = None) -> dict:
    """Run the closed loop over a recorded human; returns (and writes) ``interact.json``.

    Args:
        predictor: a :class:`~evaluation.online.LeanPredictor`.
        human_model: ``(T, 9)`` the human in the model's representation (what it consumes).
        human_scene: ``(T, 9)`` the same human as recorded (what the scene shows).
        robot_recorded: ``(T, 7)`` the recorded robot, if any (for ``nrmsd_mean``).
        ranges: ``(7,)`` joint ranges of the training trials (NRMSD normalisation).
        n_samples, sample_index: ``0``: command the predictive mean; else sample ``k`` of ``S``.
    """
    Hm, Hs = np.asarray(human_model, float), np.asarray(human_scene, float)
    if Hm.shape != Hs.shape or Hm.ndim != 2 or Hm.shape[1] != 9:
        raise ValueError(f"human_model and human_scene must both be (T, 9), got {Hm.shape}, {Hs.shape}")
    if n_samples and not 0 <= sample_index < n_samples:
        raise ValueError(f"sample_index must be in 0..{n_samples - 1}, got {sample_index}")
    T = len(Hm)
    points = (placement or HumanPlacement()).to_base(Hs)
    scene = build_scene(human=True, placement=placement)
    sim = YumiSim(scene, rate_hz=rate_hz)
    if q0 is None:
        from recordings.synthetic.teaching import REST_POSES

        q0 = robot_recorded[0] if robot_recorded is not None else np.asarray(REST_POSES[action])
    sim.reset(q0)
    set_human(scene, points[0], half_lengths=human_half_lengths(points))
    # warm-up: the first calls touch every code path and the allocator
    predictor.reset()
    for _ in range(warmup):
        predictor.update(Hm[0], sim.joints())
        predictor.predict(n_samples)
    predictor.reset()
    stride = frame_stride(rate_hz, fps)
    snapshots = []          # (qpos, mocap_pos, mocap_quat): rendered after the loop, which stays lean
    lat, commands, sent, executed, tool = [], [], [], [], []
    executed.append(sim.joints())
    tool.append(sim.tool_position())
    for t in range(T - 1):
        q_t = sim.joints()
        t0 = time.perf_counter()
        predictor.update(Hm[t], q_t)
        win = predictor.predict(n_samples)
        cmd = win[sample_index, 0] if n_samples else win[0]
        lat.append(time.perf_counter() - t0)
        commands.append(cmd)
        sent.append(sim.step(cmd, points[t + 1]))
        executed.append(sim.joints())
        tool.append(sim.tool_position())
        if t % stride == 0:
            d = scene.data
            snapshots.append((d.qpos.copy(), d.mocap_pos.copy(), d.mocap_quat.copy()))
    video = _render(scene, snapshots, out_dir, render, camera, fps)
    lat_ms = np.array(lat) * 1e3
    sent, executed, tool = np.array(sent), np.array(executed), np.array(tool)
    lim = sim.safety.limits
    dist = np.linalg.norm(tool - points[:, 2], axis=1)
    contact = None
    if action in CONTACT_GESTURES:
        hit = np.flatnonzero(dist < CONTACT_M)
        contact = None if len(hit) == 0 else float(hit[0] / rate_hz)
    nrmsd = None
    if robot_recorded is not None and ranges is not None:
        R = np.asarray(robot_recorded, float)[:T]
        nrmsd = float((np.sqrt(((executed - R) ** 2).mean(0)) / ranges).mean())
    result = {
        "steps": int(T - 1), "rate_hz": float(rate_hz), "action": action,
        "latency_ms": {"p50": float(np.percentile(lat_ms, 50)), "p99": float(np.percentile(lat_ms, 99)),
                       "max": float(lat_ms.max()), "mean": float(lat_ms.mean())},
        "samples": int(n_samples), "sample_index": int(sample_index) if n_samples else None,
        "safety_interventions": int(sim.safety.report.total), "safety": sim.safety.report.to_dict(),
        "commands_within_limits": bool(np.all(sent >= lim.lower - 1e-9) and np.all(sent <= lim.upper + 1e-9)),
        "tracking_error_rad": {"mean": float(np.abs(executed[1:] - sent).mean()),
                               "max": float(np.abs(executed[1:] - sent).max())},
        "min_tool_wrist_distance_m": float(dist.min()),
        "min_distance_time_s": float(np.argmin(dist) / rate_hz),
        "contact_time_s": contact, "contact_threshold_m": CONTACT_M,
        "tool_wrist_distance_m": dist.round(4).tolist(),
        "nrmsd_mean": nrmsd, "video": video, **(meta or {}),
    }
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        from recordings.atomic import atomic_path

        with atomic_path(Path(out_dir) / "trajectory.npz") as tmp:
            np.savez(tmp, commands=np.array(commands), sent=sent, executed=executed, tool=tool, wrist=points[:, 2])
        write_text(Path(out_dir) / "interact.json", json.dumps(result, indent=1))
    return result
