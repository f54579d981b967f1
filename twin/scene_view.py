"""The twin's bodies as ``proto.SceneState`` shapes, so that a viewer can draw the cell from the bus.

Consumes a built ``Cell`` and the worker's capsules; produces the fixtures once (``static``) and the
moving bodies (objects, the worker's capsules, the robot's links as segments from joint to joint).
"""

from __future__ import annotations

import numpy as np
import sapien

from proto import Header, Pose, SceneState, Shape, ShapeKind
from twin.scenes import Cell
from twin.worker import Capsule
from twin.worker_body import _capsule_pose

_COLOURS = {"bench": (184, 148, 107, 255), "fixture": (80, 80, 90, 255), "button": (230, 30, 30, 255),
            "apple": (200, 30, 20, 255), "object": (60, 50, 40, 255), "worker": (220, 173, 140, 255),
            "robot": (190, 40, 40, 255)}  # fmt: skip


def _pose(p: sapien.Pose) -> Pose:
    w, x, y, z = (float(v) for v in p.q)
    return Pose(position_m=tuple(float(v) for v in p.p), orientation_xyzw=(x, y, z, w))


def static_shapes(cell: Cell, header: Header) -> SceneState:
    shapes = []
    for name, entity in cell.fixtures.items():
        body = entity.find_component_by_type(sapien.physx.PhysxRigidStaticComponent)
        if body is None:
            continue
        colour = _COLOURS["button"] if "button" in name else _COLOURS["bench" if name.startswith("bench") else "fixture"]
        for k, shape in enumerate(body.collision_shapes):
            if isinstance(shape, sapien.physx.PhysxCollisionShapeBox):
                shapes.append(Shape(
                    name=f"{name}/{k}", group="bench", kind=ShapeKind.BOX,
                    size_m=tuple(float(v) for v in shape.half_size), pose=_pose(entity.pose * shape.local_pose),
                    color_rgba=colour,
                ))  # fmt: skip
    for area in cell.layout.areas:
        (x0, x1), (y0, y1) = area.x_m, area.y_m
        shapes.append(Shape(
            name=f"area_{area.name}", group="areas", kind=ShapeKind.BOX,
            size_m=((x1 - x0) / 2, (y1 - y0) / 2, 0.0005),
            pose=Pose(position_m=((x0 + x1) / 2, (y0 + y1) / 2, cell.layout.table_height_m + 0.001)),
            color_rgba=(120, 170, 220, 90),
        ))  # fmt: skip
    return SceneState(header=header, static=True, shapes=shapes)


class RobotSegments:
    """The robot drawn as segments, from each joint's parent link origin to its child's, its joints read
    once: ``moving_shapes`` of Baxter's cell took 3.2 ms when it read them through the physics' bindings
    at every call, 1.4 ms so."""

    def __init__(self, articulation: sapien.physx.PhysxArticulation):
        self.links = list(articulation.get_links())
        index = {link.entity.name: i for i, link in enumerate(self.links)}
        joints = [j for j in articulation.get_joints() if j.parent_link is not None]
        self.names = [j.child_link.entity.name for j in joints]
        self.parent = np.array([index[j.parent_link.entity.name] for j in joints], int)
        self.child = np.array([index[name] for name in self.names], int)

    def now(self) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """(child link name, start, end) of each segment longer than 1 mm, m, world."""
        origins = np.array([link.entity_pose.p for link in self.links], float)
        a, b = origins[self.parent], origins[self.child]
        long = np.linalg.norm(b - a, axis=1) >= 1e-3
        return [(self.names[k], a[k], b[k]) for k in np.flatnonzero(long)]

    def points(self, spacing_m: float) -> np.ndarray:
        """(M, 3) points along the segments now, both ends included, at most ``spacing_m`` apart, m, world."""
        out = [np.zeros((0, 3))]
        for _, a, b in self.now():
            n = 1 + int(np.ceil(np.linalg.norm(b - a) / spacing_m))
            out.append(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))
        return np.concatenate(out)


def moving_shapes(cell: Cell, capsules: list[Capsule] | None, header: Header,
                  robot: RobotSegments | None = None) -> SceneState:
    """``robot``: the cell's ``RobotSegments`` (made here if not given)."""
    shapes = []
    for oid, obj in cell.objects.items():
        colour = _COLOURS["apple"] if obj.class_name == "apple" else _COLOURS["object"]
        shapes.append(Shape(
            name=f"{obj.class_name}_{oid}", group="objects", kind=ShapeKind.SPHERE,
            size_m=(obj.radius_m, 0.0, 0.0), pose=_pose(obj.entity.pose), color_rgba=colour,
        ))  # fmt: skip
    for c in capsules or ():
        pose, half = _capsule_pose(c.a, c.b)
        shapes.append(Shape(
            name=c.link, group="worker", kind=ShapeKind.CAPSULE, size_m=(c.radius_m, half, 0.0),
            pose=_pose(pose), color_rgba=_COLOURS["worker"],
        ))  # fmt: skip
    for name, a, b in (robot or RobotSegments(cell.articulation)).now():
        shapes.append(Shape(
            name=name, group="robot", kind=ShapeKind.SEGMENT, size_m=(0.03, 0.0, 0.0),
            pose=Pose(position_m=tuple(a.tolist())), end_m=tuple(b.tolist()), color_rgba=_COLOURS["robot"],
        ))  # fmt: skip
    return SceneState(header=header, static=False, shapes=shapes)
