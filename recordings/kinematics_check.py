"""Validate the robot model against the raw logs: forward kinematics of recorded joints vs the tool point.

(Here, in the data layer, because it reads recordings; :mod:`robot` imports nothing of
:mod:`recordings`, so the two packages have no import cycle.)

:func:`check_kinematics` reads every row of every ``r2/*.csv`` of a raw YuMi folder (or
one CSV), computes the flange point of the recorded right-arm joints (``R-JOINT-P1..7``,
chain order) with :class:`~robot.kinematics.Yumi`, and compares it with the controller's
logged ``R-CART1..3`` (m, base frame).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from robot.kinematics import Yumi

from .errors import DataError
from .importers.yumi_raw import POSITION_COLUMNS, TOOL_COLUMNS, read_yumi_csv


def _csvs(path: Path) -> list[Path]:
    if not path.exists():
        raise DataError("no such file or folder", source=str(path))
    if path.is_file():
        return [path]
    for folder in (path / "r2", path):
        found = sorted(folder.glob("*.csv"))
        if found:
            return found
    raise DataError("no raw YuMi CSV files here (expected r2/*.csv or *.csv)", source=str(path))


def check_kinematics(path: str | Path, *, yumi: Yumi | None = None) -> dict:
    """``{"frames", "median_m", "p95_m", "max_m", "files": {name: {...}}}`` over all rows."""
    yumi = yumi or Yumi()
    per_file, errors = {}, []
    for csv in _csvs(Path(path)):
        _, cols = read_yumi_csv(csv)
        Q = np.stack([cols[c] for c in POSITION_COLUMNS], 1)
        P = np.stack([cols[c] for c in TOOL_COLUMNS], 1)
        ok = np.all(np.isfinite(Q), 1) & np.all(np.isfinite(P), 1)
        if not ok.any():
            raise DataError("no finite joint/tool rows", source=str(csv))
        e = np.linalg.norm(yumi.tool_path(Q[ok]) - P[ok], axis=1)
        errors.append(e)
        per_file[csv.name] = {"frames": int(ok.sum()), "median_m": float(np.median(e)),
                              "p95_m": float(np.percentile(e, 95)), "max_m": float(e.max())}
    e = np.concatenate(errors)
    return {"frames": int(len(e)), "median_m": float(np.median(e)), "p95_m": float(np.percentile(e, 95)),
            "max_m": float(e.max()), "files": per_file}
