"""``ibg interact RUN --human PATH|synthetic [--trial K] --out DIR``: one closed-loop interaction in MuJoCo,
and ``ibg closed-loop RUN [RUN ...] --hri TEST --out DIR``: the closed-loop benchmark."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from recordings.errors import DataError

from .data import add_load_options, load_from_args
from .play import pick_trial


def _at_least_zero(kind):
    """An argparse type: a ``kind`` (int or float) >= 0, refused with the value named."""
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}") from None
        if not value >= 0:
            raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
        return value
    return parse


def _loop_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--execution", choices=("receding", "ensemble", "chunk"), default=None,
                   help="command the first frame of each new window (receding), average the windows that cover "
                        "the next frame (ensemble) or execute a window's first frames before decoding the next "
                        "(chunk); default: the run's [loop] execution")
    p.add_argument("--chunk-frames", type=int, default=None, metavar="K",
                   help="chunk execution: frames of each window executed (default: the run's [loop] chunk_frames, "
                        "else the window)")
    p.add_argument("--ensemble-m", type=float, default=None,
                   help="ensemble weights exp(-m * age) (default: the run's [loop] ensemble_m)")
    p.add_argument("--prime-frames", type=_at_least_zero(int), default=None, metavar="P",
                   help="the model consumes the first frame P extra times before its first command, as if "
                        "person and robot had stood still (default: the run's [loop] prime_frames)")
    p.add_argument("--reach-radius", type=_at_least_zero(float), default=None, metavar="M",
                   help="reach assist (ours, not the paper's method): within M metres of the person's wrist the "
                        "commanded tool point is pulled onto it (0: off; default: the run's [loop] reach_radius_m)")
    p.add_argument("--reach-gate", choices=("none", "recognised"), default=None,
                   help="what holds the reach assist back: recognised: it acts only while a gesture recogniser "
                        "(fitted on the run's training people, told nothing) names the shake or a fist bump; none: "
                        "never (default: the run's [loop] reach_gate)")
    p.add_argument("--feedback", choices=("readings", "commands"), default=None,
                   help="what the run reads as the robot's own past: the simulator's joint readings, or its own "
                        "previous command (an efference copy, which a late reading does not disturb); default: the "
                        "run's [loop] feedback")
    p.add_argument("--actuation-delay", type=_at_least_zero(int), default=0, metavar="D",
                   help="steps (25 ms each at 40 Hz) before a command reaches the simulated controller, as a real "
                        "arm's transport and controller delay (default 0)")
    p.add_argument("--samples", type=int, default=0,
                   help="posterior-predictive paths per step (default 0: command the mean)")
    p.add_argument("--sample", type=int, default=0, help="which path to command (default 0)")
    p.add_argument("--threads", type=int, default=1, help="torch/BLAS threads (default 1: the loop's core)")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("interact", help="the trained model drives the simulated YuMi online",
                       description="Stream a human partner's frames at 40 Hz into the trained model one at a "
                                   "time; each step the robot's next frame is predicted (the mean or one posterior-"
                                   "predictive path) and sent through the safety filter to the MuJoCo YuMi, whose "
                                   "joints feed back. Writes a video and DIR/interact.json.")
    p.add_argument("run", metavar="RUN", help="run directory")
    p.add_argument("--average-with", nargs="+", default=[], metavar="RUN",
                   help="further runs (e.g. other seeds of RUN's configuration): the robot is commanded the mean of "
                        "every run's prediction")
    p.add_argument("--human", required=True, metavar="PATH|synthetic",
                   help="recording with a human stream, or 'synthetic' (a fresh synthetic human-robot trial)")
    p.add_argument("--trial", default="0", metavar="K", help="trial index or id (default 0)")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--start", choices=("recorded", "home"), default="recorded",
                   help="start at the trial's first recorded robot pose, or at the run's home pose")
    p.add_argument("--faults", action="store_true",
                   help="inject sensor faults into the human stream (a NaN frame, a 10-frame burst, a repeated "
                        "frame, a 0.5 m jump, the stream ending early)")
    p.add_argument("--render", choices=("mp4", "png", "none"), default="mp4")
    p.add_argument("--camera", default="side")
    p.add_argument("--fps", type=float, default=20.0)
    _loop_options(p)
    add_load_options(p)
    p.set_defaults(func=cmd_interact)

    c = sub.add_parser("closed-loop", help="the closed-loop benchmark on held-out trials",
                       description="Every method (the paper's method, Raw HR, Raw R, the interaction ProMP, the DTW "
                                   "Gaussian, the floors hold_first, gesture_mean (told the gesture), gesture_recognised and "
                                   "nearest_demo) "
                                   "drives the simulated YuMi "
                                   "through the safety filter over every test trial, seeing only the person and the "
                                   "simulator's joints. Writes DIR/closed_loop.json, DIR/table.md, a figure and one "
                                   "video per gesture of the paper's method.")
    c.add_argument("runs", nargs="+", metavar="RUN", help="run directories (the first paper-method run is 'hme')")
    c.add_argument("--hri", required=True, metavar="TEST", help="held-out human-robot trials (a path or synthetic)")
    c.add_argument("--out", required=True, metavar="DIR")
    c.add_argument("--start", choices=("recorded", "home", "both"), default="both",
                   help="start condition(s) (default both)")
    c.add_argument("--trials", default=None, metavar="K,K,...", help="test trial indices or ids (default all)")
    c.add_argument("--methods", default=None, metavar="NAME,...", help="a subset of the methods (default all)")
    c.add_argument("--no-fit", action="store_true", help="do not fit missing Raw HR / Raw R variants")
    c.add_argument("--no-videos", action="store_true", help="skip the videos")
    c.add_argument("--predictive-samples", type=int, default=50, metavar="S",
                   help="posterior-predictive draws per probe of the loop's own state, scored against the recorded "
                        "robot (0: off; default 50)")
    c.add_argument("--predictive-every", type=int, default=10, metavar="N",
                   help="probe the predictive every N frames (default 10)")
    c.add_argument("--average-runs", action="store_true",
                   help="the runs of the paper's method's role (e.g. seeds of one configuration) act as one method, "
                        "hme: the mean of their predictions (a deep ensemble; its predictive the mixture of theirs)")
    c.add_argument("--quiet", action="store_true")
    _loop_options(c)
    c.set_defaults(func=cmd_closed_loop)


def _threads(n: int) -> None:
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(max(1, n))
    threadpool_limits(max(1, n))


def human_trial(spec: str, trial: str, v, args):
    """The chosen trial, resampled to the model's rate, as recorded."""
    from recordings import InteractionDataset
    from recordings.synthetic import synth_human_robot

    if spec == "synthetic":
        ds = synth_human_robot(seed=v.seed + 20011, scale=0.1)
    else:
        ds = load_from_args(spec, args)
    rec = pick_trial(ds, trial, source=spec)
    for stream in ("human", "robot"):
        if stream not in rec.streams:
            raise DataError(f"trial {rec.trial} has no {stream} stream (streams: {sorted(rec.streams)})", source=spec,
                            field=stream)
    return InteractionDataset([rec]).resample(v.rate_hz)[0]


