"""The cell's layout: the workbench, its areas, the buffers and the reset button, in the world frame.

One place for the geometry that the twin builds and that the intent, task and safety services reason
with. World frame: right-handed, z up, metres, origin on the floor under the bench centre. The worker
stands on the -y side facing +y; the robot stands on the +y side facing -y, so the robot's left arm is
on the +x side.

HIP (§IV, Fig. 4) divides the bench into collaborative areas A, B, C and the worker's areas D, E; B is
split into BL and BR so that each robot arm has two areas of its own: the left arm A and BL, the right
arm BR and C. The paper gives no dimensions; the figures below are a bench of ordinary size with each
area within reach of its arm.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

Vec3 = tuple[float, float, float]

INTENT_AREAS = ("A", "B", "C", "D", "E")
ROBOT_FACING_YAW_RAD = -np.pi / 2
"""Every robot is turned by this about z so that its front (+x) faces the worker (-y)."""
COLLABORATIVE = frozenset({"A", "B", "C"})


@dataclass(frozen=True)
class Area:
    """A rectangle of the bench top: ``x_m`` and ``y_m`` are (min, max)."""

    name: str
    x_m: tuple[float, float]
    y_m: tuple[float, float]

    def contains_xy(self, x: float, y: float) -> bool:
        return self.x_m[0] <= x <= self.x_m[1] and self.y_m[0] <= y <= self.y_m[1]

    @property
    def centre_xy(self) -> tuple[float, float]:
        return (sum(self.x_m) / 2, sum(self.y_m) / 2)

    def distance_xy(self, x: float, y: float) -> float:
        dx = max(self.x_m[0] - x, 0.0, x - self.x_m[1])
        dy = max(self.y_m[0] - y, 0.0, y - self.y_m[1])
        return float(np.hypot(dx, dy))


@dataclass(frozen=True)
class Layout:
    """A cell's fixed geometry. ``areas`` are the task's (A, BL, BR, C, D, E); B is BL and BR together."""

    name: str
    bench_size_m: Vec3
    """Length (x), depth (y) and height (z) of the workbench; its top is at z = bench_size_m[2]."""
    bench_centre_xy_m: tuple[float, float]
    areas: tuple[Area, ...]
    robot_buffers: dict[str, tuple[Vec3, ...]]
    """Per robot arm ("left", "right"), the places of its buffer, on the bench top."""
    worker_buffer: Vec3
    reset_button: Vec3
    arm_areas: dict[str, tuple[str, ...]]
    """Which task areas each robot arm picks from."""
    robot_base: dict[str, Vec3] = field(default_factory=dict)
    """Per robot uid, where its base frame stands (it faces -y)."""
    worker_stand_xy_m: tuple[float, float] = (0.0, -0.75)
    """Where the worker's feet are; the worker faces +y."""

    @property
    def table_height_m(self) -> float:
        return self.bench_size_m[2]

    def robot_base_pose(self, robot_uid: str, base_height_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(rotation 3x3, position (3,)) of a robot's root link in the world: on ``robot_base``'s surface
        (default: the floor behind the bench), raised by the robot's own ``base_height_m``, turned by
        ``ROBOT_FACING_YAW_RAD`` so that its front (its x axis) faces the worker (-y). The twin places the
        robot there; the planner and safety compute its links from there."""
        mount = self.robot_base.get(robot_uid, (0.0, self.bench_size_m[1] / 2 + 0.3, 0.0))
        c, s = np.cos(ROBOT_FACING_YAW_RAD), np.sin(ROBOT_FACING_YAW_RAD)
        rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return rotation, np.array([mount[0], mount[1], mount[2] + base_height_m], dtype=float)

    def area(self, name: str) -> Area:
        for a in self.areas:
            if a.name == name:
                return a
        raise KeyError(f"layout {self.name!r} has no area {name!r} (areas: {[a.name for a in self.areas]})")

    def task_area_of(self, xyz: Vec3 | np.ndarray) -> str:
        """The task area (A, BL, BR, C, D, E) under a point: the one containing it, else the nearest."""
        x, y = float(xyz[0]), float(xyz[1])
        for a in self.areas:
            if a.contains_xy(x, y):
                return a.name
        return min(self.areas, key=lambda a: a.distance_xy(x, y)).name

    def intent_area_of(self, xyz: Vec3 | np.ndarray) -> str:
        """The intent model's class (A, B, C, D, E) of a point: BL and BR are both B."""
        name = self.task_area_of(xyz)
        return "B" if name in ("BL", "BR") else name

    def collaborative_areas(self) -> tuple[Area, ...]:
        return tuple(a for a in self.areas if self.intent_name(a.name) in COLLABORATIVE)

    @staticmethod
    def intent_name(task_area: str) -> str:
        return "B" if task_area in ("BL", "BR") else task_area

    def random_points(self, areas: tuple[str, ...], n: int, rng: np.random.Generator, *, margin_m: float = 0.04,
                      min_spacing_m: float = 0.09, object_radius_m: float = 0.035) -> list[Vec3]:
        """``n`` points resting on the bench top in the named areas, ``min_spacing_m`` apart."""
        chosen: list[Vec3] = []
        tries = 0
        while len(chosen) < n:
            tries += 1
            if tries > 10_000:
                raise ValueError(f"cannot place {n} objects {min_spacing_m} m apart in {areas}")
            a = self.area(areas[int(rng.integers(len(areas)))])
            x = rng.uniform(a.x_m[0] + margin_m, a.x_m[1] - margin_m)
            y = rng.uniform(a.y_m[0] + margin_m, a.y_m[1] - margin_m)
            if all(np.hypot(x - c[0], y - c[1]) >= min_spacing_m for c in chosen):
                chosen.append((float(x), float(y), self.table_height_m + object_radius_m))
        return chosen


def _row(x0: float, y: float, z: float, n: int, step: float) -> tuple[Vec3, ...]:
    return tuple((x0 + i * step, y, z) for i in range(n))


_H = 0.75  # bench height, m
PICKING_V1 = Layout(
    name="picking-v1",
    bench_size_m=(1.20, 0.70, _H),
    bench_centre_xy_m=(0.0, 0.0),
    areas=(
        # Collaborative strip across the middle of the bench, from the robot's left (+x) to its right;
        # its near half is within the worker's reach, all of it within each arm's.
        Area("A", (0.25, 0.50), (-0.12, 0.12)),
        Area("BL", (0.0, 0.25), (-0.12, 0.12)),
        Area("BR", (-0.25, 0.0), (-0.12, 0.12)),
        Area("C", (-0.50, -0.25), (-0.12, 0.12)),
        # The worker's own strip along the near edge.
        Area("D", (0.0, 0.55), (-0.35, -0.12)),
        Area("E", (-0.55, 0.0), (-0.35, -0.12)),
    ),
    robot_buffers={
        "left": _row(0.30, 0.24, _H, 3, 0.085),
        "right": _row(-0.30, 0.24, _H, 3, -0.085),
    },
    worker_buffer=(0.15, -0.27, _H),
    reset_button=(-0.40, -0.25, _H),
    arm_areas={"left": ("A", "BL"), "right": ("BR", "C")},
    robot_base={"baxter": (0.0, 0.70, 0.0), "yumi": (0.0, 0.33, _H)},
    worker_stand_xy_m=(0.0, -0.52),
)

LAYOUTS: dict[str, Layout] = {PICKING_V1.name: PICKING_V1}


def layout(name: str) -> Layout:
    """A registered layout by name."""
    try:
        return LAYOUTS[name]
    except KeyError:
        raise KeyError(f"no layout {name!r} (layouts: {', '.join(sorted(LAYOUTS))})") from None
