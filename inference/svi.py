"""One stage of stochastic variational inference, with validation and early stopping.

:func:`fit_stage` runs Pyro's ``SVI`` with ``TraceMeanField_ELBO`` (closed-form KL terms
where model and guide sites are both Gaussian) on one stage's model and guide, shows a
progress bar with the loss, logs every step, evaluates the validation loss every
``eval_every`` steps, keeps the best parameters and stops early after ``patience``
evaluations without improvement (``keep = "last"``: the last step's parameters are returned instead
of the best's; ``keep_top = k``: the mean of the k best-validated states). ``ema_decay > 0`` keeps an exponential moving
average of the parameters (torch's ``swa_utils.AveragedModel``) that validation, early
stopping and the returned parameters use, while the optimiser steps the raw ones. A NaN or exploding loss stops the stage with
:class:`TrainingDiverged` and restores the last good parameters.
"""
from __future__ import annotations

import copy
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import pyro
import torch
from pyro.infer import SVI, TraceMeanField_ELBO
from pyro.optim import Adam, ClippedAdam
from torch import nn
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn
from tqdm.auto import tqdm

from .variant import TrainSpec


class TrainingDiverged(RuntimeError):
    """The loss became NaN/inf or exceeded ``max_loss``; the last good parameters were kept."""


@dataclass
class FitResult:
    stage: int
    steps: int
    best_val: float | None
    final_train: float
    stopped_early: bool
    seconds: float
    history: list[dict] = field(default_factory=list)


def make_optimizer(spec: TrainSpec):
    """The stage's Pyro optimiser; ``lr_final < 1`` decays the learning rate geometrically
    to ``lr * lr_final`` at step ``steps`` (ClippedAdam's per-step factor ``lrd``)."""
    if spec.optimizer == "adam":
        if spec.lr_final != 1.0:
            raise ValueError(f"train.lr_final = {spec.lr_final} needs optimizer = 'clipped_adam' (got 'adam')")
        return Adam({"lr": spec.lr, "weight_decay": spec.weight_decay})
    lrd = spec.lr_final ** (1.0 / spec.steps)      # ClippedAdam multiplies before each step
    return ClippedAdam({"lr": spec.lr, "clip_norm": spec.clip_norm, "weight_decay": spec.weight_decay, "lrd": lrd})


def average_states(states: list[dict]) -> dict:
    """The element-wise mean of module state dicts of one architecture (floating tensors; any other
    entry, e.g. an integer counter, from the first)."""
    out = {}
    for k, v in states[0].items():
        out[k] = (torch.stack([s[k] for s in states]).mean(0).to(v.dtype)
                  if torch.is_tensor(v) and v.is_floating_point() else v)
    return out


def fit_stage(stage: int, module: nn.Module, model: Callable, guide: Callable, *,
              train_args: Callable[[int], tuple[tuple, dict]], val_args: Callable[[], tuple[tuple, dict]] | None,
              train_units: int, val_units: int, spec: TrainSpec, seed: int,
              log: Callable[[dict], None] | None = None, progress: bool = True) -> FitResult:
    """Fit ``module``'s parameters by SVI on ``model``/``guide``.

    ``train_args(step)`` gives the ``(args, kwargs)`` of model and guide for SVI step
    ``step`` (1-based; a minibatch, a shared recurrent pass, the KL weight of the warm-up);
    ``val_args()`` those of the validation loss (computed afresh at each evaluation, under
    ``torch.no_grad``). Losses are reported per unit (window or valid time step:
    ``train_units``/``val_units``).
    """
    pyro.clear_param_store()
    pyro.set_rng_seed(seed)
    elbo = TraceMeanField_ELBO()
    svi = SVI(model, guide, make_optimizer(spec), elbo)
    best_val, best_state, bad, stopped = math.inf, copy.deepcopy(module.state_dict()), 0, False
    top: list[tuple[float, int, dict]] = []     # keep_top > 1: the best-validated (val, step, state), lowest first
    # Polyak averaging: the average follows the raw parameters; buffers are averaged too
    ema = (AveragedModel(module, multi_avg_fn=get_ema_multi_avg_fn(spec.ema_decay), use_buffers=True)
           if spec.ema_decay > 0 else None)
    history, t0, loss = [], time.perf_counter(), math.nan

    def validate() -> float:             # the validation loss per unit of the module's current parameters
        with torch.no_grad():
            vargs, vkwargs = val_args()
            return elbo.loss(model, guide, *vargs, **vkwargs) / val_units

    bar = tqdm(range(1, spec.steps + 1), desc=f"stage {stage}", disable=not progress, file=sys.stderr,
               dynamic_ncols=True, leave=True)
    step = 0
    for step in bar:
        args, kwargs = train_args(step)
        loss = svi.step(*args, **kwargs) / train_units
        if not math.isfinite(loss) or loss > spec.max_loss:
            module.load_state_dict(best_state)
            bar.close()
            raise TrainingDiverged(f"stage {stage}: loss {loss:.4g} at step {step} is "
                                   f"{'not finite' if not math.isfinite(loss) else f'above max_loss={spec.max_loss:g}'}; "
                                   "stopped, the last good parameters are kept (try a smaller lr)")
        if ema is not None:
            ema.update_parameters(module)
        rec = {"stage": stage, "step": step, "loss": loss}
        if val_args is not None and (step % spec.eval_every == 0 or step == spec.steps):
            raw = copy.deepcopy(module.state_dict()) if ema is not None else None
            if ema is not None:            # validate (and keep) the averaged parameters
                module.load_state_dict(ema.module.state_dict())
            v = rec["val_loss"] = validate()
            state = copy.deepcopy(module.state_dict()) if v < best_val or spec.keep_top > 1 else None
            if v < best_val:
                best_val, best_state, bad = v, state, 0
            else:
                bad += 1
            if spec.keep_top > 1 and math.isfinite(v):
                top = sorted(top + [(v, step, state)], key=lambda t: t[0])[:spec.keep_top]
            if raw is not None:            # the optimiser goes on from the raw parameters
                module.load_state_dict(raw)
            bar.set_postfix(loss=f"{loss:.4g}", val=f"{v:.4g}")
            if spec.patience and bad >= spec.patience:
                stopped = True
        elif step % 10 == 0:
            bar.set_postfix(loss=f"{loss:.4g}")
        history.append(rec)
        if log:
            log(rec)
        if stopped:
            break
    bar.close()
    validated = val_args is not None and math.isfinite(best_val)
    if validated and spec.keep == "best" and len(top) > 1:
        module.load_state_dict(average_states([t[2] for t in top]))
        best_val = validate()
        rec = {"stage": stage, "step": step, "kept_val_loss": best_val, "kept_steps": sorted(t[1] for t in top)}
        history.append(rec)
        if log:
            log(rec)
    elif validated and spec.keep == "best":
        module.load_state_dict(best_state)
    else:                            # no validation, or keep = "last": the last step's (averaged) parameters
        best_val = best_val if validated else None
        if ema is not None:
            module.load_state_dict(ema.module.state_dict())
    return FitResult(stage=stage, steps=step, best_val=best_val, final_train=loss, stopped_early=stopped,
                     seconds=time.perf_counter() - t0, history=history)
