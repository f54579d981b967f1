"""The worker's task behaviour: a deterministic state machine, stepped with dt, that picks apples into the
worker's buffer and presses the reset button, moving a ``BodyModel`` with minimum-jerk reaches.

Consumes, every step: a ``LayoutView`` (a small mutable dataclass the twin owns and updates: the apples
the worker may pick now, its buffer, the reset button, rest positions, whether the robot's buffers are
full). Produces, every step: a ``WorkerState`` (25 body joints, 21 keypoints a hand, collision capsules,
the current action, the active hand, targets, held objects and the ``WorkerEvent`` list of that step).

The task (HIP §IV.A): apples lie in the collaborative areas; the worker, free in pace, targets and hands,
reaches for one (chosen per its ``target_policy_weights``: nearest / random / left-to-right sweep),
grasps it (a short dwell), carries it to its buffer, releases it, pauses per its pace, and goes on. Some
reaches hesitate (stop part-way, pause, continue) and some change their mind (re-plan, mid-flight, from
the current position and velocity, to another apple). If an apple it reaches for disappears (the robot
took it), the worker notices after its reaction time and re-targets. When told that the robot's buffers
are full it presses the reset button (reach, press, return), after its reaction time, again every
``RESET_RETRY_S`` while the flag stays up. With nothing it may pick for ``WAIT_WITHDRAW_S`` (the robot is
over the apples left, or there are none) it lowers its hands off the bench until it has. Touched by the
robot (``Worker.touched``, the twin's contacts), it draws back: after its reaction time, a hand on the
touched side that is reaching for an apple gives the reach up and returns to rest, and the next pick
waits its pace (a hand holding an apple carries on).

The body follows the hands: the trunk leans and twists toward the posture where the hands are going
(``BodyModel.trunk_goal`` of the segments' ends), through a critically damped, rate-limited follower
(``TRUNK_*``), so that it starts with a reach and never turns faster than a person's; the elbows turn
round their arms no faster than ``ELBOW_SWIVEL_RATE_RAD_S``.

Events tell the twin what to do with the objects: ``grasped`` (attach the apple to the hand: its centre
is ``WorkerState.held[hand][1]`` every step until ``released``), ``released`` (the apple drops into the
worker's buffer at the event's position), ``pressed_reset``. ``reach_started``, ``target_changed`` and
``hesitated`` are ground truth for evaluating intent prediction; ``withdrew`` is a reach given up at a
contact.

Determinism: every random draw comes from one generator seeded by (participant.seed, seed); apples are
considered in sorted id order, so the same participant, seed and inputs give identical output.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from twin.worker import motion
from twin.worker.body import (
    GRASP,
    JOINT_INDEX,
    OPEN,
    PRESS,
    RELAXED,
    SIDES,
    BodyModel,
    Capsule,
    HandShape,
    TrunkPose,
    grasp_offset,
    hand_rotation,
    press_offset,
)
from twin.worker.participant import Participant

Vec3 = Sequence[float]
ApplesInput = Mapping[str, Vec3] | Sequence[tuple[str, Vec3]]

RESET_RETRY_S = 3.0
"""If the robot-buffers-full flag is still up this long after a press, the worker presses again."""
PRESS_TRAVEL_M = 0.012
"""How far the fingertip pushes the button down."""
PRESS_APPROACH_M = 0.02
"""The fingertip stops this far above the button before pressing."""
TRUNK_OMEGA_RAD_S = 7.0
"""How fast the trunk follows the posture the hands' goals call for (critically damped: 90 % of a change
in 0.56 s, unless the rate limits bind)."""
TRUNK_LEAN_RATE_RAD_S = 1.0
"""The trunk's fastest lean (rad/s): forward flexion in reaching and picking stays under ~60 deg/s."""
TRUNK_TWIST_RATE_RAD_S = 1.2
"""The trunk's fastest twist about the vertical (rad/s)."""
ELBOW_SWIVEL_RATE_RAD_S = 4.0
"""The fastest the elbow turns round the shoulder-wrist axis (rad/s)."""
REACH_CACHE_SIZE = 4096
"""Reachability answers kept (they are recomputed after the cache is cleared at this size)."""
CROSS_BODY_M = 0.18
"""A one-handed worker still uses the other hand for apples this far across the body midline (m)."""
HEAD_CLEARANCE_M = 0.30
"""Nor does it start a reach that would lean its head within this of the robot (3D, of any of its
``LayoutView.robot_points``, anywhere from where the head is to where the reach's lean takes it), m:
bending over the bench for a far apple, a tall worker's head comes up against the upper forearm of a
Baxter arm working over the strip (measured: most worker-robot contacts of participant 0's runs were
head against forearm)."""
WAIT_WITHDRAW_S = 1.0
"""A worker with nothing it may pick for this long (the apples left lie where the robot works, or there
are none) takes its hands off the bench, in front of the hips, until it has (s). Hands left hovering over
the bench beside a working arm hold that arm at the separation monitor's stop for minutes (measured: runs
of the experiment cut off at 300 s with the worker waiting for the arm and the arm for the worker)."""

