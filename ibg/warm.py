"""Compile the kernels a fit runs, once, when the project is installed: ``python -m ibg.warm``.

The training kernels (:mod:`pgm.fused_gru`, :mod:`pgm.segment_roll`, :mod:`pgm.segment_starts`,
:mod:`pgm.kernels`) are compiled by numba on their first call and cached on disk beside their
sources (``pgm/__pycache__``). Without that cache the first fit after an install compiles them
itself: on the real data (``benchmarks/train.py``, one ``configs/paper.toml`` fit) that took
~10-20 s and raised the fit's peak memory by ~130 MB (934 MB cold against 802-808 MB cached on
2026-12-24; 1023-1094 MB cold on a slower day, over issue 16's 1 GB). ``make venv`` / ``make dev``
run this module after installing, so that every fit, the first included, loads compiled kernels.

It fits ``configs/smoke.toml`` (every stage, a few steps, synthetic data: the code paths of
``configs/paper.toml``, which it is based on, at a tiny size; numba's cache is keyed by the
argument types, not their sizes) into a temporary directory that it removes, and prints how many
kernels were compiled. Where numba is missing it does nothing (the kernels then run as Python).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "configs" / "smoke.toml"
KERNEL_DIRS = ("pgm", "evaluation/baselines", "simulation")


def cached_kernels(root: Path = ROOT) -> dict[Path, int]:
    """The numba cache index files (``*.nbi``, one per kernel) beside the project's kernel modules, with
    their modification times (ns): a kernel compiled for new argument types rewrites its index."""
    return {p: p.stat().st_mtime_ns for d in KERNEL_DIRS for p in (root / d).glob("__pycache__/*.nbi")}


def warm(config: Path = SMOKE) -> dict:
    """Fit ``config`` on synthetic data in a temporary directory; return what was compiled.

    Returns ``{"available": bool, "compiled": int, "cached": int, "seconds": float}``: whether numba
    is installed, how many kernels this call compiled (cache indexes written or rewritten), how many
    kernels are cached now.
    """
    from pgm.kernels import AVAILABLE
    if not AVAILABLE:
        return {"available": False, "compiled": 0, "cached": 0, "seconds": 0.0}
    if not Path(config).is_file():
        raise FileNotFoundError(f"ibg.warm: config {config} does not exist")
    from inference.run import train_run
    from inference.variant import load_variant
    before = cached_kernels()
    t0 = time.perf_counter()
    v = load_variant(config)
    with tempfile.TemporaryDirectory(prefix="ibg-warm-") as tmp:
        train_run(v, Path(tmp) / "run", hhi="synthetic", hri="synthetic", progress=False)
    after = cached_kernels()
    return {"available": True, "compiled": sum(before.get(p) != t for p, t in after.items()), "cached": len(after),
            "seconds": round(time.perf_counter() - t0, 1)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m ibg.warm", description=__doc__.splitlines()[0])
    p.add_argument("--config", type=Path, default=SMOKE, help="the variant whose fit compiles the kernels "
                   "(default configs/smoke.toml)")
    args = p.parse_args(argv)
    print("ibg.warm: compiling the training kernels (a smoke fit on synthetic data) ...", flush=True)
    r = warm(args.config)
    if not r["available"]:
        print("ibg.warm: numba is not available; the kernels run as Python, nothing to compile")
    else:
        print(f"ibg.warm: {r['compiled']} kernels compiled, {r['cached']} cached, in {r['seconds']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
