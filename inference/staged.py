"""Staged SVI, the paper's Algorithm 1: stage 1 -> 2 -> 3 -> 4.

Each stage fits only its own module; the modules of earlier stages are frozen
(``requires_grad_(False)``, not registered with Pyro, run under ``torch.no_grad``), so
their parameters stay bit-identical. Each stage is seeded independently
(``seed * 1000 + stage``), which makes ``resume`` (skip the stages whose checkpoints
exist, load them, run the rest) reach exactly the parameters of an uninterrupted run.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import torch

from pgm import EmbodimentMapping, MotionEmbedding, TaskDynamics
from recordings import Normaliser

from . import checkpoint as ckpt
from .data import Prepared, sequence_tensors, window_tensor
from .svi import FitResult, fit_stage
from .variant import Variant, dump_variant, variant_from_dict

STAGES = (1, 2, 3, 4)
STAGE_NAMES = {1: "human motion embedding", 2: "task dynamics", 3: "robot motion embedding",
               4: "interactive embodiment mapping"}


@dataclass
class Models:
    """The four stages' modules of one variant."""

    human: MotionEmbedding
    dynamics: TaskDynamics
    robot: MotionEmbedding
    embodiment: EmbodimentMapping

    def module(self, stage: int) -> torch.nn.Module:
        return {1: self.human, 2: self.dynamics, 3: self.robot, 4: self.embodiment}[stage]


def stage4_input_dim(v: Variant, human_channels: int = 9) -> int:
    return {"dynamics": v.model.d_dim, "human_raw": human_channels, "none": 0}[v.model.stage4_input]


def build_models(v: Variant, human_channels: int = 9, robot_channels: int = 7) -> Models:
    """The four modules, initialised from ``v.seed`` alone (independent of the global RNG state)."""
    with torch.random.fork_rng():
        torch.manual_seed(v.seed)
        return _build_models(v, human_channels, robot_channels)


def _build_models(v: Variant, human_channels: int, robot_channels: int) -> Models:
    m = v.model
    common = dict(window=v.window, z_dim=m.z_dim, hidden=m.hidden, likelihood=m.likelihood,
                  obs_scale=m.obs_scale, learn_obs_scale=m.learn_obs_scale)
    return Models(
        human=MotionEmbedding(channels=human_channels, name="human_embedding", **common),
        dynamics=TaskDynamics(channels=human_channels, z_dim=m.z_dim, d_dim=m.d_dim, rnn_hidden=m.rnn_hidden,
                              hidden=m.hidden, cell=m.cell, kl_direction=m.kl_direction,
                              jsd_weight=m.jsd_weight, jsd_samples=m.jsd_samples),
        robot=MotionEmbedding(channels=robot_channels, name="robot_embedding", **common),
        embodiment=EmbodimentMapping(robot_channels=robot_channels, input_dim=stage4_input_dim(v, human_channels),
                                     z_dim=m.z_dim, rnn_hidden=m.rnn_hidden, hidden=m.hidden, cell=m.cell,
                                     kl_direction=m.kl_direction),
    )


def freeze(module: torch.nn.Module) -> None:
    module.requires_grad_(False)
    module.eval()


