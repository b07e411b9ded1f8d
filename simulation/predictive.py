"""The posterior predictive inside the closed loop: is the spread right when the robot acts?

Open loop (``ibg ppc``) a method predicts from the *recorded* robot's past. In the closed
loop its state holds the robot's *own* executed past, which drifts from the recording; a
predictive that is calibrated open loop need not be here. :class:`LoopPredictive` probes a
policy's method while it drives the simulated robot: every ``every`` frames (after the
method has observed frame ``t`` and chosen its command) it draws ``samples``
posterior-predictive futures of the robot over ``horizon`` frames from the method's
current state -- the state itself does not move, so the episode is the same as without
the probe -- and scores them against the recorded robot's frames ``t+1 .. t+horizon``
(what the demonstrator did next). The pooled predictions give the same entry as
``calibration.json`` (:func:`evaluation.ppc.calibration`): ``coverage_50``, ``coverage_90``,
``per_step_50``, ``per_step_90``, ``crps_mean``, ``crps_per_step``, ``energy_score_mean``,
``roughness_ratio``, and under ``raw`` the model's own where a post-hoc calibration is
applied. Shapes: ``robot_samples (S, H, 7)`` per probe, rad.
"""
from __future__ import annotations

import numpy as np

from evaluation.protocol import Collected


class LoopPredictive:
    """Collects the closed-loop posterior-predictive draws of one method and start condition.

    Args:
        horizon: frames predicted per probe (``H``).
        samples: draws per probe (``S >= 2``).
        every: probe every ``every`` frames (from frame ``every``).
    """

    def __init__(self, *, horizon: int = 40, samples: int = 50, every: int = 10):
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        if samples < 2:
            raise ValueError(f"samples must be >= 2 (a spread needs two draws), got {samples}")
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        self.horizon, self.samples, self.every = int(horizon), int(samples), int(every)
        self.collected = Collected()

    def __call__(self, policy, env) -> bool:
        """Probe ``policy.method`` at the environment's current frame ``t`` (if due); returns
        whether it drew (the next policy step then finds the caches the draws left)."""
        t, H = env.t, self.horizon
        if t == 0 or t % self.every or t + H >= env.n_frames:
            return False
        out = policy.method.predict(H, samples=self.samples)
        if "robot_samples" not in out:
            return True
        truth = np.asarray(env.recorded[t + 1:t + 1 + H], float)[None]
        mask = np.ones((1, H), bool)
        pred = {"robot": np.asarray(out["robot"], float)[None],
                "robot_samples": np.asarray(out["robot_samples"], float)[:, None]}
        if "robot_samples_raw" in out:
            pred["robot_samples_raw"] = np.asarray(out["robot_samples_raw"], float)[:, None]
        self.collected.add(str(env.rec.trial), [t], pred, truth, mask)
        return True

    def entry(self) -> dict | None:
        """The ``calibration.json`` entry of the pooled probes (None before any probe)."""
        from evaluation.ppc import calibration

        if not self.collected.robot_samples:
            return None
        e = calibration({"m": self.collected}).get("m")
        if e is not None:
            for part in (e, e.get("raw")):
                if isinstance(part, dict):
                    for k in [k for k in part if k.startswith("per_joint")]:
                        part.pop(k)
            e.update(horizon=self.horizon, every=self.every)
        return e


def loop_probes(tr, trials, spec, report=None) -> Collected:
    """The closed-loop posterior-predictive probes of the trained run ``tr`` (uncalibrated)
    over ``trials`` from both starts: ``spec`` (a :class:`~evaluation.protocol.ProtocolSpec`)
    gives the horizon, draws and spacing; ``report(k, rec)`` is told each trial."""
    from .benchmark import run_episode
    from .env import STARTS, HumanRobotEnv
    from .policies import run_policy

    env = HumanRobotEnv(list(trials), home_pose=tr.home_pose, ranges=tr.joint_ranges)
    pol = run_policy(tr, calibrated=False, seed=spec.seed)
    probe = LoopPredictive(horizon=spec.horizon, samples=spec.samples, every=spec.every)
    for k, rec in enumerate(trials):
        if report:
            report(k, rec)
        for start in STARTS:
            run_episode(env, pol, k, start, seed=spec.seed + k, probe=probe)
    return probe.collected
