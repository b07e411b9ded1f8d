"""Which fitted stages two runs share, and handing them from one run directory to another.

Every module is initialised from the variant's seed alone and every stage is fitted with its own
seed (``seed * 1000 + stage``, :mod:`inference.staged`), so stages 1-3 of two variants that differ
only in what stages 1-3 never read -- stage 4's input, objective and rollouts, ``[train.stage4]``,
the prediction and the loop -- are the same fits on the same data: fitting them twice computes
the same parameters twice. "Raw HR" and "Raw R" differ from the paper's method in
``model.stage4_input`` alone. A sweep (:mod:`sweep.runner`) fits such stages once: the tasks that
share them copy the first task's ``stage1.pt`` .. ``stage3.pt`` (every member's) and fit stage 4
(``train_run(..., resume=True)``), which reaches exactly the parameters a full fit reaches
(tested, ``tests/inference/test_shared_stages.py``). :func:`copy_stages_1_3` is also how a derived
stage-4 variant (:func:`inference.run.derive_stage4_variant`) and a calibration fold
(:mod:`inference.crossfit`) take their run's frozen stages.

:data:`STAGE4_MODEL_FIELDS` lists the ``[model]`` fields that only stage 4, prediction and the
loop read (checked against the code: stages 1-3 are built and fitted by
``inference.staged.stage_problem`` for stages 1-3 and the first three modules of
``build_models``, none of which reads them); a field not listed counts as read by every stage,
so a variant that changes it shares nothing.
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from .variant import Variant

#: ``[model]`` fields read by stage 4 (its module, its training problem), the predictor and the loop only
STAGE4_MODEL_FIELDS = (
    "stage4_rnn_hidden", "stage4_hidden", "stage4_input", "stage4_objective", "rollout_latent",
    "free_running_stride", "rollout_home_fraction", "rollout_prime_frames", "anchor_frames", "rollout_stride",
    "robot_rollout_stride", "predictive", "predictive_smoothing", "stage4_input_noise", "stage4_input_dropout", "rollout_feedback_noise",
    "stage4_clock_s", "stage4_clock_features", "stage4_tool_scale_m", "stage4_free_running_weight")
#: top-level fields that no fit reads (the name, how an ensemble's predictive is formed)
UNFITTED_FIELDS = ("name", "members_predictive")
#: the files of one fit (a member) that stages 1-3 leave
STAGE_FILES = ("stage1.pt", "stage2.pt", "stage3.pt")


def stages_1_3_key(v: Variant) -> str:
    """A text that is equal for two variants exactly when their stages 1-3 are the same fits
    (given the same data): the resolved variant without stage 4's, the predictor's and the loop's
    fields. The seed and the member count are part of it."""
    d = v.to_dict()
    for k in UNFITTED_FIELDS:
        d.pop(k, None)
    d.pop("loop", None)
    d["model"] = {k: val for k, val in d["model"].items() if k not in STAGE4_MODEL_FIELDS}
    d["train"] = {k: val for k, val in d["train"].items() if k != "stage4"}
    return json.dumps(d, sort_keys=True, default=str)


def share_stages_1_3(a: Variant, b: Variant) -> bool:
    """Whether ``a`` and ``b`` fit the same stages 1-3 (on the same data)."""
    return stages_1_3_key(a) == stages_1_3_key(b)


def fit_dirs(run: str | Path, members: int) -> list[Path]:
    """The directories of a run's fits: the run itself (member 0) and ``members/<i>/``."""
    from .run import member_dir
    return [Path(run)] + [member_dir(run, i) for i in range(1, int(members))]


def copy_stages_1_3(src: str | Path, dst: str | Path, members: int) -> list[Path]:
    """Copy ``src``'s stage-1..3 checkpoints (of each of its ``members`` fits) into ``dst``'s fit
    directories, each file written whole (a temporary name, then renamed), so that ``train_run(v,
    dst, resume=True)`` fits stage 4 only. Refuses a ``src`` that lacks any of them, naming it;
    returns the files written."""
    srcs, dsts = fit_dirs(src, members), fit_dirs(dst, members)
    missing = [str(s / f) for s in srcs for f in STAGE_FILES if not (s / f).exists()]
    if missing:
        raise FileNotFoundError(f"run {src}: no stage-1..3 checkpoints to share: missing {', '.join(missing)}")
    written = []
    for s, d in zip(srcs, dsts):
        d.mkdir(parents=True, exist_ok=True)
        for f in STAGE_FILES:
            tmp = d / f".{f}.part"
            shutil.copyfile(s / f, tmp)
            os.replace(tmp, d / f)
            written.append(d / f)
    return written


def group_by_stages(variants: list[Variant]) -> list[list[int]]:
    """Indices of ``variants`` grouped by :func:`stages_1_3_key`, in first-appearance order (the
    first index of a group is the one whose stages the others share)."""
    groups: dict[str, list[int]] = {}
    for i, v in enumerate(variants):
        groups.setdefault(stages_1_3_key(v), []).append(i)
    return list(groups.values())


__all__ = ["STAGE4_MODEL_FIELDS", "stages_1_3_key", "share_stages_1_3", "copy_stages_1_3", "group_by_stages",
           "fit_dirs"]
