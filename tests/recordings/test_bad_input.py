"""Every bad-input case gets a clear error (or warning) naming file, field and trial."""
import os

import numpy as np
import pytest

import recordings as R
from recordings.frames import check_timestamps, fill_gaps


def _hri_arrays(n_trials=3, T=20, seed=0):
    rng = np.random.default_rng(seed)
    N = n_trials * T
    return dict(human=rng.normal(size=(N, 9)).astype(np.float32) * 0.1,
                robot=rng.normal(size=(N, 7)).astype(np.float32),
                lengths=np.full(n_trials, T), action=np.array(["hand_wave", "rocket", "parachute"][:n_trials]),
                active=np.ones(N, bool), rate_hz=np.float64(40.0))


def _write(tmp_path, name="x.npz", **arrays):
    path = tmp_path / name
    np.savez(path, **arrays)
    return path


def test_missing_file(tmp_path):
    with pytest.raises(R.DataError, match=r"nope\.npz.*no such file"):
        R.load(tmp_path / "nope.npz")


def test_unknown_format(tmp_path):
    path = _write(tmp_path, foo=np.zeros(3))
    with pytest.raises(R.DataError, match=r"unknown format: keys \['foo'\]"):
        R.load(path)
    (tmp_path / "notnpz.npz").write_text("hello")
    with pytest.raises(R.DataError, match="not a readable .npz"):
        R.load(tmp_path / "notnpz.npz")
    with pytest.raises(R.DataError, match="unknown format 'csv'"):
        R.load(path, format="csv")
    os.makedirs(tmp_path / "folder")
    with pytest.raises(R.DataError, match="not a raw YuMi folder"):
        R.load(tmp_path / "folder")


def test_format_override(tmp_path):
    a = _hri_arrays()
    path = _write(tmp_path, **a)
    with pytest.raises(R.DataError, match="field 'agent1'.*missing key"):
        R.load(path, format="hhi")
    assert len(R.load(path, format="hri")) == 3


def test_wrong_number_of_columns(tmp_path):
    a = _hri_arrays()
    a["robot"] = a["robot"][:, :6]
    with pytest.raises(R.DataError, match=r"field 'robot'.*wrong number of columns: 6, expected 7"):
        R.load(_write(tmp_path, **a))


def test_inconsistent_lengths(tmp_path):
    a = _hri_arrays()
    a["lengths"] = np.array([20, 20, 19])
    with pytest.raises(R.DataError, match=r"field 'lengths'.*sum to 59.*60 frames"):
        R.load(_write(tmp_path, **a))
    b = _hri_arrays()
    b["robot"] = b["robot"][:-1]
    with pytest.raises(R.DataError, match="inconsistent lengths"):
        R.load(_write(tmp_path, "b.npz", **b))


def test_unknown_action_names_the_trial(tmp_path):
    a = _hri_arrays()
    a["action"] = np.array(["hand_wave", "high_five", "rocket"])
    with pytest.raises(R.DataError, match=r"trial 1.*unknown action 'high_five'"):
        R.load(_write(tmp_path, **a))


def test_empty_trial(tmp_path):
    a = _hri_arrays()
    a["lengths"] = np.array([40, 0, 20])
    with pytest.raises(R.DataError, match=r"field 'lengths', trial 1: empty trial"):
        R.load(_write(tmp_path, **a))


def test_short_gap_interpolated_with_warning(tmp_path):
    a = _hri_arrays()
    a["human"][25:28] = np.nan  # trial 1, frames 5..7
    with pytest.warns(R.DataWarning, match=r"field 'human', trial 1: interpolated 3 missing frames"):
        ds = R.load(_write(tmp_path, **a))
    x = ds[1]["human"]
    assert np.all(np.isfinite(x))
    np.testing.assert_allclose(x[6], 0.5 * (x[4] + x[8]), atol=1e-6)
    from recordings.info import summarise
    assert summarise(ds)["missing_frames"] == 3


def test_long_gap_refused_with_frame_range(tmp_path):
    a = _hri_arrays()
    a["robot"][42:55, 2] = np.nan  # trial 2, frames 2..14
    with pytest.raises(R.DataError, match=r"field 'robot', trial 2: 13 consecutive missing frames \(frames 2\.\.14\)"):
        R.load(_write(tmp_path, **a), max_gap=10)
    with pytest.warns(R.DataWarning):
        assert len(R.load(_write(tmp_path, "c.npz", **a), max_gap=13)) == 3


