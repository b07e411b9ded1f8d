"""``ibg sweep SWEEP.toml --out DIR [--address auto|HOST:PORT]``: variants x seeds on Ray."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="variant sweeps and repeated seeds on Ray",
                       description="Run every (variant, seed) of a sweep file as a Ray task (training, then "
                                   "evaluation, in its own run directory); finished pairs are skipped on restart, "
                                   "failures retried once and reported. Tasks of one seed whose variants fit the same stages 1-3 "
                                   "(Raw HR and Raw R beside the paper's method) fit them once: the others copy them "
                                   "and fit stage 4 (share_stages = false in the sweep file fits every task whole). "
                                   "Writes DIR/sweep.json, DIR/table.md, DIR/sweep.png.")
    p.add_argument("sweep", metavar="SWEEP.toml")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--address", default=None, metavar="auto|HOST:PORT",
                   help="join an existing Ray cluster (default: start a local one on this machine)")
    p.add_argument("--num-cpus", type=int, default=None,
                   help="CPUs of the local Ray instance (default: all of this machine's)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_sweep)


def cmd_sweep(args: argparse.Namespace) -> int:
    from sweep import load_sweep, run_sweep
    from inference.variant import VariantError

    try:
        spec = load_sweep(args.sweep)
    except VariantError as exc:
        print(f"ibg sweep: error: {exc}", file=sys.stderr)
        return 2
    res = run_sweep(spec, args.out, address=args.address, num_cpus=args.num_cpus, progress=not args.quiet)
    print((Path(args.out) / "table.md").read_text())
    print(f"wrote {Path(args.out) / 'sweep.json'} ({res['tasks']}, {res['wall_s']} s)")
    return 1 if res["failed"] else 0
