"""``ibg calibrate RUN``: a post-hoc spread calibration fitted on the run's validation trials."""
from __future__ import annotations

import argparse
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="fit a run's post-hoc predictive calibration on its validation trials",
                       description="Posterior-predictive samples of the run at anchors of its stored validation "
                                   "trials (RUN/hri_val.npz; never the test trials); one spread scale per horizon "
                                   "step and joint, moment-matched to the ensemble mean's errors, written to "
                                   "RUN/calibration.json. evaluate, ppc and interact then use the calibrated "
                                   "predictive and report the model's own under 'raw'. Delete the file to undo. "
                                   "A run fitted on all its trials (data.val_fraction = 0) holds none: it is "
                                   "cross-fitted, its stage 4 refitted on 80 % of its training trials "
                                   "(RUN/calibration_fold/, stages 1-3 the run's) and the calibration fitted on "
                                   "that fold's errors on the other 20 % (inference.crossfit).")
    p.add_argument("run", metavar="RUN", help="a run directory of ibg train")
    p.add_argument("--hri", metavar="VAL", default=None,
                   help="calibrate on these human-robot trials instead of the run's stored validation trials "
                        "(a path or synthetic; refused if they are training trials; never the test trials)")
    p.add_argument("--method", choices=("scale", "residual"), default="residual",
                   help="residual (default): samples replaced by a Gaussian error model around their mean, correlated "
                        "over the horizon (smooth samples); scale: the model's samples widened or narrowed per step "
                        "and joint")
    p.add_argument("--heteroscedastic", action=argparse.BooleanOptionalAction, default=None,
                   help="residual: scale the error model of each future by a power of the model's own spread "
                        "there (fitted with it on the same trials; 0 where the spread tells nothing), so the "
                        "predictive is wider where the model is less sure (default: on, but off with --loop: "
                        "evaluation.calibrate.HETEROSCEDASTIC, HETEROSCEDASTIC_LOOP)")
    p.add_argument("--step-quantiles", action=argparse.BooleanOptionalAction, default=None,
                   help="residual: then map each horizon step's deviations monotonically onto the calibration "
                        "errors' quantiles at that step, so that every central interval matches at every step "
                        "(default: on, but off with --loop: evaluation.calibrate.STEP_QUANTILES, STEP_QUANTILES_LOOP)")
    p.add_argument("--pool-members", action=argparse.BooleanOptionalAction, default=None,
                   help="an ensemble run: fit one error model on every member's validation futures together (each "
                        "member's errors on its own validation trials) and store it in every member, instead of one "
                        "per member on its own few trials (default: evaluation.calibrate.POOL_MEMBERS, "
                        "POOL_MEMBERS_LOOP with --loop)")
    p.add_argument("--folds", type=int, default=1,
                   help="a run without validation trials (data.val_fraction = 0): 1 (default) cross-fits one fold "
                        "holding out 20 %% of its trials; K >= 2 fits K folds that hold every trial out once "
                        "(K stage-4 fits per member; RUN/calibration_folds/K/)")
    p.add_argument("--ensemble", action=argparse.BooleanOptionalAction, default=None,
                   help="an ensemble run whose predictive is centred on its members' mean: also fit an error model on "
                        "the errors of that mean (RUN/calibration_ensemble.json), on trials held out of every member's "
                        "stage 4 (a fold ensemble: each member's stage 4 refitted on 80 %% of the run's trials, "
                        "RUN/calibration_ensemble_fold/; or the --hri trials); evaluate and ppc apply it to the centred "
                        "draws (default: evaluation.calibrate.ENSEMBLE with the residual method, ENSEMBLE_LOOP with "
                        "--loop)")
    p.add_argument("--samples", type=int, default=50, help="samples per anchor (default 50)")
    p.add_argument("--every", type=int, default=5, help="anchor spacing in frames (default 5)")
    p.add_argument("--smooth", type=int, default=1, help="moving average of the scales over steps (default 1: none; chosen by benchmarks/calibration.py on validation trials)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--loop", action="store_true",
                   help="calibrate the closed loop's predictive (futures drawn from the loop's own state while the run "
                        "drives the simulated robot over the trials): RUN/calibration_loop.json, used by closed-loop "
                        "and interact")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_calibrate)


def cmd_calibrate(args: argparse.Namespace) -> int:
    from evaluation.calibrate import calibrate_run

    collect = None
    if args.loop:          # the simulator is loaded only for the closed loop's calibration
        from simulation.predictive import loop_probes as collect

    try:
        calibrate_run(args.run, hri=args.hri, method=args.method, samples=args.samples, every=args.every,
                      smooth=args.smooth, seed=args.seed, progress=not args.quiet, collect=collect,
                      heteroscedastic=args.heteroscedastic, step_quantiles=args.step_quantiles,
                      pool_members=args.pool_members, folds=args.folds, ensemble=args.ensemble)
    except ValueError as e:         # options that do not go together, a bad --samples: said, nothing written
        print(f"ibg calibrate: error: {e}", file=sys.stderr)
        return 2
    return 0
