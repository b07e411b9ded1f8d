"""Truncated back-propagation: trials cut into chunks with an unscored burn-in."""
from pathlib import Path

import pytest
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


def test_stage4_both_on_chunks_and_segments_scores_what_whole_trials_score():
    """Stage 4's ``both`` objective with ``train.chunk_frames`` (the teacher-forced half on
    chunks, a minibatch of ``batch_size`` of them) and ``train.rollout_segment`` (truncated
    back-propagation through the free-running half): with every chunk in the step and a
    burn-in as long as the trials, its loss is the whole-trial loss; the gradient differs."""
    import dataclasses

    import pyro
    from pyro.infer import TraceMeanField_ELBO

    from inference import load_variant
    from inference.data import prepare
    from inference.staged import build_models, data_channels, stage_problem
    from recordings.synthetic import synth_human_human, synth_human_robot

    v = load_variant(Path(__file__).resolve().parents[2] / "configs" / "smoke.toml")
    v = dataclasses.replace(v, model=dataclasses.replace(v.model, rollout_home_fraction=0.0))
    data = prepare(v, synth_human_human(seed=0, scale=0.1), synth_human_robot(seed=0, scale=0.1))
    torch.manual_seed(0)
    models = build_models(v, *data_channels(data))
    T = max(r.n_frames for r in data.hri_fit)

    def problem(**train):
        spec = dataclasses.replace(v.stage_train(4), **{"batch_size": 10_000, **train})
        return stage_problem(4, dataclasses.replace(v, stages={**v.stages, 4: spec}), data, models)

    whole, cut = problem(), problem(chunk_frames=16, burn_in=T, rollout_segment=8)
    (b,), kw = cut.train_args(1)
    assert kw["tf"]["mask"].shape[1] == 16 + T and kw["tf"]["mask"].sum() == b["mask"].sum()
    elbo = TraceMeanField_ELBO()

    def loss_and_grad(p):
        pyro.clear_param_store()
        args, kw = p.train_args(1)
        loss = elbo.differentiable_loss(p.model, p.guide, *args, **kw)
        params = [q for q in models.embodiment.parameters()]
        return loss.detach(), torch.autograd.grad(loss, params)

    (lw, gw), (lc, gc) = loss_and_grad(whole), loss_and_grad(cut)
    assert torch.allclose(lw, lc, rtol=1e-4), (lw, lc)
    assert not all(torch.allclose(a, b_, rtol=1e-3) for a, b_ in zip(gw, gc))
    small = problem(chunk_frames=16, burn_in=4, batch_size=3)
    (_,), kw = small.train_args(1)
    assert kw["tf"]["mask"].shape == (3, 20)


def test_chunks_keep_per_trial_values():
    """A mixed-source stage-2 batch carries ``pair`` and ``weight`` per trial: every chunk keeps its trial's."""
    x = torch.randn(2, 30, 3)
    batch = {"x1": x, "mask": torch.ones(2, 30, dtype=torch.bool), "pair": torch.tensor([True, False]),
             "weight": torch.tensor([1.0, 0.5])}
    c = chunk_sequences(batch, chunk=10, burn_in=5)
    assert c["pair"].tolist() == [True] * 3 + [False] * 3 and c["weight"].tolist() == [1.0] * 3 + [0.5] * 3
    assert c["x1"].shape == (6, 15, 3)


def _prepared_with_and_without(copies_field: str, hri_scale: float, **data):
    """``prepare`` on the synthetic data with the ``[data]`` fields ``data``, and the same with
    ``copies_field = 0`` (no augmentation): ``(variant, hhi, hri, augmented, plain)``."""
    import dataclasses

    from inference.data import prepare
    from inference.variant import Variant
    from recordings.synthetic import synth_human_human, synth_human_robot

    v = Variant()
    v = dataclasses.replace(v, data=dataclasses.replace(v.data, **data))
    hhi, hri = synth_human_human(seed=0, scale=0.1), synth_human_robot(seed=0, scale=hri_scale)
    plain = prepare(dataclasses.replace(v, data=dataclasses.replace(v.data, **{copies_field: 0})), hhi, hri)
    return v, hhi, hri, prepare(v, hhi, hri), plain


