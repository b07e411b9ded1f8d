"""``ibg evaluate RUN [RUN ...] --hri TEST [--hhi TEST] --out REPORT`` and ``ibg reproduce --out DIR``."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _spec_options(p: argparse.ArgumentParser, samples: int) -> None:
    p.add_argument("--every", type=int, default=10, help="anchor spacing in frames (default 10)")
    p.add_argument("--horizon", type=int, default=None,
                   help="frames predicted per anchor (default: the run's variant horizon, 40 = 1 s in paper.toml)")
    p.add_argument("--samples", type=int, default=samples,
                   help=f"posterior-predictive samples per anchor for coverage (default {samples}; 0: none)")
    p.add_argument("--quiet", action="store_true", help="no progress output")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="evaluate runs and baselines on held-out trials",
                       description="Evaluate the paper's method (RUN), its stage-4 variants (runs given alongside, "
                                   "or fitted here from RUN's training data) and the baselines (Gaussian model, "
                                   "interaction ProMP, hold, constant velocity) on the same held-out trials, under "
                                   "the 'anchors' and 'paper_blocks' protocols. Writes REPORT/metrics.json, "
                                   "REPORT/table.md and figures.")
    p.add_argument("runs", nargs="+", metavar="RUN", help="run directories (the first paper-method run is 'hme')")
    p.add_argument("--hri", required=True, metavar="TEST", help="held-out human-robot trials (a path or synthetic)")
    p.add_argument("--hhi", default=None, metavar="TEST", help="human-human test trials for the human MSPE")
    p.add_argument("--out", required=True, metavar="REPORT", help="report folder")
    p.add_argument("--no-fit", action="store_true", help="do not fit missing Raw HR / Raw R variants")
    p.add_argument("--average-runs", action="store_true",
                   help="the runs of the paper's method's role (e.g. seeds of one configuration) act as one method: "
                        "the mean of their predictions, their predictive the mixture of theirs")
    _spec_options(p, samples=50)
    p.set_defaults(func=cmd_evaluate)

    r = sub.add_parser("reproduce", help="the whole study on the real data, printing the paper's table",
                       description="Hold out a test split of the YuMi trials, train the paper's method and the "
                                   "HRI-only dynamics variant, calibrate their predictives on their own validation "
                                   "trials, fit every baseline and variant, evaluate, print the table. Defaults read "
                                   "../shared/data.")
    r.add_argument("--out", required=True, metavar="DIR")
    r.add_argument("--hri", default=None, help="human-robot recordings (default ../shared/data/buetepage_hri/train.npz)")
    r.add_argument("--hhi", default=None, help="human-human recordings (default ../shared/data/nuisi/hhi.npz)")
    r.add_argument("--config", default=None, help="variant of the paper's method (default configs/paper.toml)")
    r.add_argument("--test-fraction", type=float, default=0.25, help="held-out share of each gesture (default 0.25)")
    r.add_argument("--seed", type=int, default=0, help="seed of the test split (default 0)")
    r.add_argument("--no-calibrate", action="store_true",
                   help="leave the runs' predictives uncalibrated (by default each run is calibrated post hoc on its "
                        "own validation trials, as `ibg calibrate RUN` does, before the evaluation; the report then "
                        "gives the calibrated predictive and the model's own under 'raw')")
    _spec_options(r, samples=50)
    r.set_defaults(func=cmd_reproduce)


def _spec(args, horizon: int | None = None):
    from evaluation.protocol import ProtocolSpec

    if args.samples < 0:
        raise SystemExit("--samples must be >= 0")
    return ProtocolSpec(every=args.every, horizon=args.horizon or horizon or 40, samples=args.samples)


def _run_horizon(run) -> int:
    """The variant's ``horizon`` of a run directory (what its predictions are evaluated over)."""
    from inference.checkpoint import read_config

    return read_config(run).horizon


def cmd_evaluate(args: argparse.Namespace) -> int:
    from evaluation.evaluate import evaluate

    res = evaluate(args.runs, args.hri, args.out, hhi=args.hhi, spec=_spec(args, _run_horizon(args.runs[0])),
                   fit_missing=not args.no_fit, average_runs=args.average_runs,
                   progress=not args.quiet).metrics
    print((Path(args.out) / "table.md").read_text())
    print(f"wrote {Path(args.out) / 'metrics.json'} and {len(res.get('figures', []))} figures ({res['seconds']} s)")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from evaluation.reproduce import reproduce
    from inference.svi import TrainingDiverged

    try:
        from evaluation.reproduce import CONFIGS
        from inference.variant import load_variant

        horizon = load_variant(args.config or CONFIGS / "paper.toml").horizon
        res = reproduce(args.out, hri=args.hri, hhi=args.hhi, config=args.config, test_fraction=args.test_fraction,
                        seed=args.seed, spec=_spec(args, horizon), calibrate=not args.no_calibrate,
                        progress=not args.quiet)
    except TrainingDiverged as exc:
        print(f"ibg reproduce: error: {exc}", file=sys.stderr)
        return 3
    print((Path(args.out) / "report" / "table.md").read_text())
    print(f"runtime: {res['reproduce']['timings']}")
    return 0
