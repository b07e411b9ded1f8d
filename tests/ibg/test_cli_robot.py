"""``ibg yumi check-kinematics`` and ``ibg play`` through the CLI entry point."""
from __future__ import annotations

import json

import numpy as np
import pytest

from ibg.cli import main
from robot import facts


@pytest.mark.realdata
def test_check_kinematics_json(raw_dir, capsys):
    assert main(["yumi", "check-kinematics", str(raw_dir), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"frames", "median_m", "p95_m"} <= set(out)
    assert out["frames"] > 30000 and out["median_m"] < 0.01


def test_check_kinematics_missing_path(tmp_path, capsys):
    assert main(["yumi", "check-kinematics", str(tmp_path / "nope")]) == 2
    assert "nope" in capsys.readouterr().err


def test_play_npy_trajectory(tmp_path, capsys):
    Q = np.tile(facts().home, (20, 1))
    np.save(tmp_path / "q.npy", Q)
    assert main(["play", "--robot", str(tmp_path / "q.npy"), "--out", str(tmp_path / "out"), "--render", "png",
                 "--fps", "10"]) == 0
    data = json.loads((tmp_path / "out" / "play.json").read_text())
    assert data["frames"] == 20 and len(list((tmp_path / "out" / "frames").glob("*.png"))) == 5


def test_play_bad_trajectory_is_named(tmp_path, capsys):
    np.save(tmp_path / "bad.npy", np.zeros((5, 3)))
    assert main(["play", "--robot", str(tmp_path / "bad.npy"), "--out", str(tmp_path / "o")]) == 2
    assert "bad.npy" in capsys.readouterr().err


@pytest.mark.realdata
def test_play_real_trial_with_its_human(hri_path, tmp_path, capsys):
    assert main(["play", "--robot", str(hri_path), "--trial", "8", "--out", str(tmp_path), "--render", "none"]) == 0
    data = json.loads((tmp_path / "play.json").read_text())
    assert data["action"] == "hand_shake" and data["closest_approach_m"] < 0.15
    assert main(["play", "--robot", str(hri_path), "--trial", "99", "--out", str(tmp_path)]) == 2


@pytest.mark.parametrize("flag", ["--prime-frames", "--reach-radius"])
def test_loop_options_refuse_negative_values(flag, tmp_path, capsys):
    """The closed loop's own options are checked before any run is loaded; the error names the flag."""
    with pytest.raises(SystemExit) as e:
        main(["closed-loop", str(tmp_path / "run"), "--hri", "synthetic", "--out", str(tmp_path / "o"), flag, "-1"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert flag in err and ">= 0" in err and not (tmp_path / "o").exists()
