"""``ibg interact RUN --human PATH|synthetic [--trial K] --out DIR``: the closed loop in MuJoCo."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from recordings.errors import DataError

from .data import add_load_options, load_from_args
from .play import pick_trial


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("interact", help="the posterior predictive drives the simulated YuMi online",
                       description="Stream a human partner's frames at 40 Hz into the trained model one at a "
                                   "time; each step the robot's next window is predicted (mean or one posterior-"
                                   "predictive sample) and its next frame sent through the safety filter to the "
                                   "MuJoCo YuMi, whose state feeds back. Writes a video and DIR/interact.json.")
    p.add_argument("run", metavar="RUN", help="run directory")
    p.add_argument("--human", required=True, metavar="PATH|synthetic",
                   help="recording with a human stream, or 'synthetic' (a fresh synthetic human-robot trial)")
    p.add_argument("--trial", default="0", metavar="K", help="trial index or id (default 0)")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--samples", type=int, default=0,
                   help="posterior-predictive samples per step (default 0: command the mean)")
    p.add_argument("--sample", type=int, default=0, help="which sample to command (default 0)")
    p.add_argument("--render", choices=("mp4", "png", "none"), default="mp4")
    p.add_argument("--camera", default="side")
    p.add_argument("--fps", type=float, default=20.0)
    p.add_argument("--threads", type=int, default=1, help="torch/BLAS threads (default 1: the loop's core)")
    add_load_options(p)
    p.set_defaults(func=cmd_interact)


def human_trial(spec: str, trial: str, v, args):
    """The chosen trial, resampled to the model's rate, as recorded and as the model sees it."""
    from inference.data import prepare_humans
    from recordings import InteractionDataset
    from recordings.synthetic import synth_human_robot

    if spec == "synthetic":
        ds = synth_human_robot(seed=v.seed + 20011, scale=0.1)
    else:
        ds = load_from_args(spec, args)
    rec = pick_trial(ds, trial, source=spec)
    if "human" not in rec.streams:
        raise DataError(f"trial {rec.trial} has no human stream (streams: {sorted(rec.streams)})", source=spec,
                        field="human")
    raw = InteractionDataset([rec]).resample(v.rate_hz)[0]
    model = prepare_humans(InteractionDataset([rec]), v)[0]
    return raw, model


def cmd_interact(args: argparse.Namespace) -> int:
    import torch

    from threadpoolctl import threadpool_limits

    torch.set_num_threads(max(1, args.threads))
    threadpool_limits(max(1, args.threads))
    from evaluation.evaluate import load_run
    from evaluation.online import LeanPredictor
    from evaluation.simulation.interact import interact
    from evaluation import metrics as M
    from inference.run import load_run_data

    if args.samples < 0 or (args.samples and not 0 <= args.sample < args.samples):
        raise SystemExit("ibg interact: error: --sample must be in 0..--samples-1 (and --samples >= 0)")
    run = load_run(args.run)
    raw, model = human_trial(args.human, args.trial, run.variant, args)
    robot = raw.streams.get("robot")
    ranges = None
    if robot is not None:
        try:
            data, _ = load_run_data(run.variant)
            ranges = M.joint_ranges(list(data.hri_train) + list(data.hri_val))
        except (DataError, FileNotFoundError):
            ranges = np.ptp(robot, 0)
    pred = LeanPredictor(run.models, run.variant, run.norms)
    res = interact(pred, model.streams["human"], raw.streams["human"], action=raw.action, rate_hz=raw.rate_hz,
                   robot_recorded=robot, ranges=ranges, n_samples=args.samples, sample_index=args.sample,
                   out_dir=args.out, render=args.render, camera=args.camera, fps=args.fps,
                   meta={"run": str(args.run), "human_source": args.human, "trial": str(raw.trial)})
    print(json.dumps({k: res[k] for k in ("steps", "latency_ms", "safety_interventions", "min_tool_wrist_distance_m",
                                          "contact_time_s", "nrmsd_mean", "video")}, indent=1))
    print(f"wrote {Path(args.out) / 'interact.json'}")
    return 0