def test_dynamics_augmentation_turns_and_retimes_copies_of_the_training_trials_only():
    import numpy as np

    _, _, _, data, plain = _prepared_with_and_without("dynamics_augment_copies", 0.1, dynamics_augment_copies=2,
                                                      dynamics_yaw_deg=30.0, dynamics_pitch_deg=40.0,
                                                      dynamics_speed=0.2)
    assert data.human_augmented is not None and plain.human_augmented is None
    assert len(data.human_fit) == 3 * len(data.human_train) and data.human_fit is not data.human_train
    assert [str(r.trial) for r in data.human_val] == [str(r.trial) for r in plain.human_val]   # never augmented
    assert np.allclose(data.human_norm.mean["human"], plain.human_norm.mean["human"])          # fitted on the trials
    by_id = {str(r.trial): r for r in data.human_train}
    for c in [r for r in data.human_fit if "~" in str(r.trial)][:6]:
        r = by_id[str(c.trial).split("~")[0]]
        assert abs(c.n_frames / r.n_frames - 1) <= 0.25 + 1e-6          # retimed within 1 +- 0.2
        for s in ("human", "partner"):       # every person turned about the shoulder: distances kept
            a = np.linalg.norm(r.streams[s][0].reshape(3, 3), axis=-1)
            b = np.linalg.norm(c.streams[s][0].reshape(3, 3), axis=-1)
            assert np.allclose(a, b, atol=1e-4)
        assert not np.allclose(c.streams["human"][0], r.streams["human"][0], atol=1e-3)


def test_dynamics_still_augmentation_frames_both_partners_copies_by_the_same_still_phases():
    import numpy as np

    _, _, _, data, plain = _prepared_with_and_without("dynamics_augment_copies", 0.1, dynamics_augment_copies=2,
                                                      dynamics_still_s=1.0)
    by_id = {str(r.trial): r for r in data.human_train}
    copies = [r for r in data.human_fit if "~" in str(r.trial)]
    assert len(copies) == 2 * len(data.human_train)
    longer = 0
    for c in copies:
        r = by_id[str(c.trial).split("~")[0]]
        extra = c.n_frames - r.n_frames
        assert 0 <= extra <= 2 * 40                                        # at most 1 s before and 1 s after
        a = r.streams["human"]
        starts = [k for k in range(extra + 1) if np.array_equal(c.streams["human"][k:k + len(a)], a)]
        assert starts, "the recorded motion is inside the copy, unchanged"
        k = starts[0]
        for s in ("human", "partner"):                                     # both partners still together
            np.testing.assert_array_equal(c.streams[s][:k], np.repeat(r.streams[s][:1], k, 0))
            np.testing.assert_array_equal(c.streams[s][k + len(a):], np.repeat(r.streams[s][-1:], extra - k, 0))
        longer += extra > 0
    assert longer >= len(copies) - 1
    assert [str(r.trial) for r in data.human_val] == [str(r.trial) for r in plain.human_val]   # never augmented


def test_dynamics_slower_and_shorter_copies_keep_the_arm_and_move_less():
    """``dynamics_speed_centre`` < 1 plays every copy slower (longer); ``dynamics_reach``
    shrinks each person's motion with their segments' lengths kept."""
    import numpy as np

    _, _, _, data, _ = _prepared_with_and_without("dynamics_augment_copies", 0.1, dynamics_augment_copies=2,
                                                  dynamics_speed=0.1, dynamics_speed_centre=0.8,
                                                  dynamics_reach=0.5)
    by_id = {str(r.trial): r for r in data.human_train}
    copies = [r for r in data.human_fit if "~" in str(r.trial)]
    assert len(copies) == 2 * len(data.human_train)
    lengths = lambda x: (np.linalg.norm(x[:, 3:6] - x[:, 0:3], axis=1), np.linalg.norm(x[:, 6:9] - x[:, 3:6], axis=1))
    reach = lambda x: np.linalg.norm(x[:, 6:9] - x[:1, 6:9], axis=1).max()      # the wrist's farthest from rest
    ratios = []
    for c in copies:
        r = by_id[str(c.trial).split("~")[0]]
        assert 1 / 0.9 - 0.02 <= c.n_frames / r.n_frames <= 1 / 0.7 + 0.02      # played at 0.7-0.9
        for s in ("human", "partner"):
            a, b = r.streams[s], c.streams[s]
            np.testing.assert_allclose(np.median(lengths(b)[0]), np.median(lengths(a)[0]), rtol=0.02)
            np.testing.assert_allclose(np.median(lengths(b)[1]), np.median(lengths(a)[1]), rtol=0.02)
            assert reach(b) <= reach(a) + 1e-4                                    # never reaches further
            ratios.append(reach(b) / reach(a))
    assert np.mean(ratios) < 0.9             # ... and less far on average (fractions uniform in [0.5, 1])


