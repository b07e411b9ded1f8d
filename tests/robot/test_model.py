"""The YuMi model: one MJCF file, two engines that agree, and reality."""
from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from robot import IKError, MODEL_PATH, RIGHT_ARM_JOINTS, Yumi, facts
from robot.model import BASE_BODY, TOOL_SITE
from recordings.kinematics_check import check_kinematics


@pytest.fixture(scope="module")
def yumi():
    return Yumi()


def test_model_loads_in_both_engines():
    m = mujoco.MjModel.from_xml_path(str(MODEL_PATH))
    pm = pin.buildModelFromMJCF(str(MODEL_PATH))
    assert m.nq == pm.nq == 16                       # two arms of 7 + two fingers
    for j in RIGHT_ARM_JOINTS:
        assert pm.existJointName(j) and m.joint(j).id >= 0
    assert 30.0 < float(m.body_mass.sum()) < 45.0   # about the robot's 38 kg


def test_engines_agree_on_tool_points(yumi):
    m = mujoco.MjModel.from_xml_path(str(MODEL_PATH))
    d = mujoco.MjData(m)
    adr = [m.jnt_qposadr[m.joint(j).id] for j in RIGHT_ARM_JOINTS]
    base, site = m.body(BASE_BODY).id, m.site(TOOL_SITE).id
    f = facts()
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = rng.uniform(f.lower, f.upper)
        d.qpos[:] = 0
        d.qpos[adr] = q
        d.qpos[[m.jnt_qposadr[m.joint(j.replace("_r_", "_l_")).id] for j in RIGHT_ARM_JOINTS]] = f.home
        mujoco.mj_kinematics(m, d)
        R, p0 = d.xmat[base].reshape(3, 3), d.xpos[base]
        p_mj = R.T @ (d.site_xpos[site] - p0)
        np.testing.assert_allclose(yumi.tool_position(q), p_mj, atol=1e-6)


def test_zero_pose_and_home_match_the_facts(yumi):
    np.testing.assert_allclose(yumi.tool_position(np.zeros(7)), [0.5645, 0.0015, 0.4184], atol=2e-3)
    np.testing.assert_allclose(yumi.tool_position(facts().home), [-0.016, -0.184, 0.200], atol=2e-2)


def test_jacobian_matches_finite_differences(yumi):
    q = np.array([0.9, -1.2, -1.0, 0.1, 1.3, 0.3, 1.4])
    J = yumi.jacobian(q)[:3]
    eps = 1e-6
    num = np.stack([(yumi.tool_position(q + eps * e) - yumi.tool_position(q - eps * e)) / (2 * eps)
                    for e in np.eye(7)], 1)
    np.testing.assert_allclose(J, num, atol=1e-6)


def test_ik_reaches_reachable_targets_within_limits(yumi):
    rng = np.random.default_rng(1)
    f = facts()
    for _ in range(10):
        q_true = rng.uniform(f.soft_lower * 0.8, f.soft_upper * 0.8)
        target = yumi.tool_position(q_true)
        res = yumi.ik(target, facts().home)
        assert res.converged and res.error_m < 1e-4
        assert np.all(res.q >= f.lower) and np.all(res.q <= f.upper)
        np.testing.assert_allclose(yumi.tool_position(res.q), target, atol=1e-4)


def test_ik_fails_clearly_on_unreachable_targets(yumi):
    with pytest.raises(IKError, match="out of reach") as err:
        yumi.ik([1.5, -0.2, 0.4])
    assert err.value.result.error_m > 0.5 and not err.value.result.converged
    res = yumi.ik([1.5, -0.2, 0.4], raise_on_failure=False)
    assert not res.converged
    with pytest.raises(ValueError, match="target"):
        yumi.ik([np.nan, 0, 0])
    with pytest.raises(ValueError, match=r"\(7,\)"):
        yumi.tool_position(np.zeros(6))


def test_ik_points_the_gripper(yumi):
    q0 = np.array([0.9, -1.2, -1.0, 0.1, 1.3, 0.3, 1.4])
    target = yumi.tool_position(q0) + np.array([0.03, 0.0, 0.02])
    res = yumi.ik(target, q0, direction=[1.0, 0.0, 0.0], direction_weight=0.3, max_iter=400)
    z = yumi.pose(res.q).rotation[:, 2]
    assert res.error_m < 1e-3 and z @ np.array([1.0, 0, 0]) > 0.99


@pytest.mark.realdata
def test_forward_kinematics_reproduces_the_recorded_tool_point(raw_dir, capsys):
    res = check_kinematics(raw_dir)
    with capsys.disabled():
        print(f"\nFK vs recorded tool point: {res['frames']} frames, median {res['median_m'] * 1e3:.4f} mm, "
              f"p95 {res['p95_m'] * 1e3:.4f} mm, max {res['max_m'] * 1e3:.1f} mm")
    assert res["frames"] > 30000
    assert res["median_m"] < 0.01 and res["p95_m"] < 0.01


def test_joints_that_turn_more_than_once_reach_one_pose_in_two_windings(yumi):
    from robot.model import TURN, full_turn_joints, turn_difference

    turns = full_turn_joints()
    assert [a for a, t in zip((1, 2, 7, 3, 4, 5, 6), turns) if t] == [4, 6]     # ABB axes 4 and 6
    f, rng = facts(), np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(f.lower, f.upper)
        for j in np.flatnonzero(turns):
            twin = q.copy()
            twin[j] += TURN if q[j] + TURN <= f.upper[j] else -TURN
            if not f.lower[j] <= twin[j] <= f.upper[j]:
                continue
            a, b = yumi.pose(q), yumi.pose(twin)        # every link where it was: the same tool pose
            np.testing.assert_allclose(a.translation, b.translation, atol=1e-9)
            np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-9)
            np.testing.assert_allclose(turn_difference(twin, q), 0.0, atol=1e-12)
    # a turn-free difference is the plain one; a difference over half a turn wraps to the short way round
    a, b = np.full(7, 0.3), np.zeros(7)
    np.testing.assert_allclose(turn_difference(a, b), a)
    b[4] = -3.0
    assert turn_difference(a, b)[4] == pytest.approx(3.3 - TURN)


def test_the_recorded_waves_hold_the_wrist_one_turn_from_the_other_gestures(hri_path):
    from recordings import load
    from robot.model import TURN, turn_difference

    ds = load(hri_path)
    first = {r.action: [] for r in ds}
    for r in ds:
        first[r.action].append(r.streams["robot"][0])
    others = np.concatenate([first[a] for a in first if a != "hand_wave"])
    home = others.mean(0)
    spread = np.abs(others - home).max(0)             # how far the other gestures' own starts lie from it
    for q in first["hand_wave"]:
        assert abs(q[4] - home[4]) > TURN - 0.2                              # a full turn apart as joint angles ...
        assert np.all(np.abs(turn_difference(q, home)) <= spread + 0.1)      # ... one start pose as a configuration
