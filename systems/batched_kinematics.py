"""Forward kinematics of a MultibodyPlant for many joint positions at once, in numpy.

For a judge that reads a whole logged run (``diagrams.trial_judge``): the bodies' world poses
at every sample in a few array operations per joint, instead of one plant evaluation per
sample. Built from the plant's own joints and checked against its forward kinematics.
"""

from __future__ import annotations

import numpy as np
from pydrake.multibody.tree import BodyIndex, JointIndex

# How far numpy's forward kinematics may lie from the plant's (checked when built), m.
_KINEMATICS_TOLERANCE_M = 1.0e-9
_JOINT_TYPES = ("revolute", "prismatic", "weld")


def _homogeneous(X) -> np.ndarray:
    return np.asarray(X.GetAsMatrix4())


class BodyKinematics:
    """World poses of a plant's bodies for many joint positions at once (numpy).

    Built from the plant's joints (revolute, prismatic and weld; any other joint type raises
    ValueError), checked against the plant's own forward kinematics at random positions.
    """

    def __init__(self, plant, *, seed: int = 0):
        joints = [plant.get_joint(JointIndex(i)) for i in range(plant.num_joints())]
        unsupported = sorted({j.type_name() for j in joints} - set(_JOINT_TYPES))
        if unsupported:
            raise ValueError(
                f"BodyKinematics: joint types {unsupported} are not supported (only "
                f"{', '.join(_JOINT_TYPES)})"
            )
        self.num_positions = plant.num_positions()
        world = plant.world_body().index()
        resolved, steps = {world}, []
        pending = list(joints)
        while pending:
            ready = [j for j in pending if j.parent_body().index() in resolved]
            if not ready:
                names = [j.child_body().name() for j in pending]
                raise ValueError(f"BodyKinematics: bodies {names} hang from no joint chain")
            for joint in ready:
                X_FM = np.eye(4)
                axis = np.zeros(3)
                if joint.type_name() == "weld":
                    X_FM = _homogeneous(joint.X_FM())
                elif joint.type_name() == "revolute":
                    axis = np.asarray(joint.revolute_axis(), dtype=float)
                else:
                    axis = np.asarray(joint.translation_axis(), dtype=float)
                X_PF = _homogeneous(joint.frame_on_parent().GetFixedPoseInBodyFrame())
                X_CM = _homogeneous(joint.frame_on_child().GetFixedPoseInBodyFrame())
                steps.append(
                    (
                        int(joint.parent_body().index()),
                        int(joint.child_body().index()),
                        int(joint.position_start()) if joint.num_positions() else -1,
                        joint.type_name(),
                        *_joint_terms(X_PF @ X_FM, axis, np.linalg.inv(X_CM), joint.type_name()),
                    )
                )
                resolved.add(joint.child_body().index())
                pending.remove(joint)
        self._steps = steps
        self._world = int(world)
        self._check(plant, seed)

    def poses(self, positions: np.ndarray) -> dict[int, np.ndarray]:
        """Body index -> X_WB (T, 4, 4) for plant positions (T, num_positions)."""
        rotations, translations = self.rotations_translations(positions)
        poses = {}
        for body, R in rotations.items():
            X = np.zeros((R.shape[-1], 4, 4))
            X[:, :3, :3] = np.moveaxis(R, -1, 0)
            X[:, :3, 3] = translations[body].T
            X[:, 3, 3] = 1.0
            poses[body] = X
        return poses

    def rotations_translations(self, positions: np.ndarray) -> tuple[dict, dict]:
        """Body index -> R_WB (3, 3, T), and body index -> p_WB (3, T), time last: the
        arithmetic runs on whole rows of T samples (numpy's loops over small trailing
        dimensions cost many times more)."""
        q = np.asarray(positions, dtype=float).reshape(-1, self.num_positions).T.copy()
        T = q.shape[1]
        R = {self._world: np.broadcast_to(np.eye(3)[:, :, None], (3, 3, T))}
        p = {self._world: np.zeros((3, T))}
        for parent, child, start, kind, M, v in self._steps:
            # The joint's X_PC = (R(q), p(q)) is affine in cos q and sin q (revolute) or in q
            # (prismatic), with constant coefficients (_joint_terms).
            if kind == "revolute":
                c, s = np.cos(q[start]), np.sin(q[start])
                R_PC = M[0][:, :, None] + M[1][:, :, None] * c + M[2][:, :, None] * s
                p_PC = v[0][:, None] + v[1][:, None] * c + v[2][:, None] * s
            else:
                R_PC = M[0][:, :, None]
                p_PC = v[0][:, None] + (v[1][:, None] * q[start] if kind == "prismatic" else 0.0)
            R[child] = (R[parent][:, :, None, :] * R_PC[None, :, :, :]).sum(axis=1)
            p[child] = p[parent] + (R[parent] * p_PC[None, :, :]).sum(axis=1)
        return R, p

    def _check(self, plant, seed: int) -> None:
        rng = np.random.default_rng(seed)
        lower = np.nan_to_num(plant.GetPositionLowerLimits(), neginf=-np.pi)
        upper = np.nan_to_num(plant.GetPositionUpperLimits(), posinf=np.pi)
        q = rng.uniform(lower, upper, size=(4, self.num_positions))
        mine = self.poses(q)
        context = plant.CreateDefaultContext()
        for row, positions in enumerate(q):
            plant.SetPositions(context, positions)
            for index, X in mine.items():
                body = plant.get_body(BodyIndex(index))
                X_WB = _homogeneous(plant.EvalBodyPoseInWorld(context, body))
                error = np.abs(X[row] - X_WB).max()
                if not error < _KINEMATICS_TOLERANCE_M:
                    raise RuntimeError(
                        f"BodyKinematics: body {body.name()} is {error:.3g} "
                        "off the plant's forward kinematics"
                    )


def _joint_terms(X_PF: np.ndarray, axis: np.ndarray, X_MC: np.ndarray, kind: str) -> tuple:
    """Constant coefficients of a joint's X_PC = X_PF X_FM(q) X_MC (4 x 4 homogeneous).

    Revolute about the unit ``axis`` (Rodrigues: R_u(q) = U + cos q (I - U) + sin q K, U = u u^T,
    K = [u]x): R_PC = M0 + cos q M1 + sin q M2 and p_PC = v0 + cos q v1 + sin q v2. Prismatic
    (X_FM a shift q u) and weld (X_FM folded into X_PF): R_PC = M0, p_PC = v0 + q v1.
    """
    A, a = X_PF[:3, :3], X_PF[:3, 3]
    B, b = X_MC[:3, :3], X_MC[:3, 3]
    if kind == "revolute":
        U = np.outer(axis, axis)
        K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
        terms = [A @ U, A @ (np.eye(3) - U), A @ K]
        M = np.stack([T @ B for T in terms])
        v = np.stack([terms[0] @ b + a, terms[1] @ b, terms[2] @ b])
    else:
        M = (A @ B)[None]
        v = np.stack([A @ b + a, A @ axis])
    return M, v
