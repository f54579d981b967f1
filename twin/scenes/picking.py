"""``picking-v1``: the HIP collaborative picking cell (HIP §IV, Fig. 4).

A workbench divided into areas A, BL, BR, C (collaborative) and D, E (the worker's); 10 apples placed at
random in the collaborative areas; a buffer of 3 places per robot arm and one for the worker; a reset
button. Geometry comes from ``common.layout.PICKING_V1``.
"""

from __future__ import annotations

import numpy as np
import sapien

from common.layout import PICKING_V1, ROBOT_FACING_YAW_RAD, Layout
from twin.scenes import Cell, TaskObject, register_scene
from twin.scenes.build import add_bench, add_box, add_sphere, new_scene

APPLE_ROLLING_DAMPING = 2.0
"""Angular damping of an apple, 1/s (a quarter of it linear)."""
APPLE_RADIUS_M = 0.02  # a small apple, 4 cm across: Baxter's and YuMi's grippers open 4.8-5.8 cm
APPLE_MASS_KG = 0.15
N_APPLES = 10
_APPLE_COLOURS = ((0.78, 0.1, 0.08, 1.0), (0.55, 0.75, 0.15, 1.0), (0.85, 0.35, 0.1, 1.0))


def place_robot(scene: sapien.Scene, layout: Layout, robot_uid: str, *, render: bool):
    """Load a robot at its place in the layout, facing the worker (-y).

    ``layout.robot_base`` gives the surface the robot stands on (the floor for Baxter's pedestal, the
    bench top for YuMi); the robot's own base height above that surface comes from its spec.
    """
    from twin.robots import robot_spec

    spec = robot_spec(robot_uid)
    _, position = layout.robot_base_pose(robot_uid, spec.base_position_m[2])
    yaw = ROBOT_FACING_YAW_RAD  # the robot's x axis (its front) along -y
    articulation = spec.load(scene, render=render, pose=sapien.Pose(position, [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]))
    return spec, articulation


def add_apples(scene: sapien.Scene, layout: Layout, rng: np.random.Generator, n: int, *, render: bool) -> dict[int, TaskObject]:
    areas = tuple(a.name for a in layout.collaborative_areas())
    points = layout.random_points(areas, n, rng, object_radius_m=APPLE_RADIUS_M)
    objects = {}
    for i, p in enumerate(points, start=1):
        colour = _APPLE_COLOURS[int(rng.integers(len(_APPLE_COLOURS)))]
        entity = add_sphere(scene, f"apple_{i}", APPLE_RADIUS_M, p, color=colour, render=render, mass_kg=APPLE_MASS_KG)
        # An apple is no billiard ball: rolling, it soon stops (its shape and stalk, which a sphere lacks).
        body = entity.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
        body.set_angular_damping(APPLE_ROLLING_DAMPING)
        body.set_linear_damping(APPLE_ROLLING_DAMPING / 4)
        objects[i] = TaskObject(object_id=i, class_name="apple", entity=entity, radius_m=APPLE_RADIUS_M)
    return objects


WORKER_TRAY_HALF_M = 0.08
"""Half the inner side of the worker's tray (a square box around ``layout.worker_buffer``), m."""
WORKER_TRAY_WALL_M = 0.05
"""Height of the tray's walls, m."""


def worker_tray_slots(layout: Layout, radius_m: float = APPLE_RADIUS_M) -> list[np.ndarray]:
    """Where apples lie in the worker's tray, in the order it fills: a 3 x 3 layer on its floor, then 4 on
    top in the hollows between them (centres, m, world)."""
    x, y, _ = layout.worker_buffer
    h = layout.table_height_m
    step = 2 * radius_m + 0.002
    slots = [np.array([x + i * step, y + j * step, h + radius_m]) for j in (-1, 0, 1) for i in (-1, 0, 1)]
    lift = float(np.sqrt((2 * radius_m) ** 2 - (step * np.sqrt(2) / 2) ** 2))
    slots += [np.array([x + i * step / 2, y + j * step / 2, h + radius_m + lift]) for j in (-1, 1) for i in (-1, 1)]
    return slots


def add_buffers_and_button(scene: sapien.Scene, layout: Layout, *, render: bool) -> dict[str, sapien.Entity]:
    h = layout.table_height_m
    fixtures = {}
    places = [(f"buffer_{arm}_{i}", p) for arm, ps in layout.robot_buffers.items() for i, p in enumerate(ps)]
    for name, (x, y, _) in places:
        # A shallow ring of four walls keeps an apple where it is dropped.
        for k, (dx, dy, hx, hy) in enumerate(((0.04, 0, 0.004, 0.04), (-0.04, 0, 0.004, 0.04),
                                              (0, 0.04, 0.04, 0.004), (0, -0.04, 0.04, 0.004))):  # fmt: skip
            fixtures[f"{name}_wall_{k}"] = add_box(
                scene, f"{name}_wall_{k}", (hx, hy, 0.012), sapien.Pose([x + dx, y + dy, h + 0.012]),
                color=(0.25, 0.25, 0.3, 1.0), render=render,
            )  # fmt: skip
    # The worker's tray: a square box that holds a run's apples (``worker_tray_slots``).
    x, y, _ = layout.worker_buffer
    half, t, wall = WORKER_TRAY_HALF_M, 0.004, WORKER_TRAY_WALL_M
    for k, (dx, dy, hx, hy) in enumerate(((half + t, 0, t, half + 2 * t), (-half - t, 0, t, half + 2 * t),
                                          (0, half + t, half, t), (0, -half - t, half, t))):  # fmt: skip
        fixtures[f"buffer_worker_wall_{k}"] = add_box(
            scene, f"buffer_worker_wall_{k}", (hx, hy, wall / 2), sapien.Pose([x + dx, y + dy, h + wall / 2]),
            color=(0.35, 0.3, 0.25, 1.0), render=render,
        )  # fmt: skip
    bx, by, _ = layout.reset_button
    fixtures["reset_button"] = add_box(
        scene, "reset_button", (0.03, 0.03, 0.015), sapien.Pose([bx, by, h + 0.015]),
        color=(0.9, 0.1, 0.1, 1.0), render=render,
    )  # fmt: skip
    return fixtures


@register_scene("picking-v1")
def build_picking(*, robot: str, render: bool, seed: int, n_apples: int = N_APPLES) -> Cell:
    layout = PICKING_V1
    rng = np.random.default_rng(seed)
    scene = new_scene(render=render)
    fixtures = add_bench(scene, layout, render=render)
    fixtures.update(add_buffers_and_button(scene, layout, render=render))
    spec, articulation = place_robot(scene, layout, robot, render=render)
    objects = add_apples(scene, layout, rng, n_apples, render=render)
    return Cell("picking-v1", scene, layout, spec, articulation, objects, fixtures, render, seed)
