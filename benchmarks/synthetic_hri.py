"""Synthetic (simulated kinesthetic teaching) vs real YuMi demonstrations: ranges and speeds.

Prints, per gesture and joint (chain order), the range (max - min, rad) and the 95th
percentile of |joint speed| (rad/s) of the synthetic human-robot data set and of the real
training trials in ``../shared/data/buetepage_hri/train.npz`` (skipped where absent), plus
the generator's run time and safety-filter interventions.

    python benchmarks/synthetic_hri.py [--seed 0]
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from recordings import ACTIONS, load
from recordings.synthetic import synth_human_robot

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "buetepage_hri" / "train.npz"


def joint_stats(ds) -> dict:
    out = {}
    for a in ACTIONS:
        R = [r.streams["robot"].astype(float) for r in ds if r.action == a]
        A = np.concatenate(R)
        V = np.concatenate([np.abs(np.diff(x, axis=0)) * r.rate_hz for x, r in
                            zip(R, [r for r in ds if r.action == a])])
        out[a] = {"range": A.max(0) - A.min(0), "speed_p95": np.percentile(V, 95, axis=0),
                  "trials": len(R), "duration_s": [len(x) / 40.0 for x in R]}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    t = time.perf_counter()
    syn = synth_human_robot(seed=args.seed)
    print(f"synthetic human-robot data: {len(syn)} trials in {time.perf_counter() - t:.1f} s; safety-filter "
          f"interventions per trial: median {np.median([r.meta['teaching']['safety_interventions'] for r in syn]):.0f}")
    s = joint_stats(syn)
    r = joint_stats(load(REAL)) if REAL.exists() else None
    if r is None:
        print(f"(real data absent at {REAL}: printing the synthetic figures only)")
    np.set_printoptions(precision=2, suppress=True)
    for a in ACTIONS:
        d = s[a]["duration_s"]
        print(f"\n{a}: {s[a]['trials']} synthetic trials of {min(d):.1f}-{max(d):.1f} s")
        print(f"  range (rad)       synthetic {s[a]['range']}")
        if r:
            print(f"                    real      {r[a]['range']}")
        print(f"  |speed| p95 (r/s) synthetic {s[a]['speed_p95']}")
        if r:
            print(f"                    real      {r[a]['speed_p95']}")


if __name__ == "__main__":
    main()
