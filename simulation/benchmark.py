"""The closed-loop benchmark: every method drives the simulated YuMi over every test trial.

``ibg closed-loop RUN [RUN ...] --hri TEST --out DIR [--start recorded|home|both] [--trials ...]``

Each method (the names of ``closed_loop.json``) acts as a policy
(:class:`~simulation.policies.MethodPolicy`) in :class:`~simulation.env.HumanRobotEnv`,
seeing only the person (through the tracker's stream) and the simulator's joints:

* ``hme`` (the paper's method), ``raw_hr``, ``raw_r``: trained runs (Raw HR / Raw R fitted
  from the main run's stored trials when not given, as ``ibg evaluate`` does);
* ``promp``: the interaction ProMP conditioned online on the person observed so far (not on the
  robot's own executed past), with online phase and gesture estimation; ``gaussian``: the DTW Gaussian, its gesture inferred online
  from the person (open-end DTW, :class:`evaluation.baselines.recognise.GestureRecogniser`);
* the floors ``hold_first`` (stand still at the first pose) and ``gesture_mean`` (replay the
  per-gesture mean training trajectory; the only method *told the gesture*), and
  ``gesture_recognised`` (the same playback, the gesture recognised online from the person);
* ``nearest_demo``: the robot of the nearest training demonstrations, replayed from the frame their
  people have reached (open-end DTW against the training people; not told the gesture).

Per trial (:func:`episode_metrics`): NRMSD of the executed against the recorded joints
over the whole trial (RMSD / joint range, mean over joints), and after DTW alignment
within one second (a correct answer a little late is not scored as wrong), and with the
differences of the joints that turn more than once (ABB axes 4 and 6) taken modulo a full
turn (``nrmsd_wrapped``: the recorded waves hold axis 4 a turn away from every other
gesture, ~-4.95 against ~1.35 rad, the same wrist; :func:`robot.model.full_turn_joints`); position
clamps and every other safety intervention (and how often the policy itself asked for a
pose beyond the limits, which it clips as any agent keeps to its action space); for the shake and fist bumps, contact (the
tool point within 0.10 m of the person's wrist) and its time error against the recorded
robot's own contact, replayed in the same scene -- counted over the trials where that
replay makes contact itself; the jerk of the executed motion relative to the recorded
one; the closest approach; and which way the timing errs: ``dtw_lag_s``, the mean offset of the
DTW alignment (s; positive: the executed motion reaches the recorded poses late), and
``contact_delay_s``, the signed contact time error. Aggregated per method and start condition, and per gesture.
The recorded robot replayed through the filter is reported beside the methods
(``reference.recorded``): its interventions are the yardstick of the trims.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from dtaidistance import dtw_ndim

from recordings.atomic import atomic_path, write_text
from robot.model import full_turn_joints, turn_difference

from .env import CONTACT_GESTURES, STARTS, HumanRobotEnv
from .policies import MethodPolicy

SCHEMA = "ibg.closed_loop/1"
METHODS = ("hme", "raw_hr", "raw_r", "promp", "gaussian", "hold_first", "gesture_mean", "gesture_recognised",
           "nearest_demo")


@dataclass
class Episode:
    """One closed-loop run of one policy over one trial."""

    method: str
    start: str
    trial: str
    action: str
    executed: np.ndarray             # (T, 7) measured joints, frame 0 = the start pose
    commands: np.ndarray             # (T-1, 7) what the policy asked
    sent: np.ndarray                 # (T-1, 7) what the filter let through
    tool_wrist_m: np.ndarray         # (T,)
    safety: dict                     # the filter's counts per kind (totals)
    latency_ms: np.ndarray           # (T-1,) select_action time per step
    imputed: dict = field(default_factory=dict)
    snapshots: list = field(default_factory=list)
    beyond_limits: int = 0           # steps whose command the policy clipped to the position limits
    assisted: int = 0                # steps whose command the reach assist corrected (simulation.assist)
    after_probe: np.ndarray | None = None   # (T-1,) bool: a predictive probe ran just before this step
    gated: int = 0                   # steps within the assist's reach on which its gesture gate held it back


def run_episode(env: HumanRobotEnv, policy, trial: int, start: str, *, seed: int = 0, snapshot_every: int = 0,
                warmup: int = 0, probe=None) -> Episode:
    """Reset ``env`` at ``trial`` and ``start`` and let ``policy`` act until the trial ends.

    ``probe(policy, env)``, if given, is called after every command (outside the timed
    ``select_action``), e.g. :class:`~simulation.predictive.LoopPredictive`; where it returns
    True (it drew) the next step is marked in ``Episode.after_probe``."""
    obs, info = env.reset(options={"trial": trial, "start": start})
    if warmup:      # touch every code path before timing (the same first frame, then reset)
        policy.reset(action=info["action"], seed=seed)
        for _ in range(warmup):
            policy.select_action(obs)
    policy.reset(action=info["action"], seed=seed)
    executed, dist, commands, sent, lat, snaps = [obs["robot"]], [info["tool_wrist_m"]], [], [], [], []
    after, probed = [], False
    done = False
    while not done:
        t0 = time.perf_counter()
        a = policy.select_action(obs)
        lat.append(time.perf_counter() - t0)
        after.append(probed)
        probed = bool(probe(policy, env)) if probe is not None else False
        obs, _, done, _, info = env.step(a)
        commands.append(a)
        sent.append(info["sent"])
        executed.append(obs["robot"])
        dist.append(info["tool_wrist_m"])
        if snapshot_every and env.t % snapshot_every == 0:
            snaps.append(env.snapshot())
    counts = {k: int(sum(v)) for k, v in env.sim.safety.report.counts.items()}
    guard = getattr(policy, "guard", None)
    return Episode(policy.name, start, str(env.rec.trial), env.rec.action, np.asarray(executed),
                   np.asarray(commands), np.asarray(sent), np.asarray(dist), counts, np.asarray(lat) * 1e3,
                   guard.report() if guard is not None else {}, snaps, int(getattr(policy, "beyond_limits", 0)),
                   int(getattr(getattr(policy, "assist", None), "steps", 0)), np.asarray(after, bool),
                   int(getattr(getattr(policy, "assist", None), "gated", 0)))


class ReplayPolicy:
    """The recorded robot trajectory itself, through the same filter (the reference)."""

    name = "recorded"

    def __init__(self, env: HumanRobotEnv):
        self.env = env

    def reset(self, *, action=None, seed=0):
        pass

    def select_action(self, obs):
        return self.env.recorded[self.env.t + 1]


#: a person has started once a tracked point has left its first-frame position by this much (m)
ONSET_M = 0.05


def person_onset(human: np.ndarray, threshold_m: float = ONSET_M) -> int | None:
    """The first frame at which a 3-D point of ``human (T, 3k)`` is more than ``threshold_m``
    from where it was at frame 0 (NaN frames never count); None if the person never moves."""
    x = np.asarray(human, float)
    if x.ndim != 2 or x.shape[1] % 3:
        raise ValueError(f"human frames must be (T, 3k) points, got shape {x.shape}")
    dist = np.linalg.norm((x - x[:1]).reshape(len(x), -1, 3), axis=-1)
    hit = np.flatnonzero(np.nan_to_num(dist, nan=0.0).max(-1) > threshold_m)
    return int(hit[0]) if len(hit) else None


class WaitingReplayPolicy:
    """A reference, not a method: the pose the episode starts in held until the person's onset
    (:func:`person_onset` of the trial's recorded human), then the recorded robot trajectory at
    the recording's own time, the filter limiting how fast it catches up. Told the whole recorded
    answer, but nothing before the person moves: from ``home`` it shows what the start costs a
    robot that must first see the gesture (the waves' full turn of joint 4). ``react_frames``
    more frames of holding after the onset model a reaction time."""

    name = "waiting_replay"

    def __init__(self, env: HumanRobotEnv, threshold_m: float = ONSET_M, react_frames: int = 0):
        if react_frames < 0:
            raise ValueError(f"react_frames must be >= 0, got {react_frames}")
        self.env, self.threshold_m, self.react = env, float(threshold_m), int(react_frames)
        self.hold, self.onset = None, 0

    def reset(self, *, action=None, seed=0):
        self.hold = None
        on = person_onset(self.env.human, self.threshold_m)
        self.onset = len(self.env.recorded) if on is None else on + self.react

    def select_action(self, obs):
        if self.hold is None:
            self.hold = np.array(obs["robot"], float)
        t = self.env.t + 1
        return self.hold if t < self.onset else self.env.recorded[t]


def nrmsd(executed: np.ndarray, recorded: np.ndarray, ranges: np.ndarray, *, turns: np.ndarray | None = None) -> float:
    """Whole-trial NRMSD: per joint RMSD / range, mean over joints. ``turns`` (``(7,)`` bool, e.g.
    :func:`robot.model.full_turn_joints`): those joints' differences taken modulo a full turn
    (:func:`robot.model.turn_difference`), so that two windings of one configuration score alike."""
    d = executed - recorded if turns is None else turn_difference(executed, recorded, turns)
    return float((np.sqrt((d ** 2).mean(0)) / ranges).mean())


def dtw_path(executed: np.ndarray, recorded: np.ndarray, ranges: np.ndarray, window: int) -> np.ndarray:
    """``(L, 2)`` DTW warping path ``(executed frame, recorded frame)`` of two ``(T, 7)`` joint
    trajectories (range-normalised joints, warping at most ``window`` frames)."""
    a = np.ascontiguousarray(executed / ranges, dtype=np.double)
    b = np.ascontiguousarray(recorded / ranges, dtype=np.double)
    return np.asarray(dtw_ndim.warping_path(a, b, window=int(window)))


def dtw_alignment(executed: np.ndarray, recorded: np.ndarray, ranges: np.ndarray, window: int,
                  rate_hz: float) -> tuple[float, float]:
    """``(nrmsd_dtw, dtw_lag_s)`` from one DTW alignment (:func:`dtw_path`): the NRMSD of the aligned
    frames, and how late the executed motion runs behind the recorded one (s; negative: ahead), the
    mean over the path of ``(executed frame - recorded frame) / rate_hz`` (bounded by ``window / rate_hz``)."""
    path = dtw_path(executed, recorded, ranges, window)
    return (nrmsd(executed[path[:, 0]], recorded[path[:, 1]], ranges),
            float((path[:, 0] - path[:, 1]).mean() / rate_hz))


def nrmsd_dtw(executed: np.ndarray, recorded: np.ndarray, ranges: np.ndarray, window: int) -> float:
    """NRMSD after aligning the executed to the recorded joints by DTW (on range-normalised
    joints, warping at most ``window`` frames: a little late is not wrong)."""
    return dtw_alignment(executed, recorded, ranges, window, 1.0)[0]


def dtw_lag_s(executed: np.ndarray, recorded: np.ndarray, ranges: np.ndarray, window: int, rate_hz: float) -> float:
    """How late the executed motion runs behind the recorded one (s; negative: ahead), on the same
    alignment as :func:`nrmsd_dtw` (:func:`dtw_alignment`)."""
    return dtw_alignment(executed, recorded, ranges, window, rate_hz)[1]


def mean_jerk(x: np.ndarray) -> float:
    """Mean absolute third difference (rad per frame^3) of a ``(T, 7)`` trajectory."""
    return float(np.abs(np.diff(x, 3, axis=0)).mean()) if len(x) > 3 else 0.0


def first_contact_s(dist: np.ndarray, rate_hz: float, threshold: float = 0.10) -> float | None:
    hit = np.flatnonzero(dist < threshold)
    return None if len(hit) == 0 else float(hit[0] / rate_hz)


def episode_metrics(ep: Episode, recorded: np.ndarray, ranges: np.ndarray, rate_hz: float,
                    replay: Episode | None) -> dict:
    """The per-trial numbers of ``closed_loop.json`` (see the module doc)."""
    T = min(len(ep.executed), len(recorded))
    ex, rec = ep.executed[:T], recorded[:T]
    aligned, lag = dtw_alignment(ex, rec, ranges, int(rate_hz), rate_hz)      # one second of warping, one DTW
    out = {"trial": ep.trial, "action": ep.action, "start": ep.start,
           "nrmsd": nrmsd(ex, rec, ranges), "nrmsd_dtw": aligned, "dtw_lag_s": lag,
           "nrmsd_wrapped": nrmsd(ex, rec, ranges, turns=full_turn_joints()),
           "position_clamps": ep.safety.get("position", 0), "safety_interventions": int(sum(ep.safety.values())),
           "safety": ep.safety, "jerk_ratio": mean_jerk(ex) / max(mean_jerk(rec), 1e-12),
           "closest_approach_m": float(ep.tool_wrist_m.min()), "imputed_human_frames": ep.imputed.get("imputed", 0),
           "commands_beyond_limits": ep.beyond_limits, "assisted_steps": ep.assisted,
           "assist_gated_steps": ep.gated}
    contact = first_contact_s(ep.tool_wrist_m, rate_hz)
    out["contact_time_s"] = contact
    ref = None if replay is None else first_contact_s(replay.tool_wrist_m, rate_hz)
    out["reference_contact_time_s"] = ref
    counted = ep.action in CONTACT_GESTURES and ref is not None
    out["contact_counted"] = counted
    out["contact"] = bool(contact is not None) if counted else None
    out["contact_delay_s"] = (contact - ref if contact is not None else None) if counted else None
    out["contact_time_error_s"] = None if out["contact_delay_s"] is None else abs(out["contact_delay_s"])
    return out


def aggregate(rows: list[dict]) -> dict:
    """Means and totals of per-trial rows (one method, one start), plus per gesture."""
    def agg(rs):
        if not rs:
            return {}
        counted = [r for r in rs if r["contact_counted"]]
        errs = [r["contact_time_error_s"] for r in counted if r["contact_time_error_s"] is not None]
        delays = [r["contact_delay_s"] for r in counted if r["contact_delay_s"] is not None]
        return {"trials": len(rs),
                "nrmsd_mean": float(np.mean([r["nrmsd"] for r in rs])),
                "nrmsd_dtw_mean": float(np.mean([r["nrmsd_dtw"] for r in rs])),
                "nrmsd_wrapped_mean": float(np.mean([r["nrmsd_wrapped"] for r in rs])),
                "position_clamps": int(sum(r["position_clamps"] for r in rs)),
                "safety_interventions": int(sum(r["safety_interventions"] for r in rs)),
                "contact_trials": len(counted),
                "contact_rate": (float(np.mean([r["contact"] for r in counted])) if counted else None),
                "contact_time_error_median_s": float(np.median(errs)) if errs else None,
                "contact_delay_median_s": float(np.median(delays)) if delays else None,
                "dtw_lag_mean_s": float(np.mean([r["dtw_lag_s"] for r in rs])),
                "jerk_ratio": float(np.mean([r["jerk_ratio"] for r in rs])),
                "closest_approach_mean_m": float(np.mean([r["closest_approach_m"] for r in rs])),
                "imputed_human_frames": int(sum(r["imputed_human_frames"] for r in rs)),
                "commands_beyond_limits": int(sum(r["commands_beyond_limits"] for r in rs)),
                "assisted_steps": int(sum(r.get("assisted_steps", 0) for r in rs)),
                "assist_gated_steps": int(sum(r.get("assist_gated_steps", 0) for r in rs))}
    out = agg(rows)
    out["per_gesture"] = {a: agg([r for r in rows if r["action"] == a]) for a in dict.fromkeys(r["action"] for r in rows)}
    out["per_trial"] = rows
    return out
