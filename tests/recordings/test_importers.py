"""Importers on the real files in ../shared/data (skipped where absent)."""
import numpy as np
import pytest

import recordings as R
from recordings.info import summarise

pytestmark = pytest.mark.realdata


def test_hri_counts_shapes_and_ranges(hri_path):
    ds = R.load(hri_path)
    assert R.detect_format(hri_path) == "hri"
    assert len(ds) == 32 and ds.n_frames == 16457
    assert ds.rate_hz == 40.0
    assert dict(ds.actions) == {"hand_wave": 8, "hand_shake": 8, "rocket": 8, "parachute": 8}
    r = ds[0]
    assert r["human"].shape[1] == 9 and r["robot"].shape[1] == 7
    assert r.channels["human"] == R.HUMAN_CHANNELS
    assert r.channels["robot"] == R.ROBOT_CHANNELS
    assert r.units == {"human": "m", "robot": "rad"}
    human = np.concatenate([x["human"] for x in ds])
    robot = np.concatenate([x["robot"] for x in ds])
    assert np.abs(human).max() < 1.0  # metres, relative to the shoulder
    # hand waves put the wrist rotation (ABB axis 4, chain column 4) at its -290 deg limit
    assert robot[:, 4].min() == pytest.approx(np.deg2rad(-290), abs=0.01)
    assert 13000 < sum(int(x.active.sum()) for x in ds) < 16457


def test_hhi_published_split(hhi_path):
    ds = R.load(hhi_path)
    assert R.detect_format(hhi_path) == "hhi"
    assert len(ds) == 44 and ds.rate_hz == 30.0
    parts = ds.published_split()
    assert len(parts["train"]) == 33 and len(parts["test"]) == 11
    r = ds[0]
    assert set(r.streams) == {"human", "partner"}
    assert r["human"].shape == r["partner"].shape == (430, 9)


def test_raw_yumi_folder_matches_hri_file(raw_dir, hri_path):
    raw = R.load(raw_dir)
    assert R.detect_format(raw_dir) == "yumi_raw"
    assert len(raw) == 32 and raw.rate_hz == pytest.approx(40.0, rel=1e-3)
    r = raw[0]
    assert set(r.streams) == {"robot", "robot_velocity", "robot_tool"}
    assert r["robot_tool"].shape[1] == 3 and r.units["robot_velocity"] == "rad/s"
    hri = R.load(hri_path)
    # the segmented raw trials are the HRI file's robot trials, gesture by gesture
    for action in R.ACTIONS:
        a, b = raw.filter(action=action), hri.filter(action=action)
        assert [x.n_frames for x in a] == [x.n_frames for x in b]
        np.testing.assert_allclose(a[0]["robot"], b[0]["robot"], atol=1e-5)


def test_info_summary_fields(hri_path):
    s = summarise(R.load(hri_path))
    assert s["trials"] == 32 and s["frames"] == 16457 and s["rate_hz"] == 40.0
    assert s["agents"]["robot"] == list(R.ROBOT_CHANNELS)
    assert 10.0 < s["duration_s"]["min"] < s["duration_s"]["max"] <= 16.0
    assert s["missing_frames"] == 0
