"""``ibg train``: fit the four stages of a variant by staged SVI into a run directory."""
from __future__ import annotations

import argparse
import json
import sys

from inference.run import train_run
from inference.svi import TrainingDiverged
from inference.variant import VariantError, load_variant


def _stages(text: str) -> list[int]:
    try:
        stages = sorted({int(s) for s in text.split(",") if s.strip()})
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a comma-separated list of stages 1-4, got {text!r}") from None
    if not stages or any(s not in (1, 2, 3, 4) for s in stages):
        raise argparse.ArgumentTypeError(f"stages must be among 1,2,3,4, got {text!r}")
    return stages


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="fit the four stages by staged SVI",
                       description="Fit stage 1 -> 2 -> 3 -> 4 (the paper's Algorithm 1) into a run directory: "
                                   "RUN/config.toml, RUN/stage{1..4}.pt, RUN/log.jsonl; a variant with members = K (configs/paper.toml: 4) "
                                   "fits K such runs, the others into RUN/members/<i>/, and the run acts as their ensemble.")
    p.add_argument("--config", required=True, help="variant TOML (e.g. configs/paper.toml)")
    p.add_argument("--hhi", default=None, metavar="PATH|synthetic", help="human-human data (default: the variant's)")
    p.add_argument("--hri", default=None, metavar="PATH|synthetic", help="human-robot data (default: the variant's)")
    p.add_argument("--out", required=True, metavar="RUN", help="run directory")
    p.add_argument("--stages", type=_stages, default=[1, 2, 3, 4], help="stages to fit, e.g. 1,2 (default all)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run from its last checkpoint")
    p.add_argument("--allow-pickle", action="store_true", help="allow object-array .npz data (runs pickle)")
    p.add_argument("--workers", default="auto", metavar="N|auto",
                   help="members of an ensemble fitted at once, each in its own process (default auto: one per CPU "
                        "core, at most one per member; 1: one after another with per-stage progress bars)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_train)


def cmd_train(args: argparse.Namespace) -> int:
    try:
        v = load_variant(args.config)
        results = train_run(v, args.out, hhi=args.hhi, hri=args.hri, stages=args.stages, resume=args.resume,
                            progress=not args.quiet, allow_pickle=args.allow_pickle, workers=args.workers)
    except VariantError as exc:
        print(f"ibg train: error: {exc}", file=sys.stderr)
        return 2
    except TrainingDiverged as exc:
        print(f"ibg train: error: {exc}", file=sys.stderr)
        return 3
    summary = {k: (None if r is None else {"steps": r.steps, "best_val": r.best_val, "final_train": r.final_train,
                                         "stopped_early": r.stopped_early, "seconds": round(r.seconds, 2)})
               for k, r in results.items()}
    print(json.dumps({"run": str(args.out), "stages": summary}, indent=1))
    return 0
