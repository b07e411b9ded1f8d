"""Play a joint trajectory on the simulated YuMi, with the recorded human partner beside it.

:func:`play` runs the commands at their rate through the safety filter, places the human's
arm each frame, renders, and returns the figures written to ``play.json``:

``frames``, ``rate_hz``, ``duration_s``;
``tracking_error_rad``: simulated joints against the safe commands (``mean``, ``max``,
``rms_per_joint``), after each 25 ms period;
``command_deviation_rad``: the safe commands against the requested ones (``max``);
``tool_path_m``: the simulated flange point per frame (base frame);
``closest_approach_m`` / ``closest_approach_time_s``: smallest distance between the tool
point and the human's wrist (null without a human);
``safety``: the filter's report (counts per kind and joint, first events);
``video``: the MP4 or frame folder (null with ``render="none"``).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from recordings.atomic import write_text

from .render import FrameWriter, frame_stride
from .scene import HumanPlacement, build_scene, human_half_lengths, set_human
from .sim import YumiSim


def play(robot, *, rate_hz: float = 40.0, human=None, placement: HumanPlacement | None = None,
         out_dir: str | Path | None = None, render: str = "mp4", camera: str = "side", fps: float = 20.0,
         meta: dict | None = None) -> dict:
    """Play ``robot`` ``(T, 7)`` (rad, chain order), optionally beside ``human`` ``(T, 9)``."""
    Q = np.asarray(robot, dtype=float)
    if Q.ndim != 2 or Q.shape[1] != 7 or len(Q) == 0:
        raise ValueError(f"robot trajectory must be (T, 7) joint angles with T >= 1, got {Q.shape}")
    points = None
    if human is not None:
        H = np.asarray(human, dtype=float)
        if H.ndim != 2 or H.shape[1] != 9:
            raise ValueError(f"human must be (T, 9) shoulder/elbow/wrist xyz, got {H.shape}")
        n = min(len(H), len(Q))
        Q, H = Q[:n], H[:n]
        points = (placement or HumanPlacement()).to_base(H)
    scene = build_scene(human=points is not None, placement=placement)
    sim = YumiSim(scene, rate_hz=rate_hz)
    start = Q[0] if np.all(np.isfinite(Q[0])) else None
    sim.reset(start)
    if points is not None:
        set_human(scene, points[0], half_lengths=human_half_lengths(points))
    if render != "none" and out_dir is None:
        raise ValueError("render needs out_dir")
    writer = FrameWriter(scene, Path(out_dir) if out_dir else Path("."), fmt=render, camera=camera, fps=fps)
    stride = frame_stride(rate_hz, fps)
    sent, measured, tool = [], [], []
    for t, q in enumerate(Q):
        sent.append(sim.step(q, None if points is None else points[t]))
        measured.append(sim.joints())
        tool.append(sim.tool_position())
        if t % stride == 0:
            writer.capture()
    video = writer.close()
    sent, measured, tool = np.array(sent), np.array(measured), np.array(tool)
    err = np.abs(measured - sent)
    finite = np.isfinite(Q)
    dev = np.abs(np.where(finite, Q, sent) - sent)
    result = {
        "frames": int(len(Q)), "rate_hz": float(rate_hz), "duration_s": len(Q) / float(rate_hz),
        "tracking_error_rad": {"mean": float(err.mean()), "max": float(err.max()),
                               "rms_per_joint": np.sqrt((err ** 2).mean(0)).tolist()},
        "command_deviation_rad": {"max": float(dev.max())},
        "tool_path_m": tool.round(5).tolist(),
        "closest_approach_m": None, "closest_approach_time_s": None,
        "safety": sim.safety.report.to_dict(),
        "video": video, **(meta or {}),
    }
    if points is not None:
        dist = np.linalg.norm(tool - points[:, 2], axis=1)
        k = int(np.argmin(dist))
        result["closest_approach_m"] = float(dist[k])
        result["closest_approach_time_s"] = k / float(rate_hz)
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        write_text(Path(out_dir) / "play.json", json.dumps(result, indent=1))
    return result
