"""``train_run``: variant + data sources -> a complete run directory."""
from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Iterable

from . import checkpoint as ckpt
from .data import load_source, prepare
from .staged import STAGES, train_stages
from .svi import FitResult
from .variant import Variant, VariantError, dump_variant, variant_from_dict


def resolve_sources(v: Variant, hhi: str | None, hri: str | None) -> Variant:
    """The variant with its data sources replaced by the given ones (paths made absolute)."""
    def norm(spec):
        return spec if spec == "synthetic" else str(Path(spec).resolve())
    data = dataclasses.replace(v.data, hhi=norm(hhi or v.data.hhi), hri=norm(hri or v.data.hri))
    return dataclasses.replace(v, data=data)


def train_run(v: Variant, out: str | Path, *, hhi: str | None = None, hri: str | None = None,
              stages: Iterable[int] = STAGES, resume: bool = False, progress: bool = True,
              allow_pickle: bool = False) -> dict[int, FitResult | None]:
    """Resolve the variant, write ``RUN/config.toml``, load and prepare the data, fit the stages."""
    out = Path(out)
    v = resolve_sources(v, hhi, hri)
    cfg = out / "config.toml"
    if resume and cfg.exists():
        old = variant_from_dict(tomllib.loads(cfg.read_text()))
        if old != v:
            raise VariantError(f"file {cfg}: --resume with a different variant or data than the run was started "
                               "with; use a new --out directory")
    out.mkdir(parents=True, exist_ok=True)
    ckpt.write_config(out, dump_variant(v))
    data, _ = load_run_data(v, allow_pickle=allow_pickle)
    return train_stages(v, data, out, stages=stages, resume=resume, progress=progress)


def load_run_data(v: Variant, *, allow_pickle: bool = False):
    """Re-load and prepare a run's training data from the sources its config records."""
    scale = v.data.synthetic_scale
    hhi_ds = load_source(v.data.hhi, "hhi", seed=v.seed, scale=scale, allow_pickle=allow_pickle) \
        if v.data.dynamics_data == "hhi" else None
    hri_ds = load_source(v.data.hri, "hri", seed=v.seed, scale=scale, allow_pickle=allow_pickle)
    return prepare(v, hhi_ds, hri_ds), hri_ds


def derive_stage4_variant(run: str | Path, stage4_input: str, out: str | Path, *, name: str | None = None,
                          progress: bool = True, data=None) -> Path:
    """A run that shares ``run``'s stages 1-3 and refits stage 4 with another input.

    The stage-1..3 checkpoints are copied (frozen, bit-identical); stage 4 is fitted on
    the same training data (the sources in ``run``'s config) with ``stage4_input``
    (``human_raw`` for "Raw HR", ``none`` for "Raw R"). A complete ``out`` is reused.
    """
    import shutil

    run, out = Path(run), Path(out)
    base = variant_from_dict(tomllib.loads((run / "config.toml").read_text()))
    v = dataclasses.replace(base, name=name or stage4_input,
                            model=dataclasses.replace(base.model, stage4_input=stage4_input))
    if (out / "config.toml").exists() and ckpt.stage_path(out, 4).exists():
        if variant_from_dict(tomllib.loads((out / "config.toml").read_text())) == v:
            return out
    out.mkdir(parents=True, exist_ok=True)
    for s in (1, 2, 3):
        shutil.copyfile(ckpt.stage_path(run, s), ckpt.stage_path(out, s))
    ckpt.write_config(out, dump_variant(v))
    if data is None:
        data, _ = load_run_data(v)
    train_stages(v, data, out, stages=[4], progress=progress)
    return out