WITHDRAW_SPEED = 1.0
"""A hand withdrawing from a contact with the robot moves at this fraction of the participant's reach
speed (a return to rest after a pick: 0.8)."""

ACTIONS: tuple[str, ...] = (
    "idle", "reach", "hesitate", "grasp", "carry", "release", "return", "press_reach", "press",
)  # fmt: skip
"""Per-hand actions; ``WorkerState.action`` is the active hand's."""

EVENT_KINDS: tuple[str, ...] = (
    "reach_started", "target_changed", "hesitated", "grasped", "released", "pressed_reset", "withdrew",
)  # fmt: skip


@dataclass
class LayoutView:
    """What the worker knows of the cell (world frame, z up, metres). The twin owns it and may update any
    field between steps; ``apples`` and ``robot_buffers_full`` may also be callables read every step."""

    stand_position: Vec3
    """Floor point under the worker's pelvis (its z is the floor height), m."""
    buffer_position: Vec3
    """The worker's buffer: where a carried apple is released (the bench-top point under it), m."""
    reset_button_position: Vec3
    """Top centre of the reset button, m."""
    apples: ApplesInput | Callable[[], ApplesInput] = field(default_factory=dict)
    """The apples the worker may pick now: {id: centre xyz (m)} or [(id, xyz), ...], or a callable
    returning either. An apple the worker grasped should no longer be listed."""
    robot_buffers_full: bool | Callable[[], bool] = False
    """True while the robot's buffers are full and the worker should press reset."""
    facing: Vec3 = (0.0, 1.0, 0.0)
    """The direction the worker faces (horizontal), toward the bench."""
    table_height_m: float = 0.9
    """Height of the bench top, m."""
    rest_positions: Mapping[str, Vec3] | None = None
    """Per hand ("left", "right"), where the palm centre rests between actions, m; None: a relaxed
    posture in front of the hips, at least 12 cm above the bench top."""
    object_radius_m: float = 0.04
    """Radius of an apple, m."""
    release_height_m: float = 0.05
    """How far above the buffer position the apple's centre is when the hand lets it go, m."""
    robot_points: Callable[[], np.ndarray] | None = None
    """Points on the robot over the bench now ((M, 3), m; the twin's lie along its links, 5 cm apart at
    most), read when the worker chooses an apple; None: no robot to keep clear of
    (``Participant.robot_clearance_m``)."""

    def robot_now(self) -> np.ndarray:
        """The robot's points over the bench now, (M, 3) (empty without a robot)."""
        if self.robot_points is None:
            return np.zeros((0, 3))
        return np.asarray(self.robot_points(), float).reshape(-1, 3)

    def current_apples(self) -> dict[str, np.ndarray]:
        """The available apples now, as {id: centre (3,)}."""
        src = self.apples() if callable(self.apples) else self.apples
        items = src.items() if isinstance(src, Mapping) else src
        return {str(k): np.asarray(v, float).reshape(3) for k, v in items}

    def buffers_full(self) -> bool:
        return bool(self.robot_buffers_full() if callable(self.robot_buffers_full) else self.robot_buffers_full)


@dataclass(frozen=True)
class WorkerEvent:
    """Something the worker did during a step. ``kind`` is one of ``EVENT_KINDS``; ``object_id`` the apple
    concerned (None for ``pressed_reset``); ``position`` the apple centre (grasped, released), the
    button (pressed_reset) or the new target (reach_started, target_changed), m."""

    kind: str
    hand: str
    t_s: float
    object_id: str | None = None
    position: tuple[float, float, float] | None = None
    detail: str = ""


@dataclass
class WorkerState:
    """The worker after one step. Positions in metres, world frame."""

    t_s: float
    joints: np.ndarray
    """(25, 3) body joints in ``proto.sensors.BODY_JOINTS`` order."""
    hand_keypoints: dict[str, np.ndarray]
    """Per hand, (21, 3) keypoints in ``proto.sensors.HAND_KEYPOINTS`` order."""
    capsules: list[Capsule]
    action: str
    """The active hand's action (one of ``ACTIONS``)."""
    hand_actions: dict[str, str]
    active_hand: str | None
    """The hand that started the latest action (None before the first)."""
    target_id: str | None
    """The active hand's target apple (None when it has none)."""
    targets: dict[str, str | None]
    held: dict[str, tuple[str, np.ndarray]]
    """Per hand holding an apple: (apple id, apple centre now)."""
    events: list[WorkerEvent]
    gaze_direction: np.ndarray
    reached: dict[str, bool]
    """Per hand, whether the arm IK reached the planned wrist position."""
    reach_error_m: dict[str, float]
    """Per hand, how far the wrist stopped short of the planned position (0 when reached), m."""

    def joint(self, name: str) -> np.ndarray:
        return self.joints[JOINT_INDEX[name]]


