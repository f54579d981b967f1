"""Collision checking for one arm's motion: the robot's collision geometry, the cell's obstacles and the other
arm in; whether a configuration (rad) or a straight joint-space motion is free, and why not, out.

Geometry: the collision elements of the collision-only URDF, loaded by pinocchio; meshes are replaced by
their convex hulls (built once), primitives stay as they are. Queries are coal's, run by pinocchio's
broad-phase manager (a dynamic AABB tree, so that only overlapping boxes reach the narrow phase), with a
security margin: a configuration is "in collision" when two checked bodies are closer than the margin.

Which pairs of the robot's own links are checked: every pair except those of one rigid body or of two
links joined by a joint (adjacent), and except those the robot's SRDF disables when it has one (Baxter:
``baxter_manipulation.srdf`` of example-robot-data, Rethink's MoveIt configuration). A robot without an
SRDF (YuMi) gets them the way MoveIt's setup assistant derives them: ``SAMPLES`` random configurations of
both arms, and a pair that is in collision in almost all of them ("always"), in none ("never") or at the
home configuration ("default") is disabled; two links of one arm with a single link between them are
not checked either (YuMi's URDF is made of capsules that overlap at ordinary elbow and wrist angles,
where the real arm's links clear each other; its joint limits keep such links apart). The result is
cached beside the prepared URDFs (``twin.robots.cache_dir()``), keyed by the URDF's content.

Obstacles are world-frame boxes, spheres and capsules (``Obstacle``, or ``proto.Shape``); the bench of
the layout is one (a solid block from the floor to its top). The other arm is held at a configuration,
or swept along a path: a copy of its links at each configuration of the path, densified to
``sweep_resolution_rad``, so that the planned arm avoids every place the other arm will pass.

A path checked against obstacles only (the task's watch of a running motion) is first tested with
bounding capsules of the arm's links (``ArmBounds``, all configurations at once in numpy): the exact
test runs only at the configurations where a capsule comes near an obstacle.
"""

from __future__ import annotations

import collections
import hashlib
import json
import logging
import math
import os
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin

import proto
from common.geometry import closest_segment_points
from services.planner.kinematics import Pose, RobotKinematics
from twin.robots import ARM_SIDES, cache_dir

log = logging.getLogger("hrcell.planner")

SAMPLES = 10_000
"""Random configurations that decide the self-collision pairs of a robot without an SRDF."""
_ALWAYS_FRACTION = 0.98
_PAIRS_FORMAT = 2


@dataclass(frozen=True)
class Obstacle:
    """A fixed body of the cell in the world frame.

    ``kind`` and ``size_m`` follow ``proto.ShapeKind``: box half extents (x, y, z); sphere (radius, 0, 0);
    capsule along the pose's x axis (radius, half length, 0). ``clearance_m`` is kept from it beyond the
    scene's margin (a person is kept farther from than the bench), and relaxed with the margin.
    """

    name: str
    kind: proto.ShapeKind
    size_m: tuple[float, float, float]
    pose: Pose
    clearance_m: float = 0.0

    def __post_init__(self) -> None:
        kind = proto.ShapeKind(self.kind)
        size = tuple(float(v) for v in self.size_m)
        if len(size) != 3 or not all(math.isfinite(v) for v in size):
            raise ValueError(f"obstacle {self.name!r}: size_m must be 3 finite numbers, got {self.size_m}")
        need = {proto.ShapeKind.BOX: 3, proto.ShapeKind.SPHERE: 1, proto.ShapeKind.CAPSULE: 2}.get(kind)
        if need is None:
            raise ValueError(f"obstacle {self.name!r}: kind {kind.value!r} is not an obstacle (box, sphere, capsule)")
        if any(v <= 0 for v in size[:need]):
            raise ValueError(f"obstacle {self.name!r}: the first {need} of size_m must be > 0, got {size}")
        if not (np.all(np.isfinite(self.pose.position_m)) and np.all(np.isfinite(self.pose.rotation))):
            raise ValueError(f"obstacle {self.name!r}: its pose is not finite")
        if not (math.isfinite(self.clearance_m) and self.clearance_m >= 0):
            raise ValueError(f"obstacle {self.name!r}: clearance_m must be >= 0, got {self.clearance_m}")

    @staticmethod
    def from_shape(shape: proto.Shape, clearance_m: float = 0.0) -> Obstacle:
        """An obstacle from a scene shape (a ``ValueError`` for a segment, or bad sizes)."""
        return Obstacle(shape.name, proto.ShapeKind(shape.kind), tuple(shape.size_m),
                        Pose.from_xyzw(shape.pose.position_m, shape.pose.orientation_xyzw), clearance_m)  # fmt: skip

    def geometry(self) -> coal.CollisionGeometry:
        kind = proto.ShapeKind(self.kind)
        if kind is proto.ShapeKind.BOX:
            return coal.Box(*(2.0 * np.asarray(self.size_m)))
        if kind is proto.ShapeKind.SPHERE:
            return coal.Sphere(self.size_m[0])
        return coal.Capsule(self.size_m[0], 2.0 * self.size_m[1])

    def placement(self) -> pin.SE3:
        """The geometry's frame in the world (coal's capsule lies along z; ours along the pose's x)."""
        m = self.pose.se3()
        if proto.ShapeKind(self.kind) is proto.ShapeKind.CAPSULE:
            m = m * pin.SE3(pin.utils.rpyToMatrix(0.0, math.pi / 2, 0.0), np.zeros(3))
        return m