def test_a_rollout_segment_that_is_no_multiple_of_the_stride_is_refused_naming_both_fields():
    """Refused where the variant is built (``Variant.__post_init__``: a TOML file or
    ``dataclasses.replace``), before any data are read or any stage is fitted; a multiple passes."""
    import dataclasses

    import pytest

    from inference import load_variant
    from inference.variant import VariantError

    v = load_variant(Path(__file__).resolve().parents[2] / "configs" / "smoke.toml")
    model = dataclasses.replace(v.model, free_running_stride=2)
    with pytest.raises(VariantError, match=r"train\.stage4\.rollout_segment': 3 .*model\.free_running_stride \(2\)"):
        dataclasses.replace(v, model=model, stages={**v.stages, 4: dataclasses.replace(v.stage_train(4), rollout_segment=3)})
    ok = dataclasses.replace(v, model=model, stages={**v.stages, 4: dataclasses.replace(v.stage_train(4), rollout_segment=4)})
    assert ok.stage_train(4).rollout_segment == 4


def test_stage4_training_perturbations_are_drawn_per_step_and_never_on_validation():
    """``model.stage4_input_noise`` draws u around stage 2's mean with p(d|h)'s scale and
    ``rollout_feedback_noise`` gives the rollouts noise to feed back -- in training steps only."""
    import dataclasses

    from inference.data import prepare
    from inference.staged import build_models, data_channels, stage_problem
    from inference.variant import Variant
    from recordings.synthetic import synth_human_human, synth_human_robot

    base = Variant()
    model = dataclasses.replace(base.model, stage4_objective="free_running", stage4_input_noise=1.0,
                                rollout_feedback_noise=0.05)
    v = dataclasses.replace(base, model=model, data=dataclasses.replace(base.data, val_fraction=0.5))
    data = prepare(v, synth_human_human(seed=0, scale=0.1), synth_human_robot(seed=0, scale=0.25))
    models = build_models(v, *data_channels(data))
    prob = stage_problem(4, v, data, models)
    (b1,), _ = prob.train_args(0)
    (b2,), _ = prob.train_args(1)
    assert "u_scale" not in b1 and b1["feedback_noise"].shape == b1["xr"].shape
    assert abs(float(b1["feedback_noise"].std()) - 0.05) < 0.01
    assert not torch.allclose(b1["u"], b2["u"])                      # a new draw every step
    (vb,), _ = prob.val_args()
    assert "feedback_noise" not in vb and "u_scale" not in vb
    clean = dataclasses.replace(v, model=dataclasses.replace(model, stage4_input_noise=0.0,
                                                             rollout_feedback_noise=0.0))
    cp = stage_problem(4, clean, data, models)
    (c1,), _ = cp.train_args(0)
    (c2,), _ = cp.train_args(1)
    assert "feedback_noise" not in c1 and torch.equal(c1["u"], c2["u"])     # off: the mean, every step
    # d drawn from p(d_t | h_t): the spread of u around the mean is stage 2's own scale
    spread = (b1["u"] - c1["u"]).std()
    assert 0.01 < float(spread) < 10.0
    # inherited where they cannot apply, they do nothing: teacher forced, no rollouts to perturb;
    # no input stream, nothing to draw
    tf = dataclasses.replace(v, model=dataclasses.replace(model, stage4_objective="teacher_forced"))
    (t1,), _ = stage_problem(4, tf, data, models).train_args(0)
    assert "feedback_noise" not in t1 and "u_scale" not in t1
    none = dataclasses.replace(v, model=dataclasses.replace(model, stage4_input="none"))
    (n1,), _ = stage_problem(4, none, data, build_models(none, *data_channels(data))).train_args(0)
    assert n1["u"].shape[-1] == 0 and "feedback_noise" in n1


