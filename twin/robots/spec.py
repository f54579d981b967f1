"""What the twin knows about a robot (``RobotSpec``, ``ArmSpec``) and how it puts one in a SAPIEN scene.

Units are SI throughout: metres, radians, seconds, newtons, kilograms. Quaternions are ``xyzw``
(SAPIEN's own ``Pose`` takes ``wxyz``; :meth:`RobotSpec.base_pose` converts).

This module imports neither SAPIEN nor pinocchio at import time: :meth:`RobotSpec.load` and
:meth:`RobotSpec.load_pinocchio_model` import them when called.

URDF preparation
----------------
SAPIEN and pinocchio both read the URDF from a file. :meth:`RobotSpec.prepared_urdf` writes a copy of the
robot's URDF into a cache folder when the source cannot be used as it is:

* ``package://NAME/...`` mesh references are rewritten to absolute paths, using
  :attr:`RobotSpec.package_dirs` (``NAME -> folder``); relative mesh paths are made absolute as well, so
  the copy works from anywhere;
* for a physics-only load (``visuals=False``) every ``<visual>`` and ``<material>`` element is dropped,
  so nothing render-related is created (SAPIEN fails to create a render material without a render
  device).

The cache folder is ``$HRCELL_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/hrcell`` (``~/.cache/hrcell``),
with a ``urdf/`` sub-folder; the file name carries a hash of its content, so a changed source gives a new
file and concurrent writers write the same bytes (atomically, by rename). If that folder cannot be
written, a folder under the system temporary directory is used instead.
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from twin.visual_lod import DEFAULT_CELL_M, simplify_visuals

if TYPE_CHECKING:  # pragma: no cover - typing only
    import pinocchio
    import sapien

ARM_SIDES = ("left", "right")

#: Bits of a collision shape's group word 2 used for the robot's self-collision filter (see
#: :meth:`RobotSpec.load`). Shapes that share a bit here and the same low 16 bits of word 3 never collide.
#: Bits of collision group words 0 and 1 (a shape's own groups, and the groups it collides with):
#: everything is in group 1; robot links are also in ROBOT_GROUP and collide with WORKER_GROUP, the
#: simulated worker's capsules, which collide with the robot only (their hands are scripted: an apple is
#: attached when grasped, never pushed), see ``twin.worker_body``.
DEFAULT_GROUP = 1 << 0
WORKER_GROUP = 1 << 1
ROBOT_GROUP = 1 << 2
_LEFT_BIT = 1 << 29
_RIGHT_BIT = 1 << 30
_next_collision_id = 0x4000


@dataclass(frozen=True)
class ArmSpec:
    """One 7-joint arm and its parallel gripper, as the twin models it.

    Sequences are ordered like :attr:`joint_names` (shoulder to wrist). Joint values are radians,
    gripper joint values metres.
    """

    joint_names: tuple[str, ...]
    """URDF names of the arm's 7 revolute joints, from the shoulder to the wrist."""
    lower_rad: tuple[float, ...]
    """Lower joint limits, rad (as in the URDF)."""
    upper_rad: tuple[float, ...]
    """Upper joint limits, rad (as in the URDF)."""
    max_velocity_rad_s: tuple[float, ...]
    """Maximum joint speeds, rad/s (as in the URDF's ``<limit velocity>``)."""
    max_acceleration_rad_s2: tuple[float, ...]
    """Maximum joint accelerations, rad/s^2, for trajectory timing (source or justification in the
    robot's module)."""
    home_rad: tuple[float, ...]
    """Home configuration, rad: where :meth:`RobotSpec.load` puts the arm."""
    ee_link: str
    """The end-effector link, the IK target: a frame at the gripper's fingers (Baxter: Rethink's
    gripper endpoint at the fingertip joints; YuMi: between the finger pads, halfway along them)."""
    flange_link: str
    """The link whose origin is the arm's tool flange (wrist end, gripper mounted on it)."""
    shoulder_link: str
    """The link whose origin is the arm's shoulder point: the child of joint 2, origin on joint 2's axis
    (where the arm's reach is measured from)."""
    gripper_joint_names: tuple[str, ...]
    """URDF names of the gripper's two prismatic finger joints."""
    gripper_closed_m: tuple[float, ...]
    """Finger joint values, m, with the gripper fully closed."""
    gripper_open_m: tuple[float, ...]
    """Finger joint values, m, with the gripper fully open."""
    gripper_min_width_m: float
    """Distance between the finger pads fully closed, m."""
    gripper_max_width_m: float
    """Distance between the finger pads fully open, m."""
    gripper_max_force_n: float
    """Maximum grip force, N: the force limit of each finger's drive."""
    drive_stiffness: tuple[float, ...]
    """PD position-drive stiffness per arm joint, N m/rad."""
    drive_damping: tuple[float, ...]
    """PD position-drive damping per arm joint, N m s/rad."""
    drive_force_limit: tuple[float, ...]
    """Drive torque limit per arm joint, N m (the URDF's ``<limit effort>``)."""
    gripper_drive_stiffness: float = 2000.0
    """PD position-drive stiffness of each finger, N/m."""
    gripper_drive_damping: float = 20.0
    """PD position-drive damping of each finger, N s/m."""
    gripper_max_speed_m_s: float = 0.05
    """Maximum finger speed, m/s (set as the finger joints' PhysX velocity cap, which PhysX enforces
    only approximately on light fingers: a gripper controller should ramp its targets)."""

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        if n != 7:
            raise ValueError(f"an arm has 7 joints, got {n}: {self.joint_names}")
        for name in (
            "lower_rad",
            "upper_rad",
            "max_velocity_rad_s",
            "max_acceleration_rad_s2",
            "home_rad",
            "drive_stiffness",
            "drive_damping",
            "drive_force_limit",
        ):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} has {len(getattr(self, name))} values, expected {n}")
        for lo, hi, home, jn in zip(self.lower_rad, self.upper_rad, self.home_rad, self.joint_names):
            if not lo <= home <= hi:
                raise ValueError(f"home of {jn} ({home}) is outside [{lo}, {hi}]")
        g = len(self.gripper_joint_names)
        if len(self.gripper_closed_m) != g or len(self.gripper_open_m) != g:
            raise ValueError("gripper_closed_m / gripper_open_m need one value per gripper joint")

    @property
    def limits_rad(self) -> np.ndarray:
        """Joint limits as a (7, 2) array of [lower, upper], rad."""
        return np.column_stack([self.lower_rad, self.upper_rad])

    def gripper_positions(self, width_m: float) -> tuple[float, ...]:
        """Finger joint values, m, that put the pads ``width_m`` apart (clipped to the gripper's range)."""
        span = self.gripper_max_width_m - self.gripper_min_width_m
        s = float(np.clip((width_m - self.gripper_min_width_m) / span, 0.0, 1.0))
        return tuple(c + s * (o - c) for c, o in zip(self.gripper_closed_m, self.gripper_open_m))

    def gripper_width(self, positions: Sequence[float]) -> float:
        """Distance between the finger pads, m, at finger joint values ``positions``."""
        s = [
            (p - c) / (o - c)
            for p, c, o in zip(positions, self.gripper_closed_m, self.gripper_open_m)
            if o != c
        ]
        frac = float(np.mean(s)) if s else 0.0
        return self.gripper_min_width_m + frac * (self.gripper_max_width_m - self.gripper_min_width_m)


