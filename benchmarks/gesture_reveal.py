"""When does the person reveal the gesture, and when does the recorded robot commit to it?

A robot that reads the gesture from the person cannot answer before the person shows it.
This script measures both sides on real trials, from the recordings alone:

* onsets: the first frame at which the human's wrist/elbow/shoulder points are 5 cm from
  their first position, and the first frame at which a robot joint is 0.1 rad from its
  start (``--human-m``, ``--robot-rad``);
* how early the gesture can be read from the person's motion so far: a 1-nearest-neighbour
  classifier (multi-dimensional DTW within 1 s, on the human's displacement from its first
  frame) of the prefix ``0 .. t`` of each evaluation trial against the same prefix of every
  reference trial, at ``t = 0.5, 1.0, ...`` s. Not told the gesture; no robot frame is read.

Choose settings on validation data: give a validation split as ``EVAL`` (e.g. a sweep's
``select*_validation.npz``) and the trials fitted on as ``REFERENCE``.

    python benchmarks/gesture_reveal.py REFERENCE EVAL [--rate 40] [--until 6] [--json OUT]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def onset(x: np.ndarray, threshold: float, points: bool, rate: float) -> float | None:
    """Seconds until ``x (T, D)`` first leaves its first frame by ``threshold`` (m per 3-D
    point with ``points``: :func:`simulation.benchmark.person_onset`, else rad per channel);
    None if it never does."""
    if points:
        from simulation.benchmark import person_onset

        frame = person_onset(x, threshold)
        return None if frame is None else float(frame / rate)
    hit = np.flatnonzero(np.abs(x - x[:1]).max(-1) > threshold)
    return float(hit[0] / rate) if len(hit) else None


def nearest_gesture(prefix: np.ndarray, refs: list, rate: float) -> str:
    from dtaidistance import dtw_ndim

    n = len(prefix)
    d = [dtw_ndim.distance(np.ascontiguousarray(prefix), np.ascontiguousarray(h[:n]), window=int(rate))
         for h, _ in refs]
    return refs[int(np.argmin(d))][1]


def main(argv=None) -> int:
    from recordings import load

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("reference", help="trials with known gestures (an HRI file)")
    ap.add_argument("eval", help="trials to classify (an HRI file)")
    ap.add_argument("--rate", type=float, default=40.0)
    ap.add_argument("--until", type=float, default=6.0, help="last prefix length (s)")
    ap.add_argument("--human-m", type=float, default=0.05)
    ap.add_argument("--robot-rad", type=float, default=0.1)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    for p in (a.reference, a.eval):
        if not Path(p).exists():
            print(f"skipped: {p} not found", file=sys.stderr)
            return 0
    ref, ev = load(Path(a.reference)).resample(a.rate), load(Path(a.eval)).resample(a.rate)
    if not len(ref) or not len(ev):
        raise SystemExit("both files need at least one trial")
    rel = lambda r: r.streams["human"].astype(float) - r.streams["human"][:1].astype(float)
    refs = [(rel(r), r.action) for r in ref]
    ts = np.arange(0.5, a.until + 1e-9, 0.5)
    rows = []
    for r in ev:
        H, R = rel(r), r.streams["robot"].astype(float)
        hits = [nearest_gesture(H[:int(t * a.rate)], refs, a.rate) == r.action for t in ts]
        rows.append({"trial": str(r.trial), "action": r.action,
                     "human_onset_s": onset(r.streams["human"].astype(float), a.human_m, True, a.rate),
                     "robot_onset_s": onset(R, a.robot_rad, False, a.rate), "correct": hits})
        ho, ro = rows[-1]["human_onset_s"], rows[-1]["robot_onset_s"]
        print(f"{r.action:11s} trial {str(r.trial):>4s}  human onset {ho if ho is None else round(ho, 2)} s, robot onset "
              f"{ro if ro is None else round(ro, 2)} s  {''.join('x' if h else '.' for h in hits)}", flush=True)
    acc = np.mean([r["correct"] for r in rows], 0)
    first = [next((t for t, h in zip(ts, r["correct"]) if all(r["correct"][list(ts).index(t):])), None) for r in rows]
    lead = [r["human_onset_s"] - r["robot_onset_s"] for r in rows
            if r["human_onset_s"] is not None and r["robot_onset_s"] is not None]
    print("prefix (s) " + " ".join(f"{t:4.1f}" for t in ts))
    print("accuracy   " + " ".join(f"{x:4.2f}" for x in acc))
    print(f"the robot moves first in {sum(x > 0 for x in lead)} of {len(lead)} trials "
          f"(human onset - robot onset: median {np.median(lead):+.2f} s); the gesture is read for good from "
          f"{np.median([f for f in first if f is not None]):.1f} s (median over trials)")
    if a.json:
        from recordings.atomic import write_text
        write_text(a.json, json.dumps({"prefix_s": ts.tolist(), "accuracy": acc.tolist(), "trials": rows,
                                       "read_for_good_s": first}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