def test_stage4_input_dropout_drops_whole_person_channels_in_training_only():
    """``model.stage4_input_dropout = p``: in each training step every channel of the person's stream of
    every rollout and chunk is zeroed for the whole sequence or kept scaled by 1 / (1 - p); the clock's
    channels never; validation reads the input as it is."""
    import dataclasses

    from inference.data import prepare
    from inference.staged import build_models, data_channels, stage_problem
    from inference.variant import Variant, VariantError, variant_from_dict
    from recordings.synthetic import synth_human_human, synth_human_robot

    p = 0.4
    base = Variant()
    model = dataclasses.replace(base.model, stage4_objective="both", stage4_input_dropout=p, stage4_clock_s=1.0)
    stages = {4: dataclasses.replace(base.stage_train(4), chunk_frames=20, burn_in=5)}
    v = dataclasses.replace(base, model=model, stages=stages, data=dataclasses.replace(base.data, val_fraction=0.5))
    data = prepare(v, synth_human_human(seed=0, scale=0.1), synth_human_robot(seed=0, scale=0.25))
    models = build_models(v, *data_channels(data))
    clean = dataclasses.replace(v, model=dataclasses.replace(model, stage4_input_dropout=0.0))
    (ref,), ref_kw = stage_problem(4, clean, data, models).train_args(0)
    torch.manual_seed(0)
    prob = stage_problem(4, v, data, models)
    (b,), kw = prob.train_args(0)
    n_clock = 3
    for drawn, mean in ((b["u"], ref["u"]), (kw["tf"]["u"], None)):
        person = drawn[..., :-n_clock]
        if mean is not None:           # the rollouts: each sequence's channel zeroed or scaled, over all its frames
            ratio = person / mean[..., :-n_clock]
            ok = mean[..., :-n_clock].abs() > 1e-3
            per_channel = torch.where(ok, ratio, torch.nan)
            lo = per_channel.nan_to_num(nan=1e9).amin(1)
            hi = per_channel.nan_to_num(nan=-1e9).amax(1)
            seen = ok.any(1)
            assert torch.allclose(lo[seen], hi[seen], atol=1e-4)          # one factor per sequence and channel
            factors = lo[seen]
            assert torch.all((factors.abs() < 1e-4) | ((factors - 1 / (1 - p)).abs() < 1e-4))
            dropped = float((factors.abs() < 1e-4).float().mean())
            assert 0.2 < dropped < 0.6
            torch.testing.assert_close(drawn[..., -n_clock:], mean[..., -n_clock:])   # the clock kept whole
        zero = (person == 0).all(1)              # the chunks: some channels of some chunks dropped, not all
        assert zero.any() and not zero.all()
    (b2,), _ = prob.train_args(1)
    assert not torch.equal(b2["u"], b["u"])                               # a new draw every step
    (vb,), _ = prob.val_args()
    (vref,), _ = stage_problem(4, clean, data, models).val_args()
    torch.testing.assert_close(vb["u"], vref["u"])                        # validation reads every channel
    with pytest.raises(VariantError, match="stage4_input_dropout"):
        variant_from_dict({"model": {"stage4_input_dropout": 0.95}})


def test_primed_stage4_inputs_are_the_primed_loops():
    """``model.rollout_prime_frames = P``: stage 2 reads each trial's first human frame P more
    times (as the primed closed loop feeds it), the rollouts get those P inputs as ``u_prime``
    and ``u`` is stage 2's output from there on; validation alike; teacher forced, no rollouts."""
    import dataclasses

    from inference.data import prepare
    from inference.staged import build_models, data_channels, human_input, stage_problem
    from inference.variant import Variant
    from recordings.synthetic import synth_human_human, synth_human_robot

    P = 4
    base = Variant()
    model = dataclasses.replace(base.model, stage4_objective="free_running", rollout_prime_frames=P)
    v = dataclasses.replace(base, model=model, data=dataclasses.replace(base.data, val_fraction=0.5))
    data = prepare(v, synth_human_human(seed=0, scale=0.1), synth_human_robot(seed=0, scale=0.25))
    models = build_models(v, *data_channels(data))
    (b,), _ = stage_problem(4, v, data, models).train_args(0)
    (plain,), _ = stage_problem(4, dataclasses.replace(v, model=dataclasses.replace(model, rollout_prime_frames=0)),
                                data, models).train_args(0)
    assert "u_prime" not in plain and b["u_prime"].shape == (b["u"].shape[0], P, b["u"].shape[-1])
    assert b["u"].shape == plain["u"].shape and not torch.allclose(b["u"][:, 0], plain["u"][:, 0])
    # the online chain of stage 2, fed the first frame P + 1 times and then the trial, frame by frame
    from inference.staged import sequence_tensors
    xh, _, _ = sequence_tensors(data.hri_fit, "human", data.human_norm, "human", v.window, v.human_origin)
    dyn = models.dynamics
    with torch.no_grad():
        state, got = dyn.initial_state(xh.shape[0]), []
        for t in range(P + 6):
            got.append(dyn.emit(state)[0])
            state = dyn.step(state, xh[:, max(t - P, 0)])
        got = torch.stack(got, 1)
    rows = b["u"].shape[0]
    assert torch.allclose(b["u_prime"], got[:rows, :P], atol=1e-5)
    assert torch.allclose(b["u"][:, :6], got[:rows, P:], atol=1e-5)
    assert torch.allclose(human_input(v, models, xh)[:rows, 1:6], plain["u"][:, 1:6], atol=1e-6)
    (vb,), _ = stage_problem(4, v, data, models).val_args()
    assert vb["u_prime"].shape[1] == P
    tf = dataclasses.replace(v, model=dataclasses.replace(model, stage4_objective="teacher_forced"))
    (t1,), _ = stage_problem(4, tf, data, models).train_args(0)
    assert "u_prime" not in t1


