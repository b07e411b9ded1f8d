"""Truncated back-propagation: trials cut into chunks with an unscored burn-in."""
import torch

from inference.data import chunk_sequences
from pgm import TaskDynamics


def test_chunks_score_every_frame_once_and_burn_in_is_masked():
    B, T = 3, 23
    mask = torch.ones(B, T, dtype=torch.bool)
    mask[1, 15:] = False
    x = torch.arange(B * T, dtype=torch.float32).reshape(B, T, 1).expand(B, T, 2).contiguous()
    c = chunk_sequences({"x1": x, "mask": mask}, chunk=5, burn_in=3)
    assert c["x1"].shape[1:] == (8, 2) and c["mask"].shape[1] == 8
    scored = c["x1"][..., 0][c["mask"]]
    assert sorted(scored.tolist()) == sorted(x[..., 0][mask].tolist())     # every frame once
    # a chunk after the first starts with 3 burn-in frames: the frames just before it, unscored
    second = c["x1"][1, :, 0]
    assert second[:3].tolist() == [2.0, 3.0, 4.0] and not c["mask"][1, :3].any() and c["mask"][1, 3:].all()


def test_burn_in_makes_a_chunk_see_what_the_whole_trial_sees():
    """With enough burn-in, the chunk's p(d_t | h_t) on scored frames is the whole trial's."""
    torch.manual_seed(0)
    m = TaskDynamics(channels=4, z_dim=2, d_dim=2, rnn_hidden=8, hidden=8)
    x = torch.randn(1, 200, 4) * 0.3
    full, _ = m.dynamics(x)
    c = chunk_sequences({"x1": x, "mask": torch.ones(1, 200, dtype=torch.bool)}, chunk=50, burn_in=60)
    loc, _ = m.dynamics(c["x1"])
    got = loc[c["mask"]]
    assert torch.allclose(got, full[0], atol=1e-3)


def test_speed_augmentation_plays_the_trials_faster_and_slower():
    import dataclasses

    import numpy as np

    from inference.data import prepare, speeds
    from inference.variant import Variant
    from recordings.synthetic import synth_human_human, synth_human_robot

    v = Variant()
    v = dataclasses.replace(v, data=dataclasses.replace(v.data, speed_augment=0.2, speed_copies=2))
    assert speeds(v) == [0.8, 1.2]
    data = prepare(v, synth_human_human(seed=0, scale=0.1), synth_human_robot(seed=0, scale=0.1))
    train, aug = data.hri_train, data.hri_fit
    assert len(aug) == 3 * len(train) and all("@" not in str(r.trial) for r in train)
    fast = next(r for r in aug if str(r.trial).endswith("@1.200"))
    orig = next(r for r in train if str(r.trial) == str(fast.trial).split("@")[0])
    assert abs(fast.n_frames - orig.n_frames / 1.2) <= 1 and fast.rate_hz == orig.rate_hz
    # the same motion, sooner: frame k of the fast copy is frame 1.2 k of the original
    k = 50
    assert np.abs(fast.streams["robot"][k] - orig.streams["robot"][int(round(1.2 * k))]).max() < 0.05
    assert data.hri_val is not None and all("@" not in str(r.trial) for r in data.hri_val)


def test_chunk_padding_repeats_the_last_frame_so_scales_stay_positive():
    import torch

    from inference.data import chunk_sequences

    T = 25
    batch = {"x": torch.arange(T, dtype=torch.float32).reshape(1, T, 1), "scale": torch.ones(1, T, 2),
             "mask": torch.ones(1, T, dtype=torch.bool)}
    out = chunk_sequences(batch, 10, 4)
    assert out["x"].shape == (3, 14, 1)
    assert bool((out["scale"] > 0).all())
    last = out["x"][-1, :, 0]
    assert last[:9].tolist() == list(range(16, 25)) and bool((last[9:] == 24).all())
    assert int(out["mask"][-1].sum()) == 5
