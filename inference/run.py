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
    scale = v.data.synthetic_scale
    hhi_ds = load_source(v.data.hhi, "hhi", seed=v.seed, scale=scale, allow_pickle=allow_pickle) \
        if v.data.dynamics_data == "hhi" else None
    hri_ds = load_source(v.data.hri, "hri", seed=v.seed, scale=scale, allow_pickle=allow_pickle)
    data = prepare(v, hhi_ds, hri_ds)
    return train_stages(v, data, out, stages=stages, resume=resume, progress=progress)