@torch.no_grad()
def encode_sequence_windows(emb: MotionEmbedding, windows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Frozen ``q(z_t | x_{t:t+w})`` for every start frame: ``(B, T, w, D) -> (B, T, Z)`` x 2."""
    return emb.encode(windows)


# ------------------------------------------------------------------ stage data
def stage_inputs(stage: int, v: Variant, data: Prepared, models: Models):
    """``(train, val, train_units, val_units, batch_size)`` of one stage."""
    spec = v.stage_train(stage)
    w = v.window
    origin = v.model.window_origin
    if stage in (1, 3):
        if stage == 1:
            tr = window_tensor(data.human_train, data.human_streams, data.human_norm, w, origin)
            va = window_tensor(data.human_val, data.human_streams, data.human_norm, w, origin)
        else:
            tr = window_tensor(data.hri_train, ("robot",), data.robot_norm, w, origin)
            va = window_tensor(data.hri_val, ("robot",), data.robot_norm, w, origin)
        return tr, (va if len(va) else None), len(tr), max(len(va), 1), min(spec.batch_size, len(tr))
    if stage == 2:
        def batch(ds):
            if len(ds) == 0:
                return None, 1
            out = {}
            for s, stream in enumerate(data.human_streams, start=1):
                x, win, mask = sequence_tensors(ds, stream, data.human_norm, "human", w, origin)
                out[f"x{s}"] = x
                out[f"q{s}_loc"], out[f"q{s}_scale"] = encode_sequence_windows(models.human, win)
                out["mask"] = mask
            return out, int(out["mask"].sum())
        tr, nt = batch(data.human_train)
        va, nv = batch(data.human_val)
        return tr, va, nt, nv, min(spec.batch_size, len(data.human_train))

    def batch4(ds):
        if len(ds) == 0:
            return None, 1
        xr, win, mask = sequence_tensors(ds, "robot", data.robot_norm, "robot", w, origin)
        qloc, qscale = encode_sequence_windows(models.robot, win)
        xh, _, _ = sequence_tensors(ds, "human", data.human_norm, "human", w, origin)
        u = human_input(v, models, xh)
        return {"xr": xr, "u": u, "qr_loc": qloc, "qr_scale": qscale, "mask": mask}, int(mask.sum())
    tr, nt = batch4(data.hri_train)
    va, nv = batch4(data.hri_val)
    return tr, va, nt, nv, min(spec.batch_size, len(data.hri_train))


@torch.no_grad()
def human_input(v: Variant, models: Models, xh: torch.Tensor) -> torch.Tensor:
    """Stage 4's input stream ``u (B, T, U)`` from the normalised human frames ``xh (B, T, 9)``."""
    kind = v.model.stage4_input
    if kind == "dynamics":
        loc, _ = models.dynamics.dynamics(xh)
        return loc
    if kind == "human_raw":
        return xh
    return xh.new_zeros(xh.shape[:2] + (0,))


# ---------------------------------------------------------------- the run
def _payload(stage: int, v: Variant, models: Models, data: Prepared, fit: FitResult | None) -> dict:
    module = models.module(stage)
    return {
        "state_dict": module.state_dict(),
        "name": STAGE_NAMES[stage],
        "variant": dump_variant(v),
        "normalisers": {"human": data.human_norm.state_dict(), "robot": data.robot_norm.state_dict()},
        "channels": {"human": list(data.human_norm.channels["human"]), "robot": list(data.robot_norm.channels["robot"])},
        "human_streams": list(data.human_streams),
        "fit": None if fit is None else {k: val for k, val in dataclasses.asdict(fit).items() if k != "history"},
    }


def train_stages(v: Variant, data: Prepared, run: Path, *, stages: Iterable[int] = STAGES, resume: bool = False,
                 progress: bool = True) -> dict[int, FitResult | None]:
    """Fit the requested stages in order, writing ``RUN/stage{k}.pt`` after each.

    Stages not requested (or already checkpointed when ``resume``) are loaded from their
    checkpoints when a later stage needs them.
    """
    run = Path(run)
    stages = sorted(set(stages))
    bad = [s for s in stages if s not in STAGES]
    if bad:
        raise ValueError(f"--stages: unknown stage(s) {bad}; allowed: 1, 2, 3, 4")
    models = build_models(v)
    log = ckpt.JsonlLog(run / "log.jsonl")
    results: dict[int, FitResult | None] = {}
    try:
        for stage in STAGES:
            if stage > max(stages):
                break
            module = models.module(stage)
            done = ckpt.stage_path(run, stage).exists()
            if stage not in stages or (resume and done):
                if not done:
                    raise FileNotFoundError(f"{ckpt.stage_path(run, stage)}: stage {stage} ({STAGE_NAMES[stage]}) "
                                            f"is needed by a later stage; run it first (--stages {stage},...)")
                module.load_state_dict(ckpt.load_stage(run, stage)["state_dict"])
                freeze(module)
                results[stage] = None
                continue
            spec = v.stage_train(stage)
            train, val, nt, nv, bs = stage_inputs(stage, v, data, models)
            module.train()
            module.requires_grad_(True)
            fit = fit_stage(stage, module, module.model, module.guide, train=train, val=val, train_units=nt,
                            val_units=nv, spec=spec, seed=v.seed * 1000 + stage, batch_size=bs,
                            anneal_kl=stage in (1, 3), log=log, progress=progress)
            freeze(module)
            ckpt.save_stage(run, stage, _payload(stage, v, models, data, fit))
            results[stage] = fit
    finally:
        log.close()
    return results


def load_models(run: Path, stages: Iterable[int] = STAGES) -> tuple[Variant, Models, dict[str, Normaliser]]:
    """Rebuild the frozen modules of a run directory from its checkpoints."""
    import tomllib
    run = Path(run)
    v = variant_from_dict(tomllib.loads((run / "config.toml").read_text()))
    models = build_models(v)
    norms = {}
    for stage in stages:
        payload = ckpt.load_stage(run, stage)
        models.module(stage).load_state_dict(payload["state_dict"])
        freeze(models.module(stage))
        norms = {k: Normaliser.from_state_dict(s) for k, s in payload["normalisers"].items()}
    return v, models, norms