@dataclass(frozen=True)
class JointDrive:
    """Drive settings of an active joint that belongs to no arm (a head pan joint, say)."""

    home: float
    """Position held after loading (rad or m)."""
    stiffness: float
    """PD stiffness (N m/rad or N/m)."""
    damping: float
    """PD damping (N m s/rad or N s/m)."""
    force_limit: float
    """Drive force limit (N m or N)."""


@dataclass(frozen=True)
class RobotSpec:
    """A robot of the twin: its URDF, default placement, arms and how to load it."""

    uid: str
    """Registry key, e.g. ``"baxter"``."""
    urdf_path: Path
    """The robot's source URDF (it may reference meshes by ``package://``; see :meth:`prepared_urdf`)."""
    arms: Mapping[str, ArmSpec]
    """The arms, by side: ``"left"`` and ``"right"``."""
    base_position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Default position of the URDF root link in the world, m (scenes may override it)."""
    base_orientation_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    """Default orientation of the URDF root link in the world, quaternion xyzw."""
    other_joints: Mapping[str, JointDrive] = field(default_factory=dict)
    """Active joints outside the arms and grippers, with their drive settings."""
    package_dirs: Mapping[str, Path] = field(default_factory=dict)
    """``package://NAME/...`` resolution: NAME -> folder that holds that package's files."""
    finger_friction: float = 1.0
    """Static and dynamic friction of the finger links' physical material (no restitution): what holds a
    grasped object."""
    finger_patch_radius_m: float = 0.002
    """Each contact of a finger link is a patch of at least this radius, m, with torsional friction (PhysX's
    minimum torsional patch radius): without it a contact is a point that nothing stops spinning about its
    normal. Held off-centre between the Baxter right gripper's half-round tips (upright rods), an apple
    then rolls down between them as the arm lifts it, about the axis through the two contacts: with the
    gripper's point 2 / 3 / 4 mm beside its centre across the fingers it came 5.0 / 5.9 / 7.4 mm down the
    fingers in the 0.12 m retreat, towards their ends, and it was squeezed out at -2.2 mm and +4.8 mm;
    with the patch 1.2 / 0.4 / 1.3 mm (1.9 / 1.5 / 2.3 mm 3 s later), held from -5 to +9 mm, as far as
    tried. 2 mm is the Hertz contact radius of an apple (20 mm radius, Young's modulus about 4 MPa)
    pressed by an 8 mm rod with the 6 N each finger exerts at a 20 N grip."""
    joint_state_hz: float = 100.0
    """Rate at which the real robot reports its joint states, Hz (the simulated hardware matches it)."""
    visual_cell_m: float | None = DEFAULT_CELL_M
    """Visual meshes are simplified to this grid (``twin.visual_lod``) when loaded for rendering, m;
    None keeps them as the URDF has them."""
    """Static and dynamic friction coefficient of the finger links (grip)."""
    description: str = ""
    """One line on what this model is and where it comes from."""

    def __post_init__(self) -> None:
        if set(self.arms) != set(ARM_SIDES):
            raise ValueError(f"arms must be exactly {ARM_SIDES}, got {sorted(self.arms)}")
        q = np.asarray(self.base_orientation_xyzw, dtype=float)
        if q.shape != (4,) or not math.isclose(float(np.linalg.norm(q)), 1.0, abs_tol=1e-6):
            raise ValueError(
                f"base_orientation_xyzw must be a unit quaternion, got {self.base_orientation_xyzw}"
            )

    # ---- names ----------------------------------------------------------------------------------

    @property
    def arm_joint_names(self) -> tuple[str, ...]:
        """All arm joints, left arm then right arm."""
        return tuple(n for side in ARM_SIDES for n in self.arms[side].joint_names)

    @property
    def gripper_joint_names(self) -> tuple[str, ...]:
        """All gripper joints, left gripper then right gripper."""
        return tuple(n for side in ARM_SIDES for n in self.arms[side].gripper_joint_names)

    def home_positions(self) -> dict[str, float]:
        """Home value of every active joint, by name (arms at home, grippers open)."""
        out: dict[str, float] = {n: d.home for n, d in self.other_joints.items()}
        for side in ARM_SIDES:
            arm = self.arms[side]
            out.update(zip(arm.joint_names, arm.home_rad))
            out.update(zip(arm.gripper_joint_names, arm.gripper_open_m))
        return out

    # ---- URDF -------------------------------------------------------------------------------------

    def prepared_urdf(self, *, visuals: bool) -> Path:
        """A URDF file SAPIEN and pinocchio can load as it is: the source, or a resolved cached copy.

        ``visuals=False`` gives a copy without any ``<visual>`` or ``<material>`` (physics only).
        Raises FileNotFoundError if the source or a referenced mesh is missing.
        """
        src = Path(self.urdf_path)
        if not src.is_file():
            raise FileNotFoundError(f"{self.uid}: URDF not found: {src}")
        text = src.read_text(encoding="utf-8")
        root = ET.fromstring(text)
        changed = False
        if not visuals:
            for parent in root.iter():
                for child in list(parent):
                    if child.tag in ("visual", "material"):
                        parent.remove(child)
                        changed = True
        for mesh in root.iter("mesh"):
            filename = mesh.get("filename", "")
            resolved = self._resolve_mesh(filename, src.parent)
            if resolved != filename:
                mesh.set("filename", resolved)
                changed = True
        if not changed:
            return src
        out_text = ET.tostring(root, encoding="unicode")
        digest = hashlib.sha256(out_text.encode("utf-8")).hexdigest()[:16]
        variant = "full" if visuals else "collision"
        return _write_cached(f"{self.uid}-{variant}-{digest}.urdf", out_text)

    def _resolve_mesh(self, filename: str, urdf_dir: Path) -> str:
        if filename.startswith("package://"):
            package, _, rest = filename[len("package://") :].partition("/")
            if package not in self.package_dirs:
                raise FileNotFoundError(
                    f"{self.uid}: mesh {filename!r} is in package {package!r}, which package_dirs "
                    f"does not resolve (known: {sorted(self.package_dirs)})"
                )
            path = Path(self.package_dirs[package]) / rest
        elif filename.startswith("file://"):
            path = Path(filename[len("file://") :])
        else:
            path = Path(filename)
            if not path.is_absolute():
                path = urdf_dir / path
        if not path.is_file():
            raise FileNotFoundError(f"{self.uid}: mesh {filename!r} not found at {path}")
        return str(path.resolve())

    # ---- SAPIEN -----------------------------------------------------------------------------------

    def base_pose(self) -> sapien.Pose:
        """The default base pose as a SAPIEN ``Pose``."""
        import sapien

        x, y, z, w = self.base_orientation_xyzw
        return sapien.Pose(p=list(self.base_position_m), q=[w, x, y, z])

    def load(
        self,
        scene: sapien.Scene,
        *,
        render: bool,
        fix_base: bool = True,
        pose: sapien.Pose | None = None,
        gravity_compensation: bool = True,
        name: str | None = None,
    ) -> sapien.physx.PhysxArticulation:
        """Load the robot into ``scene``, drives set, at the home configuration; return the articulation.

        * ``render``: load visual geometry (needs a scene with a render system); ``False`` loads
          collision geometry only and creates nothing render-related.
        * ``fix_base``: fix the root link to the world (a standing robot).
        * ``pose``: where to put the root link; default :meth:`base_pose`.
        * ``gravity_compensation``: the robot's links feel no gravity, as a real robot's controller
          compensates gravity; PD drives then track commanded positions without sag. Objects the
          robot holds still weigh on it through contact.
        * ``name``: articulation name (default: the uid).

        Every active joint gets a PD position drive (force mode): arm joints with the arm's
        stiffness/damping/torque limit and the joint speed limit, finger joints with the gripper's, any
        other joint from :attr:`other_joints`; drive targets are set to the home values (grippers
        open). Self-collision: links of one arm do not collide with each other nor with the body (the
        links outside both arms); the two arms do collide with each other, and everything collides
        with the rest of the scene.
        """
        urdf = self.prepared_urdf(visuals=render)
        loader = scene.create_urdf_loader()
        loader.fix_root_link = fix_base
        for side in ARM_SIDES:
            for link in self._finger_links(urdf, side):
                loader.set_link_material(link, self.finger_friction, self.finger_friction, 0.0)
        robot = loader.load(str(urdf))
        if robot is None:  # pragma: no cover - SAPIEN returns None on parse failure in some versions
            raise RuntimeError(f"{self.uid}: SAPIEN could not load {urdf}")
        robot.name = name or self.uid
        robot.set_root_pose(pose if pose is not None else self.base_pose())
        self._configure_drives(robot)
        fingers = {link for side in ARM_SIDES for link in self._finger_links(urdf, side)}
        for link in robot.links:
            if link.name in fingers:
                for shape in link.get_collision_shapes():
                    shape.set_min_patch_radius(self.finger_patch_radius_m)
        if gravity_compensation:
            for link in robot.links:
                link.disable_gravity = True
        self._set_collision_filter(robot)
        if render and self.visual_cell_m:
            for link in robot.links:
                simplify_visuals(link.entity, self.visual_cell_m)
        home = self.home_qpos(robot)
        robot.set_qpos(home)
        robot.set_qvel(np.zeros_like(home))
        for joint, value in zip(robot.get_active_joints(), home):
            joint.set_drive_target(float(value))
            joint.set_drive_velocity_target(0.0)
        return robot

    def home_qpos(self, robot: sapien.physx.PhysxArticulation) -> np.ndarray:
        """Home configuration in the order of ``robot.get_active_joints()`` (float32, as SAPIEN uses)."""
        home = self.home_positions()
        names = [j.name for j in robot.get_active_joints()]
        missing = [n for n in names if n not in home]
        if missing:
            raise ValueError(f"{self.uid}: active joints without a home value in the spec: {missing}")
        return np.array([home[n] for n in names], dtype=np.float32)

    def joint_indices(self, robot: sapien.physx.PhysxArticulation, names: Sequence[str]) -> np.ndarray:
        """Indices into ``robot``'s qpos of the joints ``names``."""
        index = {j.name: i for i, j in enumerate(robot.get_active_joints())}
        try:
            return np.array([index[n] for n in names], dtype=int)
        except KeyError as e:
            raise KeyError(f"{self.uid}: {e.args[0]!r} is not an active joint of the articulation") from None

    def _configure_drives(self, robot: Any) -> None:
        settings: dict[str, tuple[float, float, float, float | None]] = {}
        for side in ARM_SIDES:
            arm = self.arms[side]
            for i, n in enumerate(arm.joint_names):
                settings[n] = (
                    arm.drive_stiffness[i],
                    arm.drive_damping[i],
                    arm.drive_force_limit[i],
                    arm.max_velocity_rad_s[i],
                )
            for n in arm.gripper_joint_names:
                settings[n] = (
                    arm.gripper_drive_stiffness,
                    arm.gripper_drive_damping,
                    arm.gripper_max_force_n,
                    arm.gripper_max_speed_m_s,
                )
        for n, d in self.other_joints.items():
            settings[n] = (d.stiffness, d.damping, d.force_limit, None)
        for joint in robot.get_active_joints():
            if joint.name not in settings:
                raise ValueError(f"{self.uid}: active joint {joint.name!r} has no drive settings in the spec")
            stiffness, damping, force_limit, max_velocity = settings[joint.name]
            joint.set_drive_properties(stiffness, damping, force_limit=force_limit, mode="force")
            if max_velocity is not None:
                joint.set_max_velocity(max_velocity)

    def link_sides(self, robot: Any) -> dict[str, str]:
        """Each link's arm ("left" or "right": the link hangs below that arm's first joint), or "" for
        the body."""
        first_joints = {self.arms[side].joint_names[0]: side for side in ARM_SIDES}
        out = {}
        for link in robot.links:
            side, walk = "", link
            while walk is not None:
                if walk.joint is not None and walk.joint.name in first_joints:
                    side = first_joints[walk.joint.name]
                    break
                walk = walk.parent
            out[link.entity.name] = side
        return out

    def _set_collision_filter(self, robot: Any) -> None:
        global _next_collision_id
        robot_id = _next_collision_id
        _next_collision_id = 0x4000 + (_next_collision_id - 0x4000 + 1) % 0xC000
        sides = self.link_sides(robot)
        side_bits = {"left": _LEFT_BIT, "right": _RIGHT_BIT, "": _LEFT_BIT | _RIGHT_BIT}  # the body ignores both arms
        for link in robot.links:
            bits = side_bits[sides[link.entity.name]]
            for shape in link.get_collision_shapes():
                g = list(shape.get_collision_groups())
                g[0] |= ROBOT_GROUP
                g[1] |= WORKER_GROUP
                g[2] |= bits
                g[3] = (g[3] & 0xFFFF0000) | robot_id
                shape.set_collision_groups(g)

    def _finger_links(self, urdf: Path, side: str) -> list[str]:
        """Child links of the side's gripper joints and everything fixed below them (the fingers)."""
        root = ET.parse(urdf).getroot()
        children: dict[str, list[str]] = {}
        child_of_joint: dict[str, str] = {}
        for j in root.iter("joint"):
            parent = j.find("parent")
            child = j.find("child")
            if parent is None or child is None:
                continue
            children.setdefault(parent.get("link", ""), []).append(child.get("link", ""))
            child_of_joint[j.get("name", "")] = child.get("link", "")
        out: list[str] = []
        stack = [child_of_joint[n] for n in self.arms[side].gripper_joint_names if n in child_of_joint]
        while stack:
            link = stack.pop()
            out.append(link)
            stack.extend(children.get(link, []))
        return out

    # ---- pinocchio --------------------------------------------------------------------------------

    def load_pinocchio_model(self) -> pinocchio.Model:
        """The robot's kinematic/dynamic model in pinocchio (fixed base at the URDF root link).

        Mimic joints are kept as ordinary joints, so the model's joints are the articulation's active
        joints (same names, same limits).
        """
        import pinocchio

        return pinocchio.buildModelFromUrdf(str(self.prepared_urdf(visuals=False)))


def cache_dir() -> Path:
    """The folder prepared URDF copies go to (not created here)."""
    env = os.environ.get("HRCELL_CACHE_DIR")
    if env:
        return Path(env) / "urdf"
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "hrcell" / "urdf"


def _write_cached(filename: str, text: str) -> Path:
    candidates = [
        cache_dir(),
        Path(tempfile.gettempdir()) / f"hrcell-{getattr(os, 'getuid', lambda: 0)()}" / "urdf",
    ]
    last_error: OSError | None = None
    for folder in candidates:
        path = folder / filename
        try:
            if path.is_file() and path.read_text(encoding="utf-8") == text:
                return path
            folder.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=".urdf")
            try:
                with os.fdopen(fd, "w", encoding="utf-8") as f:
                    f.write(text)
                os.replace(tmp, path)
            except BaseException:
                Path(tmp).unlink(missing_ok=True)
                raise
            return path
        except OSError as e:
            last_error = e
    raise OSError(f"cannot write a prepared URDF to any of {candidates}: {last_error}")
