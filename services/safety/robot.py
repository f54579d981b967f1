"""The robot's arm links as capsules (and convex hulls) in the world, from its joint positions and speeds.

Consumes a robot's collision-only URDF (``twin.robots``), where the twin puts it (``common.layout``), and
per arm the joint positions (rad) and velocities (rad/s); produces per arm each collision shape's end
points (m, world frame), radius (m) and end-point velocities (m/s), through pinocchio's forward
kinematics.

Each collision primitive becomes the capsule that encloses it: a cylinder of radius r and length l the
capsule of the same axis, radius and length (its caps stick out by r); a capsule itself; a sphere a
capsule of no length; a box the capsule along its longest axis with its cross-section's half diagonal
as radius. Meshes become convex hulls of their vertices, measured with coal. Shapes of the body (links
that no arm joint moves) are left out: the body does not move, so an arm's speed changes nothing there.
The gripper's finger joints are held open (the fingers' widest envelope); they belong to the arm.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from common.geometry import ConvexHull
from common.layout import Layout


def twin_base_pose(layout: Layout, robot_uid: str, spec_base_height_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(rotation 3x3, translation) of the robot's URDF root in the world, exactly as the twin places it
    (``twin.scenes.picking.place_robot``): on ``layout.robot_base``'s surface, raised by the spec's base
    height, turned by -90 degrees about z so that the robot's front (its x axis) faces the worker (-y)."""
    return layout.robot_base_pose(robot_uid, spec_base_height_m)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (n, 3) arrays (numpy's own is several times slower on small arrays)."""
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)  # fmt: skip


@dataclass(frozen=True)
class PlacedHull:
    """A mesh link's convex hull placed in the world, with the velocity field of its rigid body."""

    link: str
    body: str
    hull: ConvexHull
    rotation: np.ndarray
    translation: np.ndarray
    linear_m_s: np.ndarray
    """Velocity of the world origin as carried by the link: v(p) = linear + angular x p."""
    angular_rad_s: np.ndarray

    def velocity_at(self, point) -> np.ndarray:
        return self.linear_m_s + np.cross(self.angular_rad_s, np.asarray(point, float))


@dataclass(frozen=True)
class ArmShapes:
    """One arm's capsules in the world at one instant; arrays have one row per capsule.

    Capsules are grouped by rigid body: ``body_columns`` (bodies, k) holds, per body, the indices of its
    shapes (capsules first, then hulls at ``len(links)`` onward), padded with -1.
    """

    links: tuple[str, ...]
    """The URDF link each capsule belongs to."""
    bodies: tuple[str, ...]
    """The arm joint that moves each capsule (its nearest arm-joint ancestor): one rigid body each."""
    a_m: np.ndarray
    b_m: np.ndarray
    radius_m: np.ndarray
    va_m_s: np.ndarray
    """Velocity of the end point ``a_m``, m/s (world)."""
    vb_m_s: np.ndarray
    body_names: tuple[str, ...]
    body_columns: np.ndarray
    hulls: tuple[PlacedHull, ...] = ()
    """Mesh links, as convex hulls placed in the world."""


@dataclass(frozen=True)
class _ArmModel:
    joint_names: tuple[str, ...]
    q_index: np.ndarray
    v_index: np.ndarray
    links: tuple[str, ...]
    bodies: tuple[str, ...]
    frame_rows: np.ndarray
    """Per capsule, the row of its arm joint among ``RobotGeometry``'s computed joint frames."""
    a_local: np.ndarray
    b_local: np.ndarray
    radius_m: np.ndarray
    hulls: tuple[tuple[str, str, int, np.ndarray, np.ndarray, ConvexHull], ...]
    """(link, body, frame row, rotation in the body's joint frame, translation, hull)."""
    body_names: tuple[str, ...]
    body_columns: np.ndarray


