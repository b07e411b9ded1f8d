"""How soon the baselines that are not told the gesture name it, second by second.

The interaction ProMP, the closed loop's DTW Gaussian and the ``gesture_recognised`` floor read
the gesture from the person. This script replays each trial of ``--hri`` frame by frame (the
person in RUN's human representation, as ``ibg evaluate`` and ``ibg closed-loop`` hand it to
the baselines), fits the recognisers on RUN's training trials (its stored training and
validation trials, as the baselines are fitted) and prints, per second of the trial, the
fraction of trials whose gesture each recogniser names at that moment (every 10 frames):

* ``dtw`` -- :class:`evaluation.baselines.recognise.GestureRecogniser` (open-end DTW of the
  person's whole history against the training people; what the baselines use);
* ``likelihood`` -- the ProMP's earlier search (maximum marginal likelihood of the last 20
  frames over gestures and durations, ``InteractionProMP(recognition="likelihood")``).

Choose settings on validation trials (a run of a validation split and that split's
validation file), never on the test trials.

    python benchmarks/recognition.py RUN --hri TRIALS [--seconds 12] [--json OUT]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def accuracy_by_second(make, train, trials, *, seconds: int, rate: float) -> tuple[np.ndarray, list[str]]:
    """``(seconds,)`` fraction of ``trials`` named right at the frames of each second (NaN where no
    trial lasts that long) and one letter per 0.25 s per trial (the gesture named then)."""
    rec = make().fit(train)
    hits, n = np.zeros(seconds), np.zeros(seconds)
    strips = []
    for r in trials:
        rec.reset(seed=0)
        H, R = r.streams["human"].astype(float), r.streams["robot"].astype(float)
        strip = ""
        for t in range(len(H)):
            rec.observe(H[t], R[t])
            if t % 10 == 9:
                g = rec.estimate()[0]
                strip += g.split("_")[-1][0]
                k = int(t / rate)
                if k < seconds:
                    hits[k] += g == r.action
                    n[k] += 1
        strips.append(f"{r.action:<11} {strip}")
    with np.errstate(invalid="ignore"):
        return hits / n, strips


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="a trained run (its training trials and human representation)")
    ap.add_argument("--hri", required=True, help="the trials to recognise (an HRI file; not the run's training trials)")
    ap.add_argument("--seconds", type=int, default=12)
    ap.add_argument("--json", help="write the accuracies here")
    args = ap.parse_args(argv)
    from evaluation.baselines import InteractionProMP
    from evaluation.evaluate import load_test_trials
    from inference.trained import load_run

    tr = load_run(args.run)
    train = tr.training_trials()
    trials, _ = load_test_trials(args.hri, tr.variant, run=tr)      # refuses the run's training trials
    out = {"run": str(args.run), "hri": args.hri, "trials": len(trials), "training_trials": len(train)}
    for kind in ("dtw", "likelihood"):
        t0 = time.perf_counter()
        acc, strips = accuracy_by_second(lambda: InteractionProMP(recognition=kind, refresh=1), train, list(trials),
                                         seconds=args.seconds, rate=tr.rate_hz)
        print(f"{kind}: accuracy by second " + " ".join("-" if np.isnan(a) else f"{a:.2f}" for a in acc)
              + f"  ({time.perf_counter() - t0:.1f} s)")
        for s in strips:
            print("   " + s)
        out[kind] = {"accuracy_by_second": [None if np.isnan(a) else float(a) for a in acc], "named": strips}
    if args.json:
        from recordings.atomic import write_text

        write_text(Path(args.json), json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
