"""Sweep files: which variants, which seeds, which data, what each task may use.

::

    name = "paper_ablation"
    seeds = [0, 1, 2]
    variants = ["../paper.toml", "../raw_hr.toml"]   # variant files (relative to this file) ...
    [grid]                                           # ... and/or a grid over fields of `base`
    base = "../paper.toml"
    "model.jsd_weight" = [0.0, 1.0]
    [data]
    hhi = "synthetic"            # or a path
    hri = "synthetic"            # or a path
    hri_test = "synthetic"       # a path, "synthetic", or "holdout" (a test split of `hri`)
    hhi_test = "synthetic"       # optional
    test_fraction = 0.25         # with hri_test = "holdout"
    split_seed = 0
    select_on = "validation"     # model selection: train on the rest of the training part, evaluate on a
    dev_fraction = 0.34          # validation split of it (dev_fraction of each gesture, seed dev_seed);
    dev_seed = 100               # the held-out test split is then never read
    [evaluation]
    every = 10
    samples = 30
    calibrate = true             # default: each task's run calibrated post hoc on its own validation trials
                                 # (ibg calibrate's defaults) before it is evaluated; false: the model's own
    closed_loop = true           # also the closed-loop benchmark (simulation.closed_loop), both starts;
                                 # the paper's-method tasks also run its baselines and floors
    closed_loop_ensemble = true  # and, per variant, its seeds' runs as one method (the mean of their
                                 # predictions, ibg closed-loop --average-runs): OUT/ensembles/<variant>/
    [resources]
    cpus = 1                     # per task
    gpus = 0

``share_stages`` (top level, default true): tasks of one seed whose variants differ only in
what stage 4, the predictor and the loop read (:mod:`inference.shared_stages`; "Raw HR" and
"Raw R" against the paper's method) fit stages 1-3 once: the first such task fits them, the
others start when it is done, copy its checkpoints and fit stage 4 (the same parameters a full
fit reaches); ``task.json``'s ``stages_1_3_from`` and ``sweep.json``'s ``shared_stages`` say which.

Each (variant, seed) pair is one task; a variant's name is its file's ``name`` (grid
points get ``<base name>[field=value,...]``).
"""
from __future__ import annotations

import dataclasses
import itertools
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from inference.variant import Variant, VariantError, load_raw, variant_from_dict

DATA_KEYS = {"hhi", "hri", "hri_test", "hhi_test", "test_fraction", "split_seed", "select_on", "dev_fraction",
             "dev_seed"}
EVAL_KEYS = {"every", "samples", "horizon", "calibrate", "closed_loop", "closed_loop_trials", "closed_loop_ensemble"}
RES_KEYS = {"cpus", "gpus"}
TOP_KEYS = {"name", "seeds", "variants", "grid", "data", "evaluation", "resources", "share_stages"}


@dataclass(frozen=True)
class SweepSpec:
    name: str
    path: Path
    variants: tuple[Variant, ...]
    seeds: tuple[int, ...]
    data: dict = field(default_factory=dict)
    evaluation: dict = field(default_factory=dict)
    cpus: float = 1.0
    gpus: float = 0.0
    #: tasks of one seed whose variants fit the same stages 1-3 (e.g. the paper's method, Raw HR and Raw R)
    #: fit them once (inference.shared_stages): the others copy them and fit stage 4 only
    share_stages: bool = True

    def tasks(self) -> list[tuple[Variant, int]]:
        """Every (variant, seed) pair, the variant's seed set to the pair's."""
        return [(dataclasses.replace(v, seed=s), s) for v in self.variants for s in self.seeds]


def _err(path, msg):
    return VariantError(f"sweep file {path}: {msg}")


def _set(raw: dict, dotted: str, value) -> dict:
    out = dict(raw)
    head, _, rest = dotted.partition(".")
    if rest:
        out[head] = _set(dict(out.get(head, {})), rest, value)
    else:
        out[head] = value
    return out


def load_sweep(path: str | Path) -> SweepSpec:
    path = Path(path).resolve()
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise _err(path, "no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise _err(path, f"not valid TOML ({exc})") from None
    unknown = set(raw) - TOP_KEYS
    if unknown:
        raise _err(path, f"unknown field(s) {sorted(unknown)}; allowed: {sorted(TOP_KEYS)}")
    seeds = raw.get("seeds", [0])
    if not isinstance(seeds, list) or not seeds or not all(isinstance(s, int) and s >= 0 for s in seeds):
        raise _err(path, f"'seeds' must be a non-empty list of non-negative integers, got {seeds!r}")
    variants: list[Variant] = []
    for f in raw.get("variants", []):
        if not isinstance(f, str):
            raise _err(path, f"'variants' lists variant files, got {f!r}")
        try:
            variants.append(variant_from_dict(load_raw(path.parent / f)))
        except VariantError as exc:
            raise _err(path, f"variant {f}: {exc}") from None
    grid = dict(raw.get("grid", {}))
    if grid:
        base = grid.pop("base", None)
        if not isinstance(base, str):
            raise _err(path, "[grid] needs base = \"VARIANT.toml\"")
        base_raw = load_raw(path.parent / base)
        for k, vals in grid.items():
            if not isinstance(vals, list) or not vals:
                raise _err(path, f"grid field {k!r} must be a non-empty list of values")
        keys = list(grid)
        for combo in itertools.product(*(grid[k] for k in keys)):
            r = base_raw
            for k, val in zip(keys, combo):
                r = _set(r, k, val)
            label = ",".join(f"{k.split('.')[-1]}={val}" for k, val in zip(keys, combo))
            r = _set(r, "name", f"{base_raw.get('name', 'variant')}[{label}]")
            try:
                variants.append(variant_from_dict(r))
            except VariantError as exc:
                raise _err(path, f"grid point {label}: {exc}") from None
    if not variants:
        raise _err(path, "no variants: give 'variants' (files) and/or a [grid]")
    names = [v.name for v in variants]
    if len(set(names)) != len(names):
        raise _err(path, f"variant names must be unique, got {names}")
    data = dict(raw.get("data", {}))
    for section, allowed, table in (("data", DATA_KEYS, data), ("evaluation", EVAL_KEYS, raw.get("evaluation", {})),
                                    ("resources", RES_KEYS, raw.get("resources", {}))):
        bad = set(table) - allowed
        if bad:
            raise _err(path, f"unknown field(s) {sorted(bad)} in [{section}]; allowed: {sorted(allowed)}")
    for k in ("hhi", "hri", "hri_test", "hhi_test"):
        if k in data and data[k] not in ("synthetic", "holdout"):
            data[k] = str((path.parent / data[k]).resolve())
    data.setdefault("hri_test", "synthetic")
    cal = raw.get("evaluation", {}).get("calibrate", True)
    if not isinstance(cal, bool):
        raise _err(path, f"[evaluation] calibrate must be true or false, got {cal!r}")
    share = raw.get("share_stages", True)
    if not isinstance(share, bool):
        raise _err(path, f"'share_stages' must be true or false, got {share!r}")
    res = raw.get("resources", {})
    cpus, gpus = float(res.get("cpus", 1)), float(res.get("gpus", 0))
    if cpus <= 0 or gpus < 0:
        raise _err(path, f"[resources] cpus must be > 0 and gpus >= 0, got {cpus}, {gpus}")
    return SweepSpec(name=str(raw.get("name", path.stem)), path=path, variants=tuple(variants), seeds=tuple(seeds),
                     data=data, evaluation=dict(raw.get("evaluation", {})), cpus=cpus, gpus=gpus,
                     share_stages=share)
