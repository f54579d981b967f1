"""The YuMi's home (``twin.robots.yumi``) in the picking-v1 cell: both arms parked behind the collaborative
strip, out of the worker's way, and a pick in each arm's areas planned from there as the task asks for it
(to a point above the apple, then straight down)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import proto
from common.layout import PICKING_V1
from proto import Header, IkMode, PlanKind, PlanRequest
from proto.planning import DOWN_XYZW
from services.planner.collision import CollisionScene, Obstacle
from services.planner.config import Config
from services.planner.core import Planner
from services.task.core import CycleConfig

ARMS = ("left", "right")
TABLE_Z = PICKING_V1.table_height_m
APPLE_CENTRE_Z = TABLE_Z + 0.035
APPROACH_M = CycleConfig().approach_height_m
#: The joints the left arm's home negates from the right's (URDF chain order j1, j2, j7, j3, j4, j5, j6).
MIRRORED = np.array([-1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0])


@pytest.fixture(scope="module")
def planner() -> Planner:
    return Planner(Config(robot="yumi"))


def _other(arm: str) -> str:
    return "right" if arm == "left" else "left"


def _strip() -> Obstacle:
    """The collaborative areas up to 0.30 m above the bench, where the worker's hands go."""
    areas = [PICKING_V1.area(name) for arms in PICKING_V1.arm_areas.values() for name in arms]
    x0, x1 = min(a.x_m[0] for a in areas), max(a.x_m[1] for a in areas)
    y0, y1 = min(a.y_m[0] for a in areas), max(a.y_m[1] for a in areas)
    shape = proto.Shape(name="strip", group="bench", kind=proto.ShapeKind.BOX,
                        size_m=((x1 - x0) / 2, (y1 - y0) / 2, 0.15),
                        pose=proto.Pose(position_m=((x0 + x1) / 2, (y0 + y1) / 2, TABLE_Z + 0.15)))  # fmt: skip
    return Obstacle.from_shape(shape)


def test_the_arms_are_mirror_images_at_home(planner):
    assert np.allclose(planner.kin.arm("left").home_rad, MIRRORED * planner.kin.arm("right").home_rad)


@pytest.mark.parametrize("arm", ARMS)
def test_home_parks_the_gripper_behind_the_strip_pointing_down_and_away_from_the_limits(planner, arm):
    a = planner.kin.arm(arm)
    tcp = a.fk(a.home_rad, world=True)
    x, y, z = tcp.position_m
    assert y >= 0.20  # the strip ends at y = 0.12
    outward = 1.0 if arm == "left" else -1.0  # the left arm is on the world's +x side
    assert 0.2 <= outward * x <= 0.35
    assert 0.2 <= z - TABLE_Z <= 0.4
    assert tcp.rotation[2, 2] < -math.cos(math.radians(3))
    span = a.upper_rad - a.lower_rad
    assert np.all(np.minimum(a.home_rad - a.lower_rad, a.upper_rad - a.home_rad) >= 0.10 * span)


@pytest.mark.parametrize("arm", ARMS)
def test_at_home_both_arms_keep_clear_of_the_strip_the_bench_and_each_other(planner, arm):
    other = planner.kin.arm(_other(arm)).home_rad
    home = planner.kin.arm(arm).home_rad
    scene = CollisionScene(planner.geometry, arm, other, [planner.bench])
    assert scene.valid(home), scene.collisions(home)
    strip = CollisionScene(planner.geometry, arm, other, [_strip()], margin_m=0.05)
    assert strip.valid(home), strip.collisions(home)


@pytest.mark.parametrize("arm", ARMS)
def test_from_home_the_task_reaches_above_apples_in_the_arms_areas_and_descends_to_them(planner, arm):
    home = planner.kin.arm(arm).home_rad.tolist()
    other = planner.kin.arm(_other(arm)).home_rad.tolist()
    for name in PICKING_V1.arm_areas[arm]:
        area = PICKING_V1.area(name)
        for fx in (0.1, 0.5, 0.9):
            for fy in (0.15, 0.85):
                x = area.x_m[0] + fx * (area.x_m[1] - area.x_m[0])
                y = area.y_m[0] + fy * (area.y_m[1] - area.y_m[0])
                above = proto.Pose(position_m=(x, y, APPLE_CENTRE_Z + APPROACH_M), orientation_xyzw=DOWN_XYZW)
                to_above = planner.plan(PlanRequest(header=Header(), arm=arm, kind=PlanKind.POSE, target=above,
                                                    mode=IkMode.POSITION_APPROACH, start_rad=home,
                                                    other_arm_rad=other))  # fmt: skip
                assert to_above.success, (name, x, y, to_above.reason)
                down = planner.plan(PlanRequest(header=Header(), arm=arm, kind=PlanKind.LINE,
                                                line_offset_m=(0.0, 0.0, -APPROACH_M), start_rad=to_above.goal_rad,
                                                other_arm_rad=other))  # fmt: skip
                assert down.success, (name, x, y, down.reason)
