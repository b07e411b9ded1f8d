"""``ibg data info`` and ``ibg data synth`` end to end."""
import json
import subprocess
import sys

import numpy as np
import pytest

import recordings as R
from ibg.cli import main


def test_help_lists_subcommands(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    assert "data" in capsys.readouterr().out


def test_synth_then_info_json(tmp_path, capsys):
    out = tmp_path / "syn.npz"
    assert main(["data", "synth", "--out", str(out), "--scale", "0.05", "--seed", "2"]) == 0
    capsys.readouterr()
    assert main(["data", "info", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["trials"] == len(R.load(out)) and s["rate_hz"] == 40.0
    assert set(s["actions"]) == set(R.ACTIONS)
    assert s["agents"] == {"human": list(R.HUMAN_CHANNELS), "partner": list(R.HUMAN_CHANNELS)}
    assert 0 < s["duration_s"]["min"] <= s["duration_s"]["max"]
    assert s["frames"] == sum(r.n_frames for r in R.load(out))


def test_info_text_and_errors(tmp_path, capsys):
    out = tmp_path / "syn.npz"
    main(["data", "synth", "--out", str(out), "--scale", "0.05"])
    capsys.readouterr()
    assert main(["data", "info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "trials per action" in text and "right_wrist_z" in text
    assert main(["data", "info", str(tmp_path / "missing.npz")]) == 2
    assert "missing.npz: no such file" in capsys.readouterr().err
    trials = np.empty(1, dtype=object)
    trials[0] = np.zeros((5, 9))
    np.savez(tmp_path / "obj.npz", train_data=trials, train_labels=np.array([0]))
    assert main(["data", "info", str(tmp_path / "obj.npz")]) == 2
    assert "--allow-pickle" in capsys.readouterr().err
    assert main(["data", "info", str(tmp_path / "obj.npz"), "--allow-pickle", "--json"]) == 0


@pytest.mark.realdata
def test_info_on_real_hri_file(hri_path, capsys):
    assert main(["data", "info", str(hri_path), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["trials"] == 32 and s["frames"] == 16457
    assert len(s["agents"]["human"]) == 9 and len(s["agents"]["robot"]) == 7


def test_console_script_runs():
    r = subprocess.run([sys.executable, "-m", "ibg", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "data" in r.stdout


def test_synth_hri_round_trips(tmp_path, capsys):
    from ibg.cli import main
    from recordings import load

    out = tmp_path / "hri.npz"
    assert main(["data", "synth", "--kind", "hri", "--scale", "0.1", "--out", str(out)]) == 0
    ds = load(out)
    assert len(ds) == 4 and all(set(r.streams) == {"human", "robot"} for r in ds)