class _Hand:
    """Motion and task state of one hand (internal)."""

    def __init__(self, side: str, wrist: np.ndarray, rot: np.ndarray, shape: HandShape):
        self.side = side
        self.action = "idle"
        self.seg: motion.Quintic | None = None
        self.seg_t0 = 0.0
        self.hold = wrist.copy()
        self.rot_from = rot.copy()
        self.rot_to = rot.copy()
        self.shape_from = shape
        self.shape_to = shape
        self.shape_t0 = 0.0
        self.shape_dur = 1e-3
        self.target_id: str | None = None
        self.target_pos: np.ndarray | None = None
        self.held_id: str | None = None
        self.timer = 0.0
        self.hesitate_at: float | None = None
        self.change_at: float | None = None
        self.vanished_t: float | None = None
        self.press_stage = ""

    # kinematics -------------------------------------------------------------------------------------
    def kin(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.seg is None:
            z = np.zeros(3)
            return self.hold.copy(), z, z.copy()
        return self.seg.state(t - self.seg_t0)

    def goal(self) -> np.ndarray:
        """Where the wrist is going: the end of the current segment (where it is, at rest)."""
        return self.hold.copy() if self.seg is None else self.seg.p1.copy()

    def rot(self, t: float) -> np.ndarray:
        if self.seg is None:
            return self.rot_to
        return motion.slerp(self.rot_from, self.rot_to, self.seg.phase(t - self.seg_t0))

    def shape(self, t: float) -> HandShape:
        s = motion.smoothstep((t - self.shape_t0) / self.shape_dur)
        return self.shape_from.blend(self.shape_to, s)

    def seg_done(self, t: float) -> bool:
        return self.seg is None or self.seg.done(t - self.seg_t0)

    def move(self, t: float, seg: motion.Quintic, rot_to: np.ndarray) -> None:
        self.rot_from = self.rot(t)
        self.rot_to = rot_to
        self.seg, self.seg_t0 = seg, t

    def settle(self, t: float) -> None:
        """Freeze at the current position (end of a segment)."""
        p, _, _ = self.kin(t)
        self.rot_from = self.rot_to = self.rot(t)
        self.hold, self.seg = p, None

    def set_shape(self, t: float, shape: HandShape, duration: float) -> None:
        self.shape_from = self.shape(t)
        self.shape_to = shape
        self.shape_t0 = t
        self.shape_dur = max(duration, 1e-3)

    @property
    def free(self) -> bool:
        return self.action in ("idle", "return") and self.held_id is None

    @property
    def reaching(self) -> bool:
        """Going for an apple, not holding one yet (reaching, hesitating or closing on it)."""
        return self.action in ("reach", "hesitate", "grasp") and self.held_id is None


class Worker:
    """The simulated worker: ``Worker(participant, layout_view, seed)``, then ``step(dt)`` each tick."""

    def __init__(self, participant: Participant, layout: LayoutView, seed: int = 0):
        self.participant = participant
        self.layout = layout
        self.body = BodyModel(participant)
        self.rng = np.random.default_rng([int(participant.seed) % (2**63), int(seed) % (2**63)])
        self.t = 0.0
        self._next_pick_t = participant.reaction_time_s
        self._second_pick_t: float | None = None
        self._waiting_since: float | None = None
        """When the worker last found nothing it may pick with both hands free (None: since it has)."""
        self._full_since: float | None = None
        self._last_press_t: float | None = None
        self._active: str | None = None
        self._events: list[WorkerEvent] = []
        self._hands: dict[str, _Hand] = {}
        self._reach_cache: dict[tuple, bool] = {}
        for side in SIDES:
            w, r = self._rest_goal(side)
            self._hands[side] = _Hand(side, w, r, RELAXED)
        self._gaze_point = self._stand + self._forward * 0.5 + np.array([0, 0, layout.table_height_m])
        # The trunk leans and twists toward where the hands are going (it starts with the reach, as
        # people's does), smoothly and no faster than a person's trunk turns.
        self._trunk = motion.CriticallyDamped(self._trunk_goal(), TRUNK_OMEGA_RAD_S,
                                              (TRUNK_LEAN_RATE_RAD_S, TRUNK_LEAN_RATE_RAD_S, TRUNK_TWIST_RATE_RAD_S))
        self._elbow_dirs: dict[str, np.ndarray] | None = None
        self._touched: dict[str, float] = {}
        """Per hand, when a contact on its side (or the head or trunk) was first felt and not yet reacted to."""
        self.touches = 0
        """Contacts with the robot the worker has been told of (``touched``)."""
        self._state = self._compose(0.0)

    # --- geometry -------------------------------------------------------------------------------------
    @property
    def _stand(self) -> np.ndarray:
        return np.asarray(self.layout.stand_position, float).reshape(3)

    @property
    def _forward(self) -> np.ndarray:
        return self.body.frame(self.layout.facing)[0]

    @property
    def _right(self) -> np.ndarray:
        return self.body.frame(self.layout.facing)[1]

    def _yaw_ref(self, side: str) -> np.ndarray:
        """The point the hand's pointing direction is taken from: behind the upright shoulder."""
        return self.body.upright_shoulder(self._stand, self.layout.facing, side) - self._forward * 0.3

    def _rest_palm(self, side: str) -> np.ndarray:
        rp = self.layout.rest_positions
        if rp is not None and side in rp:
            return np.asarray(rp[side], float).reshape(3)
        H = self.participant.body_height_m
        sgn = 1.0 if side == "right" else -1.0
        z = max(self.layout.table_height_m + 0.12, self._stand[2] + 0.60 * H)
        p = self._stand + self._forward * 0.22 + self._right * sgn * 0.16
        return np.array([p[0], p[1], z])

    def _rest_goal(self, side: str) -> tuple[np.ndarray, np.ndarray]:
        r = hand_rotation(self._forward + self._right * (0.25 if side == "right" else -0.25), 0.35)
        palm = np.array([0.22 * self.participant.hand_m, 0.0, 0.0])
        return self._rest_palm(side) - r @ palm, r

    def _waiting_goal(self, side: str) -> tuple[np.ndarray, np.ndarray]:
        """Hands off the bench while waiting: in front of the hips, short of the bench's edge."""
        sgn = 1.0 if side == "right" else -1.0
        palm = self._stand + self._forward * 0.10 + self._right * sgn * 0.15
        palm[2] = self._stand[2] + 0.55 * self.participant.body_height_m
        r = hand_rotation(self._forward + self._right * sgn * 0.25, 0.6)
        return palm - r @ np.array([0.22 * self.participant.hand_m, 0.0, 0.0]), r

    def _grasp_goal(self, side: str, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = hand_rotation(centre - self._yaw_ref(side), 0.35)
        return centre - r @ grasp_offset(self.participant.hand_m, self.layout.object_radius_m), r

    def _carry_goal(self, side: str) -> tuple[np.ndarray, np.ndarray]:
        sgn = 1.0 if side == "right" else -1.0
        drop = (np.asarray(self.layout.buffer_position, float) + np.array([0, 0, self.layout.release_height_m])
                + np.array([0, 0, self.layout.object_radius_m]) + self._right * sgn * 0.03)
        r = hand_rotation(drop - self._yaw_ref(side), 0.45)
        return drop - r @ grasp_offset(self.participant.hand_m, self.layout.object_radius_m), r

    def _press_goal(self, side: str, depth: float) -> tuple[np.ndarray, np.ndarray]:
        button = np.asarray(self.layout.reset_button_position, float)
        r = hand_rotation(button - self._yaw_ref(side), 0.9)
        tip = button + np.array([0.0, 0.0, depth])
        return tip - r @ press_offset(side, self.participant.hand_m), r

    def held_position(self, side: str) -> np.ndarray:
        """Where the centre of an apple held in ``side``'s hand is now, m."""
        h = self._hands[side]
        p, _, _ = h.kin(self.t)
        return p + h.rot(self.t) @ grasp_offset(self.participant.hand_m, self.layout.object_radius_m)

    def can_reach(self, side: str, centre) -> bool:
        """Whether ``side``'s hand can grasp an apple centred at ``centre`` (leaning as needed)."""
        centre = np.asarray(centre, float)
        # A pure function of the arguments, the stand and the facing, asked for every apple every step.
        key = (side, centre.tobytes(), self._stand.tobytes(), tuple(self.layout.facing))
        known = self._reach_cache.get(key)
        if known is None:
            if len(self._reach_cache) > REACH_CACHE_SIZE:
                self._reach_cache.clear()
            w, _ = self._grasp_goal(side, centre)
            known = self._reach_cache[key] = self.body.can_reach(self._stand, self.layout.facing, side, w)
        return known

    # --- randomness ---------------------------------------------------------------------------------
    def _speed(self, factor: float = 1.0) -> float:
        """This movement's peak speed: the person's, with a little trial-to-trial variation."""
        return self.participant.peak_hand_speed_m_s * factor * float(np.clip(self.rng.lognormal(0.0, 0.08), 0.8, 1.25))

    def _pace(self) -> float:
        p = self.participant
        return max(0.0, float(self.rng.normal(p.pace_mean_s, p.pace_spread_s)))

    # --- actions ------------------------------------------------------------------------------------
    def _emit(self, kind: str, side: str, object_id: str | None = None, position=None, detail: str = "") -> None:
        pos = None if position is None else tuple(float(x) for x in np.asarray(position).reshape(3))
        self._events.append(WorkerEvent(kind, side, self.t, object_id, pos, detail))

    def _start_reach(self, side: str, apple_id: str, centre: np.ndarray, *, changed_from: str | None = None) -> None:
        h, t, p = self._hands[side], self.t, self.participant
        pos, vel, acc = h.kin(t)
        goal, rot = self._grasp_goal(side, centre)
        fresh = changed_from is None
        seg = motion.replan(pos, vel, acc, goal, self._speed(), p.min_reach_duration_s,
                            arc_height_m=0.04 if fresh and float(np.linalg.norm(vel)) < 0.05 else 0.0)
        h.move(t, seg, rot)
        h.set_shape(t, OPEN, 0.6 * seg.duration_s)
        h.action, h.target_id, h.target_pos = "reach", apple_id, centre.copy()
        h.vanished_t = None
        self._active = side
        # Mid-reach events of this reach (at most one of the two; a re-targeted reach has none).
        u_h, u_c = self.rng.random(), self.rng.random()
        at_h, at_c = self.rng.uniform(0.3, 0.6), self.rng.uniform(0.25, 0.55)
        h.hesitate_at = h.change_at = None
        if fresh:
            if u_h < p.hesitation_prob:
                h.hesitate_at = t + at_h * seg.duration_s
            if u_c < p.change_of_mind_prob and (h.hesitate_at is None or at_c < at_h):
                h.hesitate_at, h.change_at = None, t + at_c * seg.duration_s
            self._emit("reach_started", side, apple_id, centre)
        else:
            self._emit("target_changed", side, apple_id, centre, detail=f"from {changed_from}")

    def _start_return(self, side: str, *, waiting: bool = False, speed: float | None = None) -> None:
        """Back to rest, or (``waiting``) off the bench; ``speed``: of the reach speed (0.8, 0.5 waiting)."""
        h, t = self._hands[side], self.t
        pos, vel, acc = h.kin(t)
        goal, rot = self._waiting_goal(side) if waiting else self._rest_goal(side)
        if speed is None:
            speed = 0.5 if waiting else 0.8
        seg = motion.replan(pos, vel, acc, goal, self._speed(speed),
                            self.participant.min_reach_duration_s, arc_height_m=0.02)  # fmt: skip
        h.move(t, seg, rot)
        h.set_shape(t, RELAXED, seg.duration_s)
        h.action, h.target_id, h.target_pos = "return", None, None
        h.hesitate_at = h.change_at = None

    def touched(self, link: str) -> None:
        """A robot link touched the worker's ``link`` (a ``Capsule`` link: ``hand_left``, ``forearm_right``,
        ``upper_arm_left``, ``head``, ``torso``), now. The hand of that side, or both for the head and
        trunk, react at the next step after the participant's reaction time (``_withdraw``)."""
        self.touches += 1
        sides = [s for s in SIDES if link.endswith("_" + s)] or list(SIDES)
        for side in sides:
            self._touched.setdefault(side, self.t)

    def _withdraw(self) -> None:
        """The reaction to a contact: each touched hand reaching for an apple, not holding one, gives the
        reach up and draws back to rest (``WITHDRAW_SPEED``); the next pick waits the worker's pace."""
        due = [s for s, t0 in self._touched.items() if self.t - t0 >= self.participant.reaction_time_s]
        for side in due:
            del self._touched[side]
            h = self._hands[side]
            if not h.reaching:
                continue
            self._emit("withdrew", side, h.target_id, h.target_pos)
            self._start_return(side, speed=WITHDRAW_SPEED)
            self._next_pick_t = max(self._next_pick_t, self.t + self._pace())
            self._second_pick_t = None

    def _start_press(self, side: str) -> None:
        h, t = self._hands[side], self.t
        pos, vel, acc = h.kin(t)
        goal, rot = self._press_goal(side, PRESS_APPROACH_M)
        seg = motion.replan(pos, vel, acc, goal, self._speed(0.9), self.participant.min_reach_duration_s,
                            arc_height_m=0.04)
        h.move(t, seg, rot)
        h.set_shape(t, PRESS, 0.7 * seg.duration_s)
        h.action, h.press_stage, h.target_id, h.target_pos = "press_reach", "", None, None
        self._active = side

    def _other_target(self, side: str, apples: dict[str, np.ndarray], exclude: set[str]) -> str | None:
        """A new apple for ``side`` after a change of mind or a vanished target: the nearest other
        reachable one half the time, else any other."""
        ids = [i for i in sorted(apples) if i not in exclude and i not in self._claimed(side)
               and self.can_reach(side, apples[i])]
        if not ids:
            return None
        if self.rng.random() < 0.5:
            here = self.held_position(side)
            return min(ids, key=lambda i: float(np.linalg.norm(apples[i] - here)))
        return ids[int(self.rng.integers(len(ids)))]

    def _carriers(self, sides: list[str]) -> list[str]:
        """Those of ``sides`` that can reach the buffer (all of them if none can: then it is the
        layout's problem, and the worker still tries)."""
        ok = [s for s in sides if self.body.can_reach(self._stand, self.layout.facing, s, self._carry_goal(s)[0])]
        return ok or list(sides)

    def _claimed(self, side: str) -> set[str]:
        """Apples the other hand is going for or holds."""
        o = self._hands["left" if side == "right" else "right"]
        return {x for x in (o.target_id, o.held_id) if x is not None}

    # --- the per-hand machine -----------------------------------------------------------------------
    def _update_hand(self, side: str, apples: dict[str, np.ndarray]) -> None:
        h, t, p = self._hands[side], self.t, self.participant
        if h.reaching:
            target = apples.get(h.target_id) if h.target_id is not None else None
            if target is None:  # taken away (by the robot): react after the reaction time
                if h.vanished_t is None:
                    h.vanished_t = t
                if t - h.vanished_t >= p.reaction_time_s:
                    old = h.target_id
                    new = self._other_target(side, apples, {old} if old else set())
                    if new is None:
                        self._start_return(side)
                    else:
                        self._start_reach(side, new, apples[new], changed_from=old)
                    return
            else:
                h.vanished_t = None
                if h.action == "reach" and float(np.linalg.norm(target - h.target_pos)) > 0.015:
                    # The apple was nudged: steer to where it is now.
                    pos, vel, acc = h.kin(t)
                    goal, rot = self._grasp_goal(side, target)
                    h.move(t, motion.replan(pos, vel, acc, goal, self._speed(), 0.2), rot)
                    h.target_pos = target.copy()
        if h.action == "reach":
            if h.change_at is not None and t >= h.change_at:
                h.change_at = None
                new = self._other_target(side, apples, {h.target_id} if h.target_id else set())
                if new is not None:
                    self._start_reach(side, new, apples[new], changed_from=h.target_id)
                    return
            if h.hesitate_at is not None and t >= h.hesitate_at:
                h.hesitate_at = None
                pos, vel, acc = h.kin(t)
                # Brake within ~0.25 s, stopping no further than half-way to the goal.
                goal, _ = self._grasp_goal(side, h.target_pos)
                remaining = float(np.linalg.norm(goal - pos))
                stop_s = float(np.clip(remaining / max(float(np.linalg.norm(vel)), 1e-6), 0.12, 0.25))
                h.move(t, motion.stop(pos, vel, acc, stop_s), h.rot(t))
                h.action = "hesitate"
                pause = float(np.clip(self.rng.lognormal(np.log(p.hesitation_pause_s), 0.3), 0.2, 2.0))
                h.timer = t + stop_s + pause
                self._emit("hesitated", side, h.target_id, h.target_pos)
                return
            if h.seg_done(t):
                h.settle(t)
                h.action = "grasp"
                h.timer = t + p.grasp_dwell_s
                h.set_shape(t, GRASP, p.grasp_dwell_s)
        elif h.action == "hesitate":
            if t >= h.timer:
                pos, vel, acc = h.kin(t)
                goal, rot = self._grasp_goal(side, h.target_pos)
                h.move(t, motion.replan(pos, vel, acc, goal, self._speed(), p.min_reach_duration_s), rot)
                h.action = "reach"
        elif h.action == "grasp":
            if t >= h.timer and h.held_id is None:
                h.held_id = h.target_id
                h.target_id = None
                self._emit("grasped", side, h.held_id, self.held_position(side))
            other = self._hands["left" if side == "right" else "right"]
            # Both hands full: the second waits, apple in hand, until the first has let go at the buffer.
            if h.held_id is not None and other.action not in ("carry", "release"):
                pos, vel, acc = h.kin(t)
                goal, rot = self._carry_goal(side)
                seg = motion.replan(pos, vel, acc, goal, self._speed(0.9), p.min_reach_duration_s, arc_height_m=0.06)
                h.move(t, seg, rot)
                h.action = "carry"
        elif h.action == "carry":
            if h.seg_done(t):
                h.settle(t)
                self._emit("released", side, h.held_id, self.held_position(side))
                h.held_id = None
                h.action = "release"
                h.timer = t + p.release_dwell_s
                h.set_shape(t, OPEN, p.release_dwell_s)
        elif h.action == "release":
            if t >= h.timer:
                self._start_return(side)
                self._next_pick_t = max(self._next_pick_t, t + self._pace())
        elif h.action == "return":
            if h.seg_done(t):
                h.settle(t)
                h.action = "idle"
        elif h.action == "press_reach":
            if h.press_stage == "" and h.seg_done(t):
                pos, _, _ = h.kin(t)
                goal, rot = self._press_goal(side, -PRESS_TRAVEL_M)
                h.move(t, motion.min_jerk(pos, goal, 0.15), rot)
                h.action, h.press_stage = "press", "down"
        elif h.action == "press":
            if h.press_stage == "down" and h.seg_done(t):
                h.settle(t)
                self._emit("pressed_reset", side, None, self.layout.reset_button_position)
                self._last_press_t = t
                h.press_stage, h.timer = "hold", t + p.press_dwell_s
            elif h.press_stage == "hold" and t >= h.timer:
                pos, _, _ = h.kin(t)
                goal, rot = self._press_goal(side, PRESS_APPROACH_M + 0.01)
                h.move(t, motion.min_jerk(pos, goal, 0.15), rot)
                h.press_stage = "up"
            elif h.press_stage == "up" and h.seg_done(t):
                h.press_stage = ""
                self._start_return(side)

    # --- the coordinator ----------------------------------------------------------------------------
    def _choose(self, apples: dict[str, np.ndarray], free: list[str], both: bool) -> tuple[str, str] | None:
        """(hand, apple id) for a new pick, or None if no free hand can reach any apple."""
        p = self.participant
        claimed = set().union(*(self._claimed(s) for s in SIDES))
        free = self._carriers(free)
        reach = {i: [s for s in free if self.can_reach(s, apples[i])] for i in sorted(apples) if i not in claimed}
        robot = self.layout.robot_now()
        ids = [i for i, hs in reach.items() if hs and self._clear_of_robot(apples[i], hs, robot)]
        if not ids:
            return None
        policy = int(self.rng.choice(3, p=np.asarray(p.target_policy_weights, float)))
        ref = p.preferred_hand if p.preferred_hand in free else free[0]
        if policy == 0:  # nearest to the hand that would pick
            here = self.held_position(ref)
            apple = min(ids, key=lambda i: float(np.linalg.norm(apples[i] - here)))
        elif policy == 1:  # random
            apple = ids[int(self.rng.integers(len(ids)))]
        else:  # left-to-right sweep: the left-most first
            apple = min(ids, key=lambda i: float(np.dot(apples[i], self._right)))
        lateral = float(np.dot(apples[apple] - self._stand, self._right))
        side_hand = "right" if lateral > 0 else "left"
        if both:
            order = [side_hand, "left" if side_hand == "right" else "right"]
        elif (p.preferred_hand == "right" and lateral < -CROSS_BODY_M) or (
                p.preferred_hand == "left" and lateral > CROSS_BODY_M):
            order = [p.other_hand, p.preferred_hand]
        else:
            order = [p.preferred_hand, p.other_hand]
        for s in order:
            if s in reach[apple]:
                return s, apple
        return None

    def _clear_of_robot(self, apple: np.ndarray, hands: list[str], robot: np.ndarray) -> bool:
        """No robot point within the clearance (horizontally) of the apple or of the line to it from the
        nearer of the hands that could take it, nor within ``HEAD_CLEARANCE_M`` of the head's way there
        (True without a robot point)."""
        if not len(robot):
            return True
        apple = np.asarray(apple, float)
        start = {s: self.held_position(s) for s in hands}
        side = min(hands, key=lambda s: float(np.linalg.norm(start[s] - apple)))
        if _segment_gap(robot[:, :2], start[side][:2], apple[:2]) < self.participant.robot_clearance_m:
            return False
        goals = {s: self._hands[s].goal() for s in SIDES}
        goals[side] = self._grasp_goal(side, apple)[0]
        lean = self.body.trunk_goal(self._stand, self.layout.facing, goals)
        head_then = self.body.head_centre(self._stand, self.layout.facing, lean)
        return _segment_gap(robot, self._state.joint("head"), head_then) >= HEAD_CLEARANCE_M

    def _press_hand(self) -> str | None:
        """The hand to press the reset button with now, or None to wait: the hand nearer the button that
        can reach it; if that hand is finishing a carry, the worker waits for it rather than cross the
        other arm over the body."""
        button = np.asarray(self.layout.reset_button_position, float)
        able = [s for s in SIDES
                if self.body.can_reach(self._stand, self.layout.facing, s, self._press_goal(s, PRESS_APPROACH_M)[0])]
        if not able:
            able = list(SIDES)  # out of reach for both: try anyway
        able.sort(key=lambda s: float(np.linalg.norm(
            self.body.upright_shoulder(self._stand, self.layout.facing, s) - button)))
        first = self._hands[able[0]]
        if first.free:
            return able[0]
        if first.action in ("carry", "release") or first.held_id is not None:
            return None
        for s in able[1:]:
            if self._hands[s].free:
                return s
        return None

    def _coordinate(self, apples: dict[str, np.ndarray], full: bool) -> None:
        t, p = self.t, self.participant
        # Reset button.
        if full:
            if self._full_since is None:
                self._full_since = t
        else:
            self._full_since = None
        pressing = any(h.action in ("press_reach", "press") for h in self._hands.values())
        reset_due = (
            self._full_since is not None
            and t >= self._full_since + p.reaction_time_s
            and (self._last_press_t is None or self._last_press_t < self._full_since
                 or t - self._last_press_t >= RESET_RETRY_S)
        )
        if reset_due or pressing:
            if reset_due and not pressing:
                side = self._press_hand()
                if side is not None:
                    self._start_press(side)
                    self._second_pick_t = None
            return
        # Picking.
        if t < self._next_pick_t:
            return
        free = [s for s in SIDES if self._hands[s].free]
        busy = [s for s in SIDES if not self._hands[s].free]
        if not busy and not apples:
            self._wait()
        if not free or not apples:
            return
        if not busy:
            both = bool(self.rng.random() < p.both_hands_prob)
            choice = self._choose(apples, free, both)
            if choice is None:
                self._wait()
                return
            self._waiting_since = None
            side, apple = choice
            self._start_reach(side, apple, apples[apple])
            other = "left" if side == "right" else "right"
            self._second_pick_t = t + float(self.rng.uniform(0.15, 0.45)) if both and other in free else None
        elif self._second_pick_t is not None and t >= self._second_pick_t:
            self._second_pick_t = None
            side = free[0]
            if side not in self._carriers([side]):
                return
            claimed = set().union(*(self._claimed(s) for s in SIDES))
            sgn = 1.0 if side == "right" else -1.0
            # The second hand takes the nearest apple on its own side of the body (hands do not cross).
            robot = self.layout.robot_now()
            ids = [i for i in sorted(apples) if i not in claimed and self.can_reach(side, apples[i])
                   and sgn * float(np.dot(apples[i] - self._stand, self._right)) > -0.05
                   and self._clear_of_robot(apples[i], [side], robot)]
            if ids:
                here = self.held_position(side)
                apple = min(ids, key=lambda i: float(np.linalg.norm(apples[i] - here)))
                self._start_reach(side, apple, apples[apple])

    def _wait(self) -> None:
        """Nothing to pick with both hands free: after ``WAIT_WITHDRAW_S``, the hands at rest leave the bench."""
        if self._waiting_since is None:
            self._waiting_since = self.t
        elif self.t - self._waiting_since >= WAIT_WITHDRAW_S:
            for side in SIDES:
                h = self._hands[side]
                if h.action == "idle" and float(np.linalg.norm(h.hold - self._waiting_goal(side)[0])) > 0.01:
                    self._start_return(side, waiting=True)

    # --- stepping -----------------------------------------------------------------------------------
    def step(self, dt: float) -> WorkerState:
        """Advance the worker by ``dt`` seconds and return its state (with this step's events)."""
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt}")
        self.t += float(dt)
        self._events = []
        apples = self.layout.current_apples()
        full = self.layout.buffers_full()
        if self._touched:
            self._withdraw()
        for side in SIDES:
            self._update_hand(side, apples)
        self._coordinate(apples, full)
        self._state = self._compose(dt)
        return self._state

    @property
    def state(self) -> WorkerState:
        """The state returned by the last ``step`` (the initial rest posture before any)."""
        return self._state

    def _gaze_goal(self) -> np.ndarray:
        side = self._active
        if side is None:
            return self._gaze_point
        h = self._hands[side]
        if h.action in ("reach", "hesitate", "grasp") and h.target_pos is not None:
            return h.target_pos
        if h.action in ("press_reach", "press"):
            return np.asarray(self.layout.reset_button_position, float)
        if h.action in ("carry", "release"):
            return np.asarray(self.layout.buffer_position, float)
        return self.held_position(side)

    def _trunk_goal(self) -> np.ndarray:
        goal = self.body.trunk_goal(self._stand, self.layout.facing, {s: self._hands[s].goal() for s in SIDES})
        return np.array(goal)

    def _compose(self, dt: float) -> WorkerState:
        t = self.t
        trunk = TrunkPose(*(float(x) for x in self._trunk.step(self._trunk_goal(), dt)))
        wrists = {s: self._hands[s].kin(t)[0] for s in SIDES}
        rots = {s: self._hands[s].rot(t) for s in SIDES}
        shapes = {s: self._hands[s].shape(t) for s in SIDES}
        k = 1.0 - np.exp(-dt / 0.12) if dt > 0 else 1.0
        self._gaze_point = self._gaze_point + (self._gaze_goal() - self._gaze_point) * k
        turn = ELBOW_SWIVEL_RATE_RAD_S * dt if dt > 0 else None
        pose = self.body.pose(self._stand, self.layout.facing, wrists, rots, shapes, self._gaze_point, trunk,
                              elbow_dirs=self._elbow_dirs, max_swivel_turn_rad=turn)
        self._elbow_dirs = pose.elbow_dirs
        held = {}
        for s in SIDES:
            h = self._hands[s]
            if h.held_id is not None:
                kp_wrist = pose.hands[s][0]
                held[s] = (h.held_id, kp_wrist + rots[s] @ grasp_offset(self.participant.hand_m,
                                                                        self.layout.object_radius_m))
        active = self._active
        action = self._hands[active].action if active else "idle"
        target = self._hands[active].target_id if active else None
        return WorkerState(
            t_s=t,
            joints=pose.joints,
            hand_keypoints=pose.hands,
            capsules=pose.capsules,
            action=action,
            hand_actions={s: self._hands[s].action for s in SIDES},
            active_hand=active,
            target_id=target,
            targets={s: self._hands[s].target_id for s in SIDES},
            held=held,
            events=list(self._events),
            gaze_direction=pose.gaze_direction,
            reached=pose.reached,
            reach_error_m=pose.reach_error_m,
        )


def _segment_gap(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """The least distance from any of ``points`` ((M, k)) to the segment from ``a`` to ``b`` (k values)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ab = b - a
    s = np.clip((points - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return float(np.linalg.norm(points - (a + s[:, None] * ab), axis=1).min())
