"""The raw YuMi recording folder of ``buetepage_raw/hr/``.

Layout::

    hr/
      r2/<action>.csv                 one continuous 40 Hz recording per gesture
      segmentation/<action>_r2.npy    (K, 2) [start, stop) rows of each trial

CSV header ``TIME,R-JOINT-P1,L-JOINT-P1,...,R-JOINT-V7,L-JOINT-V7,R-CART1,...,L-CART3,``
(trailing comma). Each trial becomes a robot-only :class:`Recording` with streams
``robot`` (right-arm joint positions, rad, chain order), ``robot_velocity`` (rad/s) and
``robot_tool`` (tool-point position in the base frame, m).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..dataset import InteractionDataset
from ..errors import DataError
from ..frames import DEFAULT_MAX_GAP, check_timestamps, fill_streams
from ..recording import ACTIONS, ROBOT_CHANNELS, Recording

POSITION_COLUMNS = tuple(f"R-JOINT-P{i}" for i in range(1, 8))
VELOCITY_COLUMNS = tuple(f"R-JOINT-V{i}" for i in range(1, 8))
TOOL_COLUMNS = ("R-CART1", "R-CART2", "R-CART3")
VELOCITY_CHANNELS = tuple(c + "_velocity" for c in ROBOT_CHANNELS)
TOOL_CHANNELS = ("tool_x", "tool_y", "tool_z")


def is_yumi_raw(path: Path) -> bool:
    return path.is_dir() and (path / "r2").is_dir() and (path / "segmentation").is_dir()


def read_yumi_csv(path: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Parse one raw CSV; returns ``(time (N,), {column name: (N,)})`` of the named columns."""
    try:
        with open(path) as fh:
            header = fh.readline().strip()
    except FileNotFoundError:
        raise DataError("no such file", source=str(path)) from None
    names = [h.strip() for h in header.split(",")]
    while names and names[-1] == "":
        names.pop()
    needed = ("TIME",) + POSITION_COLUMNS + VELOCITY_COLUMNS + TOOL_COLUMNS
    missing = [c for c in needed if c not in names]
    if missing:
        raise DataError(f"header lacks columns {missing}", source=str(path), field="header")
    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1, usecols=range(len(names)), dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise DataError(f"malformed row ({exc})", source=str(path)) from None
    if data.shape[0] == 0:
        raise DataError("no data rows", source=str(path))
    cols = {n: data[:, i] for i, n in enumerate(names)}
    return cols["TIME"], cols


def load_yumi_raw(path: str | Path, *, max_gap: int = DEFAULT_MAX_GAP) -> InteractionDataset:
    """Read every ``r2/<action>.csv`` with its segmentation into robot-only trials."""
    root = Path(path)
    if not root.exists():
        raise DataError("no such folder", source=str(root))
    if not is_yumi_raw(root):
        raise DataError("not a raw YuMi folder: expected sub-folders r2/ and segmentation/", source=str(root))
    csvs = sorted((root / "r2").glob("*.csv"))
    if not csvs:
        raise DataError("no CSV recordings in r2/", source=str(root / "r2"))
    recs = []
    for csv in csvs:
        action = csv.stem
        if action not in ACTIONS:
            raise DataError(f"unknown action {action!r} (from the file name); allowed: {', '.join(ACTIONS)}",
                            source=str(csv), field="action")
        seg_path = root / "segmentation" / f"{action}_r2.npy"
        if not seg_path.exists():
            raise DataError("segmentation file missing", source=str(seg_path))
        seg = np.load(seg_path, allow_pickle=False)
        if seg.ndim != 2 or seg.shape[1] != 2 or seg.dtype.kind not in "iu":
            raise DataError(f"expected a (K, 2) integer array of [start, stop) rows, got {seg.dtype} {seg.shape}",
                            source=str(seg_path))
        time, cols = read_yumi_csv(csv)
        rate = check_timestamps(time, source=str(csv))
        pos = np.stack([cols[c] for c in POSITION_COLUMNS], 1)
        vel = np.stack([cols[c] for c in VELOCITY_COLUMNS], 1)
        tool = np.stack([cols[c] for c in TOOL_COLUMNS], 1)
        for k, (a, b) in enumerate(seg.tolist()):
            trial = f"{action}#{k}"
            if not 0 <= a < b <= len(time):
                raise DataError(f"segment [{a}, {b}) outside the {len(time)} rows of {csv.name}",
                                source=str(seg_path), trial=trial)
            streams, filled = fill_streams({"robot": pos[a:b], "robot_velocity": vel[a:b], "robot_tool": tool[a:b]},
                                           max_gap=max_gap, source=str(csv), trial=trial)
            recs.append(Recording(
                streams=streams,
                channels={"robot": ROBOT_CHANNELS, "robot_velocity": VELOCITY_CHANNELS, "robot_tool": TOOL_CHANNELS},
                units={"robot": "rad", "robot_velocity": "rad/s", "robot_tool": "m"},
                rate_hz=round(rate, 3), action=action, active=np.ones(b - a, bool),
                source=str(csv), trial=trial, meta={"rows": (a, b), "interpolated_frames": filled}))
    return InteractionDataset(recs, name=str(root))