def cmd_interact(args: argparse.Namespace) -> int:
    from inference.trained import load_run
    from simulation.interact import interact
    from simulation.sensor import SensorFaults

    _threads(args.threads)
    if args.samples < 0 or (args.samples and not 0 <= args.sample < args.samples):
        raise SystemExit("ibg interact: error: --sample must be in 0..--samples-1 (and --samples >= 0)")
    run = load_run(args.run)
    rec = human_trial(args.human, args.trial, run.variant, args)
    stream = SensorFaults.all_of_them(rec.n_frames).apply(rec.streams["human"]) if args.faults else None
    res = interact(run, rec, start=args.start, samples=args.samples, sample_index=args.sample,
                   execution=args.execution or run.variant.loop.execution,
                   ensemble_m=run.variant.loop.ensemble_m if args.ensemble_m is None else args.ensemble_m,
                   sensor_stream=stream, out_dir=args.out, chunk_frames=args.chunk_frames,
                   prime_frames=args.prime_frames, reach_radius_m=args.reach_radius, reach_gate=args.reach_gate,
                   feedback=args.feedback, actuation_delay=args.actuation_delay,
                   render=args.render, camera=args.camera, fps=args.fps,
                   average_with=[load_run(r) for r in args.average_with],
                   meta={"run": str(args.run), "human_source": args.human, "trial": str(rec.trial),
                         "faults": bool(args.faults), "average_with": list(args.average_with)})
    print(json.dumps({k: res[k] for k in ("steps", "latency_ms", "safety_interventions", "min_tool_wrist_distance_m",
                                          "contact_time_s", "nrmsd_mean", "imputed", "video")}, indent=1))
    print(f"wrote {Path(args.out) / 'interact.json'}")
    return 0


def cmd_closed_loop(args: argparse.Namespace) -> int:
    from simulation.benchmark import METHODS
    from simulation.closed_loop import closed_loop

    _threads(args.threads)
    starts = ("recorded", "home") if args.start == "both" else (args.start,)
    methods = METHODS if not args.methods else tuple(m.strip() for m in args.methods.split(","))
    res = closed_loop(args.runs, args.hri, args.out, starts=starts, trials=args.trials, execution=args.execution,
                      ensemble_m=args.ensemble_m, samples=args.samples, sample_index=args.sample,
                      videos=not args.no_videos, fit_missing=not args.no_fit, methods=methods,
                      progress=not args.quiet, predictive_samples=args.predictive_samples, chunk_frames=args.chunk_frames,
                      predictive_every=args.predictive_every, average_runs=args.average_runs,
                      prime_frames=args.prime_frames, reach_radius_m=args.reach_radius, reach_gate=args.reach_gate,
                      feedback=args.feedback, actuation_delay=args.actuation_delay)
    print((Path(args.out) / "table.md").read_text())
    print(f"wrote {Path(args.out) / 'closed_loop.json'} ({res['seconds']} s)")
    return 0
