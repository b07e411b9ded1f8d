"""Helpers the notebooks share: smoke mode, where the data and configs are, showing figures.

Notebooks run top to bottom in CI in a smoke mode (tiny configs, few samples), switched on
by the environment variable ``IBG_NOTEBOOK_SMOKE=1`` (``make test`` sets it).
"""
from __future__ import annotations

import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
SHARED_DATA = Path(os.environ.get("IBG_SHARED_DATA", ROOT.parent / "shared" / "data"))


def smoke() -> bool:
    """True in CI's smoke mode (``IBG_NOTEBOOK_SMOKE=1``)."""
    return os.environ.get("IBG_NOTEBOOK_SMOKE", "") not in ("", "0", "false", "no")


def config(full: str = "demo.toml") -> Path:
    """The variant a notebook trains: ``smoke.toml`` in smoke mode, else ``full``."""
    return CONFIGS / ("smoke.toml" if smoke() else full)


def real_data() -> dict | None:
    """Paths of the real recordings, or None (with a message) where they are absent."""
    paths = {"hri": SHARED_DATA / "buetepage_hri" / "train.npz", "hhi": SHARED_DATA / "nuisi" / "hhi.npz",
             "raw": SHARED_DATA / "buetepage_raw" / "hr"}
    missing = [str(p) for p in paths.values() if not p.exists()]
    if missing:
        print("The real recordings are not here:", ", ".join(missing))
        print("Place the shared data beside the repository (../shared/data) or set IBG_SHARED_DATA; "
              "the cells below that need it do nothing.")
        return None
    return paths


def configs_digest() -> str:
    """8 hex digits of the contents of ``configs/*.toml``: changes whenever a variant file does."""
    import hashlib

    h = hashlib.sha256()
    for f in sorted(CONFIGS.glob("*.toml")):
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:8]


def workdir(name: str) -> Path:
    """A folder for a notebook's runs and reports (``runs/notebooks/<name>/<smoke|full>-<digest>``:
    the two modes train different variants, so their runs never meet; and the digest of the variant
    files (:func:`configs_digest`) gives an edited or updated ``configs/`` a fresh folder, where a
    stored run of the old variant would refuse to be resumed with the new one)."""
    d = ROOT / "runs" / "notebooks" / name / f"{'smoke' if smoke() else 'full'}-{configs_digest()}"
    d.mkdir(parents=True, exist_ok=True)
    return d


def show(*pngs, width: float = 10.0):
    """Display PNG files inline (matplotlib, so it works in any front end)."""
    import matplotlib.image as mpimg
    import matplotlib.pyplot as plt

    for p in pngs:
        img = mpimg.imread(p)
        h, w = img.shape[:2]
        fig, ax = plt.subplots(figsize=(width, width * h / w))
        ax.imshow(img)
        ax.axis("off")
        plt.show()


def fit_or_reuse(config, out: Path, **kwargs):
    """:func:`ibg.fit` with ``resume=True``; a folder that holds a run of another variant (an
    older notebook run) is trained afresh instead of refused."""
    import shutil

    from inference.variant import VariantError

    from . import fit

    try:
        return fit(config, out=out, resume=True, **kwargs)
    except VariantError:
        print(f"{out} holds a run of another variant: training it afresh")
        shutil.rmtree(out)
        return fit(config, out=out, **kwargs)
