"""The evaluation protocols, run for every method on the same test trials (``docs/evaluation.md``).

``anchors`` (the default): for every test trial, anchors every ``every`` frames (from
frame ``start`` while the anchor frame is active and a full horizon remains); at each
anchor the methods have observed the true human and robot frames before it and predict
the next ``horizon`` frames.

``paper_blocks`` (our reading of the paper's text): observe ``observe`` true frames,
predict the next ``predict`` frames feeding predictions back, and repeat block after block
to the end of the trial. The models' recurrent states carry their own predictions from one
block into the next; baselines see only the true blocks.

Methods are adapters with two calls, :meth:`anchors` and :meth:`blocks`; the model-based
ones (``hme``, ``raw_hr``, ``raw_r``) wrap :class:`~evaluation.generation.Generator`, the
others a :class:`~evaluation.baselines.Baseline`.
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass, field

import numpy as np

from . import metrics as M
from .generation import Generator, block_starts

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


def anchors_for(n_frames: int, n_active: int, spec: ProtocolSpec) -> list[int]:
    """Anchor frames of one trial: ``start, start + every, ...`` with a full horizon left."""
    last = min(n_frames - spec.horizon, max(n_active - 1, spec.start))
    return list(range(spec.start, last + 1, spec.every))


class ModelMethod:
    """A trained run (the paper's method or a stage-4 variant) as an evaluated method."""

    samples = True

    def __init__(self, name: str, generator: Generator, *, stride: int | None = None):
        self.name, self.g, self.stride = name, generator, stride
        self.predicts_human = generator.input == "dynamics"

    def anchors(self, rec, anchors, spec: ProtocolSpec) -> dict:
        out = self.g.predict_anchors(rec.streams["human"], rec.streams["robot"], anchors, spec.horizon,
                                     samples=spec.samples, stride=self.stride,
                                     seed=spec.seed + zlib.crc32(str(rec.trial).encode()) % 9973)
        if not self.predicts_human:
            out.pop("human", None)
            out.pop("human_samples", None)
        return out

    def blocks(self, rec, spec: ProtocolSpec) -> dict:
        out = self.g.predict_blocks(rec.streams["human"], rec.streams["robot"], observe=spec.observe,
                                    predict=spec.predict, stride=self.stride)
        if not self.predicts_human:
            out.pop("human", None)
        return out


class BaselineMethod:
    """A fitted :class:`~evaluation.baselines.Baseline` as an evaluated method."""

    predicts_human = False

    def __init__(self, baseline):
        self.b, self.name, self.samples = baseline, baseline.name, baseline.samples

    def anchors(self, rec, anchors, spec: ProtocolSpec) -> dict:
        H, R = rec.streams["human"].astype(float), rec.streams["robot"].astype(float)
        T = len(R)
        rng = np.random.default_rng(spec.seed)
        means, samples = [], []
        for a in anchors:
            m, s = self.b.predict(H, R, rec.action, a, spec.horizon, np.arange(T) < a,
                                  n_samples=spec.samples if self.samples else 0, rng=rng)
            means.append(m)
            if s is not None:
                samples.append(s)
        out = {"robot": np.stack(means)}
        if samples:
            out["robot_samples"] = np.stack(samples, 1)
        return out

    def blocks(self, rec, spec: ProtocolSpec) -> dict:
        H, R = rec.streams["human"].astype(float), rec.streams["robot"].astype(float)
        T = len(R)
        observed = np.zeros(T, bool)
        starts, preds = [], []
        for b in block_starts(T, spec.observe, spec.predict):
            observed[b:b + spec.observe] = True
            a = b + spec.observe
            m, _ = self.b.predict(H, R, rec.action, a, spec.predict, observed)
            starts.append(a)
            preds.append(m)
        return {"starts": starts, "robot": np.stack(preds) if preds else np.zeros((0, spec.predict, 7))}


@dataclass
class Collected:
    """Predictions of one method under one protocol, pooled over test trials."""

    robot_err2: list = field(default_factory=list)     # (n, H, 7) per trial
    robot_mask: list = field(default_factory=list)     # (n, H)
    human_pred: list = field(default_factory=list)
    human_true: list = field(default_factory=list)
    human_mask: list = field(default_factory=list)
    robot_samples: list = field(default_factory=list)  # (S, n, H, 7)
    human_samples: list = field(default_factory=list)  # (S, n, H, 9)
    robot_true: list = field(default_factory=list)     # (n, H, 7)
    robot_pred: list = field(default_factory=list)
    index: list = field(default_factory=list)          # (trial, anchor) per prediction

    def coverage(self, levels=(0.5, 0.9)) -> dict | None:
        """``{"coverage_50": {overall, per_step, per_joint}, ...}`` of the robot samples (None without)."""
        s = self.cat("robot_samples")
        if s is None:
            return None
        truth, mask = self.cat("robot_true"), self.cat("robot_mask")
        return {f"coverage_{int(lv * 100)}": M.central_interval_coverage(s, truth, lv, mask) for lv in levels}

    def cat(self, name):
        parts = getattr(self, name)
        if not parts:
            return None
        return np.concatenate(parts, axis=1 if name.endswith("_samples") else 0)


def _truth(x: np.ndarray, starts, H: int) -> tuple[np.ndarray, np.ndarray]:
    """``(n, H, D)`` true frames after each start (zero-padded) and the ``(n, H)`` mask."""
    T, D = x.shape
    out, mask = np.zeros((len(starts), H, D)), np.zeros((len(starts), H), bool)
    for i, s in enumerate(starts):
        n = max(0, min(H, T - s))
        out[i, :n] = x[s:s + n]
        mask[i, :n] = True
    return out, mask


def run_protocols(methods: list, trials, spec: ProtocolSpec, *, progress=None, protocols=PROTOCOLS) -> dict:
    """``{protocol: {method name: Collected}}`` over ``trials`` (prepared test recordings)."""
    bad = [p for p in protocols if p not in PROTOCOLS]
    if bad:
        raise ValueError(f"unknown protocol(s) {bad}; allowed: {PROTOCOLS}")
    res = {p: {m.name: Collected() for m in methods} for p in PROTOCOLS}
    for k, rec in enumerate(trials):
        if progress:
            progress(k, rec)
        R, Hm = rec.streams["robot"].astype(float), rec.streams["human"].astype(float)
        anchors = anchors_for(len(R), int(rec.active.sum()), spec)
        if not anchors:
            continue
        truth_r, mask_a = _truth(R, anchors, spec.horizon)
        truth_h, _ = _truth(Hm, anchors, spec.horizon)
        for m in methods:
            c = res["anchors"][m.name]
            out = m.anchors(rec, anchors, spec)
            c.robot_err2.append((out["robot"] - truth_r) ** 2)
            c.robot_mask.append(mask_a)
            c.robot_pred.append(out["robot"])
            c.robot_true.append(truth_r)
            c.index += [(str(rec.trial), a) for a in anchors]
            if "robot_samples" in out:
                c.robot_samples.append(out["robot_samples"])
            if "human_samples" in out:
                c.human_samples.append(out["human_samples"])
            if "human" in out:
                c.human_pred.append(out["human"])
                c.human_true.append(truth_h)
                c.human_mask.append(mask_a)
            if "paper_blocks" not in protocols:
                continue
            b = m.blocks(rec, spec)
            if not b["starts"]:
                continue
            tr, mk = _truth(R, b["starts"], spec.predict)
            cb = res["paper_blocks"][m.name]
            cb.robot_err2.append((b["robot"] - tr) ** 2 * mk[..., None])
            cb.robot_mask.append(mk)
            cb.robot_pred.append(b["robot"])
            cb.robot_true.append(tr)
            cb.index += [(str(rec.trial), s) for s in b["starts"]]
            if "human" in b:
                th, _ = _truth(Hm, b["starts"], spec.predict)
                cb.human_pred.append(b["human"])
                cb.human_true.append(th)
                cb.human_mask.append(mk)
    return res