def test_hri_augmentation_changes_the_person_and_keeps_the_robots_answer():
    """``data.hri_augment_copies``: copies of the HRI training trials with the person turned and
    re-proportioned, the robot stream the recorded one; validation trials untouched; with speed
    augmentation beside it, both sets of copies (and the trials once)."""
    import dataclasses

    import numpy as np

    from inference.data import prepare

    v, hhi, hri, data, plain = _prepared_with_and_without("hri_augment_copies", 0.25, hri_augment_copies=2,
                                                          hri_yaw_deg=20.0, hri_pitch_deg=20.0,
                                                          hri_segment_ratio=0.1)
    assert plain.hri_augmented is None and len(data.hri_fit) == 3 * len(data.hri_train)
    assert [str(r.trial) for r in data.hri_val] == [str(r.trial) for r in plain.hri_val]
    assert np.allclose(data.robot_norm.mean["robot"], plain.robot_norm.mean["robot"])
    by_id = {str(r.trial): r for r in data.hri_train}
    copies = [r for r in data.hri_fit if "~" in str(r.trial)]
    assert len(copies) == 2 * len(data.hri_train)
    for c in copies:
        r = by_id[str(c.trial).split("~")[0]]
        assert np.array_equal(c.streams["robot"], r.streams["robot"]) and c.n_frames == r.n_frames
        assert not np.allclose(c.streams["human"], r.streams["human"], atol=1e-3)
    both = dataclasses.replace(v, data=dataclasses.replace(v.data, speed_augment=0.2, speed_copies=2))
    fit = prepare(both, hhi, hri).hri_fit
    ids = [str(r.trial) for r in fit]
    assert len(ids) == len(set(ids)) == 5 * len(data.hri_train)


def test_dynamics_fine_tuning_can_see_the_augmented_hri_humans():
    """``data.dynamics_hri_augmented``: the HRI humans that stages 1-2 are fine-tuned on (and that
    ``dynamics_data = "both"`` mixes in) are what stages 3-4 are fitted on -- the training trials
    and their person-augmented copies -- where it is off, the training trials alone; validation
    trials are never augmented; without copies declared the flag changes nothing."""
    import dataclasses

    from inference.data import prepare

    for source in ("hhi_then_hri", "both"):
        v, hhi, hri, data, _ = _prepared_with_and_without("hri_augment_copies", 0.25, hri_augment_copies=2,
                                                          hri_yaw_deg=20.0, dynamics_data=source)
        ids = lambda ds: [str(r.trial) for r in ds]   # noqa: E731
        assert ids(data.dynamics_hri_train) == ids(data.hri_train)
        on = prepare(dataclasses.replace(v, data=dataclasses.replace(v.data, dynamics_hri_augmented=True)), hhi, hri)
        assert ids(on.dynamics_hri_train) == ids(on.hri_fit) and len(on.dynamics_hri_train) == 3 * len(on.hri_train)
        assert ids(on.dynamics_hri_val) == ids(data.dynamics_hri_val) == ids(data.hri_val)
        bare = dataclasses.replace(v.data, dynamics_hri_augmented=True, hri_augment_copies=0)
        assert ids(prepare(dataclasses.replace(v, data=bare), hhi, hri).dynamics_hri_train) == ids(data.hri_train)


