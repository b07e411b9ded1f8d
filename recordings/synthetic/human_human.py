"""Seeded synthetic human-human greetings: the embedded default data set.

Two people stand facing each other about a metre apart; each is recorded in their own
body frame (origin on the upper torso, x forward, y left, z up; right shoulder about
0.17 m to the right of the origin, as in NuiSI). Every trial follows one timeline::

    rest -> (onset jitter) -> reach [t0, t1] -> settle -> interaction [t2, t3]
         -> hold -> lower [t4, t5] -> idle tail (active = False)

Gestures, after the paper's task description:

* ``hand_wave`` (leader-follower): the arm is raised to an upright ninety-degree angle,
  the lower arm oscillates sideways for 3-6 cycles, the arm is lowered; the follower
  answers the leader's wave with a small lag.
* ``hand_shake`` (equal roles): the hands reach forward to meet between the partners,
  the lower arms oscillate up and down 3-6 cycles in a shared phase and frequency,
  release, lower.
* ``parachute`` (leader-follower): fists meet high; the leader's open hand stays above
  the follower's and oscillates slightly sideways (3-6 cycles) while both descend to
  hip height.
* ``rocket`` (equal roles): fists meet low; both move upward to shoulder height.

Variability: distance, body sizes, onset jitter, durations, frequencies, amplitudes,
follower lag, physiological tremor (8-12 Hz) and white sensor noise.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from ..dataset import InteractionDataset
from ..recording import ACTIONS, HUMAN_CHANNELS, Recording
from .arm import envelope, minjerk, two_link_ik, unit

#: The paper's human-human statistics: trials and duration range (s) per gesture.
PAPER_HHI_STATS: Mapping[str, tuple[int, float, float]] = {
    "hand_shake": (38, 8.5, 12.5),
    "hand_wave": (31, 8.5, 17.5),
    "parachute": (49, 7.0, 12.0),
    "rocket": (70, 3.0, 6.0),
}
LEADER_FOLLOWER = ("hand_wave", "parachute")
OSCILLATING = ("hand_wave", "hand_shake", "parachute")


@dataclass(frozen=True)
class SynthConfig:
    """Options of the generator (keyword-only use recommended).

    ``stats`` maps each gesture to (trials, min duration s, max duration s).
    """

    rate_hz: float = 40.0
    stats: Mapping[str, tuple[int, float, float]] = field(default_factory=lambda: dict(PAPER_HHI_STATS))
    distance_m: tuple[float, float] = (0.9, 1.1)
    cycles: tuple[int, int] = (3, 6)
    lag_s: tuple[float, float] = (0.1, 0.35)
    sensor_noise_m: float = 0.003
    tremor_m: float = 0.0015

    def __post_init__(self):
        unknown = set(self.stats) - set(ACTIONS)
        if unknown:
            raise ValueError(f"SynthConfig.stats: unknown action(s) {sorted(unknown)}; allowed: {', '.join(ACTIONS)}")
        for a, (n, lo, hi) in self.stats.items():
            if n < 0 or not 0 < lo <= hi:
                raise ValueError(f"SynthConfig.stats[{a!r}] = {(n, lo, hi)}: need trials >= 0 and 0 < min <= max")
        if self.rate_hz <= 0:
            raise ValueError(f"SynthConfig.rate_hz must be positive, got {self.rate_hz}")


@dataclass
class _Person:
    shoulder_y: float   # own-frame y of the right shoulder (negative: right)
    l1: float           # upper arm (m)
    l2: float           # forearm (m)
    dz: float           # height offset of this person's frame in the pair frame
    lean: float         # forward shoulder motion when reaching (m)

    def shoulder(self) -> np.ndarray:
        return np.array([0.0, self.shoulder_y, 0.0])

    def rest_wrist(self) -> np.ndarray:
        return self.shoulder() + np.array([0.04, -0.04, -0.93 * (self.l1 + self.l2)])


def _to_own(p_pair: np.ndarray, who: int, dist: float, dz: float) -> np.ndarray:
    """Pair frame (person 0's frame) -> person ``who``'s own frame (person 1 faces -x)."""
    p = p_pair.copy()
    if who == 1:
        p[..., 0] = dist - p[..., 0]
        p[..., 1] = -p[..., 1]
    p[..., 2] = p[..., 2] - dz
    return p


def _timeline(rng, duration: float, action: str, cfg: SynthConfig) -> dict:
    t0 = rng.uniform(0.2, 0.7)
    reach = rng.uniform(0.7, 1.1) if duration > 6 else rng.uniform(0.5, 0.7)
    settle = rng.uniform(0.15, 0.4)
    hold = rng.uniform(0.15, 0.4)
    lower = rng.uniform(0.7, 1.1) if duration > 6 else rng.uniform(0.5, 0.7)
    tail_min = 0.3
    fixed = t0 + reach + settle + hold + lower + tail_min
    avail = duration - fixed
    n = int(rng.integers(cfg.cycles[0], cfg.cycles[1] + 1))
    if action in OSCILLATING:
        f_lo, f_hi = {"hand_wave": (0.6, 1.6), "hand_shake": (0.5, 1.4), "parachute": (0.5, 1.5)}[action]
        # spend 70-95 % of the free time oscillating, within the frequency band
        osc = rng.uniform(0.7, 0.95) * avail
        f = float(np.clip(n / osc, f_lo, f_hi))
        osc = n / f
        if osc > avail:  # too short a trial for this many cycles at f_hi
            f = n / avail
            osc = avail
    else:
        f = 0.0
        osc = rng.uniform(0.55, 0.9) * avail
    t1 = t0 + reach
    t2 = t1 + settle
    t3 = t2 + osc
    t4 = t3 + hold
    t5 = t4 + lower
    return dict(t0=t0, t1=t1, t2=t2, t3=t3, t4=t4, t5=t5, cycles=n if action in OSCILLATING else 0, freq_hz=f)


def _pair_targets(action: str, rng, tl: dict, t: np.ndarray, persons: list[_Person], dist: float,
                  roles: tuple[int, int], lag: float):
    """World (pair-frame) wrist targets and own-frame elbow pole vectors for both people.

    Returns lists (per person) of wrist (T, 3) in own frames and pole (T, 3) in own frames.
    """
    leader, follower = roles
    amps = rng.uniform(0.8, 1.2, size=2)
    out_wrist, out_pole = [None, None], [None, None]
    # between the right shoulders (person 1's right shoulder sits at pair-frame y = -shoulder_y)
    mid = np.array([dist / 2, 0.5 * (persons[0].shoulder_y - persons[1].shoulder_y), 0.0])
    for who in (0, 1):
        p = persons[who]
        tt = t - lag if (action in LEADER_FOLLOWER and who == follower) else t
        s_up = minjerk(tt, tl["t0"], tl["t1"])[:, None]
        s_dn = minjerk(tt, tl["t4"], tl["t5"])[:, None]
        env = envelope(tt, tl["t2"], tl["t3"], ramp=min(0.4, 0.5 / max(tl["freq_hz"], 1.0)))[:, None]
        phase = 2 * np.pi * tl["freq_hz"] * np.clip(tt - tl["t2"], 0, None)[:, None]
        prog = minjerk(tt, tl["t2"], tl["t3"])[:, None]
        S = p.shoulder()
        amp = amps[who]
        if action == "hand_wave":
            up = unit(np.array([0.35, -0.9, -0.05]))
            theta = np.deg2rad(rng.uniform(8, 14)) + np.deg2rad(25 * amp) * np.sin(phase) * env
            fore = np.concatenate([np.zeros_like(theta), np.sin(theta), np.cos(theta)], axis=1)
            # blend the segment directions (not the wrist) so the elbow swings out smoothly
            w_int = s_up * (1 - s_dn)
            rest_dir = unit(p.rest_wrist() - S)
            up_dir = unit((1 - w_int) * rest_dir + w_int * up)
            # pass the forearm in front of the body: down and up are opposite directions
            fore_dir = unit((1 - w_int) * rest_dir + w_int * fore + 2.0 * w_int * (1 - w_int) * np.array([0.8, -0.2, 0.0]))
            elbow = S + p.l1 * up_dir
            out_wrist[who] = (elbow + p.l2 * fore_dir, np.broadcast_to(S, (len(t), 3)), elbow)
            out_pole[who] = None
            continue
        elif action == "hand_shake":
            z = -0.22 + 0.03 * rng.standard_normal()
            inter = np.broadcast_to(mid + np.array([0.0, 0.0, z]), (len(t), 3)).copy()
            inter[:, 2:3] += 0.07 * amp * np.sin(phase) * env
            pole_int = np.array([0.0, -0.5, -1.0])
            own = False
        elif action == "parachute":
            z = 0.12 - (0.12 + 0.42) * prog  # from +0.12 (high) to -0.42 (hip height)
            inter = np.concatenate([np.full_like(z, mid[0]), np.full_like(z, mid[1]), z], axis=1)
            if who == leader:
                inter[:, 2:3] += 0.07
                inter[:, 1:2] += 0.06 * amp * np.sin(phase) * env
            pole_int = np.array([0.0, -0.8, -0.6])
            own = False
        else:  # rocket
            z = -0.32 + (0.32 - 0.02) * prog  # from low to shoulder height
            inter = np.concatenate([np.full_like(z, mid[0]), np.full_like(z, mid[1]), z], axis=1)
            pole_int = np.array([0.0, -0.6, -1.0])
            own = False
        if not own:
            inter = _to_own(inter, who, dist, p.dz)
            S_t = S + np.array([p.lean, 0, 0]) * s_up * (1 - s_dn)
        else:
            S_t = np.broadcast_to(S, (len(t), 3))
        rest = p.rest_wrist()
        wrist = rest + s_up * (inter - rest)
        wrist = wrist + s_dn * (rest - wrist)
        pole_rest = np.array([0.2, -0.3, -1.0])
        w_int = s_up * (1 - s_dn)
        pole = (1 - w_int) * pole_rest + w_int * pole_int
        out_wrist[who] = (wrist, S_t, None)
        out_pole[who] = pole
    return out_wrist, out_pole


def synth_trial(action: str, duration_s: float, rng: np.random.Generator, cfg: SynthConfig,
                trial: int = 0) -> Recording:
    """One synthetic human-human trial of ``action`` lasting ``duration_s`` seconds."""
    if action not in ACTIONS:
        raise ValueError(f"unknown action {action!r}; allowed: {', '.join(ACTIONS)}")
    T = int(round(duration_s * cfg.rate_hz))
    t = np.arange(T) / cfg.rate_hz
    dist = rng.uniform(*cfg.distance_m)
    persons = [_Person(shoulder_y=-rng.uniform(0.15, 0.19), l1=rng.normal(0.29, 0.015),
                       l2=rng.normal(0.26, 0.015), dz=rng.normal(0.0, 0.03), lean=rng.uniform(0.02, 0.08))
               for _ in range(2)]
    leader = int(rng.integers(2))
    roles = (leader, 1 - leader)
    lag = rng.uniform(*cfg.lag_s) if action in LEADER_FOLLOWER else 0.0
    tl = _timeline(rng, duration_s, action, cfg)
    wrists, poles = _pair_targets(action, rng, tl, t, persons, dist, roles, lag)
    streams = {}
    for who, name in ((0, "human"), (1, "partner")):
        p = persons[who]
        wrist, shoulder, elbow = wrists[who]
        sway = 0.004 * np.sin(2 * np.pi * rng.uniform(0.1, 0.3) * t + rng.uniform(0, 6.28))[:, None]
        if elbow is None:
            elbow, wrist = two_link_ik(shoulder, wrist, poles[who], p.l1, p.l2)
        shoulder, elbow, wrist = shoulder + sway, elbow + sway, wrist + sway
        f_tr = rng.uniform(8.0, 12.0)
        tremor = cfg.tremor_m * np.sin(2 * np.pi * f_tr * t[:, None] + rng.uniform(0, 6.28, size=3))
        wrist = wrist + tremor
        x = np.concatenate([shoulder, elbow, wrist], axis=1)
        x = x + cfg.sensor_noise_m * rng.standard_normal(x.shape)
        streams[name] = x.astype(np.float32)
    active = t <= tl["t5"] + 0.1
    meta = dict(tl, leader=("human", "partner")[leader] if action in LEADER_FOLLOWER else None,
                lag_s=lag, distance_m=dist, synthetic=True)
    return Recording(streams=streams, channels={"human": HUMAN_CHANNELS, "partner": HUMAN_CHANNELS},
                     units={"human": "m", "partner": "m"}, rate_hz=cfg.rate_hz, action=action,
                     active=active, source="synthetic:hhi", trial=trial, meta=meta)


def synth_human_human(*, seed: int = 0, config: SynthConfig | None = None,
                      scale: float = 1.0) -> InteractionDataset:
    """A seeded synthetic human-human dataset.

    ``scale`` multiplies every gesture's trial count (at least one trial each), e.g.
    ``scale=0.1`` for a quick test set. Same seed and options give identical data.
    """
    cfg = config or SynthConfig()
    if scale <= 0:
        raise ValueError(f"scale must be positive, got {scale}")
    rng = np.random.default_rng(seed)
    recs, k = [], 0
    for action in ACTIONS:
        if action not in cfg.stats:
            continue
        n, lo, hi = cfg.stats[action]
        n = max(1, int(round(n * scale))) if n > 0 else 0
        for _ in range(n):
            recs.append(synth_trial(action, float(rng.uniform(lo, hi)), rng, cfg, trial=k))
            k += 1
    return InteractionDataset(recs, name=f"synthetic:hhi(seed={seed})")
