"""Wall time of the whole closed-loop benchmark (every method, both starts, every test trial).

    python benchmarks/closed_loop.py RUN [RUN ...] --hri TEST [--out DIR]

Prints the seconds per method (both starts together), the replay of the recorded robot,
the total, and the paper's method's per-step latency; ``closed_loop.json`` in ``--out``.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--hri", required=True)
    ap.add_argument("--out", default=None)
    ap.add_argument("--no-videos", action="store_true")
    args = ap.parse_args()
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(1)
    threadpool_limits(1)
    import simulation.closed_loop as cl
    from simulation import benchmark

    times: dict = {}
    original = benchmark.run_episode

    def timed(env, policy, *a, **k):
        t0 = time.perf_counter()
        ep = original(env, policy, *a, **k)
        times[policy.name] = times.get(policy.name, 0.0) + time.perf_counter() - t0
        return ep

    cl.run_episode = timed
    out = args.out or tempfile.mkdtemp(prefix="ibg-closed-loop-")
    t0 = time.perf_counter()
    res = cl.closed_loop(args.runs, args.hri, out, videos=not args.no_videos, progress=False)
    total = time.perf_counter() - t0
    for name, s in times.items():
        print(f"{name:<13} {s:7.1f} s")
    print(f"total         {total:7.1f} s (incl. fitting Raw HR / Raw R: {sorted(res['runs_fitted_here'])}, "
          f"baselines, figures, videos) -> {out}")
    print(f"latency of the paper's method per step: p50 {res['latency_ms']['p50']:.3f} ms, "
          f"p99 {res['latency_ms']['p99']:.3f} ms")
    print(json.dumps({"total_s": round(total, 1), "per_method_s": {k: round(v, 1) for k, v in times.items()}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
