"""Forward kinematics and Jacobians of a robot's arms: joint angles (rad) in, end-effector poses and (6, 7)
Jacobians out, in the robot's base frame and in the cell's world frame.

Each arm gets a pinocchio model of its own, reduced from the robot's collision-only URDF
(``RobotSpec.prepared_urdf(visuals=False)``) to its 7 joints: the other joints do not move the arm's
end effector, so the reduced model is exact for it and its calls are cheap (about 1 us for a frame
placement and Jacobian).

The base pose in the world is the twin's (``twin.scenes.picking.place_robot``): the robot's root link
stands at ``layout.robot_base[uid]`` raised by the robot's own base height (``spec.base_position_m[2]``),
turned by -90 degrees about z so that it faces the worker (-y). Targets in the world are the twin's
world.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from common.layout import Layout, layout as layout_by_name
from twin.robots import ARM_SIDES, robot_spec

if TYPE_CHECKING:  # pragma: no cover - typing only
    from twin.robots import ArmSpec, RobotSpec

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def base_pose_in_world(spec: RobotSpec, layout: Layout) -> pin.SE3:
    """Where the twin puts the robot's root link in the world (see the module docstring)."""
    rotation, position = layout.robot_base_pose(spec.uid, spec.base_position_m[2])
    return pin.SE3(rotation, position)


@dataclass(frozen=True)
class Pose:
    """A rigid pose: ``position_m`` (3,) and ``rotation`` (3, 3), child in parent."""

    position_m: np.ndarray
    rotation: np.ndarray

    def se3(self) -> pin.SE3:
        return pin.SE3(self.rotation, self.position_m)

    @staticmethod
    def from_se3(m: pin.SE3) -> Pose:
        return Pose(np.array(m.translation), np.array(m.rotation))

    @staticmethod
    def from_xyzw(position_m: Sequence[float], orientation_xyzw: Sequence[float]) -> Pose:
        """A pose from a position and a quaternion ``xyzw`` (normalised here; a zero quaternion raises)."""
        q = np.asarray(orientation_xyzw, dtype=float)
        n = float(np.linalg.norm(q))
        if q.shape != (4,) or not np.isfinite(n) or n < 1e-9:
            raise ValueError(f"orientation_xyzw must be a non-zero quaternion, got {list(orientation_xyzw)}")
        x, y, z, w = q / n
        return Pose(np.asarray(position_m, dtype=float).reshape(3), pin.Quaternion(w, x, y, z).toRotationMatrix())

    def xyzw(self) -> tuple[float, float, float, float]:
        q = pin.Quaternion(self.rotation)
        return (float(q.x), float(q.y), float(q.z), float(q.w))


_AXES = {"RX": (1.0, 0.0, 0.0), "RY": (0.0, 1.0, 0.0), "RZ": (0.0, 0.0, 1.0)}


@dataclass(frozen=True)
class SerialChain:
    """An arm's kinematics as plain arrays, for the compiled IK (``services.planner.ik_compiled``): a chain
    of revolute joints, ``rotation`` (n, 3, 3) and ``position_m`` (n, 3) of each joint's
    placement in its parent joint (the base for the first), unit ``axis`` (n, 3) in the joint's frame,
    and the end-effector frame's ``ee_rotation`` (3, 3) and ``ee_position_m`` (3,) in the last joint."""

    rotation: np.ndarray
    position_m: np.ndarray
    axis: np.ndarray
    ee_rotation: np.ndarray
    ee_position_m: np.ndarray

    @property
    def dof(self) -> int:
        return len(self.axis)

    @staticmethod
    def from_model(model: pin.Model, ee_frame: int) -> SerialChain:
        """The chain of ``model`` (revolute joints 1..n, joint i the child of i - 1) up to ``ee_frame``.

        ValueError when the model is not such a chain (a branch, a prismatic or unbounded joint), or the
        frame does not hang from its last joint."""
        n = model.njoints - 1
        rotations, positions, axes = [], [], []
        for i in range(1, n + 1):
            joint = model.joints[i]
            kind = joint.shortname()
            if model.parents[i] != i - 1 or joint.nq != 1 or joint.nv != 1:
                raise ValueError(f"joint {model.names[i]!r} is not a one-axis joint on a serial chain")
            if kind[len("JointModel") :] in _AXES:
                axis = np.array(_AXES[kind[len("JointModel") :]])
            elif kind == "JointModelRevoluteUnaligned":
                axis = np.asarray(joint.extract().axis, dtype=float)
            else:
                raise ValueError(f"joint {model.names[i]!r} is a {kind}; the compiled IK takes revolute joints")
            placement = model.jointPlacements[i]
            rotations.append(np.array(placement.rotation))
            positions.append(np.array(placement.translation))
            axes.append(axis / np.linalg.norm(axis))
        frame = model.frames[ee_frame]
        if frame.parentJoint != n:
            raise ValueError(f"frame {frame.name!r} hangs from joint {frame.parentJoint}, not the chain's last ({n})")
        # C order throughout (pinocchio's matrices come in Fortran order): the compiled code is
        # specialised on the arrays' layout, and another layout would compile anew in a query.
        c = np.ascontiguousarray
        return SerialChain(c(rotations, dtype=float), c(positions, dtype=float), c(axes, dtype=float),
                           c(frame.placement.rotation, dtype=float), c(frame.placement.translation, dtype=float))  # fmt: skip


