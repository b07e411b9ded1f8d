"""What waiting for the person costs: the recorded robot, replayed in full but only once the person moves.

The recorded robot often starts its answer before its partner moves (``benchmarks/gesture_reveal.py``).
A robot that knew the whole recorded answer but waited for the person to reveal the gesture would
play it late. This floor measures that cost with the closed-loop benchmark's own scene, safety filter
and metrics (:mod:`simulation.benchmark`), from the recordings alone: each trial's recorded robot
trajectory is commanded delayed by ``max(0, person's onset - robot's onset)`` (onsets as
``gesture_reveal.py`` defines them: a human point 5 cm, a robot joint 0.1 rad from its first frame),
from the recorded start and from ``home``. It is told everything but *when*; a policy that scores below
it must have started before the person moved.

``--hold`` measures a second floor (:class:`simulation.benchmark.WaitingReplayPolicy`, which ``ibg
closed-loop`` reports as ``reference.waiting``): the robot holds the pose it starts in until the person's
onset and then commands the recorded trajectory at the recording's own time (the filter limiting how fast
it catches up): told the whole answer, but nothing before the person moves. From ``home`` this is what the
waves' full turn of joint 4 costs a robot that must first see the person (docs/evaluation.md).

    python benchmarks/reveal_oracle.py RUN --hri TRIALS [--react 0.0] [--hold] [--json OUT]

``RUN`` supplies the home pose, the joint ranges and the rate (a trained run of those trials'
robot); ``--react S`` adds a reaction time after the person's onset. Prints per trial the delay and the
whole-trial NRMSD (plain and after DTW) from both starts, and their means.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


class DelayedReplay:
    """The trial's recorded robot trajectory, ``delay`` frames late (its first frame held until then)."""

    name = "delayed_replay"

    def __init__(self, env, delay: int):
        self.env, self.delay = env, int(delay)

    def reset(self, *, action=None, seed=0):
        pass

    def select_action(self, obs):
        return self.env.recorded[max(0, self.env.t + 1 - self.delay)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", help="a trained run (home pose, joint ranges, rate)")
    ap.add_argument("--hri", required=True, help="human-robot trials (.npz)")
    ap.add_argument("--react", type=float, default=0.0, help="reaction time added after the person's onset (s)")
    ap.add_argument("--human-m", type=float, default=0.05)
    ap.add_argument("--robot-rad", type=float, default=0.1)
    ap.add_argument("--hold", action="store_true",
                    help="the other floor: hold the start pose until the person's onset, then the recording's own time")
    ap.add_argument("--json", default=None, help="write the per-trial rows here")
    args = ap.parse_args()
    if args.react < 0:
        ap.error(f"--react must be >= 0 s, got {args.react}")
    from gesture_reveal import onset

    from evaluation.evaluate import load_test_trials
    from inference.trained import load_run
    from simulation.benchmark import WaitingReplayPolicy, episode_metrics, run_episode
    from simulation.env import STARTS, HumanRobotEnv

    run = load_run(args.run)
    _, raw = load_test_trials(args.hri, run.variant, run=run)
    tests = raw.resample(run.rate_hz)
    env = HumanRobotEnv(list(tests), home_pose=run.home_pose, ranges=run.joint_ranges)
    rate = run.rate_hz
    rows = []
    for k, rec in enumerate(tests):
        h_on = onset(rec.streams["human"], args.human_m, True, rate)
        r_on = onset(rec.streams["robot"], args.robot_rad, False, rate)
        lead = 0.0 if h_on is None or r_on is None else h_on - r_on
        delay = int(round(max(0.0, lead + args.react) * rate))
        row = {"trial": str(rec.trial), "action": rec.action, "robot_lead_s": round(lead, 3), "delay_s": delay / rate}
        policy = (WaitingReplayPolicy(env, args.human_m, int(round(args.react * rate))) if args.hold
                  else DelayedReplay(env, delay))
        for start in STARTS:
            ep = run_episode(env, policy, k, start)
            m = episode_metrics(ep, rec.streams["robot"], run.joint_ranges, rate, ep)
            row[start] = {"nrmsd": m["nrmsd"], "nrmsd_dtw": m["nrmsd_dtw"], "safety_interventions": m["safety_interventions"]}
        if args.hold:       # the frame the policy held until (its reset found the person's onset)
            row["hold_until_s"] = policy.onset / rate
        rows.append(row)
        print(f"{row['trial']:>4} {row['action']:<11} robot leads by {lead:+.2f} s, "
              + (f"held until {policy.onset / rate:.2f} s: " if args.hold else f"delay {delay / rate:.2f} s: ")
              + "  ".join(f"{s} {row[s]['nrmsd']:.3f} (DTW {row[s]['nrmsd_dtw']:.3f})" for s in STARTS))
    means = {s: (float(np.mean([r[s]["nrmsd"] for r in rows])), float(np.mean([r[s]["nrmsd_dtw"] for r in rows])))
             for s in STARTS}
    print("mean NRMSD " + " | ".join(f"{s} {a:.4f} (DTW {b:.4f})" for s, (a, b) in means.items()))
    if args.json:
        from recordings.atomic import write_text      # a temporary file renamed: never half-written

        write_text(Path(args.json), json.dumps({"react_s": args.react, "hold": args.hold, "trials": rows, "means": means},
                                               indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