def _capsule_of(shape, rot: np.ndarray, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray, float] | None:
    """(a, b, radius) enclosing a coal primitive placed at (rot, pos), or None for a mesh."""
    import coal

    if isinstance(shape, (coal.Cylinder, coal.Capsule)):
        half, radius = float(shape.halfLength), float(shape.radius)
        ends = np.array([[0.0, 0.0, -half], [0.0, 0.0, half]])
    elif isinstance(shape, coal.Sphere):
        radius = float(shape.radius)
        ends = np.zeros((2, 3))
    elif isinstance(shape, coal.Box):
        h = np.asarray(shape.halfSide, dtype=float)
        k = int(np.argmax(h))
        others = [i for i in range(3) if i != k]
        radius = float(np.hypot(h[others[0]], h[others[1]]))
        ends = np.zeros((2, 3))
        ends[0, k], ends[1, k] = -h[k], h[k]
    elif isinstance(shape, coal.BVHModelBase):
        return None
    else:
        raise ValueError(f"collision shape {type(shape).__name__} is neither a primitive nor a mesh")
    a, b = ends @ rot.T + pos
    return a, b, radius


class RobotGeometry:
    """The arms of one robot for distance queries: ``set_arm`` each arm, ``update``, then ``shapes(side)``."""

    def __init__(
        self,
        urdf_path: str,
        arms: Mapping[str, Sequence[str]],
        *,
        base_rotation=np.eye(3),
        base_translation=(0.0, 0.0, 0.0),
        held_positions: Mapping[str, float] | None = None,
    ):
        """``arms``: per side, the URDF names of the arm's joints, shoulder to wrist. ``held_positions``:
        values for the other joints (fingers, head), else their neutral value; they never change."""
        import pinocchio as pin

        self._pin = pin
        self.model = pin.buildModelFromUrdf(str(urdf_path))
        self.geometry = pin.buildGeomFromUrdf(self.model, str(urdf_path), pin.GeometryType.COLLISION)
        self.data = self.model.createData()
        self.base_rotation = np.asarray(base_rotation, dtype=float)
        self.base_translation = np.asarray(base_translation, dtype=float)
        model = self.model
        self.q = pin.neutral(model)
        self.v = np.zeros(model.nv)
        for name, value in (held_positions or {}).items():
            if model.existJointName(name):
                jid = model.getJointId(name)
                if model.joints[jid].nq == 1:
                    self.q[model.joints[jid].idx_q] = value
        pin.forwardKinematics(model, self.data, self.q)  # the held joints' poses, for _arm
        self._frame_joints: list[int] = []
        self.arms: dict[str, _ArmModel] = {side: self._arm(side, tuple(names)) for side, names in arms.items()}
        self._frames: tuple[np.ndarray, ...] | None = None

    @classmethod
    def from_spec(cls, spec, layout: Layout) -> RobotGeometry:
        """A ``twin.robots`` RobotSpec's arms, placed as the twin places the robot in ``layout``."""
        rotation, translation = twin_base_pose(layout, spec.uid, spec.base_position_m[2])
        held = {}
        for arm in spec.arms.values():
            held.update(zip(arm.gripper_joint_names, arm.gripper_open_m))
        held.update({n: d.home for n, d in spec.other_joints.items()})
        return cls(
            str(spec.prepared_urdf(visuals=False)),
            {side: arm.joint_names for side, arm in spec.arms.items()},
            base_rotation=rotation,
            base_translation=translation,
            held_positions=held,
        )

    def _arm(self, side: str, joint_names: tuple[str, ...]) -> _ArmModel:
        model, data = self.model, self.data
        ids = []
        for name in joint_names:
            if not model.existJointName(name):
                raise ValueError(f"arm {side}: joint {name!r} is not in the URDF")
            jid = model.getJointId(name)
            if model.joints[jid].nq != 1 or model.joints[jid].nv != 1:
                raise ValueError(f"arm {side}: joint {name!r} is not a one-axis joint")
            ids.append(jid)
        arm_joint = dict(zip(ids, joint_names))

        def body_of(jid: int) -> int | None:
            while jid > 0:
                if jid in arm_joint:
                    return jid
                jid = model.parents[jid]
            return None

        links, bodies, rows, a_loc, b_loc, radii, hulls = [], [], [], [], [], [], []
        for obj in self.geometry.geometryObjects:
            body = body_of(obj.parentJoint)
            if body is None:
                continue
            # Shapes below a held joint (a finger) move rigidly with their arm joint: re-express them there.
            placement = data.oMi[body].actInv(data.oMi[obj.parentJoint]) * obj.placement
            rot, pos = np.array(placement.rotation), np.array(placement.translation)
            if body not in self._frame_joints:
                self._frame_joints.append(body)
            row = self._frame_joints.index(body)
            link = model.frames[obj.parentFrame].name
            capsule = _capsule_of(obj.geometry, rot, pos)
            if capsule is None:
                vertices = np.asarray(obj.geometry.vertices(), dtype=float)
                hulls.append((link, arm_joint[body], row, rot, pos, ConvexHull(vertices)))
                continue
            a, b, r = capsule
            links.append(link)
            bodies.append(arm_joint[body])
            rows.append(row)
            a_loc.append(a)
            b_loc.append(b)
            radii.append(r)
        if not links and not hulls:
            raise ValueError(f"arm {side}: no collision geometry below its joints")
        every_body = bodies + [h[1] for h in hulls]
        body_names = tuple(dict.fromkeys(every_body))
        columns = [[i for i, b in enumerate(every_body) if b == name] for name in body_names]
        width = max(len(c) for c in columns)
        return _ArmModel(
            joint_names=joint_names,
            q_index=np.array([model.joints[j].idx_q for j in ids]),
            v_index=np.array([model.joints[j].idx_v for j in ids]),
            links=tuple(links),
            bodies=tuple(bodies),
            frame_rows=np.array(rows, dtype=int),
            a_local=np.array(a_loc).reshape(-1, 3),
            b_local=np.array(b_loc).reshape(-1, 3),
            radius_m=np.array(radii, dtype=float),
            hulls=tuple(hulls),
            body_names=body_names,
            body_columns=np.array([c + [-1] * (width - len(c)) for c in columns], dtype=int),
        )

    def set_arm(self, side: str, position_rad: Sequence[float], velocity_rad_s: Sequence[float] | None = None) -> None:
        """Set one arm's joints (in the order of its joint names); no velocity means at rest."""
        arm = self.arms[side]
        self.q[arm.q_index] = position_rad
        self.v[arm.v_index] = 0.0 if velocity_rad_s is None else velocity_rad_s

    def update(self) -> None:
        """Forward kinematics (positions and velocities) at the joints set so far."""
        pin, data = self._pin, self.data
        pin.forwardKinematics(self.model, data, self.q, self.v)
        h = np.array([data.oMi[j].homogeneous for j in self._frame_joints])
        twist = np.array([data.v[j].vector for j in self._frame_joints])  # local frame: linear, angular
        rot = np.einsum("ij,njk->nik", self.base_rotation, h[:, :3, :3])
        origin = h[:, :3, 3] @ self.base_rotation.T + self.base_translation
        v_origin = np.einsum("nij,nj->ni", rot, twist[:, :3])
        omega = np.einsum("nij,nj->ni", rot, twist[:, 3:])
        self._frames = (rot, origin, v_origin, omega)

    def shapes(self, side: str) -> ArmShapes:
        """The arm's capsules and hulls in the world at the last ``update``."""
        if self._frames is None:
            raise RuntimeError("call update() first")
        arm = self.arms[side]
        rot, origin, v_origin, omega = (x[arm.frame_rows] for x in self._frames)
        a = np.einsum("nij,nj->ni", rot, arm.a_local) + origin
        b = np.einsum("nij,nj->ni", rot, arm.b_local) + origin
        va = v_origin + cross(omega, a - origin)
        vb = v_origin + cross(omega, b - origin)
        hulls = []
        for link, body, row, h_rot, h_pos, hull in arm.hulls:
            j_rot, j_origin, j_v, j_omega = (x[row] for x in self._frames)
            hulls.append(PlacedHull(link, body, hull, j_rot @ h_rot, j_rot @ h_pos + j_origin,
                                    j_v - np.cross(j_omega, j_origin), j_omega))  # fmt: skip
        return ArmShapes(arm.links, arm.bodies, a, b, arm.radius_m, va, vb, arm.body_names, arm.body_columns,
                         tuple(hulls))  # fmt: skip

    def link_pose(self, link: str) -> tuple[np.ndarray, np.ndarray]:
        """(rotation, translation) of a URDF link in the world at the last ``update``."""
        pin = self._pin
        if not self.model.existFrame(link):
            raise KeyError(f"no link {link!r}")
        placement = pin.updateFramePlacement(self.model, self.data, self.model.getFrameId(link))
        rotation = self.base_rotation @ placement.rotation
        return rotation, self.base_rotation @ placement.translation + self.base_translation
