"""Importers: read any supported file or folder into an :class:`InteractionDataset`.

Formats (detected from the file; override with ``format=``):

=============  ================================================================
``hri``        human-robot ``.npz`` (``buetepage_hri/train.npz``)
``hhi``        human-human ``.npz`` (``nuisi/hhi.npz``)
``yumi_raw``   raw YuMi folder (``buetepage_raw/hr/``: ``r2/*.csv`` + ``segmentation/``)
``object_npz`` object-array ``.npz`` (``train_data``/``test_data``); needs ``allow_pickle``
=============  ================================================================
"""
from __future__ import annotations

from pathlib import Path

from ..dataset import InteractionDataset
from ..errors import DataError
from ..frames import DEFAULT_MAX_GAP
from . import hhi, hri, object_npz
from ._common import NpzReader
from .hhi import load_hhi, save_hhi
from .hri import load_hri, save_hri
from .object_npz import load_object_npz
from .yumi_raw import is_yumi_raw, load_yumi_raw

FORMATS = ("hri", "hhi", "yumi_raw", "object_npz")


def detect_format(path: str | Path) -> str:
    """Name of the format of ``path`` (one of :data:`FORMATS`)."""
    path = Path(path)
    if not path.exists():
        raise DataError("no such file or folder", source=str(path))
    if path.is_dir():
        if is_yumi_raw(path):
            return "yumi_raw"
        raise DataError("unknown format: a folder, but not a raw YuMi folder (r2/ + segmentation/)",
                        source=str(path))
    rd = NpzReader(path)
    files = rd.files
    rd.close()
    for name, mod in (("hri", hri), ("hhi", hhi), ("object_npz", object_npz)):
        if set(mod.KEYS) <= files:
            return name
    raise DataError(f"unknown format: keys {sorted(files)} match none of the schemas "
                    f"(hri: {list(hri.KEYS)}, hhi: {list(hhi.KEYS)}, object_npz: {list(object_npz.KEYS)})",
                    source=str(path))


def load(path: str | Path, *, format: str | None = None, allow_pickle: bool = False,
         max_gap: int = DEFAULT_MAX_GAP, **kwargs) -> InteractionDataset:
    """Read ``path`` in its detected (or the given) format.

    Parameters
    ----------
    format:
        Force a format instead of detecting it (one of :data:`FORMATS`).
    allow_pickle:
        Opt in to the object-array layout, which runs pickle (code) from the file.
    max_gap:
        Longest run of missing frames interpolated; longer gaps are refused.
    kwargs:
        Format-specific options (``rate_hz``/``actions`` for ``object_npz``).
    """
    if format is None:
        format = detect_format(path)
    elif format not in FORMATS:
        raise DataError(f"unknown format {format!r}; allowed: {', '.join(FORMATS)}", field="format")
    if format == "hri":
        return load_hri(path, max_gap=max_gap)
    if format == "hhi":
        return load_hhi(path, max_gap=max_gap)
    if format == "yumi_raw":
        return load_yumi_raw(path, max_gap=max_gap)
    return load_object_npz(path, allow_pickle=allow_pickle, max_gap=max_gap, **kwargs)


__all__ = ["FORMATS", "detect_format", "load", "load_hri", "save_hri", "load_hhi", "save_hhi",
           "load_yumi_raw", "load_object_npz"]