def test_fill_gaps_edges_and_all_missing():
    x = np.arange(20, dtype=np.float32).reshape(10, 2)
    x[:2] = np.nan
    with pytest.warns(R.DataWarning):
        y, n = fill_gaps(x, max_gap=3)
    assert n == 2 and np.all(y[:2] == y[2])
    with pytest.raises(R.DataError, match="every frame is missing"):
        fill_gaps(np.full((4, 2), np.nan), source="f.npz", field="human", trial=0)


def test_non_monotonic_timestamps():
    with pytest.raises(R.DataError, match=r"field 'TIME'.*not strictly increasing at row 3"):
        check_timestamps(np.array([0.0, 0.025, 0.05, 0.04, 0.1]), source="a.csv")
    with pytest.raises(R.DataError, match="uneven timestamp step at row 3"):
        check_timestamps(np.array([0.0, 0.025, 0.05, 0.2, 0.225]), source="a.csv")
    assert check_timestamps(np.arange(10) * 0.025) == pytest.approx(40.0)


def _raw_folder(tmp_path, times=None, action="rocket"):
    root = tmp_path / "hr"
    (root / "r2").mkdir(parents=True)
    (root / "segmentation").mkdir()
    names = ["TIME"] + [f"{s}-JOINT-P{i}" for i in range(1, 8) for s in "RL"] + \
            [f"{s}-JOINT-V{i}" for i in range(1, 8) for s in "RL"] + [f"{s}-CART{i}" for i in range(1, 4) for s in "RL"]
    N = 30
    t = np.arange(N) * 0.025 if times is None else times
    data = np.column_stack([t] + [np.full(N, 0.1 * k) for k in range(len(names) - 1)])
    with open(root / "r2" / f"{action}.csv", "w") as fh:
        fh.write(",".join(names) + ",\n")
        for row in data:
            fh.write(",".join(f"{v:g}" for v in row) + ",\n")
    np.save(root / "segmentation" / f"{action}_r2.npy", np.array([[0, 10], [12, 30]]))
    return root


def test_raw_folder_reads_and_rejects_bad_timestamps(tmp_path):
    ds = R.load(_raw_folder(tmp_path / "ok"))
    assert len(ds) == 2 and ds[1].n_frames == 18 and ds.rate_hz == pytest.approx(40.0)
    t = np.arange(30) * 0.025
    t[7] = t[5]
    with pytest.raises(R.DataError, match=r"rocket\.csv, field 'TIME'.*row 7"):
        R.load(_raw_folder(tmp_path / "bad", times=t))
    with pytest.raises(R.DataError, match="unknown action 'wave'"):
        R.load(_raw_folder(tmp_path / "name", action="wave"))


def test_object_npz_refused_without_opt_in(tmp_path):
    trials = np.empty(2, dtype=object)
    trials[0] = np.zeros((12, 16), np.float32)
    trials[1] = np.ones((9, 16), np.float32)
    path = tmp_path / "obj.npz"
    np.savez(path, train_data=trials, train_labels=np.array([0, 2]),
             test_data=trials[:1], test_labels=np.array([3]))
    assert R.detect_format(path) == "object_npz"
    with pytest.raises(R.DataError, match="pickle runs code.*allow_pickle=True.*--allow-pickle"):
        R.load(path)
    ds = R.load(path, allow_pickle=True)
    assert [r.action for r in ds] == ["hand_wave", "rocket", "parachute"]
    assert [r.split for r in ds] == ["train", "train", "test"]
    assert set(ds[0].streams) == {"human", "robot"} and ds[1].n_frames == 9
    bad = np.empty(1, dtype=object)
    bad[0] = np.zeros((5, 11))
    np.savez(tmp_path / "bad.npz", train_data=bad, train_labels=np.array([1]))
    with pytest.raises(R.DataError, match=r"trial 0: wrong number of columns: 11"):
        R.load(tmp_path / "bad.npz", allow_pickle=True)


def test_writers_are_atomic(tmp_path, monkeypatch):
    ds = R.load(_write(tmp_path, **_hri_arrays()))
    target = tmp_path / "out.npz"

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(RuntimeError):
        R.save_hri(ds, target)
    assert not target.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.npz")]


def test_recording_validation_messages():
    ok = dict(streams={"human": np.zeros((5, 9))}, channels={"human": R.HUMAN_CHANNELS},
              units={"human": "m"}, rate_hz=40.0, action="rocket", active=np.ones(5, bool))
    R.Recording(**ok)
    with pytest.raises(R.DataError, match="rate must be a positive"):
        R.Recording(**{**ok, "rate_hz": 0})
    with pytest.raises(R.DataError, match="active mask has shape"):
        R.Recording(**{**ok, "active": np.ones(4, bool)})
    with pytest.raises(R.DataError, match="9 columns but channel names"):
        R.Recording(**{**ok, "channels": {"human": ("a", "b")}})