def bench_obstacle(kin: RobotKinematics) -> Obstacle:
    """The layout's workbench as a solid block from the floor to its top."""
    lx, ly, h = kin.layout.bench_size_m
    cx, cy = kin.layout.bench_centre_xy_m
    return Obstacle("bench", proto.ShapeKind.BOX, (lx / 2, ly / 2, h / 2), Pose(np.array([cx, cy, h / 2]), np.eye(3)))


# --------------------------------------------------------------------------------------------------
# The robot's geometry and its self-collision pairs


class RobotGeometry:
    """The whole robot's collision geometry in pinocchio (convex hulls of meshes) and the link pairs checked.

    ``q_full`` builds a configuration of the whole model from the two arms' joint values (grippers
    open, other joints at their home).
    """

    def __init__(self, kin: RobotKinematics, *, samples: int = SAMPLES, use_cache: bool = True):
        self.kin = kin
        self.model = kin.model
        urdf = str(kin.urdf_path)
        self.geom = pin.buildGeomFromUrdf(self.model, urdf, pin.GeometryType.COLLISION)
        for obj in self.geom.geometryObjects:
            g = obj.geometry
            if isinstance(g, coal.BVHModelBase):
                g.buildConvexHull(True, "Qt")
                obj.geometry = g.convex
        spec = kin.spec
        self.arm_q_index = {
            side: np.array([self.model.idx_qs[self.model.getJointId(n)] for n in spec.arms[side].joint_names])
            for side in ARM_SIDES
        }
        self.q_template = pin.neutral(self.model)
        for name, value in spec.home_positions().items():
            if self.model.existJointName(name):
                self.q_template[self.model.idx_qs[self.model.getJointId(name)]] = value
        self.link_of = [self.model.frames[o.parentFrame].name for o in self.geom.geometryObjects]
        self._joint_of = [o.parentJoint for o in self.geom.geometryObjects]
        self._srdf_path = self._srdf()
        self.arm_objects = {side: self._objects_moved_by(side) for side in ARM_SIDES}
        self.disabled, self.pairs_source = self._disabled_links(samples, use_cache)
        n = len(self.link_of)
        self.pair_checked = np.array([[self._checked(a, b) for b in range(n)] for a in range(n)], dtype=bool)
        """``pair_checked[a, b]``: whether the robot's objects ``a`` and ``b`` form a pair worth checking."""

    # --- which objects move with an arm
    def _objects_moved_by(self, side: str) -> list[int]:
        arm = self.kin.spec.arms[side]
        first = self.model.getJointId(arm.joint_names[0])
        out = []
        for i, obj in enumerate(self.geom.geometryObjects):
            j = obj.parentJoint
            while j not in (0, first):
                j = self.model.parents[j]
            if j == first:
                out.append(i)
        return out

    def q_full(self, arms: dict[str, np.ndarray]) -> np.ndarray:
        q = self.q_template.copy()
        for side, values in arms.items():
            q[self.arm_q_index[side]] = values
        return q

    # --- pairs
    def _adjacent(self, a: int, b: int) -> bool:
        """One rigid body, or links joined by a joint; without an SRDF also two links of one arm with one
        link between them (see the module docstring)."""
        ja, jb = self._joint_of[a], self._joint_of[b]
        parents = self.model.parents
        if ja == jb or parents[ja] == jb or parents[jb] == ja:
            return True
        if self._srdf_path is not None or 0 in (ja, jb):
            return False
        return parents[parents[ja]] == jb or parents[parents[jb]] == ja

    def _checked(self, a: int, b: int) -> bool:
        if a == b or self._adjacent(a, b):
            return False
        la, lb = self.link_of[a], self.link_of[b]
        return (min(la, lb), max(la, lb)) not in self.disabled

    def _srdf(self) -> Path | None:
        """The robot's SRDF: in the ``srdf`` folder beside the URDF's folder, as ROS description packages
        have it."""
        folder = Path(self.kin.spec.urdf_path).parent.parent / "srdf"
        found = sorted(folder.glob("*.srdf")) if folder.is_dir() else []
        return found[0] if found else None

    def _disabled_links(self, samples: int, use_cache: bool) -> tuple[set[tuple[str, str]], str]:
        srdf = self._srdf_path
        if srdf is not None:
            root = ET.parse(srdf).getroot()
            pairs = {tuple(sorted((e.get("link1", ""), e.get("link2", "")))) for e in root.iter("disable_collisions")}
            return {p for p in pairs if p[0] and p[1]}, f"srdf {srdf.name}"
        # The pairs depend on the URDF, the sampling and the home configuration (pairs touching at home
        # are disabled): a new home must not read the old home's pairs.
        home = ",".join(f"{v:.6f}" for side in sorted(self.kin.arms) for v in self.kin.arm(side).home_rad)
        key = hashlib.sha256(Path(self.kin.urdf_path).read_bytes() + f"{samples}:{_PAIRS_FORMAT}:{home}".encode()).hexdigest()[:16]
        path = cache_dir().parent / "planner" / f"{self.kin.spec.uid}-pairs-{key}.json"
        if use_cache and path.is_file():
            try:
                data = json.loads(path.read_text())
                return {tuple(p) for p in data["disabled"]}, f"sampled ({samples} configurations, cached)"
            except (OSError, ValueError, KeyError, TypeError):
                log.warning("unreadable collision pair cache %s: deriving the pairs again", path)
        disabled = self._sample_disabled(samples)
        if use_cache:
            _write_json(path, {"robot": self.kin.spec.uid, "samples": samples, "disabled": sorted(disabled)})
        return disabled, f"sampled ({samples} configurations)"

    def _sample_disabled(self, samples: int) -> set[tuple[str, str]]:
        """Link pairs always, never or at home in collision over random configurations of both arms."""
        gm = pin.GeometryModel()
        for obj in self.geom.geometryObjects:
            gm.addGeometryObject(obj)
        n = len(self.geom.geometryObjects)
        candidates = [(a, b) for a in range(n) for b in range(a + 1, n) if not self._adjacent(a, b)]
        for a, b in candidates:
            gm.addCollisionPair(pin.CollisionPair(a, b))
        gd = pin.GeometryData(gm)
        data = self.model.createData()
        rng = np.random.default_rng(0)
        counts = np.zeros(len(candidates), dtype=int)
        arms = {side: self.kin.arms[side] for side in ARM_SIDES}
        home = self.q_full({side: arm.home_rad for side, arm in arms.items()})
        pin.computeCollisions(self.model, data, gm, gd, home, False)
        at_home = np.array([r.isCollision() for r in gd.collisionResults])
        for _ in range(samples):
            q = self.q_full({side: arm.random_configuration(rng) for side, arm in arms.items()})
            pin.computeCollisions(self.model, data, gm, gd, q, False)
            counts += np.fromiter((r.isCollision() for r in gd.collisionResults), dtype=bool, count=len(candidates))
        link_counts: dict[tuple[str, str], list[int]] = {}
        for (a, b), c, home_hit in zip(candidates, counts, at_home, strict=True):
            la, lb = self.link_of[a], self.link_of[b]
            key = (min(la, lb), max(la, lb))
            entry = link_counts.setdefault(key, [0, 0])
            entry[0] = max(entry[0], int(c))
            entry[1] |= int(home_hit)
        return {
            k for k, (c, home_hit) in link_counts.items()
            if c == 0 or c >= _ALWAYS_FRACTION * samples or home_hit
        }  # fmt: skip


