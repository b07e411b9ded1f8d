"""Variant TOML files: schema validation, inheritance, shipped configs."""
from pathlib import Path

import pytest

from inference.variant import VariantError, dump_variant, load_variant, variant_from_dict

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@pytest.mark.parametrize("name", sorted(f.stem for f in CONFIGS.glob("*.toml")))
def test_shipped_configs_load(name):
    v = load_variant(CONFIGS / f"{name}.toml")
    assert v.name == name and v.rate_hz == 40.0 and v.horizon == 40


def test_inheritance_lists_only_differences():
    paper, raw_hr, raw_r = (load_variant(CONFIGS / f"{n}.toml") for n in ("paper", "raw_hr", "raw_r"))
    assert raw_hr.model.stage4_input == "human_raw" and raw_r.model.stage4_input == "none"
    assert raw_hr.model.z_dim == paper.model.z_dim and raw_hr.stage_train(2) == paper.stage_train(2)
    assert load_variant(CONFIGS / "hri_only.toml").data.dynamics_data == "hri"


def test_smoke_config_is_small_in_every_stage():
    v = load_variant(CONFIGS / "smoke.toml")
    assert all(v.stage_train(k).steps <= 50 for k in (1, 2, 3, 4))


def test_stage_overrides_and_round_trip():
    v = variant_from_dict({"train": {"steps": 5, "lr": 0.01, "stage2": {"steps": 7}}})
    assert v.stage_train(2).steps == 7 and v.stage_train(2).lr == 0.01 and v.stage_train(1).steps == 5
    import tomllib
    assert variant_from_dict(tomllib.loads(dump_variant(v))) == v


@pytest.mark.parametrize("raw,message", [
    ({"model": {"cell": "rnn"}}, r"field 'model.cell': 'rnn' is not allowed; allowed values: 'gru', 'lstm'"),
    ({"model": {"stage4_input": "raw"}}, r"allowed values: 'dynamics', 'human_raw', 'none', 'dynamics_pose'"),
    ({"model": {"kl_direction": "sym"}}, r"field 'model.kl_direction'.*'pq', 'qp'"),
    ({"model": {"zdim": 3}}, r"unknown field 'model.zdim'; allowed fields: z_dim"),
    ({"train": {"lr": -1}}, r"field 'train.lr': -1.0 must be > 0"),
    ({"train": {"stage5": {"steps": 1}}}, r"unknown field 'train.stage5'"),
    ({"train": {"stage2": {"steps": 1.5}}}, r"field 'train.stage2.steps': expected an integer"),
    ({"window": "ten"}, r"field 'window': expected an integer"),
    ({"data": {"scale_arm": "yes"}}, r"field 'data.scale_arm': expected true or false"),
    ({"data": "x"}, r"expected a table"),
    ({"colour": 1}, r"unknown field 'colour'"),
    ({"model": {"free_running_stride": 3}, "train": {"stage4": {"rollout_segment": 40}}},
     r"field 'train.stage4.rollout_segment': 40 must be a multiple of model.free_running_stride \(3\)"),
])
def test_bad_fields_are_named(raw, message):
    with pytest.raises(VariantError, match=message):
        variant_from_dict(raw)


def test_file_errors(tmp_path):
    with pytest.raises(VariantError, match="no such variant file"):
        load_variant(tmp_path / "none.toml")
    (tmp_path / "bad.toml").write_text("window = [")
    with pytest.raises(VariantError, match="not valid TOML"):
        load_variant(tmp_path / "bad.toml")
    (tmp_path / "a.toml").write_text('base = "b.toml"\n')
    (tmp_path / "b.toml").write_text('base = "a.toml"\n')
    with pytest.raises(VariantError, match="loops back"):
        load_variant(tmp_path / "a.toml")
    (tmp_path / "child.toml").write_text(f'base = "{CONFIGS / "paper.toml"}"\n[model]\nd_dim = 0\n')
    with pytest.raises(VariantError, match=r"child.toml: field 'model.d_dim': 0 must be >= 1"):
        load_variant(tmp_path / "child.toml")


def test_every_shipped_sweep_file_loads():
    from sweep import load_sweep

    for f in sorted((CONFIGS / "sweeps").glob("*.toml")):
        assert load_sweep(f).variants, f


def test_new_fields_are_checked():
    from inference.variant import VariantError, variant_from_dict

    for raw, msg in (({"model": {"stage4_objective": "sometimes"}}, "model.stage4_objective"),
                     ({"model": {"rollout_home_fraction": 1.5}}, "model.rollout_home_fraction"),
                     ({"model": {"rollout_prime_frames": -1}}, "model.rollout_prime_frames"),
                     ({"train": {"rollout_segment": -1}}, "train.rollout_segment"),
                     ({"train": {"lr_final": 0.0}}, "train.lr_final"),
                     ({"data": {"dynamics_pitch_deg": 100.0}}, "data.dynamics_pitch_deg"),
                     ({"loop": {"execution": "chunked"}}, "loop.execution"),
                     ({"train": {"chunk_frames": -1}}, "train.chunk_frames"),
                     ({"data": {"speed_augment": 0.9}}, "data.speed_augment"),
                     ({"train": {"val_objective": "rollouts"}}, "train.val_objective"),
                     ({"train": {"val_objective": "free_running"}}, "train.stage1.val_objective"),
                     ({"train": {"stage4": {"val_objective": "free_running"}}}, "train.stage4.val_objective"),
                     ({"train": {"keep_top": 0}}, "train.keep_top"),
                     ({"train": {"keep": "last", "keep_top": 2}}, "train.stage1.keep_top")):
        with pytest.raises(VariantError, match=msg.replace(".", r"\.")):
            variant_from_dict(raw)


def test_human_window_origin_defaults_to_the_robots_and_can_differ():
    import dataclasses

    from inference.variant import Variant

    v = Variant()
    for origin in ("absolute", "previous_frame"):
        w = dataclasses.replace(v, model=dataclasses.replace(v.model, window_origin=origin))
        assert w.human_origin == origin
    w = dataclasses.replace(v, model=dataclasses.replace(v.model, human_window_origin="previous_frame"))
    assert w.human_origin == "previous_frame" and w.model.window_origin == "absolute"
