"""Config and ports of the safety service: the worker's capsules, eq. 6's constants, ISO/TS 15066's
parameters, stream deadlines and the services safety depends on.

Sources of the defaults are given field by field. HRC-IMC (the seed paper) states eq. 6 but gives no
values for F_e, k_a, k_b, k_c, nor for the safety-state thresholds: those below are this project's
choices, stated with their reasoning.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from common.ports import Input, Ports
from proto import topics
from proto.sensors import BODY_JOINTS


@dataclass
class LimbCapsule:
    """One capsule of the worker's body: the segment between two skeleton joints, swept by a sphere."""

    name: str
    """The human link's name, as reported in ``ArmSafety.closest_human_link``."""
    joint_a: str
    """A joint of ``proto.sensors.BODY_JOINTS``: one end of the segment."""
    joint_b: str
    """The other end (may equal ``joint_a``: a sphere)."""
    radius_m: float
    """Radius of the flesh around the segment, m."""


def _limbs() -> list[LimbCapsule]:
    # The capsules of twin/worker/body.py (head, torso, upper arms, forearms, hands), with the radii that
    # model gives its tallest participant (1.98 m: its 1.75 m radii x 1.13), rounded up, so that one
    # table covers every worker; the hand runs to the middle finger's tip and a thin thumb capsule is
    # added, since the skeleton, unlike the twin, has no palm keypoints. The legs are left out: they stay
    # below the bench top, out of the arms' reach (add them here for a cell where they are not).
    out = [LimbCapsule("head", "neck", "head", 0.11), LimbCapsule("torso", "spine_base", "spine_shoulder", 0.15)]
    for side in ("left", "right"):
        out += [
            LimbCapsule(f"upper_arm_{side}", f"shoulder_{side}", f"elbow_{side}", 0.055),
            LimbCapsule(f"forearm_{side}", f"elbow_{side}", f"wrist_{side}", 0.045),
            LimbCapsule(f"hand_{side}", f"wrist_{side}", f"hand_tip_{side}", 0.05),
            LimbCapsule(f"thumb_{side}", f"wrist_{side}", f"thumb_{side}", 0.02),
        ]
    return out


TRUNK_JOINTS = ("spine_base", "spine_shoulder", "neck", "head", "shoulder_left", "shoulder_right")
"""The joints of the default limbs that belong to the trunk."""
RIGID_GROUPS = (TRUNK_JOINTS,) + tuple(
    (f"wrist_{side}", f"hand_tip_{side}", f"thumb_{side}") for side in ("left", "right"))
"""The default ``HumanConfig.rigid_groups``: the trunk and each hand."""