def test_the_canonical_arm_holds_for_every_augmented_copy():
    """``data.canonical_arm``: the recorded trials and every augmented copy (stages 1-2's
    re-proportioned pairs, stages 3-4's re-proportioned people and speed copies) have the
    canonical segment lengths; without the option the re-proportioned copies do not."""
    import dataclasses

    import numpy as np

    from inference.data import prepare
    from recordings.transforms import CANONICAL_SEGMENTS_M

    def lengths(ds, stream):
        x = np.concatenate([r.streams[stream] for r in ds])
        return np.linalg.norm(x[:, 3:6] - x[:, 0:3], axis=1), np.linalg.norm(x[:, 6:9] - x[:, 3:6], axis=1)

    fields = dict(hri_augment_copies=2, hri_segment_ratio=0.2, speed_augment=0.2, speed_copies=2,
                  dynamics_augment_copies=2, dynamics_segment_ratio=0.2)
    v, hhi, hri, plain, _ = _prepared_with_and_without("hri_augment_copies", 0.25, **fields)
    on = prepare(dataclasses.replace(v, data=dataclasses.replace(v.data, canonical_arm=True)), hhi, hri)
    assert len(on.hri_fit) == len(plain.hri_fit) == 5 * len(on.hri_train)
    for ds, stream in ((on.hri_fit, "human"), (on.human_fit, "human"), (on.human_fit, "partner"),
                       (on.hri_val, "human")):
        up, fo = lengths(ds, stream)
        np.testing.assert_allclose(up, CANONICAL_SEGMENTS_M[0], atol=1e-4)
        np.testing.assert_allclose(fo, CANONICAL_SEGMENTS_M[1], atol=1e-4)
    assert np.ptp(lengths(plain.hri_fit, "human")[0]) > 0.01          # the copies' arms differ without it


def test_a_chunked_step_scores_only_its_scored_frames_with_the_same_loss_and_gradient(monkeypatch):
    """``TaskDynamics.svi_inputs`` runs the heads, KL and JSD on the scored frames alone (the burn-in
    and padding are dropped): the log density and its gradient equal the whole chunk batch's."""
    import pyro
    from pyro import poutine

    from pgm import dynamics as dyn_mod
    from pgm.nets import scored_positions

    # deterministic stand-ins for the Monte-Carlo parts: the JSD by a symmetric KL, d at its mean
    monkeypatch.setattr(dyn_mod, "jsd_mc", lambda p, q, n: torch.distributions.kl_divergence(p, q)
                        + torch.distributions.kl_divergence(q, p))
    torch.manual_seed(0)
    m = TaskDynamics(channels=4, z_dim=3, d_dim=2, rnn_hidden=8, hidden=8)
    B, T = 3, 41
    mask = torch.ones(B, T, dtype=torch.bool)
    mask[2, 30:] = False
    batch = {"x1": torch.randn(B, T, 4), "x2": torch.randn(B, T, 4), "mask": mask}
    for s in (1, 2):
        batch[f"q{s}_loc"], batch[f"q{s}_scale"] = torch.randn(B, T, 3), torch.rand(B, T, 3) + 0.5
    chunks = chunk_sequences(batch, chunk=10, burn_in=6)
    at = scored_positions(chunks["mask"])
    assert at is not None and at.shape[1] == 10 < chunks["mask"].shape[1]

    def log_density(args, kwargs):
        pyro.clear_param_store()
        d = {f"d_{s}": kwargs["pass_"][s][0] for s in (1, 2)}
        tr = poutine.trace(poutine.condition(m.model, data=d)).get_trace(*args, **kwargs)
        tr.compute_log_prob()
        return sum(site["log_prob_sum"] for site in tr.nodes.values() if site["type"] == "sample")

    def value_and_grad(args, kwargs):
        m.zero_grad()
        lp = log_density(args, kwargs)
        lp.backward()
        return float(lp), [p.grad.clone() for p in m.parameters()]

    (full_b,), full_kw = (chunks,), {"pass_": m.recurrent_pass(chunks), "size": chunks["mask"].shape[0]}
    lp_full, g_full = value_and_grad((full_b,), full_kw)
    (sub,), kw = m.svi_inputs(chunks)
    assert sub["mask"].shape == at.shape and int(sub["mask"].sum()) == int(chunks["mask"].sum())
    lp, g = value_and_grad((sub,), kw)
    assert abs(lp - lp_full) <= 1e-4 * abs(lp_full)
    for a, b in zip(g, g_full):
        assert torch.allclose(a, b, atol=1e-5 * float(b.abs().max()) + 1e-7)

    # switched off (the previous code path), every frame is handed on
    monkeypatch.setattr(TaskDynamics, "score_frames_only", False)
    (whole,), _ = m.svi_inputs(chunks)
    assert whole["mask"].shape == chunks["mask"].shape
