"""Shared fixtures: the real recordings in ../shared/data (skipped where absent)."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("IBG_SHARED_DATA", ROOT.parent / "shared" / "data"))
HRI_FILE = SHARED_DATA / "buetepage_hri" / "train.npz"
HHI_FILE = SHARED_DATA / "nuisi" / "hhi.npz"
RAW_DIR = SHARED_DATA / "buetepage_raw" / "hr"


def _require(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"real data not available: {path} is absent (set IBG_SHARED_DATA to its folder)")
    return path


@pytest.fixture(scope="session")
def hri_path() -> Path:
    return _require(HRI_FILE)


@pytest.fixture(scope="session")
def hhi_path() -> Path:
    return _require(HHI_FILE)


@pytest.fixture(scope="session")
def raw_dir() -> Path:
    return _require(RAW_DIR)


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory) -> Path:
    """One tiny run (configs/smoke.toml on synthetic data), trained once per test session.

    Tests must not write into it (copy it first)."""
    from inference.run import train_run
    from inference.variant import load_variant

    run = tmp_path_factory.mktemp("smoke") / "run"
    train_run(load_variant(ROOT / "configs" / "smoke.toml"), run, hhi="synthetic", hri="synthetic", progress=False)
    return run
