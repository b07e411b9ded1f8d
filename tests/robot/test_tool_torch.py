"""The differentiable tool point (robot.tool_torch) is Pinocchio's forward kinematics, gradient included."""
import numpy as np
import pytest
import torch

from robot.kinematics import Yumi
from robot.tool_torch import ToolPoint


@pytest.fixture(scope="module")
def yumi():
    return Yumi()


def test_positions_are_pinocchios_for_any_batch_shape(yumi):
    fk = ToolPoint()
    rng = np.random.default_rng(0)
    Q = rng.uniform(yumi.lower, yumi.upper, size=(4, 25, 7))
    got = fk(torch.as_tensor(Q)).numpy()
    assert got.shape == (4, 25, 3)
    ref = yumi.tool_path(Q.reshape(-1, 7)).reshape(4, 25, 3)
    assert np.abs(got - ref).max() < 1e-9
    # float32 (the models' dtype) to float rounding; the stretched-out arm where the facts put it
    got32 = fk(torch.as_tensor(Q, dtype=torch.float32)).numpy()
    assert np.abs(got32 - ref).max() < 1e-5
    assert np.allclose(fk(torch.zeros(7)).numpy(), [0.5645, 0.0015, 0.4184], atol=2e-3)


def test_gradient_is_the_kinematic_jacobian(yumi):
    fk = ToolPoint()
    rng = np.random.default_rng(1)
    for q in rng.uniform(yumi.lower, yumi.upper, size=(3, 7)):
        J = torch.autograd.functional.jacobian(fk, torch.as_tensor(q)).numpy()     # (3, 7)
        assert np.abs(J - yumi.jacobian(q)[:3]).max() < 1e-8


def test_bad_shape_is_refused():
    with pytest.raises(ValueError, match="7 joints"):
        ToolPoint()(torch.zeros(3, 6))
