"""Wall time and peak memory of each training stage on the real data.

Stages 1-2 on NuiSI (``../shared/data/nuisi/hhi.npz``), stages 3-4 on the YuMi training
trials (``../shared/data/buetepage_hri/train.npz``), with ``configs/paper.toml``.
Target for the whole four-stage fit on a 2-core machine: under 10 minutes.

    python benchmarks/train.py [--config configs/paper.toml] [--out DIR]
"""
from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=str(ROOT / "configs" / "paper.toml"))
    ap.add_argument("--hhi", default=str(DATA / "nuisi" / "hhi.npz"))
    ap.add_argument("--hri", default=str(DATA / "buetepage_hri" / "train.npz"))
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    for p in (args.hhi, args.hri):
        if not Path(p).exists():
            print(f"skipped: real data not found at {p}", file=sys.stderr)
            return 0
    from inference.data import load_source, prepare
    from inference.run import resolve_sources
    from inference.staged import train_stages
    from inference import checkpoint as ckpt
    from inference.variant import dump_variant, load_variant

    v = resolve_sources(load_variant(args.config), args.hhi, args.hri)
    out = Path(args.out or tempfile.mkdtemp(prefix="ibg-bench-"))
    out.mkdir(parents=True, exist_ok=True)
    ckpt.write_config(out, dump_variant(v))
    t0 = time.perf_counter()
    data = prepare(v, load_source(v.data.hhi, "hhi", seed=v.seed), load_source(v.data.hri, "hri", seed=v.seed))
    t_data = time.perf_counter() - t0
    rows = [{"stage": "data", "seconds": round(t_data, 2), "peak_rss_mb": round(peak_rss_mb(), 1)}]
    print(f"data preparation: {t_data:.1f} s, peak RSS {peak_rss_mb():.0f} MB", flush=True)
    total = t_data
    for stage in (1, 2, 3, 4):
        t = time.perf_counter()
        res = train_stages(v, data, out, stages=[stage], progress=False)[stage]
        dt = time.perf_counter() - t
        total += dt
        rows.append({"stage": stage, "seconds": round(dt, 2), "steps": res.steps, "best_val": res.best_val,
                     "peak_rss_mb": round(peak_rss_mb(), 1)})
        print(f"stage {stage}: {dt:6.1f} s, {res.steps} steps, best val {res.best_val}, "
              f"peak RSS {peak_rss_mb():.0f} MB", flush=True)
    print(f"total: {total:.1f} s ({total / 60:.1f} min; target < 10 min) -> {out}")
    print(json.dumps({"total_s": round(total, 1), "stages": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
