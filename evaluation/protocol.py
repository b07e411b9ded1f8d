"""The open-loop evaluation protocols, run for every method on the same test trials.

``anchors`` (the default): for every test trial, anchors every ``every`` frames (from
frame ``start`` while the anchor frame is active and a full horizon remains); at each
anchor the methods have observed the true human and robot frames before it and predict
the next ``horizon`` frames.

``paper_blocks`` (our reading of the paper's text): observe ``observe`` true frames,
predict the next ``predict`` frames, let them pass unobserved (``advance``: the models'
recurrent states carry their own predictions from one block into the next; baselines
see only the true blocks), and repeat block after block to the end of the trial.

Every method is driven through the one interface (:class:`evaluation.baselines.Method`):
``reset``, ``observe`` frame by frame, ``predict``, ``advance``.
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass, field

import numpy as np

from . import metrics as M

PROTOCOLS = ("anchors", "paper_blocks")


@dataclass(frozen=True)
class ProtocolSpec:
    every: int = 10
    horizon: int = 40
    start: int = 10
    observe: int = 10          # paper_blocks
    predict: int = 30          # paper_blocks
    samples: int = 0           # posterior-predictive samples per anchor (0: mean only)
    seed: int = 0

    def __post_init__(self):
        for f in ("every", "horizon", "start", "observe", "predict"):
            if getattr(self, f) < 1:
                raise ValueError(f"protocol option {f} must be >= 1, got {getattr(self, f)}")
        if self.samples < 0:
            raise ValueError(f"protocol option samples must be >= 0, got {self.samples}")


def anchors_for(n_frames: int, n_active: int, spec: ProtocolSpec) -> list[int]:
    """Anchor frames of one trial: ``start, start + every, ...`` with a full horizon left."""
    last = min(n_frames - spec.horizon, max(n_active - 1, spec.start))
    return list(range(spec.start, last + 1, spec.every))


def block_starts(n_frames: int, observe: int, predict: int) -> list[int]:
    """First frames of the ``paper_blocks`` protocol's blocks: ``0, observe + predict, ...``
    while the block's observed frames are followed by at least one frame."""
    return list(range(0, max(n_frames - observe, 0), observe + predict))


def trial_seed(spec: ProtocolSpec, rec) -> int:
    """The draws' seed of one trial: the same for every method."""
    return spec.seed + zlib.crc32(str(rec.trial).encode()) % 9973


def predict_at_anchors(method, rec, anchors: list[int], horizon: int, *, samples: int = 0, seed: int = 0) -> dict:
    """Drive ``method`` along the trial's true frames; at each anchor ``a`` (increasing) it
    has observed frames ``< a`` and predicts ``horizon`` frames.

    Returns ``robot (A, H, Dr)``, optionally ``robot_samples (S, A, H, Dr)`` (and
    ``robot_samples_raw`` of a calibrated method), ``human (A, H, Dh)`` and ``human_samples``.
    """
    if list(anchors) != sorted(set(anchors)):
        raise ValueError(f"anchors must be increasing without repeats, got {list(anchors)}")
    H, R = rec.streams["human"].astype(float), rec.streams["robot"].astype(float)
    method.reset(action=rec.action, seed=seed)
    outs, t = [], 0
    for a in anchors:
        while t < a:
            method.observe(H[t], R[t])
            t += 1
        outs.append(method.predict(horizon, samples=samples if method.samples else 0))
    res = {k: np.stack([o[k] for o in outs], 1 if "_samples" in k else 0)
           for k in ("robot", "robot_samples", "robot_samples_raw", "human", "human_samples") if outs and k in outs[0]}
    return res


def predict_blocks(method, rec, spec: ProtocolSpec) -> dict:
    """The ``paper_blocks`` protocol on one trial: ``starts`` and ``robot (K, P, Dr)``
    (``human (K, P, Dh)`` for methods that predict the human)."""
    H, R = rec.streams["human"].astype(float), rec.streams["robot"].astype(float)
    method.reset(action=rec.action, seed=trial_seed(spec, rec))
    starts, outs = [], []
    for b in block_starts(len(R), spec.observe, spec.predict):
        for t in range(b, b + spec.observe):
            method.observe(H[t], R[t])
        outs.append(method.predict(spec.predict))
        starts.append(b + spec.observe)
        method.advance(spec.predict)
    res = {"starts": starts, "robot": np.stack([o["robot"] for o in outs]) if outs else np.zeros((0, spec.predict, R.shape[1]))}
    if outs and "human" in outs[0]:
        res["human"] = np.stack([o["human"] for o in outs])
    return res


