"""The simulated arm hardware: joint commands in, joint and gripper states out, as a real robot's.

Consumes ``proto.JointCommand`` and ``proto.GripperCommand`` for an arm of a loaded robot; produces
``proto.JointState`` (position, velocity, measured joint torque) and ``proto.GripperState``. Commands are
clipped to the joint limits (positions) and speed limits (velocities), as the robot's controller would.
A position command with feed-forward velocities is interpolated as a robot's joint controller does
between set points: its target moves on along those velocities, for at most ``FEED_FORWARD_HORIZON_S``
after the command (then it holds), so that set points at 20 Hz (a lockstep step) track as well as at
100 Hz.
"""

from __future__ import annotations

import numpy as np
import sapien

from proto import GripperCommand, GripperState, Header, JointCommand, JointState
from proto.robot import CommandMode


FEED_FORWARD_HORIZON_S = 0.1
"""How long a position target moves on along its feed-forward velocity without a new command, s."""


class CommandError(ValueError):
    """A command that names joints the arm does not have, or has the wrong number of values."""


class ArmHardware:
    """One arm of a SAPIEN articulation, driven through its PD joint drives."""

    def __init__(self, articulation: sapien.physx.PhysxArticulation, spec, side: str):
        self.side = side
        self.arm = spec.arms[side]
        self.articulation = articulation
        self.joints = {j.name: j for j in articulation.get_active_joints()}
        self.index = spec.joint_indices(articulation, self.arm.joint_names)
        self.gripper_index = spec.joint_indices(articulation, self.arm.gripper_joint_names)
        self.lower = np.asarray(self.arm.lower_rad)
        self.upper = np.asarray(self.arm.upper_rad)
        self.max_velocity = np.asarray(self.arm.max_velocity_rad_s)
        self.target = np.asarray(articulation.get_qpos(), dtype=float)[self.index]
        self.velocity_target: np.ndarray | None = None
        self.feed_forward = np.zeros(len(self.arm.joint_names))
        self.feed_forward_left_s = 0.0  # how much longer the target moves on along the feed-forward velocity
        self.gripper_target_m = self.arm.gripper_max_width_m
        self.gripper_force_n = self.arm.gripper_max_force_n

    def command(self, cmd: JointCommand) -> None:
        """Apply a joint command (all or some of the arm's joints, by name)."""
        names = cmd.names or list(self.arm.joint_names)
        unknown = [n for n in names if n not in self.arm.joint_names]
        if unknown:
            raise CommandError(f"{self.side} arm has no joints {unknown}")
        cols = [self.arm.joint_names.index(n) for n in names]
        if cmd.mode == CommandMode.POSITION:
            if len(cmd.position_rad) != len(names):
                raise CommandError(f"{len(cmd.position_rad)} positions for {len(names)} joints")
            if cmd.velocity_rad_s and len(cmd.velocity_rad_s) != len(names):
                raise CommandError(f"{len(cmd.velocity_rad_s)} feed-forward velocities for {len(names)} joints")
            target = self.target.copy()
            target[cols] = cmd.position_rad
            self.target = np.clip(target, self.lower, self.upper)
            self.feed_forward = np.zeros(len(self.arm.joint_names))
            if cmd.velocity_rad_s:  # a trajectory's velocity along with its position: no tracking lag
                self.feed_forward[cols] = np.clip(cmd.velocity_rad_s, -self.max_velocity[cols], self.max_velocity[cols])
            self.feed_forward_left_s = FEED_FORWARD_HORIZON_S
            self.velocity_target = None
        else:
            if len(cmd.velocity_rad_s) != len(names):
                raise CommandError(f"{len(cmd.velocity_rad_s)} velocities for {len(names)} joints")
            v = np.zeros(len(self.arm.joint_names))
            v[cols] = cmd.velocity_rad_s
            self.velocity_target = np.clip(v, -self.max_velocity, self.max_velocity)
        self._apply_targets(0.0)

    def gripper(self, cmd: GripperCommand) -> None:
        self.gripper_target_m = float(np.clip(cmd.width_m, self.arm.gripper_min_width_m, self.arm.gripper_max_width_m))
        self.gripper_force_n = float(np.clip(cmd.force_n, 0.0, self.arm.gripper_max_force_n))
        for name, value in zip(self.arm.gripper_joint_names, self.arm.gripper_positions(self.gripper_target_m), strict=True):
            joint = self.joints[name]
            joint.set_drive_target(float(value))
            stiffness, damping = self.arm.gripper_drive_stiffness, self.arm.gripper_drive_damping
            joint.set_drive_properties(stiffness, damping, self.gripper_force_n / 2.0, "force")

    def _apply_targets(self, dt: float) -> None:
        if self.velocity_target is not None and dt > 0:
            self.target = np.clip(self.target + self.velocity_target * dt, self.lower, self.upper)
        elif dt > 0 and self.feed_forward_left_s > 0:
            step = min(dt, self.feed_forward_left_s)
            self.target = np.clip(self.target + self.feed_forward * step, self.lower, self.upper)
            self.feed_forward_left_s -= step
            if self.feed_forward_left_s <= 0:
                self.feed_forward = np.zeros_like(self.feed_forward)
        velocity = self.velocity_target if self.velocity_target is not None else self.feed_forward
        for k, name in enumerate(self.arm.joint_names):
            joint = self.joints[name]
            joint.set_drive_target(float(self.target[k]))
            joint.set_drive_velocity_target(float(velocity[k]))

    def before_step(self, dt: float) -> None:
        """Advance a velocity command, or a position target along its feed-forward, by one physics step."""
        if self.velocity_target is not None or self.feed_forward_left_s > 0:
            self._apply_targets(dt)

    def joint_state(self, header: Header) -> JointState:
        qpos = np.asarray(self.articulation.get_qpos(), dtype=float)
        qvel = np.asarray(self.articulation.get_qvel(), dtype=float)
        # The torque each drive exerts: stiffness and damping on the tracking error, within its limit.
        torque = []
        for k, name in enumerate(self.arm.joint_names):
            i = self.index[k]
            err = self.target[k] - qpos[i]
            tau = self.arm.drive_stiffness[k] * err - self.arm.drive_damping[k] * qvel[i]
            torque.append(float(np.clip(tau, -self.arm.drive_force_limit[k], self.arm.drive_force_limit[k])))
        return JointState(
            header=header,
            arm=self.side,
            names=list(self.arm.joint_names),
            position_rad=[float(v) for v in qpos[self.index]],
            velocity_rad_s=[float(v) for v in qvel[self.index]],
            effort_nm=torque,
        )

    def gripper_state(self, header: Header) -> GripperState:
        qpos = np.asarray(self.articulation.get_qpos(), dtype=float)
        width = self.arm.gripper_width(qpos[self.gripper_index])
        blocked = width > self.gripper_target_m + 0.003  # closing, but an object holds the fingers apart
        return GripperState(
            header=header,
            arm=self.side,
            width_m=float(width),
            force_n=self.gripper_force_n if blocked else 0.0,
            holding=bool(blocked),
        )