class ArmKinematics:
    """One arm: its 7 joints (``joint_names``, shoulder to wrist), limits, and the end-effector frame.

    ``fk``/``jacobian`` work in the robot's base frame unless ``world=True``; the Jacobian is
    LOCAL_WORLD_ALIGNED (the frame origin's linear velocity, then the angular velocity, in the axes of
    the base or the world), shape (6, 7).
    """

    def __init__(self, full: pin.Model, arm: ArmSpec, side: str, base_in_world: pin.SE3):
        self.side = side
        self.spec = arm
        self.joint_names = tuple(arm.joint_names)
        keep = set(self.joint_names)
        missing = keep - {full.names[i] for i in range(1, full.njoints)}
        if missing:
            raise ValueError(f"{side} arm: joints {sorted(missing)} are not in the URDF")
        lock = [i for i in range(1, full.njoints) if full.names[i] not in keep]
        self.model = pin.buildReducedModel(full, lock, pin.neutral(full))
        order = [self.model.names[i] for i in range(1, self.model.njoints)]
        if order != list(self.joint_names):
            raise ValueError(f"{side} arm: the URDF orders its joints {order}, the spec {list(self.joint_names)}")
        self.data = self.model.createData()
        if not self.model.existFrame(arm.ee_link):
            raise ValueError(f"{side} arm: no end-effector link {arm.ee_link!r} in the URDF")
        self.ee_frame = self.model.getFrameId(arm.ee_link)
        self.lower_rad = np.ascontiguousarray(arm.lower_rad, dtype=float)
        self.upper_rad = np.ascontiguousarray(arm.upper_rad, dtype=float)
        self.home_rad = np.asarray(arm.home_rad, dtype=float)
        self.max_velocity_rad_s = np.asarray(arm.max_velocity_rad_s, dtype=float)
        self.max_acceleration_rad_s2 = np.asarray(arm.max_acceleration_rad_s2, dtype=float)
        self.base_in_world = base_in_world
        self.world_in_base = base_in_world.inverse()
        try:
            self.chain: SerialChain | None = SerialChain.from_model(self.model, self.ee_frame)
            self.chain_error = ""
        except ValueError as exc:
            # The IK then iterates in Python (services.planner.ik) rather than compiled.
            self.chain, self.chain_error = None, str(exc)

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    def check(self, q: Sequence[float] | np.ndarray, what: str = "configuration") -> np.ndarray:
        """``q`` as a float array of this arm's size; ValueError naming the problem otherwise."""
        arr = np.asarray(q, dtype=float).reshape(-1)
        if arr.shape != (self.dof,):
            raise ValueError(f"{what} of the {self.side} arm needs {self.dof} joint values, got {arr.size}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{what} of the {self.side} arm has non-finite values: {arr.tolist()}")
        return arr

    def within_limits(self, q: np.ndarray, tol_rad: float = 1e-9) -> bool:
        return bool(np.all(q >= self.lower_rad - tol_rad) and np.all(q <= self.upper_rad + tol_rad))

    def random_configuration(self, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(self.lower_rad, self.upper_rad)

    def fk(self, q: np.ndarray, *, world: bool = False) -> Pose:
        """The end-effector pose at ``q``, in the base frame (or the world)."""
        pin.framesForwardKinematics(self.model, self.data, q)
        m = self.data.oMf[self.ee_frame]
        return Pose.from_se3(self.base_in_world * m if world else m)

    def fk_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (3,), rotation (3, 3) and Jacobian (6, 7) of the end effector at ``q``, base frame."""
        jac = pin.computeFrameJacobian(self.model, self.data, q, self.ee_frame, _LWA)
        m = self.data.oMf[self.ee_frame]
        return m.translation, m.rotation, jac

    def jacobian(self, q: np.ndarray, *, world: bool = False) -> np.ndarray:
        """The (6, 7) LOCAL_WORLD_ALIGNED Jacobian at ``q``, in the base axes (or the world's)."""
        jac = pin.computeFrameJacobian(self.model, self.data, q, self.ee_frame, _LWA)
        if not world:
            return jac
        r = self.base_in_world.rotation
        return np.vstack([r @ jac[:3], r @ jac[3:]])

    def to_base(self, pose_world: Pose) -> Pose:
        return Pose.from_se3(self.world_in_base * pose_world.se3())

    def to_world(self, pose_base: Pose) -> Pose:
        return Pose.from_se3(self.base_in_world * pose_base.se3())


class RobotKinematics:
    """Both arms of a registered robot, placed in a layout's world as the twin places it."""

    def __init__(self, spec: RobotSpec, layout: Layout):
        self.spec = spec
        self.layout = layout
        self.urdf_path = spec.prepared_urdf(visuals=False)
        self.model = pin.buildModelFromUrdf(str(self.urdf_path))
        self.base_in_world = base_pose_in_world(spec, layout)
        self.arms = {side: ArmKinematics(self.model, spec.arms[side], side, self.base_in_world) for side in ARM_SIDES}

    @classmethod
    def load(cls, robot: str, layout: str = "picking-v1") -> RobotKinematics:
        return cls(robot_spec(robot), layout_by_name(layout))

    def arm(self, side: str) -> ArmKinematics:
        try:
            return self.arms[side]
        except KeyError:
            raise ValueError(f"{self.spec.uid} has no arm {side!r} (arms: {', '.join(self.arms)})") from None