def _write_json(path: Path, obj: object) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".json")
        with os.fdopen(fd, "w") as f:
            json.dump(obj, f)
        os.replace(tmp, path)
    except OSError as exc:  # a cache is a convenience: the pairs are known anyway
        log.warning("cannot cache the collision pairs at %s: %s", path, exc)


# --------------------------------------------------------------------------------------------------
# A scene for one arm


def densify(path: np.ndarray, resolution_rad: float) -> np.ndarray:
    """A piecewise-linear joint path with extra points so that consecutive ones are at most
    ``resolution_rad`` apart (Euclidean joint distance); the original points are kept."""
    return densify_segments(path, resolution_rad)[0]


def densify_segments(path: np.ndarray, resolution_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """``densify``'s configurations, and for each the index of the segment of ``path`` it lies on (a
    point of the path belongs to the segment it ends, the first to the first)."""
    path = np.atleast_2d(np.asarray(path, dtype=float))
    step = np.diff(path, axis=0)
    n = np.maximum(1, np.ceil(np.linalg.norm(step, axis=1) / resolution_rad)).astype(int)
    segment = np.repeat(np.arange(len(n)), n)
    fraction = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n) + 1) / np.repeat(n, n)
    configurations = np.vstack([path[:1], path[segment] + fraction[:, None] * step[segment]])
    return configurations, np.concatenate([[0], segment]).astype(int)


