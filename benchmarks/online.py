"""Latency of the closed loop's model step: screen, representation, filtering update, prediction.

Times :meth:`simulation.policies.MethodPolicy.select_action` of a trained run per 40 Hz
step on one thread (BLAS too), after a warm-up, over a recorded or synthetic human: the
predictive mean and 1, 10, 100 posterior-predictive paths, each executed ``receding`` and
``ensemble``; and, for comparison, the same chain on torch modules instead of their numpy
mirrors, and the numpy mirrors computing with numpy operations instead of the compiled kernels
(:mod:`pgm.kernels`, the previous code path). Given several runs, the same for their ensemble
(the mean of their predictions, ``ibg closed-loop --average-runs``), its members stacked into
one batch (kernels and numpy operations) and one by one. The human and robot frames are
replayed with no simulator between the steps (the caches stay warm): ``benchmarks/latency.py``
times the step inside the simulated loop, as ``ibg closed-loop`` reports it.
Bars (issue 13, "including any ensembling"): mean <= 0.2 ms p99, 100 samples <= 0.5 ms p99.

    python benchmarks/online.py RUN [RUN ...] [--steps 2000] [--human PATH]
"""
from __future__ import annotations

import argparse
import contextlib
import json
import time

import numpy as np


def time_policy(policy, H, R, steps: int, warmup: int = 50) -> np.ndarray:
    policy.reset()
    T = len(H)
    for t in range(warmup):
        policy.select_action({"human": H[t % T], "robot": R[t % T]})
    policy.reset()
    out = np.empty(steps)
    for t in range(steps):
        obs = {"human": H[t % T], "robot": R[t % T]}
        t0 = time.perf_counter()
        policy.select_action(obs)
        out[t] = time.perf_counter() - t0
        if (t + 1) % T == 0:
            policy.reset()
    return out * 1e3


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", metavar="RUN")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--human", default="synthetic")
    args = ap.parse_args()
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(1)
    threadpool_limits(1)
    from inference.trained import load_run
    from recordings import load
    from recordings.synthetic import synth_human_robot
    from inference.ensemble import ensemble_of_runs

    runs = [load_run(r) for r in args.runs]
    run = runs[0]
    rec = (synth_human_robot(seed=3, scale=0.1) if args.human == "synthetic" else load(args.human))[0]
    H, R = rec.streams["human"].astype(float), rec.streams["robot"].astype(float)
    rows = {}
    from pgm import kernels

    if len(runs) > 1:
        engines = [(f"ensemble of {len(runs)}, stacked", lambda: ensemble_of_runs(runs), True),
                   (f"ensemble of {len(runs)}, stacked, numpy ops", lambda: ensemble_of_runs(runs), False),
                   (f"ensemble of {len(runs)}, one by one",
                    lambda: ensemble_of_runs(runs, predictor=lambda r: r.predictor(backend="numpy"), stacked=False),
                    True)]
    else:
        engines = [("numpy", lambda: run.predictor(backend="numpy"), True),
                   ("numpy, numpy ops", lambda: run.predictor(backend="numpy"), False),
                   ("torch", lambda: run.predictor(backend="torch"), True)]
    if not kernels.AVAILABLE:
        print("numba is not installed: the mirrors run on numpy ops throughout")
    for engine, make, compiled in engines:
        with kernels.disabled() if not compiled else contextlib.nullcontext():
            rows.update(_engine(engine, make, run, H, R, args.steps, torch_engine=engine == "torch"))
    print(json.dumps(rows))
    return 0


def _engine(engine, make, run, H, R, steps, *, torch_engine: bool) -> dict:
    from simulation.policies import MethodPolicy

    rows = {}
    for execution in ("receding", "ensemble"):
        for S in (0, 1, 10, 100):
            if torch_engine and S not in (0, 100):
                continue
            pol = MethodPolicy(make(), representation=run.online_representation(),
                               execution=execution, samples=S, window=run.variant.window,
                               prime_frames=run.variant.loop.prime_frames)     # as the run acts
            ms = time_policy(pol, H, R, steps)
            key = f"{engine} {execution} {'mean' if S == 0 else f'{S} samples'}"
            rows[key] = {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)),
                         "max": float(ms.max())}
            print(f"{key:<56} p50 {rows[key]['p50']:.3f} ms  p99 {rows[key]['p99']:.3f} ms  "
                  f"max {rows[key]['max']:.3f} ms", flush=True)
    return rows


if __name__ == "__main__":
    raise SystemExit(main())
