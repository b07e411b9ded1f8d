"""Wall time of a 4-task sweep (two tiny variants x two seeds, synthetic data) with 1 and 2
Ray workers on this machine.

    python benchmarks/sweep.py
"""
from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    import ray

    from sweep import load_sweep, run_sweep

    spec = load_sweep(ROOT / "configs" / "sweeps" / "smoke.toml")
    spec = dataclasses.replace(spec, seeds=(0, 1))
    print(f"sweep: {len(spec.tasks())} tasks ({[v.name for v in spec.variants]} x seeds {list(spec.seeds)})")
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as tmp:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
            t = time.perf_counter()
            res = run_sweep(spec, tmp, progress=False)
            wall = time.perf_counter() - t
            ray.shutdown()
        print(f"{workers} worker{'s' if workers > 1 else ''}: {wall:.1f} s wall "
              f"({res['tasks']['run']} tasks run, {res['tasks']['failed']} failed)")


if __name__ == "__main__":
    main()
