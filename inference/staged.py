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
from typing import Callable, Iterable

import numpy as np
import pyro
import torch

from pgm import EmbodimentMapping, MotionEmbedding, TaskDynamics
from pgm.clock import clock_features
from pgm.dynamics import select
from pgm.ops import TORCH
from recordings import Normaliser

from . import checkpoint as ckpt
from .data import Prepared, chunk_sequences, sequence_tensors, target_windows, window_tensor
from .svi import FitResult, fit_stage
from .variant import Variant, VariantError, dump_variant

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


def stage4_input_dim(v: Variant, human_channels: int) -> int:
    """Channels of stage 4's input ``u``: the stage-4 input's, plus the clock's (:mod:`pgm.clock`)."""
    base = {"dynamics": v.model.d_dim, "human_raw": human_channels, "none": 0,
            "dynamics_pose": v.model.d_dim + human_channels}[v.model.stage4_input]
    return base + len(v.clock_taus)


def build_models(v: Variant, human_channels: int, robot_channels: int) -> Models:
    """The four modules for ``human_channels`` / ``robot_channels`` (the data's), initialised
    from ``v.seed`` alone (independent of the global RNG state)."""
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
                                     z_dim=m.z_dim, rnn_hidden=m.stage4_rnn_hidden or m.rnn_hidden,
                                     hidden=m.stage4_hidden or m.hidden, cell=m.cell,
                                     kl_direction=m.kl_direction),
    )


def resolve_device(spec: str) -> torch.device:
    """``train.device`` -> a torch device: ``"auto"`` is CUDA where torch sees a GPU, else the CPU."""
    if spec == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if spec == "cuda" and not torch.cuda.is_available():
        raise VariantError("train.device = 'cuda', but torch sees no CUDA device here (use 'auto' or 'cpu')")
    if spec not in ("cpu", "cuda"):
        raise ValueError(f"train.device must be 'auto', 'cpu' or 'cuda', got {spec!r}")
    return torch.device(spec)


def to_device(x, device: torch.device):
    """Tensors (in dicts, tuples and lists, recursively) moved to ``device``; anything else as is."""
    if isinstance(x, torch.Tensor):
        return x.to(device)
    if isinstance(x, dict):
        return {k: to_device(v, device) for k, v in x.items()}
    if isinstance(x, (tuple, list)):
        return type(x)(to_device(v, device) for v in x)
    return x


def freeze(module: torch.nn.Module) -> None:
    module.requires_grad_(False)
    module.eval()


