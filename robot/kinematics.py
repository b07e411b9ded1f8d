"""Kinematics of the YuMi's right arm on Pinocchio, built from the project's MJCF file.

Positions are in the robot's base frame (the controller's frame, the one the recordings'
tool point ``R-CART1..3`` is given in); joint vectors are ``(7,)`` in chain order. The
left arm and the fingers are locked (left arm at its home pose) in a reduced model, so
every call works on the seven right-arm joints only.

    >>> yumi = Yumi()
    >>> yumi.tool_position(np.zeros(7))          # arm stretched out
    array([0.5645, 0.0015, 0.4184])              # approximately
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .model import BASE_BODY, LEFT_ARM_JOINTS, MODEL_PATH, RIGHT_ARM_JOINTS, TCP_SITE, TOOL_SITE, facts


class IKError(RuntimeError):
    """Inverse kinematics did not reach the target (unreachable, or stuck at a limit)."""

    def __init__(self, message: str, result: "IKResult"):
        super().__init__(message)
        self.result = result


@dataclass(frozen=True)
class IKResult:
    q: np.ndarray           # (7,) joint angles, within the limits
    error_m: float          # final position error (m)
    iterations: int
    converged: bool


class Yumi:
    """Forward kinematics, Jacobians and damped-least-squares IK of the right arm.

    Args:
        frame: ``"tool"`` (the flange point of the recordings) or ``"tcp"`` (gripper TCP).
        margin: IK keeps the joints this far (rad) inside the hard ranges.
    """

    def __init__(self, *, frame: str = "tool", margin: float = 0.02):
        if frame not in ("tool", "tcp"):
            raise ValueError(f"frame must be 'tool' or 'tcp', got {frame!r}")
        full = pin.buildModelFromMJCF(str(MODEL_PATH))
        q_full = pin.neutral(full)
        home = facts().home
        lock = []
        for j in range(1, full.njoints):
            name = full.names[j]
            if name in RIGHT_ARM_JOINTS:
                continue
            if name in LEFT_ARM_JOINTS:
                q_full[full.joints[j].idx_q] = home[LEFT_ARM_JOINTS.index(name)]
            lock.append(j)
        self.model = pin.buildReducedModel(full, lock, q_full)
        self.data = self.model.createData()
        names = [self.model.names[j] for j in range(1, self.model.njoints)]
        if tuple(names) != RIGHT_ARM_JOINTS:
            raise RuntimeError(f"reduced model joints {names} are not the right arm in chain order")
        self.frame_id = self.model.getFrameId(TOOL_SITE if frame == "tool" else TCP_SITE)
        f = facts()
        self.lower = f.lower + margin
        self.upper = f.upper - margin
        self.base_id = self.model.getFrameId(BASE_BODY)

    # -- forward kinematics -------------------------------------------------------------
    def _check(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (7,):
            raise ValueError(f"q must have shape (7,) (right-arm joints, chain order), got {q.shape}")
        return q

    def pose(self, q) -> pin.SE3:
        """The frame's pose in the base frame."""
        pin.framesForwardKinematics(self.model, self.data, self._check(q))
        return self.data.oMf[self.base_id].actInv(self.data.oMf[self.frame_id])

    def tool_position(self, q) -> np.ndarray:
        """``(7,)`` joints -> ``(3,)`` position (m, base frame)."""
        return self.pose(q).translation

    def tool_path(self, Q) -> np.ndarray:
        """``(T, 7)`` joints -> ``(T, 3)`` positions."""
        Q = np.asarray(Q, dtype=float)
        if Q.ndim != 2 or Q.shape[1] != 7:
            raise ValueError(f"Q must have shape (T, 7), got {Q.shape}")
        return np.stack([self.tool_position(q) for q in Q]) if len(Q) else np.zeros((0, 3))

    def jacobian(self, q) -> np.ndarray:
        """``(6, 7)`` Jacobian (linear rows first) of the frame, base-aligned axes."""
        q = self._check(q)
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        J = pin.getFrameJacobian(self.model, self.data, self.frame_id, pin.LOCAL_WORLD_ALIGNED)
        R = self.data.oMf[self.base_id].rotation.T      # world-aligned -> base-aligned axes
        return np.vstack([R @ J[:3], R @ J[3:]])

    # -- inverse kinematics -------------------------------------------------------------
    def ik(self, target, q0=None, *, direction=None, direction_weight: float = 0.3, tol: float = 1e-4,
           max_iter: int = 200, damping: float = 1e-3, step: float = 1.0, posture_weight: float = 1e-3,
           raise_on_failure: bool = True) -> IKResult:
        """Damped least squares toward a ``(3,)`` position target, joints kept in limits.

        ``direction`` (optional ``(3,)``, base frame) asks the frame's z axis (the gripper's
        approach axis) to point that way, weighted by ``direction_weight`` against the
        position (metres vs radians); convergence is judged on the position. The secondary
        task pulls gently toward ``q0`` (posture regularisation) in the null space, which
        keeps successive solutions of a moving target close. Raises :class:`IKError` (with
        the result attached) when the position error stays above ``tol``, unless
        ``raise_on_failure=False``.
        """
        target = np.asarray(target, dtype=float)
        if target.shape != (3,) or not np.all(np.isfinite(target)):
            raise ValueError(f"target must be a finite (3,) position, got {target!r}")
        if direction is not None:
            direction = np.asarray(direction, dtype=float)
            n = np.linalg.norm(direction)
            if direction.shape != (3,) or not np.isfinite(n) or n < 1e-9:
                raise ValueError(f"direction must be a non-zero finite (3,) vector, got {direction!r}")
            direction = direction / n
        q_ref = facts().home.copy() if q0 is None else self._check(q0).copy()
        q = np.clip(q_ref, self.lower, self.upper)
        err = np.inf
        for it in range(1, max_iter + 1):
            M = self.pose(q)
            e = target - M.translation
            err = float(np.linalg.norm(e))
            J6 = self.jacobian(q)
            if direction is None:
                if err < tol:
                    return IKResult(q, err, it - 1, True)
                J, task = J6[:3], e
            else:
                z = M.rotation[:, 2]
                e_dir = np.cross(z, direction)
                if err < tol and np.linalg.norm(e_dir) < 1e-2:
                    return IKResult(q, err, it - 1, True)
                Jw = J6[3:] - np.outer(z, z @ J6[3:])     # rolls about z itself do not point
                J = np.vstack([J6[:3], direction_weight * Jw])
                task = np.concatenate([e, direction_weight * e_dir])
            free = np.ones(7, bool)
            for _ in range(3):      # joints pinned at a limit and pushed outward leave the task
                Jf = J * free
                JJt = Jf @ Jf.T + damping * np.eye(len(task))
                dq = Jf.T @ np.linalg.solve(JJt, task)
                null = np.eye(7) - Jf.T @ np.linalg.solve(JJt, Jf)
                dq += null @ (posture_weight * (q_ref - q) * free)
                pinned = ((q <= self.lower + 1e-9) & (dq < 0)) | ((q >= self.upper - 1e-9) & (dq > 0))
                if not np.any(pinned & free):
                    break
                free &= ~pinned
            q = np.clip(q + step * dq, self.lower, self.upper)
        if err < tol:
            return IKResult(q, err, max_iter, True)
        res = IKResult(q, err, max_iter, False)
        if raise_on_failure:
            raise IKError(f"IK did not reach {target.round(4).tolist()} m (base frame): error {err:.4f} m "
                          f"after {max_iter} iterations; the target may be out of reach (~0.56 m) or blocked "
                          f"by joint limits", res)
        return res