class CollisionScene:
    """Validity of configurations of arm ``side``: the robot with the other arm held at ``other_q`` (or swept
    along ``other_path``), and ``obstacles``.

    Obstacles and the other arm must stay ``margin_m`` away (an obstacle with a clearance, that much
    more); the arm's own links and the robot's body ``self_margin_m``. Without ``robot_pairs`` only the
    obstacles are checked (not the robot against itself or the other arm). ``valid(q)`` takes the arm's 7
    joint values; ``checks`` counts the configurations checked.
    """

    def __init__(
        self,
        robot: RobotGeometry,
        side: str,
        other_q: np.ndarray,
        obstacles: Iterable[Obstacle] = (),
        *,
        other_path: np.ndarray | None = None,
        margin_m: float = 0.01,
        self_margin_m: float = 0.0,
        sweep_resolution_rad: float = 0.05,
        robot_pairs: bool = True,
    ):
        if side not in robot.arm_objects:
            raise ValueError(f"no arm {side!r}")
        for name, v in (("margin_m", margin_m), ("self_margin_m", self_margin_m)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be >= 0, got {v}")
        if not (math.isfinite(sweep_resolution_rad) and sweep_resolution_rad > 0):
            raise ValueError(f"sweep_resolution_rad must be > 0, got {sweep_resolution_rad}")
        self.robot = robot
        self.side = side
        self.other = next(s for s in ARM_SIDES if s != side)
        self.margin_m = margin_m
        self.model = robot.model
        self.data = self.model.createData()
        self.index = robot.arm_q_index[side]
        self.q = robot.q_full({self.other: np.asarray(other_q, dtype=float), side: robot.kin.arms[side].home_rad})
        self.checks = 0
        world_in_base = robot.kin.base_in_world.inverse()

        gm = pin.GeometryModel()
        for obj in robot.geom.geometryObjects:
            gm.addGeometryObject(obj)
        n_robot = len(robot.geom.geometryObjects)
        self.moving = moving = robot.arm_objects[side]
        other_arm = set(robot.arm_objects[self.other])
        swept = other_path is not None and len(other_path) > 0
        self.obstacles = list(obstacles)
        obstacle_idx = [
            gm.addGeometryObject(pin.GeometryObject(f"obstacle:{ob.name}", 0, 0, world_in_base * ob.placement(), ob.geometry()))
            for ob in self.obstacles
        ]  # fmt: skip
        # The pairs the narrow phase checks, and their margins: the arm against itself, the body and the
        # other arm (unless swept), and every obstacle.
        checked = robot.pair_checked
        moving_idx = np.array(moving)
        mask = np.zeros((gm.ngeoms, gm.ngeoms), dtype=bool)
        margins = np.full((gm.ngeoms, gm.ngeoms), self_margin_m)
        targets = np.ones(n_robot, dtype=bool)
        if swept:
            targets[list(other_arm)] = False  # the swept copies stand in for it
        robot_mask = np.zeros((n_robot, n_robot), dtype=bool)
        robot_mask[moving_idx] = checked[moving_idx] & targets
        robot_mask = np.triu(robot_mask | robot_mask.T, 1)
        mask[:n_robot, :n_robot] = robot_mask if robot_pairs else False
        other_idx = np.array(sorted(other_arm))
        margins[np.ix_(moving_idx, other_idx)] = margin_m
        margins[np.ix_(other_idx, moving_idx)] = margin_m
        if obstacle_idx:
            mask[np.ix_(moving_idx, np.array(obstacle_idx))] = True
            margins[:, n_robot:] = margin_m + np.array([ob.clearance_m for ob in self.obstacles])
        gm.setCollisionPairs(mask, True)
        self.geom = gm
        self.gdata = pin.GeometryData(gm)
        for pair, req in zip(gm.collisionPairs, self.gdata.collisionRequests, strict=True):
            req.security_margin = float(margins[pair.first, pair.second])
        self.manager = pin.BroadPhaseManager_DynamicAABBTreeCollisionManager(self.model, self.geom, self.gdata)
        self._cleared = any(ob.clearance_m > 0 for ob in self.obstacles)
        self._no_clearance: tuple[pin.GeometryData, object] | None = None
        self._sweep = _Sweep(self, np.asarray(other_path, dtype=float), sweep_resolution_rad) if swept else None
        # Configurations near which contact-free is enough (no margin): see ``relax_near``.
        self._relaxed: list[np.ndarray] = []
        self._relax_radius_rad = 0.0
        self._exact: tuple[pin.GeometryData, object] | None = None

    def _narrow_phase(self, margins: Iterable[float]) -> tuple[pin.GeometryData, object]:
        """Geometry data and a broad-phase manager whose pairs take these margins (one per pair)."""
        gdata = pin.GeometryData(self.geom)
        for req, m in zip(gdata.collisionRequests, margins, strict=True):
            req.security_margin = float(m)
        return gdata, pin.BroadPhaseManager_DynamicAABBTreeCollisionManager(self.model, self.geom, gdata)

    def _exact_check(self) -> tuple[pin.GeometryData, object]:
        """The narrow phase without margins (built when first needed)."""
        if self._exact is None:
            self._exact = self._narrow_phase([0.0] * len(self.geom.collisionPairs))
        return self._exact

    def _margins_only(self) -> tuple[pin.GeometryData, object]:
        """The narrow phase with the margins but without the obstacles' clearances (built when needed)."""
        if self._no_clearance is None:
            n_robot = len(self.robot.geom.geometryObjects)
            self._no_clearance = self._narrow_phase(
                req.security_margin - (self.obstacles[pair.second - n_robot].clearance_m if pair.second >= n_robot else 0.0)
                for pair, req in zip(self.geom.collisionPairs, self.gdata.collisionRequests, strict=True)
            )  # fmt: skip
        return self._no_clearance

    def valid_goal(self, q: np.ndarray) -> bool:
        """Whether ``q`` may end a motion: as ``valid``, but nearer an obstacle than its clearance (not
        than the margin) is allowed, as it is near the start: a motion may end next to a person, the
        clearance keeps its way clear of them."""
        if self.valid(q):
            return True
        if not self._cleared:
            return False
        self.checks += 1
        self.q[self.index] = q
        gdata, manager = self._margins_only()
        if pin.computeCollisions(self.model, self.data, manager, self.q, True):
            return False
        return self._sweep is None or not self._sweep.hit(gdata, self.margin_m)

    def relax_near(self, configurations: Iterable[np.ndarray], radius_rad: float) -> None:
        """Within ``radius_rad`` (joint-space distance) of these configurations, a configuration only has
        to be free of contact, not of the margins: a motion may leave (or reach) a place that is closer to
        something than the margin, as a grasp near the bench is, without a detour."""
        self._relaxed = [np.asarray(c, dtype=float) for c in configurations]
        self._relax_radius_rad = float(radius_rad)

    # --- queries
    def valid(self, q: np.ndarray, *, exact: bool = False) -> bool:
        """Whether the arm at ``q`` (7 joint values, rad) keeps the margins from everything checked (or,
        with ``exact`` or near a configuration given to ``relax_near``, touches nothing)."""
        self.checks += 1
        self.q[self.index] = q
        if not exact:
            if not pin.computeCollisions(self.model, self.data, self.manager, self.q, True):
                if self._sweep is None or not self._sweep.hit(self.gdata, self.margin_m):
                    return True
            if not any(float(np.linalg.norm(q - c)) <= self._relax_radius_rad for c in self._relaxed):
                return False
        gdata, manager = self._exact_check()
        if pin.computeCollisions(self.model, self.data, manager, self.q, True):
            return False
        return self._sweep is None or not self._sweep.hit(gdata, 0.0)

    def collisions(self, q: np.ndarray, *, exact: bool = False) -> list[tuple[str, str]]:
        """The pairs (robot link, robot link or ``obstacle:NAME``) closer than their margin at ``q`` (with
        ``exact``: in contact)."""
        self.q[self.index] = q
        gdata = self._exact_check()[0] if exact else self.gdata
        pin.computeCollisions(self.model, self.data, self.geom, gdata, self.q, False)
        out = []
        for pair, result in zip(self.geom.collisionPairs, gdata.collisionResults, strict=True):
            if result.isCollision():
                out.append((self._name(pair.first), self._name(pair.second)))
        if self._sweep is not None:
            out.extend(self._sweep.hits(gdata, 0.0 if exact else self.margin_m))
        return sorted(set(out))

    def _name(self, i: int) -> str:
        obj = self.geom.geometryObjects[i]
        return obj.name if i >= len(self.robot.link_of) else self.robot.link_of[i]

    def min_distance(self, q: np.ndarray) -> tuple[float, tuple[str, str]]:
        """The smallest distance between the pairs the narrow phase checks at ``q``, m, and that pair
        (the swept copies of the other arm are not included)."""
        self.q[self.index] = q
        pin.computeDistances(self.model, self.data, self.geom, self.gdata, self.q)
        best, pair = math.inf, ("", "")
        for p, r in zip(self.geom.collisionPairs, self.gdata.distanceResults, strict=True):
            if r.min_distance < best:
                best, pair = float(r.min_distance), (self._name(p.first), self._name(p.second))
        return best, pair

    def motion_valid(self, a: np.ndarray, b: np.ndarray, resolution_rad: float) -> bool:
        """Whether the straight joint-space motion from ``a`` to ``b`` is free at ``resolution_rad``."""
        return self.first_invalid(np.vstack([a, b]), resolution_rad) is None

    def first_invalid(self, path: np.ndarray, resolution_rad: float, *, exact: bool = False) -> np.ndarray | None:
        """A configuration in collision along a piecewise-linear path checked every ``resolution_rad``
        (joint-space distance), or None when the whole path is free. Each segment is checked end first,
        then at ever finer midpoints, so that a collision shows early."""
        path = np.atleast_2d(np.asarray(path, dtype=float))
        if not self.valid(path[0], exact=exact):
            return path[0]
        for a, b in zip(path[:-1], path[1:]):
            n = max(1, int(math.ceil(float(np.linalg.norm(b - a)) / resolution_rad)))
            for k in _bisection_order(n):
                q = a + (k / n) * (b - a)
                if not self.valid(q, exact=exact):
                    return q
        return None


# --------------------------------------------------------------------------------------------------
# A quick clearance test: bounding capsules


def _bounding_capsule(geometry: coal.CollisionGeometry) -> tuple[np.ndarray, np.ndarray, float]:
    """The ends (in the geometry's frame) and radius of a capsule that holds ``geometry``: a cylinder's or
    capsule's own axis and radius; a box's longest axis and the radius of its cross-section's corners; a
    sphere, or anything else its bounding sphere."""
    z = np.array([0.0, 0.0, 1.0])
    if isinstance(geometry, (coal.Cylinder, coal.Capsule)):
        return -geometry.halfLength * z, geometry.halfLength * z, float(geometry.radius)
    if isinstance(geometry, coal.Box):
        half = np.asarray(geometry.halfSide, dtype=float)
        k = int(np.argmax(half))
        axis = np.eye(3)[k] * half[k]
        return -axis, axis, float(np.linalg.norm(np.delete(half, k)))
    if isinstance(geometry, coal.Sphere):
        return np.zeros(3), np.zeros(3), float(geometry.radius)
    geometry.computeLocalAABB()
    centre = np.asarray(geometry.aabb_center, dtype=float)
    return centre, centre, float(geometry.aabb_radius)


def shape_capsules(shapes: Sequence[proto.Shape], frame: pin.SE3) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Capsules that hold each obstacle shape, in the frame ``frame`` takes world points to: ends (n, 3)
    and (n, 3), radii (n,), m; a sphere is a capsule of no length, a box its bounding sphere. None when a
    shape is not a valid obstacle (``Obstacle.from_shape`` says why)."""
    n = len(shapes)
    kinds = [s.kind for s in shapes]
    size = np.array([s.size_m for s in shapes], dtype=float).reshape(n, 3)
    centre = np.array([s.pose.position_m for s in shapes], dtype=float).reshape(n, 3)
    quat = np.array([s.pose.orientation_xyzw for s in shapes], dtype=float).reshape(n, 4)
    box = np.array([k == proto.ShapeKind.BOX for k in kinds], dtype=bool)
    capsule = np.array([k == proto.ShapeKind.CAPSULE for k in kinds], dtype=bool)
    sphere = np.array([k == proto.ShapeKind.SPHERE for k in kinds], dtype=bool)
    norm = np.linalg.norm(quat, axis=1)
    need = np.where(box, 3, np.where(capsule, 2, 1))
    sized = np.all((size > 0) | (np.arange(3) >= need[:, None]), axis=1)
    ok = (box | capsule | sphere) & sized & np.all(np.isfinite(size), axis=1) & np.all(np.isfinite(centre), axis=1)
    ok &= np.isfinite(norm) & (norm >= 1e-9)
    if not np.all(ok):
        return None
    x, y, zq, w = (quat / norm[:, None]).T
    x_axis = np.stack([1 - 2 * (y * y + zq * zq), 2 * (x * y + zq * w), 2 * (x * zq - y * w)], axis=1)
    half = np.where(capsule, size[:, 1], 0.0)[:, None] * x_axis
    radius = np.where(box, np.linalg.norm(size, axis=1), size[:, 0])
    r, t = np.asarray(frame.rotation), np.asarray(frame.translation)
    return (centre - half) @ r.T + t, (centre + half) @ r.T + t, radius


class ArmBounds:
    """One arm's collision bodies, each held by a capsule (``_bounding_capsule``), in the base frame at
    many configurations at once: where every capsule keeps a distance from an obstacle's capsule the
    bodies keep it too, so the exact test (``CollisionScene``) is needed only at the configurations
    where one does not.

    The arm's forward kinematics runs on all configurations together, as a chain of its revolute joints
    (the fixed transforms between them taken from the model with the rest of the robot at home, as
    ``CollisionScene`` holds it); each body hangs from the last arm joint above it."""

    def __init__(self, robot: RobotGeometry, side: str):
        model, kin = robot.model, robot.kin.arms[side]
        if kin.chain is None:
            raise ValueError(f"{side} arm: {kin.chain_error}")
        joints = [model.getJointId(n) for n in kin.joint_names]
        self.axis = kin.chain.axis  # (7, 3), each in its joint's frame
        q0 = robot.q_full({side: np.zeros(len(joints))})
        data = model.createData()
        gdata = pin.GeometryData(robot.geom)
        pin.updateGeometryPlacements(model, data, robot.geom, gdata, q0)
        at_zero = [data.oMi[j] for j in joints]
        self._rel = [at_zero[0]] + [at_zero[k - 1].actInv(at_zero[k]) for k in range(1, len(joints))]
        ends, joint_of, radii = [], [], []
        for i in robot.arm_objects[side]:
            obj = robot.geom.geometryObjects[i]
            j = obj.parentJoint
            while j not in joints:
                j = model.parents[j]
            k = joints.index(j)
            m = at_zero[k].actInv(gdata.oMg[i])  # the body in that joint's frame
            a, b, r = _bounding_capsule(obj.geometry)
            ends.append([m.rotation @ a + m.translation, m.rotation @ b + m.translation])
            joint_of.append(k)
            radii.append(r)
        self._ends = np.array(ends)  # (bodies, 2, 3) in their joints' frames
        self._joint_of = np.array(joint_of)
        self.radius_m = np.array(radii)

    def joint_frames(self, path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rotations (c, 7, 3, 3) and origins (c, 7, 3) of the arm's joints in the base frame at each
        configuration of ``path`` (c, 7)."""
        path = np.atleast_2d(np.asarray(path, dtype=float))
        c, n = path.shape
        rot, pos = np.empty((c, n, 3, 3)), np.empty((c, n, 3))
        r, t = np.broadcast_to(np.eye(3), (c, 3, 3)), np.zeros((c, 3))
        for k in range(n):
            u = self.axis[k]
            cross = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
            sin, cos = np.sin(path[:, k])[:, None, None], np.cos(path[:, k])[:, None, None]
            turn = np.eye(3) + sin * cross + (1.0 - cos) * (cross @ cross)  # Rodrigues, (c, 3, 3)
            rel = self._rel[k]
            t = t + r @ rel.translation
            r = (r @ rel.rotation) @ turn
            rot[:, k], pos[:, k] = r, t
        return rot, pos

    def capsules(self, path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The bodies' capsule ends at each configuration of ``path`` (c, 7): (c, bodies, 2, 3), base
        frame; and their radii (bodies,), m."""
        rot, pos = self.joint_frames(path)
        r, t = rot[:, self._joint_of], pos[:, self._joint_of]  # (c, bodies, ...)
        return np.einsum("cbij,bej->cbei", r, self._ends) + t[:, :, None, :], self.radius_m

    def near(self, path: np.ndarray, obstacles: tuple[np.ndarray, np.ndarray, np.ndarray],
             distance_m: float) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """Per configuration of ``path``, whether a body's capsule comes within ``distance_m`` of an
        obstacle capsule (ends, ends, radii from ``shape_capsules``): where False, every body keeps it;
        and per obstacle whether a capsule comes that near it anywhere (the others are clear all along).

        Bounding spheres narrow the pairs down first: a body's over the whole path against each
        obstacle's, then the body's at each configuration; the capsules' distance decides the rest."""
        oa, ob, orad = obstacles
        ends, rad = self.capsules(path)
        hit, met = np.zeros(len(ends), dtype=bool), np.zeros(len(orad), dtype=bool)
        if not len(orad):
            return hit, met
        a, b = ends[:, :, 0], ends[:, :, 1]  # (c, bodies, 3)
        mid, o_mid = (a + b) / 2, (oa + ob) / 2
        reach = (rad + np.linalg.norm(b[0] - a[0], axis=-1) / 2)[:, None] + orad + np.linalg.norm(ob - oa, axis=-1) / 2 + distance_m
        centre = mid.mean(axis=0)  # (bodies, 3)
        spread = np.sqrt(np.max(np.sum((mid - centre) ** 2, axis=-1), axis=0))
        i, j = np.nonzero(np.linalg.norm(centre[:, None] - o_mid[None], axis=-1) < reach + spread[:, None])
        if not len(i):
            return hit, met
        close = np.linalg.norm(mid[:, i] - o_mid[j], axis=-1) < reach[i, j]  # (c, pairs)
        c, k = np.nonzero(close)
        if not len(c):
            return hit, met
        seg = closest_segment_points(a[c, i[k]], b[c, i[k]], oa[j[k]], ob[j[k]])
        within = seg.distance_m < (rad[i[k]] + orad[j[k]] + distance_m)
        hit[c[within]] = True
        met[j[k][within]] = True
        return hit, met


class _Sweep:
    """The other arm's links at every configuration of its path, as fixed coal objects: one AABB tree per
    link of the planned arm, holding the copies that link is checked against."""

    def __init__(self, scene: CollisionScene, path: np.ndarray, resolution_rad: float):
        robot = scene.robot
        self.scene = scene
        configs = densify(path, resolution_rad)
        gdata = pin.GeometryData(robot.geom)
        data = robot.model.createData()
        copies: list[tuple[int, coal.CollisionObject]] = []
        for c in configs:
            pin.updateGeometryPlacements(robot.model, data, robot.geom, gdata, robot.q_full({scene.other: c}))
            for i in robot.arm_objects[scene.other]:
                m = gdata.oMg[i]
                geometry = robot.geom.geometryObjects[i].geometry
                copies.append((i, coal.CollisionObject(geometry, coal.Transform3s(m.rotation, m.translation))))
        # Per link of the planned arm: its coal object, the tree of copies it meets, and those copies.
        self.links: list[tuple[int, coal.CollisionObject, coal.DynamicAABBTreeCollisionManager, list]] = []
        for a in scene.moving:
            chosen = [(i, obj) for i, obj in copies if robot.pair_checked[a, i]]
            if not chosen:
                continue
            manager = coal.DynamicAABBTreeCollisionManager()
            manager.registerObjects([obj for _, obj in chosen])
            manager.setup()
            mover = coal.CollisionObject(robot.geom.geometryObjects[a].geometry, coal.Transform3s())
            self.links.append((a, mover, manager, chosen))
        self.callback = coal.CollisionCallBackDefault()

    def _place(self, a: int, mover: coal.CollisionObject, gdata: pin.GeometryData) -> None:
        m = gdata.oMg[a]
        mover.setTransform(coal.Transform3s(m.rotation, m.translation))
        mover.computeAABB()

    def hit(self, gdata: pin.GeometryData, margin_m: float) -> bool:
        """Whether a link of the planned arm, as placed in ``gdata`` by the scene's last query, comes
        within ``margin_m`` of a copy."""
        cb = self.callback
        cb.data.request.security_margin = margin_m
        for a, mover, manager, _ in self.links:
            self._place(a, mover, gdata)
            cb.data.result.clear()
            cb.data.done = False
            manager.collide(mover, cb)
            if cb.data.result.isCollision():
                return True
        return False

    def hits(self, gdata: pin.GeometryData, margin_m: float) -> list[tuple[str, str]]:
        link_of = self.scene.robot.link_of
        out = []
        for a, mover, _, chosen in self.links:
            self._place(a, mover, gdata)
            for i, obj in chosen:
                req, res = coal.CollisionRequest(), coal.CollisionResult()
                req.security_margin = margin_m
                if coal.collide(mover, obj, req, res):
                    out.append((link_of[a], f"{self.scene.other} arm swept: {link_of[i]}"))
        return out


def _bisection_order(n: int) -> list[int]:
    """1..n: the end first, then the midpoints of ever finer halves, so that a collision is found early."""
    order, queue = [n], collections.deque([(0, n)])
    while queue:
        lo, hi = queue.popleft()
        if hi - lo < 2:
            continue
        mid = (lo + hi) // 2
        order.append(mid)
        queue.append((lo, mid))
        queue.append((mid, hi))
    return order
