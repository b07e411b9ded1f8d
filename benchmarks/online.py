"""Latency of the online (40 Hz) model step: filtering update + next-window prediction.

Single-threaded (``torch.set_num_threads(1)`` and BLAS limited to one thread), after a warm-up, over a recorded or
synthetic trial; prints p50 / p99 / max in ms for 1, 10 and 100 posterior-predictive
samples (and the mean), for the lean numpy predictor the closed loop uses and, for
comparison, for the torch generator it was built from.

    python benchmarks/online.py RUN [--steps 2000]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch


def _time(fn, n: int, warmup: int = 50) -> np.ndarray:
    for _ in range(warmup):
        fn()
    out = np.empty(n)
    for i in range(n):
        t = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t
    return out * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("--steps", type=int, default=2000)
    args = ap.parse_args()
    torch.set_num_threads(1)
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)      # numpy's BLAS on one thread too
    from evaluation.generation import Generator
    from evaluation.online import LeanPredictor
    from inference.data import prepare_humans
    from inference.staged import load_models
    from recordings.synthetic import synth_human_robot

    v, m, n = load_models(args.run)
    rec = prepare_humans(synth_human_robot(seed=99, scale=0.1), v)[0]
    H, R = rec.streams["human"].astype(float), rec.streams["robot"].astype(float)
    T = len(R)
    print(f"run {args.run}: window {v.window}, z {v.model.z_dim}, d {v.model.d_dim}, hidden {v.model.hidden}, "
          f"rnn {v.model.rnn_hidden} ({v.model.cell}); one thread; {args.steps} steps after warm-up")
    lp = LeanPredictor(m, v, n)
    g = Generator(m, v, n)
    for S in (0, 1, 10, 100):
        k = [0]

        def lean_step():
            t = k[0] % T
            if t == 0:
                lp.reset()
            lp.update(H[t], R[t])
            lp.predict(S)
            k[0] += 1

        lat = _time(lean_step, args.steps)
        label = "mean" if S == 0 else f"{S} sample{'s' if S > 1 else ''}"
        print(f"lean predictor, {label:>11}: p50 {np.percentile(lat, 50):.3f} ms, p99 {np.percentile(lat, 99):.3f} ms, "
              f"max {lat.max():.3f} ms")
    xh, xr = g.normalise(H, R)
    state = [g.initial_state(1)]
    k = [0]

    def torch_step():
        t = k[0] % T
        with torch.no_grad():
            state[0] = g.consume(state[0], xh[None, t], xr[None, t])
            g.decode_next(state[0])
        k[0] += 1

    lat = _time(torch_step, args.steps)
    print(f"torch generator (eager), mean: p50 {np.percentile(lat, 50):.3f} ms, p99 {np.percentile(lat, 99):.3f} ms, "
          f"max {lat.max():.3f} ms")


if __name__ == "__main__":
    main()