@torch.no_grad()
def encode_sequence_windows(emb: MotionEmbedding, windows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Frozen ``q(z_t | x_{t:t+w})`` for every start frame: ``(B, T, w, D) -> (B, T, Z)`` x 2."""
    return emb.encode(windows)


# ------------------------------------------------------------------ stage data
@dataclass
class StageProblem:
    """What :func:`~inference.svi.fit_stage` needs for one stage."""

    model: Callable
    guide: Callable
    train_args: Callable[[int], tuple[tuple, dict]]
    val_args: Callable[[], tuple[tuple, dict]] | None
    train_units: int
    val_units: int


def _subsample(B: int, batch_size: int) -> torch.Tensor | None:
    """Trials of one SVI step (Pyro's seeded torch RNG); ``None``: all of them."""
    return None if batch_size >= B else torch.randperm(B)[:batch_size]


def _sequence_problem(module, model, guide, train: dict, val: dict | None, units: tuple[int, int],
                      batch_size: int, inputs: Callable, spec=None, chunk: bool = True,
                      perturb: Callable | None = None, val_inputs: Callable | None = None) -> StageProblem:
    """Minibatches of trials (or of chunks, with ``spec.chunk_frames``); validation on whole trials.
    ``perturb(batch)``: a copy of the training batch with this step's training-time noise
    (never applied to validation); ``val_inputs``: the validation pass's ``(args, kwargs)`` where
    they differ from ``inputs``'s (``train.val_objective``)."""
    if spec is not None and spec.chunk_frames and chunk:
        train = chunk_sequences(train, spec.chunk_frames, spec.burn_in)
    if spec is not None:      # the data live where the stage is fitted (train.device)
        dev = resolve_device(spec.device)
        train, val = to_device(train, dev), to_device(val, dev)
    B = train["mask"].shape[0]
    perturb = perturb or (lambda b: b)
    return StageProblem(model, guide, lambda step: inputs(perturb(train), _subsample(B, batch_size)),
                        (lambda: (val_inputs or inputs)(val, None)) if val is not None else None, units[0],
                        max(units[1], 1))


def _cat_windows(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    if not len(b):
        return a
    return b if not len(a) else torch.cat([a, b], 0)


def _pad_time(x: torch.Tensor, T: int) -> torch.Tensor:
    """``(B, t, ...)`` -> ``(B, T, ...)``: a mask padded False, data with each row's last frame."""
    if x.shape[1] == T:
        return x
    fill = (x.new_zeros if x.dtype == torch.bool else lambda *shape: x[:, -1:].expand(shape))
    return torch.cat([x, fill(x.shape[0], T - x.shape[1], *x.shape[2:])], 1)


def mixed_sources(pairs: dict | None, singles: dict | None, weight: float) -> dict | None:
    """One stage-2 batch of human-human pairs (``x1, x2, q1_*, q2_*, mask``) and single
    humans (``x1, q1_*, mask``): the singles get their own sequence as ``x2`` (never scored:
    ``pair`` is False), every trial a ``weight`` (1 for the pairs, ``weight`` for the singles)."""
    if singles is None:
        return pairs
    singles = dict(singles, x2=singles["x1"], q2_loc=singles["q1_loc"], q2_scale=singles["q1_scale"])
    parts = [(p, is_pair) for p, is_pair in ((pairs, True), (singles, False)) if p is not None]
    T = max(p["mask"].shape[1] for p, _ in parts)
    out = {k: torch.cat([_pad_time(p[k], T) for p, _ in parts]) for k in singles}
    out["pair"] = torch.cat([torch.full((p["mask"].shape[0],), is_pair) for p, is_pair in parts])
    out["weight"] = torch.cat([torch.full((p["mask"].shape[0],), 1.0 if is_pair else float(weight))
                               for p, is_pair in parts])
    return out


def stage_problem(stage: int, v: Variant, data: Prepared, models: Models) -> StageProblem:
    """Model, guide and per-step arguments of one stage on the prepared data."""
    spec = v.stage_train(stage)
    w, origin, h_origin = v.window, v.model.window_origin, v.human_origin
    if stage in (1, 3):
        emb = models.module(stage)
        if stage == 1:
            tr = window_tensor(data.human_fit, data.human_streams, data.human_norm, w, h_origin)
            va = window_tensor(data.human_val, data.human_streams, data.human_norm, w, h_origin)
            if v.data.dynamics_data == "both":                # the HRI humans too
                tr = _cat_windows(tr, window_tensor(data.dynamics_hri_train, ("human",), data.human_norm, w, h_origin))
                va = _cat_windows(va, window_tensor(data.dynamics_hri_val, ("human",), data.human_norm, w, h_origin))
        else:
            tr = window_tensor(data.hri_fit, ("robot",), data.robot_norm, w, origin)
            va = window_tensor(data.hri_val_fit, ("robot",), data.robot_norm, w, origin)
        bs = min(spec.batch_size, len(tr))

        def kl_weight(step):
            warm = min(1.0, step / spec.kl_anneal_steps) if spec.kl_anneal_steps else 1.0
            return spec.kl_weight * warm

        dev = resolve_device(spec.device)
        tr, va = tr.to(dev), va.to(dev)
        val = (lambda: ((va,), {"batch_size": None, "kl_weight": spec.kl_weight})) if len(va) else None
        return StageProblem(emb.model, emb.guide, lambda step: ((tr,), {"batch_size": bs, "kl_weight": kl_weight(step)}),
                            val, len(tr), max(len(va), 1))
    if stage == 2:
        def batch(ds, streams=data.human_streams):
            if len(ds) == 0:
                return None, 1
            out = {}
            for s, stream in enumerate(streams, start=1):
                x, win, mask = sequence_tensors(ds, stream, data.human_norm, "human", w, h_origin)
                out[f"x{s}"] = x
                out[f"q{s}_loc"], out[f"q{s}_scale"] = encode_sequence_windows(models.human, win)
                out["mask"] = mask
            return out, int(out["mask"].sum())
        (tr, nt), (va, nv) = batch(data.human_fit), batch(data.human_val)
        if v.data.dynamics_data == "both":
            weight = v.data.hri_dynamics_weight
            (tr2, nt2), (va2, nv2) = batch(data.dynamics_hri_train, ("human",)), batch(data.dynamics_hri_val, ("human",))
            tr, nt = mixed_sources(tr, tr2, weight), nt + nt2
            va, nv = mixed_sources(va, va2, weight), nv + (nv2 if va2 is not None else 0)
        dyn = models.dynamics
        return _sequence_problem(dyn, dyn.model, dyn.guide, tr, va, (nt, nv), spec.batch_size, dyn.svi_inputs, spec)
    return _stage4_problem(v, data, models, spec)


def _stage4_problem(v: Variant, data: Prepared, models: Models, spec) -> StageProblem:
    w, origin, m = v.window, v.model.window_origin, v.model
    emb = models.embodiment
    relative = origin == "previous_frame"

    tool = _tool_map(data) if m.stage4_tool_scale_m and m.stage4_objective != "teacher_forced" else None

    def batch(ds):
        if len(ds) == 0:
            return None, 1
        xr, win, mask = sequence_tensors(ds, "robot", data.robot_norm, "robot", w, origin)
        qloc, qscale = encode_sequence_windows(models.robot, win)
        xh, _, _ = sequence_tensors(ds, "human", data.human_norm, "human", w, v.human_origin)  # frames only
        P = m.rollout_prime_frames
        if P:        # primed: stage 2 reads the first frame P more times, as the primed loop does
            xh = torch.cat([xh[:, :1].expand(-1, P, -1), xh], 1)
        u, u_scale = human_input(v, models, xh, scale=True, prime=P)
        prime = None
        if P:
            prime, u, u_scale = u[:, :P], u[:, P:], u_scale[:, P:]
        out = {"xr": xr, "u": u, "qr_loc": qloc, "qr_scale": qscale, "mask": mask}
        if prime is not None and m.stage4_objective != "teacher_forced":
            out["u_prime"] = prime           # the rollouts' priming inputs (B, P, U)
        if m.stage4_input_noise:
            out["u_scale"] = u_scale * m.stage4_input_noise
        if m.stage4_objective != "teacher_forced":
            out["target"], out["target_mask"] = target_windows(ds, "robot", data.robot_norm, w)
            if tool is not None:
                with torch.no_grad():
                    out["target_tool"] = tool(out["target"][:, :, 0])
        return out, int(mask.sum())

    (tr, nt), (va, nv) = batch(data.hri_fit), batch(data.hri_val_fit)
    if va is not None:
        va.pop("u_scale", None)              # validation is scored on the mean input, never perturbed
    drop = _input_dropout(v, tr)
    fr = dict(decoder=models.robot, relative=relative, latent=m.rollout_latent, stride=m.free_running_stride,
              segment=spec.rollout_segment)
    if tool is not None:
        fr.update(tool=tool, tool_scale=m.stage4_tool_scale_m)
    if m.stage4_objective != "teacher_forced" and m.rollout_home_fraction > 0:
        tr, va, nv = _home_starts(tr, va, nv, data, m.rollout_home_fraction)
    batch_size = spec.batch_size
    if m.stage4_objective == "teacher_forced":
        return _sequence_problem(emb, emb.model, emb.guide, tr, va, (nt, nv), batch_size, emb.svi_inputs, spec,
                                 perturb=lambda b: _perturbed(b, 0.0, *drop))

    tf_size = None
    if m.stage4_objective == "both" and spec.chunk_frames:   # the teacher-forced half on chunks
        keys = ("xr", "u", "qr_loc", "qr_scale", "mask") + (("u_scale",) if "u_scale" in tr else ())
        tr = dict(tr, _tf=chunk_sequences({k: tr[k] for k in keys}, spec.chunk_frames, spec.burn_in))
        tf_size = tr["_tf"]["mask"].shape[0]

    def inputs(b, idx):
        b = dict(b)
        if "_home" in b:     # draw this step's start poses: home for a random share of the rollouts
            home, frac = b.pop("_home"), b.pop("_home_fraction")
            at_home = torch.rand(b["xr"].shape[0], device=b["xr"].device) < frac
            b["xr0"] = torch.where(at_home[:, None], home.expand_as(b["xr"][:, 0]), b["xr"][:, 0])
        if m.stage4_objective == "free_running":
            return (b,), {"idx": idx, "size": b["mask"].shape[0]}
        tf = b.pop("_tf", None)
        if tf is None:
            _, kw = emb.svi_inputs(b, idx)
            return (b,), {**kw, "idx": idx}
        # the chunks' own minibatch: batch_size chunks (train.chunk_frames), the rollouts batch_size trials
        (sub,), kw = emb.svi_inputs(tf, _subsample(tf["mask"].shape[0], batch_size))
        return (b,), {"pass_": kw["pass_"], "size": b["mask"].shape[0], "idx": idx, "tf": sub}

    if m.stage4_objective == "free_running":
        def model(b, *, pass_=None, size=None, idx=None):
            emb.free_running_model(b, idx=idx, size=size, **fr)

        def guide(b, *, pass_=None, size=None, idx=None):
            emb.free_running_guide(b, idx=idx, size=size, **fr)
    else:   # both: the paper's teacher-forced KL plus the free-running likelihood (weighted)
        weight = float(m.stage4_free_running_weight)

        # rollouts_only (train.val_objective = "free_running", the validation pass alone): the free-running term
        def model(b, *, pass_=None, size=None, idx=None, tf=None, rollouts_only=False):
            if not rollouts_only:
                emb.model(select(b, idx) if tf is None else tf, pass_=pass_, size=size if tf is None else tf_size)
            with pyro.poutine.scale(scale=weight):
                emb.free_running_model(b, idx=idx, size=size, **fr)

        def guide(b, *, pass_=None, size=None, idx=None, tf=None, rollouts_only=False):
            if not rollouts_only:
                emb.guide(select(b, idx) if tf is None else tf, pass_=pass_, size=size if tf is None else tf_size)
            with pyro.poutine.scale(scale=weight):
                emb.free_running_guide(b, idx=idx, size=size, **fr)

    # the rollouts feed back their frames with noise (model.rollout_feedback_noise); the teacher-forced chunks none
    def perturb(b):
        out = _perturbed(b, m.rollout_feedback_noise, *drop)
        if "_tf" in out:
            out["_tf"] = _perturbed(out["_tf"], 0.0, *drop)
        return out

    val_inputs = None
    if spec.val_objective == "free_running":
        def val_inputs(b, idx):
            return (b,), {"idx": idx, "size": b["mask"].shape[0], "rollouts_only": True}
    return _sequence_problem(emb, model, guide, tr, va, (nt, nv), batch_size, inputs, spec, chunk=False,
                             perturb=perturb, val_inputs=val_inputs)


def _tool_map(data: Prepared):
    """Normalised robot frames ``(..., 7)`` -> the YuMi's tool points ``(..., 3)`` m, differentiable
    (``model.stage4_tool_scale_m``; :class:`robot.tool_torch.ToolPoint`). Refuses robot streams that
    are not the YuMi's seven right-arm joints."""
    from robot.model import RIGHT_ARM_JOINTS
    from robot.tool_torch import ToolPoint

    channels = tuple(data.robot_norm.channels["robot"])
    if channels != RIGHT_ARM_JOINTS:
        raise VariantError(f"model.stage4_tool_scale_m needs the YuMi's right-arm joints {RIGHT_ARM_JOINTS} (chain "
                           f"order) as the robot stream, got {channels}")
    fk = ToolPoint()
    mean = torch.as_tensor(data.robot_norm.mean["robot"], dtype=torch.float32)
    std = torch.as_tensor(data.robot_norm.std["robot"], dtype=torch.float32)

    def tool(x: torch.Tensor) -> torch.Tensor:
        return fk(x * std.to(x) + mean.to(x))
    return tool


def _input_dropout(v: Variant, batch: dict) -> tuple[float, torch.Tensor | None]:
    """``(p, droppable (U,) bool)`` of ``model.stage4_input_dropout`` for a stage-4 batch: the person's
    channels of ``u`` may be dropped, the interaction clock's (the last ones) never; ``(0.0, None)`` off."""
    p = float(v.model.stage4_input_dropout)
    if not p:
        return 0.0, None
    U = batch["u"].shape[-1]
    droppable = torch.ones(U, dtype=torch.bool, device=batch["u"].device)
    droppable[U - len(v.clock_taus):] = False
    return p, droppable


def _perturbed(b: dict, feedback_noise: float, dropout: float = 0.0,
               droppable: torch.Tensor | None = None) -> dict:
    """A copy of a stage-4 batch with this step's training-time perturbations drawn: ``u`` around
    its mean where the batch carries ``u_scale`` (``model.stage4_input_noise``); with ``dropout > 0``,
    each ``droppable (U,)`` channel of each sequence zeroed with probability ``dropout`` for the whole
    sequence, the kept ones scaled by ``1 / (1 - dropout)`` (``model.stage4_input_dropout``); and the
    noise ``feedback_noise (B, T, R)`` that the free-running rollouts add to the frames they feed back
    (``model.rollout_feedback_noise``). Validation batches get none of them."""
    b = dict(b)
    scale = b.pop("u_scale", None)
    if scale is not None:
        b["u"] = b["u"] + scale * torch.randn_like(b["u"])
    if droppable is not None and dropout > 0:
        u = b["u"]
        kept = torch.rand(u.shape[0], 1, u.shape[-1], device=u.device) >= dropout
        factor = torch.where(kept, 1.0 / (1.0 - dropout), 0.0).to(u.dtype)
        factor = torch.where(droppable, factor, torch.ones_like(factor))
        b["u"] = u * factor
        if "u_prime" in b:      # a primed rollout's priming frames lose the same channels
            b["u_prime"] = b["u_prime"] * factor
    if feedback_noise and "target" in b:
        b["feedback_noise"] = feedback_noise * torch.randn_like(b["xr"])
    return b


def _home_starts(tr: dict, va: dict | None, nv: int, data: Prepared, fraction: float):
    """Free-running rollouts from the home pose: a random ``fraction`` of the training rollouts
    per step (``xr0`` drawn in :func:`_subsample`'s caller), every validation trial from both
    starts (deterministic)."""
    from .run import home_pose

    # robot_turns = "home": the pose from what stage 4 is fitted on (the home gestures' first poses, never shifted)
    trials = data.hri_fit_wound if data.hri_fit_wound is not None else data.hri_train
    home = torch.as_tensor(data.robot_norm.transform("robot", np.asarray(home_pose(list(trials)), np.float32)))
    tr = dict(tr, _home=home, _home_fraction=torch.tensor(fraction))
    if va is not None:
        both = {k: torch.cat([v, v]) for k, v in va.items()}
        B = va["xr"].shape[0]
        both["xr0"] = torch.cat([va["xr"][:, 0], home.expand(B, -1)])
        va, nv = both, 2 * nv
    return tr, va, nv


@torch.no_grad()
def human_input(v: Variant, models: Models, xh: torch.Tensor, *, scale: bool = False, prime: int = 0):
    """Stage 4's input stream ``u (B, T, U)`` from the normalised human frames ``xh (B, T, Dh)``;
    with ``scale``, also ``(u, u_scale)``: p(d_t | h_t)'s scale for ``dynamics``, ones for
    ``human_raw`` (the units of ``model.stage4_input_noise``). With the interaction clock
    (``model.stage4_clock_s``) its features of frame ``t`` follow (:mod:`pgm.clock`; scale 0: never
    perturbed), counted from frame ``prime`` (the first ``prime`` frames are priming frames: 0)."""
    kind = v.model.stage4_input
    if kind == "dynamics":
        loc, sd = models.dynamics.dynamics(xh)
    elif kind == "human_raw":
        loc, sd = xh, torch.ones_like(xh)
    elif kind == "dynamics_pose":
        loc, sd = models.dynamics.dynamics(xh)
        loc, sd = torch.cat([loc, xh], -1), torch.cat([sd, torch.ones_like(xh)], -1)
    else:
        loc = sd = xh.new_zeros(xh.shape[:2] + (0,))
    taus = v.clock_taus
    if taus:
        B, T = xh.shape[:2]
        frames = (torch.arange(T, dtype=xh.dtype, device=xh.device) - prime).clamp(min=0.0)
        c = clock_features(frames[None, :, None].expand(B, T, 1), taus, TORCH)
        loc, sd = torch.cat([loc, c], -1), torch.cat([sd, torch.zeros_like(c)], -1)
    return (loc, sd) if scale else loc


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


def data_channels(data: Prepared) -> tuple[int, int]:
    """``(human, robot)`` channel counts of the prepared data."""
    return len(data.human_norm.channels["human"]), len(data.robot_norm.channels["robot"])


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
    models = build_models(v, *data_channels(data))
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
                ckpt.load_into(run, stage, module)
                freeze(module)
                results[stage] = None
                continue
            problem = stage_problem(stage, v, data, models)     # built on the CPU, its data moved to the device
            device = resolve_device(v.stage_train(stage).device)
            _models_to(models, device)
            module.train()
            module.requires_grad_(True)
            try:
                fit = fit_stage(stage, module, problem.model, problem.guide, train_args=problem.train_args,
                                val_args=problem.val_args, train_units=problem.train_units,
                                val_units=problem.val_units, spec=v.stage_train(stage), seed=v.seed * 1000 + stage,
                                log=log, progress=progress)
            finally:
                _models_to(models, torch.device("cpu"))
            if v.data.dynamics_data == "hhi_then_hri":
                if stage == 1 and v.data.embedding_finetune_steps:
                    fit = _finetune_on_hri_humans(1, v, data, models, module, log, progress)
                elif stage == 2:
                    fit = _finetune_on_hri_humans(2, v, data, models, module, log, progress)
            freeze(module)
            ckpt.save_stage(run, stage, _payload(stage, v, models, data, fit))
            results[stage] = fit
    finally:
        log.close()
    return results


def _models_to(models: Models, device: torch.device) -> None:
    for stage in STAGES:
        models.module(stage).to(device)


def _finetune_on_hri_humans(stage: int, v: Variant, data: Prepared, models: Models, module, log,
                            progress: bool) -> FitResult:
    """``dynamics_data = "hhi_then_hri"``: stage 1 (``data.embedding_finetune_steps`` > 0) or
    stage 2 (``data.dynamics_finetune_steps``), fitted on the pairs, continues on the HRI humans
    alone (single-person sequences, no JSD; the pairs' normalisation kept). Its ``log.jsonl``
    records carry ``"phase": "finetune_hri"`` (their steps count from 1 again)."""
    humans = dataclasses.replace(data, human_train=data.dynamics_hri_train, human_val=data.dynamics_hri_val,
                                 human_augmented=None, human_streams=("human",))
    fv = dataclasses.replace(v, data=dataclasses.replace(v.data, dynamics_data="hri"))
    problem = stage_problem(stage, fv, humans, models)
    steps = v.data.embedding_finetune_steps if stage == 1 else v.data.dynamics_finetune_steps
    spec = dataclasses.replace(v.stage_train(stage), steps=steps)
    _models_to(models, resolve_device(spec.device))
    try:
        return fit_stage(stage, module, problem.model, problem.guide, train_args=problem.train_args,
                         val_args=problem.val_args, train_units=problem.train_units, val_units=problem.val_units,
                         spec=spec, seed=v.seed * 1000 + 10 * stage,
                         log=lambda rec: log({**rec, "phase": "finetune_hri"}), progress=progress)
    finally:
        _models_to(models, torch.device("cpu"))


def load_models(run: Path, stages: Iterable[int] = STAGES) -> tuple[Variant, Models, dict[str, Normaliser]]:
    """Rebuild the frozen modules of a run directory from its checkpoints (channel counts,
    normalisations and names come from the checkpoints; errors name the file)."""
    run = Path(run)
    v = ckpt.read_config(run)
    stages = list(stages)
    first = ckpt.load_stage(run, stages[0])
    channels = first["channels"]
    models = build_models(v, len(channels["human"]), len(channels["robot"]))
    norms = {}
    for stage in stages:
        payload = ckpt.load_into(run, stage, models.module(stage))
        freeze(models.module(stage))
        norms = {k: Normaliser.from_state_dict(s) for k, s in payload["normalisers"].items()}
    return v, models, norms
