"""The worker's body: from where the wrists should be (and how the hands are turned and shaped) to the
25 Kinect V2 body joints, the 21 keypoints of each hand and the collision capsules.

Consumes: a ``Participant`` (dimensions), the feet position and facing direction on the floor, per hand a
wrist goal (m, world), a hand rotation (3x3, columns: toward the fingers, lateral, palm normal) and a
``HandShape``, and a point the head looks at. Produces ``BodyPose``:

* ``joints``: (25, 3) float array, metres, world frame, rows in ``proto.sensors.BODY_JOINTS`` order;
* ``hands``: {"left"/"right": (21, 3) array in ``proto.sensors.HAND_KEYPOINTS`` order};
* ``capsules``: ``Capsule(link, a, b, radius_m)`` tuples for head, torso, upper arms, forearms, hands, so
  that the twin can place SAPIEN capsules and the safety service can compute distances.

Posture: the trunk pivots at the pelvis (``spine_base``), posed as a ``TrunkPose``: by default the one
the wrist goals call for (``trunk_goal``: leaning toward far goals, ``motion.trunk_lean``, small unless
the target is far, and twisting a little toward the side a hand works on); the worker passes its own,
which follows where its hands are going smoothly and at a person's rate. The shoulders ride on the
trunk; each arm is solved with ``motion.two_link_ik`` (elbow down and out by the participant's swivel
angle, turning round the arm no faster than a given rate); the legs stand still; the head turns toward
the gaze point.

Hand geometry: knuckle positions and phalanx lengths as fractions of hand length, approximately after
Buchholz, Armstrong & Goldstein, "Anthropometric data for describing the kinematics of the human hand",
Ergonomics 35(3), 1992; finger flexion per joint blended between an open, a power-grasp and a pointing
(button press) posture.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.spatial.transform import Rotation

from proto.sensors import BODY_JOINTS, HAND_KEYPOINTS
from twin.worker import motion
from twin.worker.participant import (
    ANKLE_HEIGHT_RATIO,
    FOOT_LENGTH_RATIO,
    HEAD_CENTRE_RATIO,
    KNEE_HEIGHT_RATIO,
    NECK_HEIGHT_RATIO,
    Participant,
)

SIDES: tuple[str, str] = ("left", "right")
JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(BODY_JOINTS)}
KEYPOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(HAND_KEYPOINTS)}
UP = np.array([0.0, 0.0, 1.0])


class Capsule(NamedTuple):
    """A collision capsule: the segment from ``a`` to ``b`` (m, world) swept by a sphere of ``radius_m``."""

    link: str
    a: np.ndarray
    b: np.ndarray
    radius_m: float


@dataclass(frozen=True)
class HandShape:
    """How closed the hand is. ``grip`` 0 open (reaching) .. 1 closed around an apple (power grasp);
    ``point`` 0 .. 1 the pointing posture for pressing a button (index straight, others curled), which
    overrides ``grip`` as it grows."""

    grip: float = 0.0
    point: float = 0.0

    def blend(self, other: HandShape, s: float) -> HandShape:
        s = min(max(s, 0.0), 1.0)
        return HandShape(self.grip + (other.grip - self.grip) * s, self.point + (other.point - self.point) * s)


OPEN = HandShape(0.0, 0.0)
RELAXED = HandShape(0.4, 0.0)
GRASP = HandShape(1.0, 0.0)
PRESS = HandShape(0.0, 1.0)

# Per finger (index, middle, ring, pinky): knuckle (MCP) position along the hand and across it
# (fractions of hand length and of palm breadth, + toward the thumb), phalanx lengths (fractions of hand
# length), abduction when open (deg, + toward the thumb).
_FINGERS = ("index", "middle", "ring", "pinky")
_MCP_ALONG = np.array([0.42, 0.44, 0.42, 0.38])
_MCP_ACROSS = np.array([0.30, 0.05, -0.22, -0.46])
_PHALANX = np.array([[0.245, 0.143, 0.097], [0.277, 0.170, 0.108], [0.259, 0.165, 0.107], [0.206, 0.117, 0.093]])
_SPREAD_DEG = np.array([8.0, 1.0, -6.0, -14.0])
_PALM_BREADTH = 0.45  # palm breadth / hand length
# Flexion (deg) of MCP, PIP, DIP: open, power grasp, pointing.
_FLEX_OPEN = np.array([5.0, 6.0, 4.0])
_FLEX_GRASP = np.array([38.0, 50.0, 30.0])
_FLEX_POINT = np.array([[5.0, 8.0, 5.0], [80.0, 95.0, 60.0], [80.0, 95.0, 60.0], [80.0, 95.0, 60.0]])
# Thumb: CMC along/across, metacarpal/proximal/distal lengths; (azimuth toward the thumb side, elevation
# toward the palm, MCP flex, IP flex) in deg for open / grasp / point.
_THUMB_CMC = (0.10, 0.30)
_THUMB_PHALANX = np.array([0.251, 0.196, 0.158])
_THUMB_OPEN = np.array([45.0, 15.0, 5.0, 5.0])
_THUMB_GRASP = np.array([20.0, 55.0, 20.0, 25.0])
_THUMB_POINT = np.array([10.0, 60.0, 35.0, 40.0])


def thumb_sign(side: str) -> float:
    """+1 if the thumb lies along +y of the hand frame (left hand), -1 if along -y (right hand).

    The hand frame is right-handed: x from the wrist toward the fingers, z the palm normal (out of the
    palm, the side that grasps), y = z cross x. With the palm down and the fingers forward, y points to
    the worker's right, where a left hand's thumb is."""
    if side not in SIDES:
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    return 1.0 if side == "left" else -1.0


def hand_keypoints_local(shape: HandShape, side: str, hand_length_m: float) -> np.ndarray:
    """The 21 hand keypoints (``HAND_KEYPOINTS`` order) in the hand frame, wrist at the origin, m."""
    L = float(hand_length_m)
    B = _PALM_BREADTH * L
    s = thumb_sign(side)
    g = min(max(shape.grip, 0.0), 1.0)
    pt = min(max(shape.point, 0.0), 1.0)
    x, y, z = np.eye(3)
    out = np.zeros((21, 3))
    # Thumb.
    th = (1 - pt) * (_THUMB_OPEN + (_THUMB_GRASP - _THUMB_OPEN) * g) + pt * _THUMB_POINT
    az, el, f1, f2 = np.radians(th)
    cmc = _THUMB_CMC[0] * L * x + s * _THUMB_CMC[1] * B * y + 0.02 * L * z
    d0 = np.cos(el) * (np.cos(az) * x + s * np.sin(az) * y) + np.sin(el) * z
    zperp = z - np.dot(z, d0) * d0
    zperp /= np.linalg.norm(zperp)
    mcp = cmc + _THUMB_PHALANX[0] * L * d0
    d1 = np.cos(f1) * d0 + np.sin(f1) * zperp
    ip = mcp + _THUMB_PHALANX[1] * L * d1
    d2 = np.cos(f1 + f2) * d0 + np.sin(f1 + f2) * zperp
    tip = ip + _THUMB_PHALANX[2] * L * d2
    out[1:5] = (cmc, mcp, ip, tip)
    # Fingers.
    base_flex = _FLEX_OPEN + (_FLEX_GRASP - _FLEX_OPEN) * g
    for k in range(4):
        flex = np.radians((1 - pt) * base_flex + pt * _FLEX_POINT[k])
        spread = np.radians(_SPREAD_DEG[k] * (1.0 - 0.6 * max(g, pt)))
        inplane = np.cos(spread) * x + s * np.sin(spread) * y
        p = _MCP_ALONG[k] * L * x + s * _MCP_ACROSS[k] * B * y
        pts = [p]
        phi = 0.0
        for j in range(3):
            phi += flex[j]
            p = p + _PHALANX[k, j] * L * (np.cos(phi) * inplane + np.sin(phi) * z)
            pts.append(p)
        out[5 + 4 * k: 9 + 4 * k] = pts
    return out


def hand_keypoints(wrist, rotation, shape: HandShape, side: str, hand_length_m: float) -> np.ndarray:
    """The 21 hand keypoints in the world (m): ``hand_keypoints_local`` placed at ``wrist`` turned by
    ``rotation`` (3x3, columns: fingers, lateral, palm normal)."""
    return np.asarray(wrist, float) + hand_keypoints_local(shape, side, hand_length_m) @ np.asarray(rotation).T


def hand_rotation(direction, pitch_rad: float, roll_rad: float = 0.0) -> np.ndarray:
    """A hand frame (columns: fingers x, lateral y, palm normal z) with the fingers pointing along the
    horizontal ``direction`` tipped down by ``pitch_rad``, the palm facing down, then rolled about the
    finger axis by ``roll_rad`` (positive turns the palm normal toward +y of the hand)."""
    h = np.asarray(direction, float) * np.array([1.0, 1.0, 0.0])
    n = np.linalg.norm(h)
    h = h / n if n > 1e-9 else np.array([0.0, 1.0, 0.0])
    xh = np.cos(pitch_rad) * h - np.sin(pitch_rad) * UP
    zh = -UP - np.dot(-UP, xh) * xh
    zh /= np.linalg.norm(zh)
    yh = motion.cross3(zh, xh)
    r = np.column_stack([xh, yh, zh])
    if roll_rad:
        r = r @ Rotation.from_rotvec([roll_rad, 0.0, 0.0]).as_matrix()
    return r


def grasp_offset(hand_length_m: float, object_radius_m: float) -> np.ndarray:
    """Hand-frame vector from the wrist to the centre of an apple held in a power grasp, m."""
    return np.array([0.45 * hand_length_m, 0.0, object_radius_m + 0.13 * hand_length_m])


def press_offset(side: str, hand_length_m: float) -> np.ndarray:
    """Hand-frame vector from the wrist to the index fingertip in the pointing posture, m."""
    return hand_keypoints_local(PRESS, side, hand_length_m)[KEYPOINT_INDEX["index_tip"]]


class TrunkPose(NamedTuple):
    """How the trunk is turned about the pelvis: leaning forward and to the right (rad, about the body's
    lateral and forward axes), and twisted about the vertical (rad, + to the left)."""

    lean_forward_rad: float
    lean_right_rad: float
    twist_rad: float

    @property
    def lean_rad(self) -> float:
        return float(np.hypot(self.lean_forward_rad, self.lean_right_rad))


@dataclass(frozen=True)
class BodyPose:
    """One posture of the worker. Positions in metres, world frame."""

    joints: np.ndarray
    """(25, 3), rows in ``BODY_JOINTS`` order."""
    hands: dict[str, np.ndarray]
    """Per side, (21, 3) in ``HAND_KEYPOINTS`` order."""
    capsules: list[Capsule]
    reached: dict[str, bool]
    """Per side, whether the IK put the wrist exactly at its goal."""
    reach_error_m: dict[str, float]
    """Per side, how far the wrist stopped short of its goal (0 when reached), m."""
    gaze_direction: np.ndarray
    """Unit vector the head faces (it turns most of the way toward the gaze point)."""
    trunk_lean_rad: float
    trunk_twist_rad: float
    elbow_dirs: dict[str, np.ndarray]
    """Per side, the unit direction of the elbow from its circle's centre (``motion.ArmIK.elbow_dir``)."""

    def joint(self, name: str) -> np.ndarray:
        return self.joints[JOINT_INDEX[name]]


