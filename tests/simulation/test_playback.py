"""Playback on the simulated YuMi: frames, play.json, small tracking error for slow motion."""
from __future__ import annotations

import json

import numpy as np
import pytest

from simulation import HumanPlacement, YumiSim, build_scene, play
from recordings import load
from robot import SafetyLimits, facts


def _slow_trajectory(T=80):
    t = np.arange(T) / 40.0
    return facts().home + 0.25 * np.sin(2 * np.pi * 0.25 * t)[:, None] * np.array([1, 0.5, 1, 1, 1, 1, 1])


def test_slow_trajectory_is_tracked_closely(tmp_path):
    play(_slow_trajectory(), out_dir=tmp_path, render="png", fps=10)
    frames = sorted((tmp_path / "frames").glob("frame_*.png"))
    assert len(frames) == 20                      # 80 steps at 40 Hz, every 4th rendered
    data = json.loads((tmp_path / "play.json").read_text())
    assert data["frames"] == 80 and data["closest_approach_m"] is None
    assert data["tracking_error_rad"]["max"] < 0.01
    assert data["safety"]["total"] == 0 and len(data["tool_path_m"]) == 80


def test_mp4_video_and_human_partner(tmp_path):
    import imageio.v2 as imageio

    Q = _slow_trajectory(40)
    human = np.zeros((40, 9))
    human[:, 3:6] = [0.1, 0.0, -0.15]
    human[:, 6:9] = np.linspace([0.2, 0, -0.1], [0.35, 0, 0.0], 40)
    res = play(Q, human=human, out_dir=tmp_path, render="mp4", fps=20)
    reader = imageio.get_reader(tmp_path / "play.mp4", format="ffmpeg")
    assert reader.count_frames() == 20 and reader.get_data(0).ndim == 3
    reader.close()
    assert res["closest_approach_m"] is not None and res["closest_approach_m"] > 0


def test_commands_through_the_filter_stay_in_limits():
    sim = YumiSim(build_scene(human=False))
    sim.reset()
    lim = SafetyLimits.default()
    rng = np.random.default_rng(0)
    for _ in range(30):
        sent = sim.step(rng.uniform(-10, 10, 7))
        assert np.all(sent >= lim.lower) and np.all(sent <= lim.upper)
    assert sim.safety.report.counts["position"] != [0] * 7


def test_bad_trajectory_is_refused():
    with pytest.raises(ValueError, match=r"\(T, 7\)"):
        play(np.zeros((10, 6)), render="none")


@pytest.mark.realdata
def test_real_training_trial_plays_back(hri_path, tmp_path, capsys):
    rec = load(hri_path)[8]                       # a hand shake
    res = play(rec.streams["robot"], human=rec.streams["human"], out_dir=tmp_path, render="none")
    with capsys.disabled():
        print(f"\nreal hand shake playback: tracking mean {res['tracking_error_rad']['mean']:.4f} rad, max "
              f"{res['tracking_error_rad']['max']:.3f} rad, closest approach {res['closest_approach_m']:.3f} m")
    assert res["tracking_error_rad"]["mean"] < 0.01
    assert res["closest_approach_m"] < 0.15       # the hands meet
    assert HumanPlacement().shoulder_m[0] > 0.5
