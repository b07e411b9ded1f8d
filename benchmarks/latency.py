"""Per-step latency of a trained run as a closed-loop policy, with and without the compiled kernels.

    python benchmarks/latency.py RUN --hri TEST [--trials 0,1] [--samples 100] [--repeats 2] [--feedback commands]

Drives the simulated YuMi (``simulation.HumanRobotEnv``) over the test trials from both
starts, one thread, and times every step (after a warm-up), as ``ibg closed-loop`` does:

* ``policy``: ``select_action`` -- screening the tracker's frame, the online human
  representation, the model's update and its command (what ``latency_ms`` of
  ``closed_loop.json`` reports);
* ``model``: the model's part of it alone (``observe`` and the next mean window);
* ``samples``: the policy commanding posterior-predictive path 0 of ``--samples`` paths
  (only that path is decoded: the same window);
* ``predictive``: the model's update and all ``--samples`` paths' next windows decoded
  (the whole posterior predictive of the next window, every step). 0: neither is timed.

Each is measured with the numba kernels of :mod:`pgm.kernels` and with the numpy mirrors
(the previous code path) in the same run, alternating per trial so that both see the
same machine load; prints p50 / p99 per path and their ratio. (The human guard's jump and
the policy's limits are compiled in both paths; the model's step and the ensemble's frame
arithmetic, :data:`inference.predictor.COMPILED_IO`, follow the kernels' switch.) The simulator steps between
the policy's steps (as in the loop: the model's weights are no longer in the nearest caches).
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np


def _episode(env, policy, trial, start, *, model_only: bool, samples: int = 0):
    obs, info = env.reset(options={"trial": trial, "start": start})
    policy.reset(action=info["action"], seed=0)
    for _ in range(3):                       # warm-up: every code path once, then the episode from the start
        policy.select_action(obs)
    policy.reset(action=info["action"], seed=0)
    out, done, a = [], False, None
    method = policy.method
    while not done:
        if model_only and policy.primed:
            frame = policy.guard(obs["human"])
            frame = policy.rep(frame) if frame is not None and policy.rep is not None else frame
            robot = a if policy.feedback == "commands" and a is not None else obs["robot"]    # as the policy reads it
            t0 = time.perf_counter()
            method.observe(frame, robot)
            a = method.next_window()[0]
            if samples:
                method.next_window(samples=samples)
            out.append(time.perf_counter() - t0)
            a = np.clip(a, policy.lower, policy.upper)
        else:
            t0 = time.perf_counter()
            a = policy.select_action(obs)
            if not model_only:
                out.append(time.perf_counter() - t0)
        obs, _, done, _, _ = env.step(a)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run")
    ap.add_argument("--hri", required=True, help="test trials (.npz), not training trials of the run")
    ap.add_argument("--trials", default=None, help="indices, e.g. 0,1 (default: all)")
    ap.add_argument("--samples", type=int, default=100, help="posterior-predictive paths for the 'samples' path (0: skip)")
    ap.add_argument("--repeats", type=int, default=1, help="passes over the trials")
    ap.add_argument("--feedback", choices=("readings", "commands"), default=None,
                    help="what the run reads as the robot's past (default: the run's [loop] feedback)")
    args = ap.parse_args()
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(1)
    threadpool_limits(1)
    from evaluation.evaluate import load_test_trials
    from inference.trained import load_run
    from pgm import kernels
    from simulation.env import STARTS, HumanRobotEnv
    from simulation.policies import run_policy

    run = load_run(args.run)
    _, raw = load_test_trials(args.hri, run.variant, run=run)
    tests = raw.resample(run.rate_hz)
    picks = [int(t) for t in args.trials.split(",")] if args.trials else list(range(len(tests)))
    env = HumanRobotEnv(list(tests), home_pose=run.home_pose, ranges=run.joint_ranges)
    members = run.member_runs
    make = lambda **kw: run_policy(members if len(members) > 1 else run, rate_hz=run.rate_hz,
                                   placement=env.placement, feedback=args.feedback, **kw)
    paths = {"policy": (make(), False, 0), "model": (make(), True, 0)}
    if args.samples:
        paths["samples"] = (make(samples=args.samples, sample_index=0), False, 0)
        paths["predictive"] = (make(), True, args.samples)
    if not kernels.AVAILABLE:
        print("numba is not installed: only the numpy path is timed")
    codes = ("kernels", "numpy") if kernels.AVAILABLE else ("numpy",)
    times = {(p, c): [] for p in paths for c in codes}
    t_all = time.perf_counter()
    for _ in range(args.repeats):
        for k in picks:
            for start in STARTS:
                for code in codes:
                    for name, (pol, model_only, s) in paths.items():
                        if code == "numpy":
                            with kernels.disabled():
                                times[(name, code)] += _episode(env, pol, k, start, model_only=model_only, samples=s)
                        else:
                            times[(name, code)] += _episode(env, pol, k, start, model_only=model_only, samples=s)
    print(f"{run.path}: {len(members)} member(s), {len(picks)} trials x {len(STARTS)} starts x {args.repeats}, "
          f"{time.perf_counter() - t_all:.0f} s")
    summary = {}
    for name in paths:
        row = {}
        for code in codes:
            ms = np.asarray(times[(name, code)]) * 1e3
            row[code] = {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)),
                         "max": float(ms.max()), "steps": int(len(ms))}
        line = "  ".join(f"{c}: p50 {row[c]['p50']:.3f} ms, p99 {row[c]['p99']:.3f} ms" for c in codes)
        if len(codes) == 2:
            line += (f"  (numpy / kernels: p50 {row['numpy']['p50'] / row['kernels']['p50']:.2f}x, "
                     f"p99 {row['numpy']['p99'] / row['kernels']['p99']:.2f}x)")
        print(f"{name:<10} {line}")
        summary[name] = row
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