class BodyModel:
    """The kinematic body of one participant; ``pose(...)`` is a pure function of its arguments."""

    def __init__(self, participant: Participant):
        self.p = participant
        H = participant.body_height_m
        self.H = H
        self.torso_length_m = participant.shoulder_height_m - participant.hip_height_m
        self.reach_m = participant.arm_reach_m
        scale = H / 1.75
        self.radius_m = {
            "head": 0.095 * scale,
            "torso": 0.13 * scale,
            "upper_arm": 0.047 * scale,
            "forearm": 0.039 * scale,
            "hand": 0.045 * scale,
        }

    # --- frames -------------------------------------------------------------------------------------
    @staticmethod
    def frame(facing) -> tuple[np.ndarray, np.ndarray]:
        """(forward, right) unit vectors on the floor for a body facing ``facing`` (z ignored)."""
        f = np.asarray(facing, float) * np.array([1.0, 1.0, 0.0])
        n = np.linalg.norm(f)
        f = f / n if n > 1e-9 else np.array([0.0, 1.0, 0.0])
        return f, motion.cross3(f, UP)

    def upright_shoulder(self, stand, facing, side: str) -> np.ndarray:
        """The shoulder joint of the upright body, m."""
        _, r = self.frame(facing)
        sgn = 1.0 if side == "right" else -1.0
        return np.asarray(stand, float) + UP * self.p.shoulder_height_m + r * sgn * self.p.shoulder_width_m / 2

    def trunk_goal(self, stand, facing, wrists: dict[str, np.ndarray]) -> TrunkPose:
        """The trunk posture these wrist goals call for: leaning toward a far goal (``motion.trunk_lean``:
        none within 0.75 of the arm's reach), twisting a little toward the side the hands work on."""
        f, r = self.frame(facing)
        stand = np.asarray(stand, float)
        pelvis = stand + UP * self.p.hip_height_m
        lean, twist_sum, weight_sum = 0.0, 0.0, 0.0
        lean_dir = np.zeros(3)
        for side, w in wrists.items():
            w = np.asarray(w, float)
            s0 = self.upright_shoulder(stand, facing, side)
            dist = float(np.linalg.norm(w - s0))
            lean_h = motion.trunk_lean(dist, self.reach_m, self.p.max_trunk_lean_rad)
            hvec = (w - pelvis) * np.array([1.0, 1.0, 0.0])
            hn = np.linalg.norm(hvec)
            hdir = hvec / hn if hn > 1e-9 else f
            lean = max(lean, lean_h)
            need = lean_h / self.p.max_trunk_lean_rad
            lean_dir += need * need * hdir  # the hand that needs the lean most sets its direction
            bearing = float(np.arctan2(np.dot(motion.cross3(f, hdir), UP), np.dot(f, hdir)))  # + to the left
            weight = motion.smoothstep((dist / self.reach_m - 0.45) / 0.5) * (0.15 + need * need)
            twist_sum += weight * bearing
            weight_sum += weight
        twist = float(np.clip(0.4 * twist_sum / max(weight_sum, 1.0), -0.35, 0.35))
        forward, right = float(np.dot(lean_dir, f)), 0.5 * float(np.dot(lean_dir, r))
        n = float(np.hypot(forward, right))
        forward, right = (forward / n, right / n) if n > 1e-9 else (1.0, 0.0)
        return TrunkPose(lean * forward, lean * right, twist)

    def trunk_rotation(self, facing, trunk: TrunkPose) -> np.ndarray:
        """The trunk's rotation about the pelvis (3x3, world) for this posture."""
        f, r = self.frame(facing)
        lean_vec = trunk.lean_forward_rad * motion.cross3(UP, f) + trunk.lean_right_rad * motion.cross3(UP, r)
        rot = Rotation.from_rotvec(lean_vec) * Rotation.from_rotvec(UP * trunk.twist_rad)
        return rot.as_matrix()

    def _neck(self, pelvis: np.ndarray, rot: np.ndarray, forward: np.ndarray) -> np.ndarray:
        """The neck joint on the trunk rotated by ``rot`` about the pelvis, m."""
        return pelvis + rot @ (forward * 0.005 * self.H + UP * (NECK_HEIGHT_RATIO * self.H - self.p.hip_height_m))

    def head_centre(self, stand, facing, trunk: TrunkPose) -> np.ndarray:
        """The head's centre for this trunk posture, looking straight ahead (m): where a lean takes it."""
        f, _ = self.frame(facing)
        rot = self.trunk_rotation(facing, trunk)
        neck = self._neck(np.asarray(stand, float) + UP * self.p.hip_height_m, rot, f)
        return neck + rot @ (f * 0.02 * self.H + UP * (HEAD_CENTRE_RATIO - NECK_HEIGHT_RATIO) * self.H)

    def shoulders(self, stand, facing, wrists: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Both shoulder joints (m) of the body posed for these wrist goals (a side left out of
        ``wrists`` does not pull the trunk)."""
        rot = self.trunk_rotation(facing, self.trunk_goal(stand, facing, wrists))
        _, r = self.frame(facing)
        pelvis = np.asarray(stand, float) + UP * self.p.hip_height_m
        out = {}
        for side in SIDES:
            sgn = 1.0 if side == "right" else -1.0
            out[side] = pelvis + rot @ (UP * self.torso_length_m + r * sgn * self.p.shoulder_width_m / 2)
        return out

    def can_reach(self, stand, facing, side: str, wrist_goal, margin_m: float = 0.01) -> bool:
        """Whether ``side``'s wrist can reach ``wrist_goal`` (leaning as needed) with ``margin_m`` to spare."""
        s = self.shoulders(stand, facing, {side: np.asarray(wrist_goal, float)})[side]
        d = float(np.linalg.norm(np.asarray(wrist_goal, float) - s))
        return abs(self.p.upper_arm_m - self.p.forearm_m) + margin_m <= d <= self.reach_m - margin_m

    # --- the full posture ---------------------------------------------------------------------------
    def pose(self, stand, facing, wrists: dict[str, np.ndarray], hand_rotations: dict[str, np.ndarray],
             hand_shapes: dict[str, HandShape], gaze_target=None, trunk: TrunkPose | None = None,
             elbow_dirs: dict[str, np.ndarray] | None = None, max_swivel_turn_rad: float | None = None) -> BodyPose:
        """The posture reaching each wrist goal (both sides required), the trunk posed as ``trunk`` (by
        default, as the wrist goals call for: ``trunk_goal``). Given the last pose's ``elbow_dirs`` and
        ``max_swivel_turn_rad``, each elbow turns round its arm no more than that since then
        (``motion.two_link_ik``'s ``previous``)."""
        p, H = self.p, self.H
        stand = np.asarray(stand, float)
        f, r = self.frame(facing)
        if trunk is None:
            trunk = self.trunk_goal(stand, facing, wrists)
        rot = self.trunk_rotation(facing, trunk)
        pelvis = stand + UP * p.hip_height_m
        J = np.zeros((len(BODY_JOINTS), 3))

        def torso(x_right: float, y_fwd: float, z_up: float) -> np.ndarray:
            return pelvis + rot @ (r * x_right + f * y_fwd + UP * z_up)

        Lt = self.torso_length_m
        J[JOINT_INDEX["spine_base"]] = pelvis
        J[JOINT_INDEX["spine_mid"]] = torso(0.0, -0.01 * H, 0.48 * Lt)
        J[JOINT_INDEX["spine_shoulder"]] = torso(0.0, 0.0, Lt + 0.012 * H)
        neck = self._neck(pelvis, rot, f)
        J[JOINT_INDEX["neck"]] = neck
        # Legs: hips on the pelvis, knees and ankles under them, feet forward.
        hip_half = 0.05 * H
        for side in SIDES:
            sgn = 1.0 if side == "right" else -1.0
            J[JOINT_INDEX[f"hip_{side}"]] = pelvis + r * sgn * hip_half - UP * 0.02 * H
            knee = stand + r * sgn * hip_half * 1.05 + f * 0.012 * H + UP * KNEE_HEIGHT_RATIO * H
            J[JOINT_INDEX[f"knee_{side}"]] = knee
            ankle = stand + r * sgn * hip_half * 1.1 + UP * ANKLE_HEIGHT_RATIO * H
            J[JOINT_INDEX[f"ankle_{side}"]] = ankle
            J[JOINT_INDEX[f"foot_{side}"]] = (
                ankle + f * 0.5 * FOOT_LENGTH_RATIO * H + r * sgn * 0.01 * H - UP * 0.6 * ANKLE_HEIGHT_RATIO * H
            )
        # Arms and hands.
        hands: dict[str, np.ndarray] = {}
        reached: dict[str, bool] = {}
        miss: dict[str, float] = {}
        elbows: dict[str, np.ndarray] = {}
        elbow_dir: dict[str, np.ndarray] = {}
        elbow_ref = -UP - 0.6 * (rot @ f)
        for side in SIDES:
            sgn = 1.0 if side == "right" else -1.0
            shoulder = torso(sgn * p.shoulder_width_m / 2, 0.0, Lt)
            # The elbow hangs down and, when the arm points down, back (it never flips forward).
            ik = motion.two_link_ik(shoulder, wrists[side], p.upper_arm_m, p.forearm_m,
                                    swivel_rad=p.elbow_swivel_rad, outward=rot @ (r * sgn), down=elbow_ref,
                                    previous=None if elbow_dirs is None else elbow_dirs.get(side),
                                    max_turn_rad=max_swivel_turn_rad)
            elbow_dir[side] = ik.elbow_dir
            kp = hand_keypoints(ik.wrist, hand_rotations[side], hand_shapes[side], side, p.hand_m)
            hands[side] = kp
            reached[side] = ik.reached
            miss[side] = float(np.linalg.norm(ik.wrist - np.asarray(wrists[side], float)))
            elbows[side] = ik.elbow
            J[JOINT_INDEX[f"shoulder_{side}"]] = shoulder
            J[JOINT_INDEX[f"elbow_{side}"]] = ik.elbow
            J[JOINT_INDEX[f"wrist_{side}"]] = ik.wrist
            J[JOINT_INDEX[f"hand_{side}"]] = 0.5 * (kp[0] + kp[KEYPOINT_INDEX["middle_mcp"]])
            J[JOINT_INDEX[f"hand_tip_{side}"]] = kp[KEYPOINT_INDEX["middle_tip"]]
            J[JOINT_INDEX[f"thumb_{side}"]] = kp[KEYPOINT_INDEX["thumb_tip"]]
        # Head: from the neck, turned toward the gaze point.
        head_base = neck
        if gaze_target is None:
            gaze = rot @ f
        else:
            g = np.asarray(gaze_target, float) - (neck + UP * 0.066 * H)
            gaze = g / np.linalg.norm(g) if np.linalg.norm(g) > 1e-9 else rot @ f
        # The head turns part of the way (the eyes do the rest): ~70% of the yaw, ~60% of the pitch.
        head_rot = motion.head_rotation(f, gaze, yaw_share=0.7, pitch_share=0.6)
        head = head_base + head_rot @ np.array([0.0, 0.02 * H, (HEAD_CENTRE_RATIO - NECK_HEIGHT_RATIO) * H])
        J[JOINT_INDEX["head"]] = head
        gaze_dir = head_rot[:, 1].copy()
        # Capsules.
        rad = self.radius_m
        caps = [
            Capsule("head", neck + (head - neck) * 0.3, head + UP * 0.01 * H, rad["head"]),
            Capsule("torso", J[JOINT_INDEX["spine_base"]] + rot @ UP * 0.03 * H,
                    J[JOINT_INDEX["spine_shoulder"]] - rot @ UP * 0.04 * H, rad["torso"]),
        ]
        for side in SIDES:
            kp = hands[side]
            caps.append(Capsule(f"upper_arm_{side}", J[JOINT_INDEX[f"shoulder_{side}"]].copy(), elbows[side].copy(),
                                rad["upper_arm"]))
            caps.append(Capsule(f"forearm_{side}", elbows[side].copy(), J[JOINT_INDEX[f"wrist_{side}"]].copy(),
                                rad["forearm"]))
            hand_end = 0.5 * (kp[KEYPOINT_INDEX["middle_mcp"]] + kp[KEYPOINT_INDEX["middle_tip"]])
            caps.append(Capsule(f"hand_{side}", kp[0] + (hand_end - kp[0]) * 0.25, hand_end, rad["hand"]))
        return BodyPose(joints=J, hands=hands, capsules=caps, reached=reached, reach_error_m=miss,
                        gaze_direction=gaze_dir,
                        trunk_lean_rad=trunk.lean_rad, trunk_twist_rad=float(trunk.twist_rad),
                        elbow_dirs=elbow_dir)
