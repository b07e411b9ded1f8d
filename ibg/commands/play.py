"""``ibg play --robot TRAJECTORY_OR_RECORDING [--trial K] [--human RECORDING] --out DIR``."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from recordings.errors import DataError

from .data import add_load_options, load_from_args


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("play", help="play a joint trajectory on the simulated YuMi",
                       description="Play a robot joint trajectory (a recording's robot stream, or a (T, 7) .npy "
                                   "of joint angles in chain order) on the MuJoCo YuMi at its rate, through the "
                                   "safety filter, beside the human partner; renders off-screen and writes "
                                   "DIR/play.json.")
    p.add_argument("--robot", required=True, metavar="TRAJECTORY_OR_RECORDING",
                   help="a recording (.npz, raw YuMi folder) or a (T, 7) .npy trajectory")
    p.add_argument("--trial", default="0", metavar="K",
                   help="trial index (0-based) or trial id such as hand_wave#2 (default 0)")
    p.add_argument("--human", default=None, metavar="RECORDING",
                   help="recording with the human partner (default: the robot recording's own human stream)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (video or frames, play.json)")
    p.add_argument("--rate", type=float, default=None, help="rate (Hz) of a .npy trajectory (default 40)")
    p.add_argument("--render", choices=("mp4", "png", "none"), default="mp4", help="output (default mp4)")
    p.add_argument("--camera", default="side", help="camera: side, robot_left or overview (default side)")
    p.add_argument("--fps", type=float, default=20.0, help="video frame rate (default 20)")
    add_load_options(p)
    p.set_defaults(func=cmd_play)


def pick_trial(ds, trial: str, *, source: str):
    recs = list(ds)
    if trial.lstrip("-").isdigit():
        k = int(trial)
        if not 0 <= k < len(recs):
            raise DataError(f"trial index {k} out of range: {len(recs)} trials", source=source, field="--trial")
        return recs[k]
    for r in recs:
        if str(r.trial) == trial:
            return r
    raise DataError(f"no trial {trial!r}; trials are {[str(r.trial) for r in recs][:12]}...", source=source,
                    field="--trial")


def load_robot(path: str, args) -> tuple[np.ndarray, float, object]:
    """A ``(T, 7)`` trajectory, its rate, and the recording it came from (or None)."""
    p = Path(path)
    if p.suffix == ".npy":
        if not p.exists():
            raise DataError("no such file", source=path)
        Q = np.load(p, allow_pickle=False)
        if Q.ndim != 2 or Q.shape[1] != 7:
            raise DataError(f"a trajectory is (T, 7) joint angles (rad, chain order); got {Q.shape}", source=path)
        return Q.astype(float), float(args.rate or 40.0), None
    rec = pick_trial(load_from_args(path, args), args.trial, source=path)
    if "robot" not in rec.streams:
        raise DataError(f"trial {rec.trial} has no robot stream (streams: {sorted(rec.streams)})", source=path,
                        field="robot")
    return rec.streams["robot"].astype(float), float(rec.rate_hz), rec


def cmd_play(args: argparse.Namespace) -> int:
    from simulation import play

    Q, rate, rec = load_robot(args.robot, args)
    human = None
    if args.human:
        hrec = pick_trial(load_from_args(args.human, args), args.trial, source=args.human)
        if "human" not in hrec.streams:
            raise DataError("no human stream", source=args.human, field="human")
        if abs(hrec.rate_hz - rate) > 1e-6:
            from recordings.resample import resample_recording

            hrec = resample_recording(hrec, rate)
        human = hrec.streams["human"]
    elif rec is not None and "human" in rec.streams:
        human = rec.streams["human"]
    meta = {"robot_source": args.robot, "human_source": args.human or (args.robot if human is not None else None),
            "trial": None if rec is None else str(rec.trial), "action": None if rec is None else rec.action}
    res = play(Q, rate_hz=rate, human=human, out_dir=args.out, render=args.render, camera=args.camera,
               fps=args.fps, meta=meta)
    summary = {k: res[k] for k in ("frames", "closest_approach_m", "video")}
    summary["tracking_error_max_rad"] = res["tracking_error_rad"]["max"]
    summary["safety_interventions"] = res["safety"]["total"]
    print(json.dumps(summary))
    print(f"wrote {Path(args.out) / 'play.json'}")
    return 0
