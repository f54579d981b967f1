"""The simulated worker's body in SAPIEN: one kinematic capsule per body link, moved every step.

Consumes the ``Capsule`` list of ``twin.worker.WorkerState``; produces SAPIEN entities named
``worker/<link>`` that collide with the robot, and with nothing else, so that a worker-robot contact shows
up in the scene's contacts like any other while the worker's scripted grasps never push an apple.
"""

from __future__ import annotations

import numpy as np
import sapien

from twin.robots.spec import ROBOT_GROUP, WORKER_GROUP
from twin.worker import Capsule
from twin.worker.motion import cross3

PREFIX = "worker/"
_SKIN = (0.86, 0.68, 0.55, 1.0)


def _capsule_pose(a: np.ndarray, b: np.ndarray) -> tuple[sapien.Pose, float]:
    """SAPIEN capsules lie along their x axis: the pose at the segment's middle, and its half length."""
    d = np.asarray(b, float) - np.asarray(a, float)
    length = float(np.linalg.norm(d))
    centre = (np.asarray(a, float) + np.asarray(b, float)) / 2
    if length < 1e-9:
        return sapien.Pose(centre), 0.0
    x = d / length
    helper = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    y = cross3(helper, x)
    y /= np.linalg.norm(y)
    z = cross3(x, y)
    m = np.eye(4)
    m[:3, :3] = np.column_stack([x, y, z])
    m[:3, 3] = centre
    return sapien.Pose(m), length / 2


class WorkerBody:
    """Kinematic capsules standing in for the worker's links."""

    def __init__(self, scene: sapien.Scene, capsules: list[Capsule], *, render: bool):
        self.entities: dict[str, sapien.Entity] = {}
        self._bodies: dict[str, sapien.physx.PhysxRigidDynamicComponent] = {}
        for c in capsules:
            pose, half = _capsule_pose(c.a, c.b)
            builder = scene.create_actor_builder()
            builder.add_capsule_collision(radius=c.radius_m, half_length=max(half, 1e-4))
            if render:
                builder.add_capsule_visual(radius=c.radius_m, half_length=max(half, 1e-4), material=_SKIN)
            entity = builder.build_kinematic(name=PREFIX + c.link)
            entity.set_pose(pose)
            for shape in entity.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent).collision_shapes:
                shape.set_collision_groups([WORKER_GROUP, ROBOT_GROUP, 0, 0])  # it touches the robot only
            self.entities[c.link] = entity
            self._bodies[c.link] = entity.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)

    def move(self, capsules: list[Capsule]) -> None:
        """Set each capsule's kinematic target: the physics moves it there over the next step."""
        for c in capsules:
            body = self._bodies.get(c.link)
            if body is not None:
                pose, _ = _capsule_pose(c.a, c.b)
                body.set_kinematic_target(pose)

    def place(self, capsules: list[Capsule]) -> None:
        """Put each capsule at its pose now, without physics (for a scene that is only rendered); the
        capsules keep the lengths they were built with."""
        for c in capsules:
            entity = self.entities.get(c.link)
            if entity is not None:
                entity.set_pose(_capsule_pose(c.a, c.b)[0])

    @staticmethod
    def link_of(entity_name: str) -> str | None:
        """The worker link of an entity name, or None when it is not part of the worker."""
        return entity_name[len(PREFIX):] if entity_name.startswith(PREFIX) else None