@dataclass
class HumanConfig:
    """How the skeleton becomes capsules and speeds."""

    limbs: list[LimbCapsule] = field(default_factory=_limbs)
    """The worker's capsules; a skeleton that lacks one of their joints is rejected."""
    min_confidence: float = 0.5
    """A joint reported with a lower confidence, or ``tracked: false``, counts as untracked."""
    untracked_margin_m: float = 0.05
    """Policy for untracked joints: they are used where the tracker puts them, and each capsule touching
    one grows by this much, plus ``untracked_growth_m_s`` for every second since the joint was last
    tracked, up to ``untracked_max_margin_m`` (a joint never tracked gets the maximum at once)."""
    untracked_growth_m_s: float = 1.0
    """How fast an untracked joint's uncertainty grows, m/s (a hand can move that far unseen)."""
    untracked_max_margin_m: float = 0.2
    """The largest inflation of an untracked joint's capsules, m."""
    velocity_time_constant_s: float = 0.1
    """Joint velocities are finite differences of successive frames smoothed by a first-order low pass
    of this time constant (3 frames at 30 Hz): the tracker's jitter would otherwise read as speed."""
    max_gap_s: float = 0.3
    """Two frames further apart than this restart the velocity filter (no speed through a gap)."""
    rigid_groups: list[list[str]] = field(default_factory=lambda: [list(g) for g in RIGID_GROUPS])
    """Joints that move together as one body (members that no limb above uses are left out). A joint of a group whose own speed is
    not measured (occluded, or not yet timed) is taken to move no faster than the fastest measured joint
    of its group plus ``rigid_speed_margin_m_s``; with no measured joint in the group, the separation
    criterion's ``default_human_speed_m_s`` applies. The default groups: the trunk of a worker standing
    at the bench (spine, neck, head and shoulders; its fastest points in a lean, the head, or a twist,
    the shoulders, are the ones furthest from the pivot, and the body tracker rarely loses all of them at
    once, while the robot's arms often hide the sternum, ``spine_shoulder``, from a camera behind it), and
    each hand (wrist, hand tip, thumb: a palm a few cm across, whose fingertip and thumb joints the
    tracker loses more often than the wrist)."""
    rigid_speed_margin_m_s: float = 0.3
    """Added to a rigid group's fastest measured speed for its unmeasured joints, m/s (the trunk is not
    perfectly rigid: the shoulders shrug, the spine bends)."""

    def __post_init__(self) -> None:
        if not self.limbs:
            raise ValueError("limbs: at least one capsule is needed")
        for limb in self.limbs:
            if not limb.radius_m >= 0:
                raise ValueError(f"limb {limb.name}: radius_m must be >= 0, got {limb.radius_m}")
        for name in ("untracked_margin_m", "untracked_growth_m_s", "untracked_max_margin_m"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not self.velocity_time_constant_s > 0 or not self.max_gap_s > 0:
            raise ValueError("velocity_time_constant_s and max_gap_s must be > 0")
        if not self.rigid_speed_margin_m_s >= 0:
            raise ValueError(f"rigid_speed_margin_m_s must be >= 0, got {self.rigid_speed_margin_m_s}")
        for group in self.rigid_groups:
            strangers = [j for j in group if j not in BODY_JOINTS]
            if strangers:
                raise ValueError(f"rigid group {group}: {strangers} are not body joints ({', '.join(BODY_JOINTS)})")


@dataclass
class ForceConfig:
    """HRC-IMC eq. 6, F_vt = F_e / (1 + ((d_t - k_b) / k_a)^(2 k_c)), and the safety state from the
    superposed force F_co and its duration."""

    force_e_n: float = 140.0
    """F_e, N: the force at the end-effector that the virtual force peaks at. 140 N is ISO/TS 15066
    Table A.2's permissible quasi-static contact force for the hands and fingers, the body region that
    meets the robot in this cell, so that a virtual force reads against a contact limit."""
    k_a_m: float = 0.15
    """k_a, m: the width of the bell; F_vt is F_e / 2 at d_t = k_b + k_a."""
    k_b_m: float = 0.05
    """k_b, m: the distance at which F_vt reaches F_e; nearer than this the force stays at F_e (eq. 6
    itself would fall again below k_b, which a repulsive force must not)."""
    k_c: float = 2.0
    """k_c: the steepness; 2 gives F_vt(0.2 m) = 70 N, F_vt(0.25 m) = 34 N, F_vt(0.3 m) = 16 N,
    F_vt(0.4 m) = 4.6 N with the defaults above."""
    warning_force_n: float = 35.0
    """F_co at or above this is WARNING (a quarter of F_e: one contact region about 0.25 m from the worker)."""
    danger_force_n: float = 140.0
    """F_co at or above this is DANGER at once (F_e: one contact region at k_b, or several superposed)."""
    danger_after_s: float = 1.5
    """The duration criterion: WARNING held this long becomes DANGER (0: never)."""
    still_speed_m_s: float = 0.01
    """An arm whose capsules' ends all move slower than this stands still: the duration criterion's
    exposure does not grow, and restarts after ``release_s`` (``force.LevelTracker``), m/s."""
    release_s: float = 0.2
    """A level holds until the force has stayed below its threshold this long (no chatter on noise)."""
    contact_spacing_m: float = 0.2
    """Bodies whose points closest to the worker lie within this of a nearer body's are one contact
    region and count once in F_co (0: every body counts)."""
    warning_max_scale: float = 0.6
    """Speed scale at the WARNING threshold, falling linearly to 0 at ``danger_force_n``."""
    enabled: bool = True
    """False: the force criterion does not act (level SAFE, F_co still reported). An experimental
    condition (``hrcell experiment picking --safety contact``), never a cell's: HIP's YuMi had nothing but
    its protective stop at contact."""

    def __post_init__(self) -> None:
        if not (self.force_e_n > 0 and self.k_a_m > 0 and self.k_c > 0):
            raise ValueError("force_e_n, k_a_m and k_c must be > 0")
        if not 0 < self.warning_force_n < self.danger_force_n:
            raise ValueError(
                f"need 0 < warning_force_n ({self.warning_force_n}) < danger_force_n ({self.danger_force_n})"
            )
        if not self.contact_spacing_m >= 0:
            raise ValueError(f"contact_spacing_m must be >= 0, got {self.contact_spacing_m}")
        if not (self.danger_after_s >= 0 and self.release_s >= 0 and 0 <= self.warning_max_scale <= 1):
            raise ValueError("danger_after_s and release_s must be >= 0, warning_max_scale in [0, 1]")
        if not self.still_speed_m_s >= 0:
            raise ValueError(f"still_speed_m_s must be >= 0, got {self.still_speed_m_s}")


@dataclass
class SeparationConfig:
    """ISO/TS 15066:2016 §5.5.4 speed and separation monitoring:
    S_p = S_h + S_r + S_s + C + Z_d + Z_r, S_h = v_h (T_r + T_s), S_r = v_r T_r, S_s = v_r T_s / 2."""

    human_speed_m_s: float | None = None
    """v_h: None measures it per human link from the skeleton (filtered joint velocities; an untracked
    or not yet timed joint counts at its rigid group's bound, ``HumanConfig.rigid_groups``, or else at
    ``default_human_speed_m_s``); a number uses that constant."""
    default_human_speed_m_s: float = 1.6
    """The standard's human speed when it is not measured (ISO/TS 15066 5.5.4.2.3, after ISO 13855)."""
    reaction_time_s: float = 0.1
    """T_r, s: from the human's move to the robot starting to stop: one 30 Hz frame (33 ms), the
    tracker's and the bus's latency, this service and one arm control period. Measure it per cell."""
    stopping_time_s: float = 0.2
    """T_s, s: the robot's time to stop from speed. Neither Rethink nor the seed papers publish Baxter's;
    0.2 s is an assumption to replace by the stopping measurement of ISO 10218-1 Annex B."""
    intrusion_distance_m: float = 0.0
    """C, m: how far a body part reaches past the sensed model before it is detected. ISO 13855 sizes
    it from a protective device's detection capability; here the capsules already enclose the tracked
    limbs to the fingertips, so only the tracker's error remains, and that is Z_d."""
    human_uncertainty_m: float = 0.05
    """Z_d, m: the body tracker's position error: Kinect V2 joints are off by 2-5 cm from motion capture
    (Wang et al., IEEE ICHI 2015), about what the twin's tracker noise gives a hand at the bench."""
    robot_uncertainty_m: float = 0.005
    """Z_r, m: the robot's position uncertainty; Baxter's 5 mm repeatability (HRC-IMC §2.1.1)."""
    slowdown_distance_m: float = 0.3
    """Beyond S_p the speed scale rises linearly from 0 to 1 over this distance (SLOW); further is GO."""
    enabled: bool = True
    """False: no separation monitoring (S_p still reported); an experimental condition, as
    ``ForceConfig.enabled``. The fail-safe stops on stale or missing inputs act whatever these say."""
    directional_speeds: bool = True
    """True (the standard's definition: "directed speed ... in the direction of" the other): v_h and v_r
    are the components of the velocities along the line between the closest points, toward each other;
    a limb moving away or across counts for what it closes in. A limb whose speed is not measured counts
    at its assumed speed straight toward the robot. False: speed magnitudes, whatever their direction
    (more conservative; the robot stops more often for motion that does not approach it)."""

    def __post_init__(self) -> None:
        if self.human_speed_m_s is not None and not self.human_speed_m_s >= 0:
            raise ValueError(f"human_speed_m_s must be >= 0 or null, got {self.human_speed_m_s}")
        for name in ("default_human_speed_m_s", "reaction_time_s", "stopping_time_s", "intrusion_distance_m",
                     "human_uncertainty_m", "robot_uncertainty_m"):  # fmt: skip
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not self.slowdown_distance_m > 0:
            raise ValueError(f"slowdown_distance_m must be > 0, got {self.slowdown_distance_m}")


@dataclass
class Config:
    robot: str = "baxter"
    """Robot uid (``twin.robots``): its collision URDF gives the links; it must be the twin's robot."""
    layout: str = "picking-v1"
    """The cell's layout (``common.layout``): where the robot stands, as the twin places it."""
    arms: list[str] = field(default_factory=lambda: ["left", "right"])
    """The arms to judge; each gets an ``ArmSafety`` in every ``SafetyState``."""
    rate_hz: float = 50.0
    """A ``SafetyState`` goes out at every skeleton frame and at least this often (on the wall clock; in
    lockstep at every skeleton frame and clock tick, and only then)."""
    valid_for_s: float = 0.1
    """How long each ``SafetyState`` permits motion after its capture (5 periods at 50 Hz)."""
    skeleton_deadline_s: float = 0.2
    """A skeleton older than this means STOP (6 frames of a 30 Hz tracker)."""
    joint_state_deadline_s: float = 0.1
    """An arm whose joint state is older than this is STOPped (10 periods of Baxter's 100 Hz)."""
    intent_deadline_s: float = 0.5
    """When the intent input is wired: a newest hand intent older than this means STOP (3 of its
    150 ms ticks)."""
    required_services: list[str] | None = None
    """Services whose liveliness token must be up, else STOP. None: those the wired inputs name (the
    ``twin`` of ``twin/skeleton``; an input wired to ``*/...`` names none)."""
    human: HumanConfig = field(default_factory=HumanConfig)
    force: ForceConfig = field(default_factory=ForceConfig)
    separation: SeparationConfig = field(default_factory=SeparationConfig)

    def __post_init__(self) -> None:
        if not self.arms or len(set(self.arms)) != len(self.arms):
            raise ValueError(f"arms must name each arm once, got {self.arms}")
        if not self.rate_hz > 0 or not self.valid_for_s > 0:
            raise ValueError("rate_hz and valid_for_s must be > 0")
        for name in ("skeleton_deadline_s", "joint_state_deadline_s", "intent_deadline_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")


PORTS = Ports(
    inputs={
        "skeleton": Input(topics.SKELETON, doc="the worker's body joints (a body tracker, or the twin's)"),
        "joint_state": Input(topics.JOINT_STATE, doc="measured joints per arm (the twin's hardware or a driver)"),
        "intent": Input(topics.INTENT, required=False, doc="hand intents: when wired, a stale stream means STOP"),
        "clock": Input(topics.CLOCK, required=False, doc="a lockstep clock: answered with step_done, and "
                       "deadlines then run in simulated time"),
    },
    outputs=(topics.SAFETY, topics.STEP_DONE),
)