@dataclass
class Collected:
    """Predictions of one method under one protocol, pooled over test trials."""

    robot_err2: list = field(default_factory=list)     # (n, H, 7) per trial
    robot_mask: list = field(default_factory=list)     # (n, H)
    human_pred: list = field(default_factory=list)
    human_true: list = field(default_factory=list)
    human_mask: list = field(default_factory=list)
    robot_samples: list = field(default_factory=list)  # (S, n, H, 7)
    robot_samples_raw: list = field(default_factory=list)  # (S, n, H, 7) the model's own, where calibrated
    human_samples: list = field(default_factory=list)  # (S, n, H, 9)
    robot_true: list = field(default_factory=list)     # (n, H, 7)
    robot_pred: list = field(default_factory=list)
    index: list = field(default_factory=list)          # (trial, anchor) per prediction

    @property
    def calibrated(self) -> bool:
        """True where ``robot_samples`` are post-hoc calibrated (``robot_samples_raw`` the model's)."""
        return bool(self.robot_samples_raw)

    def coverage(self, levels=(0.5, 0.9), *, raw: bool = False) -> dict | None:
        """``{"coverage_50": {overall, per_step, per_joint}, ...}`` of the robot samples (None
        without; ``raw``: of the model's own samples before a calibration)."""
        s = self.cat("robot_samples_raw" if raw else "robot_samples")
        if s is None:
            return None
        truth, mask = self.cat("robot_true"), self.cat("robot_mask")
        return {f"coverage_{int(lv * 100)}": M.central_interval_coverage(s, truth, lv, mask) for lv in levels}

    def scores(self, *, raw: bool = False) -> dict | None:
        """CRPS, energy score and roughness ratio of the robot samples (None without;
        :func:`evaluation.scores.sample_scores`)."""
        s = self.cat("robot_samples_raw" if raw else "robot_samples")
        if s is None or s.shape[0] < 2:
            return None
        from .scores import sample_scores
        return sample_scores(s, self.cat("robot_true"), self.cat("robot_mask"))

    def cat(self, name):
        parts = getattr(self, name)
        if not parts:
            return None
        return np.concatenate(parts, axis=1 if "_samples" in name else 0)

    def add(self, trial: str, starts, out: dict, truth_r, mask, truth_h=None):
        self.robot_err2.append((out["robot"] - truth_r) ** 2 * mask[..., None])
        self.robot_mask.append(mask)
        self.robot_pred.append(out["robot"])
        self.robot_true.append(truth_r)
        self.index += [(trial, int(s)) for s in starts]
        if "robot_samples" in out:
            self.robot_samples.append(out["robot_samples"])
        if "robot_samples_raw" in out:
            self.robot_samples_raw.append(out["robot_samples_raw"])
        if "human_samples" in out:
            self.human_samples.append(out["human_samples"])
        if "human" in out and truth_h is not None:
            self.human_pred.append(out["human"])
            self.human_true.append(truth_h)
            self.human_mask.append(mask)


def truth_after(x: np.ndarray, starts, H: int) -> tuple[np.ndarray, np.ndarray]:
    """``(n, H, D)`` true frames after each start (zero-padded) and the ``(n, H)`` mask."""
    T, D = x.shape
    out, mask = np.zeros((len(starts), H, D)), np.zeros((len(starts), H), bool)
    for i, s in enumerate(starts):
        n = max(0, min(H, T - s))
        out[i, :n] = x[s:s + n]
        mask[i, :n] = True
    return out, mask


def run_protocols(methods: list, trials, spec: ProtocolSpec, *, progress=None, protocols=PROTOCOLS) -> dict:
    """``{protocol: {method name: Collected}}`` over ``trials`` (test recordings in the run's
    representation), for the requested protocols only."""
    bad = [p for p in protocols if p not in PROTOCOLS]
    if bad:
        raise ValueError(f"unknown protocol(s) {bad}; allowed: {PROTOCOLS}")
    res = {p: {m.name: Collected() for m in methods} for p in protocols}
    for k, rec in enumerate(trials):
        if progress:
            progress(k, rec)
        R, Hm = rec.streams["robot"].astype(float), rec.streams["human"].astype(float)
        trial = str(rec.trial)
        if "anchors" in protocols:
            anchors = anchors_for(len(R), int(rec.active.sum()), spec)
            if anchors:
                truth_r, mask_a = truth_after(R, anchors, spec.horizon)
                truth_h, _ = truth_after(Hm, anchors, spec.horizon)
                for m in methods:
                    out = predict_at_anchors(m, rec, anchors, spec.horizon, samples=spec.samples,
                                             seed=trial_seed(spec, rec))
                    res["anchors"][m.name].add(trial, anchors, out, truth_r, mask_a, truth_h)
        if "paper_blocks" in protocols:
            for m in methods:
                b = predict_blocks(m, rec, spec)
                if not b["starts"]:
                    continue
                tr, mk = truth_after(R, b["starts"], spec.predict)
                th, _ = truth_after(Hm, b["starts"], spec.predict)
                res["paper_blocks"][m.name].add(trial, b["starts"], b, tr, mk, th)
    return res
