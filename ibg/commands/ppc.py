"""``ibg ppc RUN --hri TEST --out DIR``: posterior predictive checks and calibration."""
from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ppc", help="posterior predictive checks (ArviZ) and calibration",
                       description="Posterior-predictive samples of every method that samples (the paper's "
                                   "method, Raw HR, Raw R, Gaussian model, ProMP) at the test anchors: ArviZ "
                                   "NetCDF per method, HDI overlays, PIT ECDF, coverage per horizon step, and "
                                   "DIR/calibration.json.")
    p.add_argument("runs", nargs="+", metavar="RUN", help="run directories (as for ibg evaluate)")
    p.add_argument("--hri", required=True, metavar="TEST", help="held-out human-robot trials (path or synthetic)")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--samples", type=int, default=100, help="samples per anchor (default 100)")
    p.add_argument("--every", type=int, default=10, help="anchor spacing (default 10)")
    p.add_argument("--no-fit", action="store_true", help="do not fit missing Raw HR / Raw R variants")
    p.add_argument("--average-runs", action="store_true",
                   help="the runs of the paper's method's role (e.g. seeds of one configuration) act as one method: "
                        "the mean of their predictions, their predictive the mixture of theirs")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_ppc)


def cmd_ppc(args: argparse.Namespace) -> int:
    from evaluation.ppc import run_ppc
    from evaluation.protocol import ProtocolSpec

    from .evaluate import _run_horizon

    spec = ProtocolSpec(samples=args.samples, every=args.every, horizon=_run_horizon(args.runs[0]))
    res = run_ppc(args.runs, args.hri, args.out, spec=spec,
                  fit_missing=not args.no_fit, progress=not args.quiet, average_runs=args.average_runs)
    print(json.dumps({k: {"coverage_50": round(e["coverage_50"], 3), "coverage_90": round(e["coverage_90"], 3)}
                      for k, e in res["methods"].items()}, indent=1))
    print(f"wrote {args.out}/calibration.json, {len(res['netcdf'])} NetCDF files, {len(res.get('figures', []))} figures")
    return 0
