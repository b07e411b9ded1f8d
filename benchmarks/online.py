"""Latency of the closed loop's model step: screen, representation, filtering update, prediction.

Times :meth:`simulation.policies.MethodPolicy.select_action` of a trained run per 40 Hz
step on one thread (BLAS too), after a warm-up, over a recorded or synthetic human: the
predictive mean and 1, 10, 100 posterior-predictive paths, each executed ``receding`` and
``ensemble``; and, for comparison, the same chain on torch modules instead of their numpy
mirrors. Given several runs, the same for their ensemble (the mean of their predictions,
``ibg closed-loop --average-runs``), its members stacked into one batch and one by one.
Bars (issue 13, "including any ensembling"): mean <= 0.2 ms p99, 100 samples <= 0.5 ms p99.

    python benchmarks/online.py RUN [RUN ...] [--steps 2000] [--human PATH]
"""
from __future__ import annotations

import argparse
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
    from simulation.policies import MethodPolicy

    from inference.ensemble import ensemble_of_runs

    runs = [load_run(r) for r in args.runs]
    run = runs[0]
    rec = (synth_human_robot(seed=3, scale=0.1) if args.human == "synthetic" else load(args.human))[0]
    H, R = rec.streams["human"].astype(float), rec.streams["robot"].astype(float)
    rows = {}
    if len(runs) > 1:
        engines = [(f"ensemble of {len(runs)}, stacked", lambda: ensemble_of_runs(runs)),
                   (f"ensemble of {len(runs)}, one by one",
                    lambda: ensemble_of_runs(runs, predictor=lambda r: r.predictor(backend="numpy"), stacked=False))]
    else:
        engines = [("numpy", lambda: run.predictor(backend="numpy")), ("torch", lambda: run.predictor(backend="torch"))]
    for engine, make in engines:
        for execution in ("receding", "ensemble"):
            for S in (0, 1, 10, 100):
                if engine == "torch" and S not in (0, 100):
                    continue
                pol = MethodPolicy(make(), representation=run.online_representation(),
                                   execution=execution, samples=S, window=run.variant.window,
                                   prime_frames=run.variant.loop.prime_frames)     # as the run acts
                ms = time_policy(pol, H, R, args.steps)
                key = f"{engine} {execution} {'mean' if S == 0 else f'{S} samples'}"
                rows[key] = {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)),
                             "max": float(ms.max())}
                print(f"{key:<48} p50 {rows[key]['p50']:.3f} ms  p99 {rows[key]['p99']:.3f} ms  "
                      f"max {rows[key]['max']:.3f} ms", flush=True)
    print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
