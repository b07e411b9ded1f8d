"""The tool point of the YuMi's right arm as a differentiable torch function.

:class:`ToolPoint` reads the kinematic chain of :class:`~robot.kinematics.Yumi` (the same
Pinocchio model, built from the project's MJCF file: seven revolute joints about their
local z axes, each behind a fixed placement) and evaluates the tool point's position in
the base frame for any batch of joint vectors in torch, so that a training objective can
score where a predicted arm puts its tool (``model.stage4_tool_scale_m``) and back-propagate
through it. It agrees with :meth:`Yumi.tool_position` to float rounding (tested).

    >>> fk = ToolPoint()
    >>> fk(torch.zeros(7))                 # the arm stretched out
    tensor([0.5645, 0.0015, 0.4184])       # approximately
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import torch


class ToolPoint(torch.nn.Module):
    """``q (..., 7)`` rad, chain order -> ``(..., 3)`` m, base frame (float64 buffers, cast to ``q``'s dtype and device; no parameters)."""

    def __init__(self, *, frame: str = "tool"):
        super().__init__()
        from .kinematics import Yumi

        yumi = Yumi(frame=frame)
        m = yumi.model
        kinds = {m.joints[j].shortname() for j in range(1, m.njoints)}
        if kinds != {"JointModelRZ"} or any(m.parents[j] != j - 1 for j in range(1, m.njoints)):
            raise RuntimeError(f"ToolPoint expects a serial chain of z-axis revolute joints, got {sorted(kinds)}")
        rot = np.stack([m.jointPlacements[j].rotation for j in range(1, m.njoints)])       # (7, 3, 3)
        pos = np.stack([m.jointPlacements[j].translation for j in range(1, m.njoints)])    # (7, 3)
        frame_ = m.frames[yumi.frame_id]
        parent = getattr(frame_, "parentJoint", getattr(frame_, "parent", None))
        if parent != m.njoints - 1:
            raise RuntimeError(f"the {frame} frame hangs on joint {parent}, not the last one")
        pin.framesForwardKinematics(m, yumi.data, np.zeros(m.nq))
        oMb = yumi.data.oMf[yumi.base_id]
        self.register_buffer("rot", torch.as_tensor(rot, dtype=torch.float64))
        self.register_buffer("pos", torch.as_tensor(pos, dtype=torch.float64))
        self.register_buffer("tip", torch.as_tensor(np.asarray(frame_.placement.translation), dtype=torch.float64))
        self.register_buffer("base_rot", torch.as_tensor(np.asarray(oMb.rotation), dtype=torch.float64))
        self.register_buffer("base_pos", torch.as_tensor(np.asarray(oMb.translation), dtype=torch.float64))

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        if q.shape[-1] != self.rot.shape[0]:
            raise ValueError(f"q must end in {self.rot.shape[0]} joints (chain order), got shape {tuple(q.shape)}")
        c, s = torch.cos(q), torch.sin(q)
        R = None
        p = None
        for j in range(q.shape[-1]):
            Rj, pj = self.rot[j].to(q), self.pos[j].to(q)
            if R is None:
                p = pj.expand(*q.shape[:-1], 3)
                R = Rj.expand(*q.shape[:-1], 3, 3)
            else:
                p = p + (R @ pj[:, None])[..., 0]
                R = R @ Rj
            # the joint's own rotation about its z axis: columns x, y of R turn by q_j
            cj, sj = c[..., j, None], s[..., j, None]
            x, y, z = R[..., 0], R[..., 1], R[..., 2]
            R = torch.stack([cj * x + sj * y, cj * y - sj * x, z], dim=-1)
        tool = p + (R @ self.tip.to(q)[:, None])[..., 0]
        return ((tool - self.base_pos.to(q))[..., None, :] @ self.base_rot.to(q))[..., 0, :]
