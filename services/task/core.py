"""Each arm's picking cycle: the phases 0-7 of HIP §III.C, driven by what the arm reports.

Consumes, every tick of one arm: the time, the detected apples, the occupied areas (``strategy``), the
arm's execution status and gripper state, and a ``Motion`` that plans; produces ``Action``s for the
service to send (a trajectory to execute, a gripper set point) and the arm's ``ArmTask`` state.

The cycle (phases of the paper's Fig. 3):

0 approach: to the approach point above the target apple.  1 descend: down to it, then close the
gripper.  2 retreat: back up to the approach point, then the grasp check (the gripper reports that it holds
something: its fingers stopped short of where they were sent); a failed check opens the gripper and starts again at 0.  3 to buffer: to
above the arm's first free buffer place.  4 release: down, open the gripper.  5 raise: up; the pick is
done.  6 home: at home, waiting for a target.  7 buffer full: home, waiting for the reset button.

The grasp aims at the mean of the target's detections, not at the one it was chosen by: from its
choice until the fingers close, each new detection of it (each frame once; none farther than
``target_moved_m`` from the mean, which is a move) is folded into its centre (``_refine_target``), and the
descent goes from where the gripper is (its measured joints) straight to ``grasp_height_m`` above that
centre (``_descent``; straight down ``approach_height_m - grasp_height_m`` when the joints are unknown).
A frame of the oracle detector is off by 4 mm (standard deviation) along each axis, in the test cell by up
to 15 mm, and Baxter's right gripper, whose half-round tips pinch an apple at two points, drops it in the
retreat when the gripper's point is more than about 2 mm (one way) to 4.5 mm (the other) beside the
apple's centre across the fingers, unless the fingertips' contacts resist spinning
(``RobotSpec.finger_patch_radius_m``). Aimed at one frame, 4 of the 14 right-arm grasps of 11 runs of
``tests/integration/test_pick.py`` dropped the apple, 4.5 to 8.8 mm off along y (across the fingers,
give or take the gripper's yaw; the held ones 0.3 to 4.8 mm); aimed at the mean (some 20 frames by the
end of the approach), 38 grasps of 19 runs were 0.7 mm off along y on average, 2.9 mm at most, and 0.6 mm
along x, 1.0 mm in height (before: 2.4 and 3.9 mm).

Corrective flags (``strategy.corrective_flag``) act while the target can still change (phases 0-1):
SWITCH re-targets and plans from where the arm is, AVOID first raises the arm out of the occupied area,
away from the worker's nearest wrist, then re-targets, HOME interrupts and goes home (all the way, if so
configured) until a target is free. An arm going down to its target when the gripper's area becomes
occupied goes straight back up (``CycleConfig.escape_descent``). SLOW and STOP are the safety
service's: the arm service slows and pauses the motion and then resumes the same trajectory.

The run's last apples are the worker's (``CycleConfig.worker_apple_s``): under a strategy that sees the
worker, an arm starts a pick, and keeps approaching its target, only while the worker has enough other
apples to keep it busy until the pick would be done; else it goes home (HOME) and the worker takes the
apple. The worker leaves an apple alone while an arm is over it, so a pick that ends after the worker's
last apple is time the worker spends waiting. The worker's time an apple is measured as it works
(``worker_pace_n``), from the apples that leave the bench for good and were no arm's target. If the
worker takes none for ``worker_stall_s``, it is not taking the rest, and the arms take them.

The running motion is watched (``CycleConfig.watch_worker``): every tick, the next stretch of the
trajectory the arm executes is checked against the worker as it is now (``Motion.blocked_ahead``); when
the two meet, a motion to a point or home is planned again around the worker from where the arm is (and
taken if its own next stretch is clear), else the arm holds where it is (``Motion.hold``; or, when the
worker would come into it there, retreats from the worker: ``CycleConfig.retreat_m``) and, each time
the hold ends, asks again for the rest of its motion (a line: what is left of it; of the lift in phase 2,
its height only, so that it does not go back over the apple's place); after ``max_hold_s`` of holding it
takes the motion as the planner gives it, around the worker or not.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence, Set
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from common.layout import Layout
from proto import ArmTask, ExecutionState, Flag, PlanFailure, Trajectory
from services.task.strategy import Apple, choose_target, corrective_flag

WORKER_TOOK_S = 1.0
"""An apple gone from the bench this long, and no arm's target, is the worker's (``CycleConfig.worker_pace_n``), s."""
PACE_PRIOR_INTERVALS = 2.0
"""How many intervals ``CycleConfig.worker_apple_s`` counts as in the worker's measured time an apple."""

Goal = tuple[str, "np.ndarray | None"]
"""What a motion goes to: ("point", the gripper's point), ("home", None) or ("line", its end point),
world frame, m."""


class Phase(enum.IntEnum):
    APPROACH = 0
    DESCEND = 1
    RETREAT = 2
    TO_BUFFER = 3
    RELEASE = 4
    RAISE = 5
    HOME = 6
    BUFFER_FULL = 7


@dataclass(frozen=True)
class Plan:
    """A planner's answer: a trajectory, or None with the reason."""

    trajectory: Trajectory | None
    reason: str = ""
    answered: bool = True
    """False when no planner answered in time (none is running yet, or it is restarting): the goal is not
    at fault, and a pick that fails so does not count towards ``CycleConfig.max_plan_failures``."""


class Motion(Protocol):
    """What the cycle needs of a planner, for one arm, from the arm's current state (world frame, m)."""

    def to_point(self, arm: str, point_m: np.ndarray) -> Plan:
        """Collision-free to the gripper pointing down at ``point_m``."""

    def line(self, arm: str, dz_m: float, dxy_m: tuple[float, float] = (0.0, 0.0)) -> Plan:
        """A straight line of ``dz_m`` up (negative: down) and ``dxy_m`` across from where the arm is."""

    def home(self, arm: str) -> Plan:
        """To the arm's home configuration."""

    def around_only(self, arm: str, goal: Goal) -> Plan:
        """A motion to a point or home that keeps clear of the worker, or none (no fallback without it)."""

    def blocked_ahead(self, arm: str, trajectory: Trajectory, from_s: float, *, from_now: bool = True) -> str:
        """What the stretch of ``trajectory`` after ``from_s`` (s along its timing) comes too near: the
        worker's parts it meets, or "" when it keeps clear (or nothing is watched). The stretch starts at
        the arm's measured joints (``from_now``), else at the trajectory's first point after ``from_s``."""

    def hold(self, arm: str) -> Plan:
        """A trajectory that keeps the arm where it is for a moment."""


@dataclass
class CycleConfig:
    approach_height_m: float = 0.12
    """Approach points are this far above the apple's centre (and above a buffer place)."""
    grasp_height_m: float = 0.0
    """The gripper's point goes this far above the apple's centre to grasp."""
    release_height_m: float = 0.06
    """Above a buffer place, where the gripper opens."""
    open_width_m: float = 0.08
    closed_width_m: float = 0.0
    grip_force_n: float = 20.0
    gripper_settle_s: float = 0.6
    """Time given to the gripper to close or open before the cycle goes on (not to open for a grasp when it
    opened at the last release and has been open that long since)."""
    keep_away_m: float = 0.4
    """New targets at least this far (horizontally) from the worker's hands come first; nearer ones, the
    farther the better (``strategy.choose_target``). The tracking and intent strategies pass the wrists
    and the hands' tips; detection ignores the worker."""
    target_lost_s: float = 0.3
    """A target no longer seen where it lay (the worker took it, or pushed it away) for this long is
    given up before the grasp, s: the arm takes another (SWITCH), or goes home when there is none."""
    hidden_radius_m: float = 0.08
    """While the gripper is above the target and within this of it horizontally, a target that no
    detection shows is hidden by the arm (a camera above the bench cannot see under the gripper), not
    gone: the arm goes on, and the grasp check tells whether it was there (m). A detection of the same
    object elsewhere still means it moved."""
    target_moved_m: float = 0.03
    """A target seen farther than this from where it lay when chosen has moved (m): given up likewise."""
    evade_m: float = 0.10
    """AVOID's evasion rises ``approach_height_m`` and moves this far (horizontally) away from the nearest
    point of the worker's hands (wrists and tips), m (HRC-IMC's evasion movement; straight up when no hand
    is known, or when the way across is blocked)."""
    max_plan_failures: int = 3
    """A target the planner fails on this many times is given up for this run."""
    watch_worker: bool = True
    """Check the running motion against the worker every tick, and plan again around it or hold when they
    meet (the motion's ``blocked_ahead`` says; it watches nothing under the detection strategy)."""
    blocked_target_s: float = 0.0
    """An approach that meets the worker, whose target the worker is at (no motion around the worker
    ends there), gives the target up for this long, s: the arm takes another (or goes home) rather than
    hold beside the worker. Off (0) by default: on 12 contact runs a strategy (participants 0-5, 2 runs
    each) at 3 s it left the collisions as they were (tracking 0.08, intent 0 a run) and cut the robot's
    apples from 0.8 and 0.4 a run to 0.2 and 0.3."""
    commit_m: float = 0.0
    """An arm whose gripper is within this of its approach point (or descending) keeps its target when the
    target's area becomes occupied: no SWITCH, AVOID or HOME (the safety service still slows and stops
    it), m; 0 (the default): the flags act until the grasp. On 16 runs under intent with the separation
    monitor (participants 0-7, 2 runs each), robot apples and collisions a run, median cycle: off 0.88,
    0.13, 31.9 s; 0.08 m 0.75, 0.13, 30.7 s; 0.2 m 1.38, 0.13, 37.2 s: the robot picks more, but it is
    slower than the worker, who waits for it (an apple under an arm is not the worker's), and the cycle
    is longer."""
    escape_descent: bool = True
    """An arm going down to its target (phase 1, before its fingers close) whose gripper is over an occupied
    area rises straight back to the approach height at once (AVOID; no ``correction_interval_s`` to wait
    for), then takes another target: a hand reaching there finds the gripper, low and still while it
    opens, at the height of the apples (on 8 runs of the tuning scenes, 3 of intent's 5 collisions came then)."""
    max_hold_s: float = 2.0
    """Held this long for the worker, an arm takes its motion as the planner gives it, s (the worker may
    stand still next to the goal)."""
    line_done_m: float = 0.005
    """A held line with less than this of it left is done, m."""
    retreat_m: float = 0.12
    """A hold that would itself meet the worker (the limbs the watch sees, where they are and where they
    are going, reach the arm where it stands) is a retreat instead: a level line of this length away from
    the worker, first away from where the worker stands, else back toward the robot (+y, the robot's
    front faces -y), the first whose end keeps clear; then the motion goes on as after a hold (an
    evasion after AVOID is done). Only with the gripper at least ``approach_height_m`` above the bench
    (lower, a level line would sweep the apples), m; 0: the arm holds where it is. On seed 6's intent
    runs, 13 of 16 collisions were the worker's upper arm coming into an arm held at its area's near edge
    (``hrcell experiment collisions``)."""
    home_before_retarget: bool = False
    """An arm sent HOME because its target's area became occupied goes all the way home before it takes
    another target (no turning back mid-way). Under the intent strategy the predicted areas move every
    second or so; an arm that turned back to each newly free apple went to and fro beside the worker,
    where the separation monitor stops it and where contacts happen. Off by default: with it on, the
    default cell's arms went home at nearly every HOME and picked no apple in 60 s beside the worker
    (tests/integration/test_cell_picks.py, twice), and the partial experiment's robot got 0.1-0.2 apples
    a run under tracking and intent."""
    worker_apple_s: float = 2.0
    """How long the worker takes to pick an apple, s, until it is measured (``worker_pace_n``). With it > 0
    and the worker in view (the tick's ``avoid_m``: none under detection, which ignores the worker), an
    arm starts a pick, and keeps approaching its target, only while the apples the worker has besides (on
    the bench, no arm's target) would keep the worker busy for ``pick_s`` or more; else it leaves the
    target to the worker and goes home. The worker leaves an apple alone while an arm is over it, so a
    robot pick that ends after the worker's last apple makes the run longer by the difference. 0: off (the
    arms take what they can). 2 s: on seed 8's scenes the runs in which the robot picked nothing took
    20.3 s (tracking) and 20.9 s (intent) at the median for 10 apples."""
    pick_s: float = 8.0
    """How long a robot pick takes with nothing in its way, first GO to release, s (``worker_apple_s``):
    7.9 s at the median under detection on seed 8's scenes."""
    worker_pace_n: int = 8
    """The worker's time an apple is measured as it works: the mean of the last this many intervals between
    two apples leaving the bench that no arm had as its target (none across a press of the reset button),
    with ``worker_apple_s`` counted as two intervals more (all there is at first); 0: ``worker_apple_s``
    fixed. Workers differ: seed 8's 16 participants measured 1.7-3.0 s an apple, the fixed 2 s being the
    quickest's. On their scenes under intent it changed neither the robot's apples (0.27 a run against
    0.23) nor the cycle median beyond the noise of 64 runs."""
    worker_stall_s: float = 5.0
    """The worker has taken no apple for this long (since the last it took, or the run's start): it is not
    taking the ones left (out of its reach, or kept off by the robot's arms), and the arms take them after
    all, s (``worker_apple_s``). Timed from apples gone for good (``WORKER_TOOK_S``): timed from any change
    in their number, the detector's misses restarted it (on seed 8, participant 3's last apple lay 26 s
    on the bench in one run, the arms leaving it to the worker, which did not take it)."""


@dataclass
class Action:
    """Something for the service to send: a trajectory, or a gripper set point (width m, force N)."""

    trajectory: Trajectory | None = None
    gripper: tuple[float, float] | None = None


@dataclass
class _Aim:
    """The detections of one target folded into its centre (``ArmCycle._refine_target``): their sum and
    count, and the last one (a frame seen again by the next tick is not counted twice)."""

    object_id: int
    sum_m: np.ndarray
    last_m: np.ndarray
    n: int = 1

    @classmethod
    def first(cls, apple: Apple) -> _Aim:
        c = np.asarray(apple.centre_m, float)
        return cls(apple.object_id, c.copy(), c)

    def add(self, centre_m: np.ndarray) -> None:
        self.sum_m, self.last_m, self.n = self.sum_m + centre_m, centre_m, self.n + 1

    @property
    def mean_m(self) -> np.ndarray:
        return self.sum_m / self.n


@dataclass
class ArmView:
    """What one tick knows of the arm: its execution of the trajectory the cycle sent (``state`` of that
    trajectory once the arm reports it), and its gripper."""

    execution: ExecutionState | None = None
    gripper_width_m: float | None = None
    holding: bool = False
    arm_area: str | None = None
    """The task area under the gripper, when it is over the bench."""
    gripper_m: np.ndarray | None = None
    """Where the gripper is (world frame, m), when the arm's joints are known."""
    progress_s: float | None = None
    """How far along the timing of the trajectory the cycle sent the arm is, s (known once it reports it)."""


@dataclass
class ArmCycle:
    arm: str
    layout: Layout
    config: CycleConfig = field(default_factory=CycleConfig)
    buffer_capacity: int = 3
    correction_interval_s: float = 0.0
    """At least this long between two corrective re-plans (SWITCH, AVOID, HOME)."""
    phase: Phase = Phase.HOME
    target: Apple | None = None
    buffer_count: int = 0
    picks_done: int = 0
    flag: Flag = Flag.GO
    moving: bool = False
    """A trajectory was sent and has not finished."""
    wait_until_s: float = 0.0
    reason: str = ""
    _failures: dict[int, int] = field(default_factory=dict)
    _gripper_step: str = ""
    _opened_s: float | None = None
    """When the gripper was last told to open, s (None: told to close since, or never told)."""
    _after_avoid: bool = False
    _pending_line: float = 0.0
    _corrected_at_s: float = -1e9
    _target_seen_s: float = 0.0
    _aim: _Aim | None = None
    """The target's detections folded into its centre (``_refine_target``)."""
    _homing_away: bool = False
    """On the way home after a HOME correction (``CycleConfig.home_before_retarget``)."""
    avoid_m: tuple[np.ndarray, ...] = ()
    trajectory: Trajectory | None = None
    """The trajectory sent last."""
    _goal: Goal | None = None
    """Where the trajectory sent last goes (None: not watched)."""
    _held_since_s: float | None = None
    """Holding for the worker since then (the trajectory sent last is a hold)."""
    _blocked_until: dict[int, float] = field(default_factory=dict)
    """Targets the worker's body blocked, and until when they are not taken again, s."""
    _stall_from_s: float | None = None
    """Since when the worker has taken no apple, s: when the last it took went (``_time_worker``), or the
    first tick after a reset (None until then; ``worker_stall_s``)."""
    _bench_ids: frozenset[int] = frozenset()
    _bench_gone_s: dict[int, float] = field(default_factory=dict)
    """Apples gone from the bench, no arm's target, not yet counted as the worker's: since when, s."""
    _worker_took_s: float | None = None
    """When the worker last took an apple in this run, s (None: none yet since the last reset)."""
    _worker_intervals: list[float] = field(default_factory=list)
    """The last ``worker_pace_n`` intervals between the worker's apples, s."""
    _now_s: float = 0.0
    _seen: tuple = ((), frozenset(), frozenset())
    """This tick's apples, occupied areas and apples the other arm has taken."""
    watch_replans: int = 0
    watch_holds: int = 0
    watch_switches: int = 0
    watch_retreats: int = 0
    """Holds replaced by a retreat from the worker (``CycleConfig.retreat_m``)."""
    escapes: int = 0
    """Descents given up because the gripper's area became occupied (``CycleConfig.escape_descent``)."""
    left_to_worker: int = 0
    """Approaches given up to leave the target to the worker (``CycleConfig.worker_apple_s``)."""

    # --- state for the status message
    def status(self) -> ArmTask:
        return ArmTask(
            arm=self.arm, phase=int(self.phase), target_object_id=None if self.target is None else self.target.object_id,
            target_area="" if self.target is None else self.layout.task_area_of(self.target.centre_m),
            buffer_count=self.buffer_count, buffer_capacity=self.buffer_capacity, flag=self.flag,
            picks_done=self.picks_done,
        )  # fmt: skip

    def buffer_place(self) -> np.ndarray:
        places = self.layout.robot_buffers[self.arm]
        return np.asarray(places[min(self.buffer_count, len(places) - 1)], float)

    def reset(self) -> None:
        """The reset button: the buffers are empty again."""
        self.buffer_count = 0
        self._worker_took_s = self._stall_from_s = None  # no interval across a press of the button
        self._bench_gone_s.clear()
        if self.phase == Phase.BUFFER_FULL:
            self.phase = Phase.HOME
        self._failures.clear()

    # --- helpers
    def _send(self, plan: Plan, phase: Phase, actions: list[Action], goal: Goal | None = None) -> bool:
        """Send a planned motion of ``phase`` (to ``goal``, watched if given); False with the reason if
        there is none."""
        if plan.trajectory is None:
            self.reason = f"phase {int(phase)}: {plan.reason}"
            return False
        self.phase = phase
        self.moving = True
        self.reason = ""
        self.trajectory = plan.trajectory
        self._goal = goal if self.config.watch_worker else None
        self._held_since_s = None
        actions.append(Action(trajectory=plan.trajectory))
        return True

    def _plan_failed(self, object_id: int, plan: Plan) -> None:
        """Count a pick of ``object_id`` given up for want of ``plan`` towards ``max_plan_failures``, unless
        no planner answered (``Plan.answered``)."""
        if plan.answered:
            self._failures[object_id] = self._failures.get(object_id, 0) + 1

    def _send_line(self, motion: Motion, view: ArmView, phase: Phase, actions: list[Action], dz_m: float,
                   dxy_m: tuple[float, float] = (0.0, 0.0)) -> bool:  # fmt: skip
        """A line of ``phase`` from where the arm is, ``dz_m`` up and ``dxy_m`` across (watched when the
        gripper's position, hence the line's end, is known)."""
        end = None if view.gripper_m is None else np.asarray(view.gripper_m, float) + [dxy_m[0], dxy_m[1], dz_m]
        plan = motion.line(self.arm, dz_m, dxy_m) if any(dxy_m) else motion.line(self.arm, dz_m)
        return self._send(plan, phase, actions, None if end is None else ("line", end))

    def _gripper(self, width_m: float, what: str, now_s: float, actions: list[Action]) -> None:
        actions.append(Action(gripper=(width_m, self.config.grip_force_n)))
        self._gripper_step = what
        self.wait_until_s = now_s + self.config.gripper_settle_s
        self._opened_s = now_s if width_m >= self.config.open_width_m else None

    def _open_now(self, now_s: float, actions: list[Action]) -> None:
        """Open the gripper for a grasp (``open_for_grasp``), at once when it was opened (the release after the
        last pick) and has had its settling time since."""
        if self._opened_s is not None and now_s - self._opened_s >= self.config.gripper_settle_s:
            self._gripper_step, self.wait_until_s = "open_for_grasp", now_s
        else:
            self._gripper(self.config.open_width_m, "open_for_grasp", now_s, actions)

    def _choose(self, apples: Sequence[Apple], occupied: set[str], taken: set[int],
                excluded: Set[int] = frozenset()) -> Apple | None:  # fmt: skip
        """The strategy's target among the apples no other arm has ``taken`` and not ``excluded``; None also
        when the apples are the worker's to finish (``CycleConfig.worker_apple_s``)."""
        target = choose_target(self.layout, self.arm, apples, occupied=occupied, taken=taken | excluded,
                               avoid_m=self.avoid_m, keep_away_m=self.config.keep_away_m)  # fmt: skip
        if target is not None and self._worker_busy_s(apples, taken, target.object_id) < self.config.pick_s:
            return None
        return target

    def _start_pick(self, apples: Sequence[Apple], occupied: set[str], taken: set[int], motion: Motion,
                    actions: list[Action]) -> None:  # fmt: skip
        self._after_avoid = False
        gave_up = {i for i, n in self._failures.items() if n >= self.config.max_plan_failures}
        gave_up |= {i for i, t in self._blocked_until.items() if t > self._now_s}
        target = self._choose(apples, occupied, taken, gave_up)
        if target is None:
            if self.phase != Phase.HOME:
                self._send(motion.home(self.arm), Phase.HOME, actions, ("home", None))
            self.target = None
            return
        above = target.centre_m + np.array([0.0, 0.0, self.config.approach_height_m])
        plan = motion.to_point(self.arm, above)
        if self._send(plan, Phase.APPROACH, actions, ("point", above)):
            self.target, self._aim = target, None  # its detections are averaged afresh (``_refine_target``)
        else:
            self._plan_failed(target.object_id, plan)

    # --- the tick
    def tick(self, now_s: float, view: ArmView, apples: Sequence[Apple], occupied: set[str], taken: set[int],
             motion: Motion, avoid_m: Sequence[np.ndarray] = ()) -> list[Action]:  # fmt: skip
        """One decision; returns the actions to send now. ``avoid_m``: points (the worker's wrists and hand
        tips, m) that new targets keep away from (``CycleConfig.keep_away_m``)."""
        actions: list[Action] = []
        self.avoid_m = tuple(avoid_m)
        self._now_s = now_s
        self._seen = (apples, occupied, taken)
        self._time_worker(now_s, apples, taken)
        self._refine_target(apples)
        if self._target_gone(now_s, apples, view):
            gone = self.target.object_id
            self.flag = Flag.SWITCH
            self.target, self._gripper_step, self.wait_until_s = None, "", now_s
            self._start_pick(apples, occupied, taken, motion, actions)
            self.reason = f"target {gone} gone"
            return actions
        if self._escape(view, occupied, motion, actions) or self._leave_target(apples, taken, motion, actions):
            return actions
        if self.moving:
            if view.execution == ExecutionState.ABORTED:
                # The arm refused the motion: give the pick up (opening the gripper) and start again.
                self.moving = False
                self.reason = "the arm refused the trajectory"
                self.target = None
                self._gripper(self.config.open_width_m, "failed", now_s, actions)
                return actions
            elif view.execution != ExecutionState.DONE:
                if self._watch(now_s, view, motion, actions):
                    return actions
                if now_s - self._corrected_at_s >= self.correction_interval_s:
                    self._correct(view, apples, occupied, taken, motion, actions)
                    if actions:
                        self._corrected_at_s = now_s
                return actions
            else:
                self.moving = False
                if self._held_since_s is not None:
                    self._resume(now_s, view, motion, actions)
                else:
                    self._arrived(now_s, view, actions)
                return actions
        if now_s < self.wait_until_s:
            return actions
        if self._gripper_step:
            self._gripper_done(now_s, view, motion, actions)
            return actions
        if self.phase in (Phase.HOME, Phase.RAISE) or (self.phase == Phase.APPROACH and self.target is None):
            if self.buffer_count >= self.buffer_capacity:
                self.phase = Phase.BUFFER_FULL
                self._send(motion.home(self.arm), Phase.BUFFER_FULL, actions, ("home", None))
                return actions
            self._start_pick(apples, occupied, taken, motion, actions)
        elif self.phase == Phase.APPROACH and self._after_avoid:
            self._after_avoid = False
            self._start_pick(apples, occupied, taken, motion, actions)
        return actions

    def _refine_target(self, apples: Sequence[Apple]) -> None:
        """Until the fingers close on it (phases 0-1), the target's centre is the mean of its detections since
        it was chosen: this tick's detection of it is folded in, unless it is the last one again (the same
        frame) or farther than ``target_moved_m`` from the mean (the target moved: ``_target_gone``)."""
        t = self.target
        if t is None or self.phase not in (Phase.APPROACH, Phase.DESCEND) or self._gripper_step == "close":
            return
        if self._aim is None or self._aim.object_id != t.object_id:
            self._aim = _Aim.first(t)
        for a in apples:
            if a.object_id != t.object_id:
                continue
            c = np.asarray(a.centre_m, float)
            if np.array_equal(c, self._aim.last_m) or float(np.linalg.norm(c - t.centre_m)) > self.config.target_moved_m:
                continue
            self._aim.add(c)
            self.target = Apple(t.object_id, self._aim.mean_m)
            return

    def _descent(self, view: ArmView) -> tuple[float, tuple[float, float]]:
        """The descent's line (up, across; m): from where the gripper is to ``grasp_height_m`` above the
        target's centre; straight down ``approach_height_m - grasp_height_m`` when the gripper's position
        (or the target) is unknown."""
        c = self.config
        if view.gripper_m is None or self.target is None:
            return c.grasp_height_m - c.approach_height_m, (0.0, 0.0)
        d = self.target.centre_m + np.array([0.0, 0.0, c.grasp_height_m]) - np.asarray(view.gripper_m, float)
        return float(d[2]), (float(d[0]), float(d[1]))

    def _target_gone(self, now_s: float, apples: Sequence[Apple], view: ArmView) -> bool:
        """Whether the target, before the fingers close on it, has not been seen where it lay for
        ``target_lost_s`` (and is not just hidden under the gripper: ``hidden_radius_m``)."""
        if self.target is None or self.phase not in (Phase.APPROACH, Phase.DESCEND) or self._gripper_step == "close":
            self._target_seen_s = now_s
            return False
        same = [a for a in apples if a.object_id == self.target.object_id]
        here = any(np.linalg.norm(np.asarray(a.centre_m) - self.target.centre_m) <= self.config.target_moved_m
                   for a in same)  # fmt: skip
        if not same and view.gripper_m is not None:
            g = np.asarray(view.gripper_m, float)
            over = float(np.linalg.norm(g[:2] - self.target.centre_m[:2])) <= self.config.hidden_radius_m
            here = over and g[2] > self.target.centre_m[2]
        if here:
            self._target_seen_s = now_s
        return now_s - self._target_seen_s >= self.config.target_lost_s

    def _escape(self, view: ArmView, occupied: set[str], motion: Motion, actions: list[Action]) -> bool:
        """Phase 1 before the fingers close, the gripper over an occupied area: back up to the approach
        height (``CycleConfig.escape_descent``); True when the rise was sent."""
        c = self.config
        if (not c.escape_descent or self.phase != Phase.DESCEND or self.target is None or self._gripper_step == "close"
                or view.arm_area is None or view.arm_area not in occupied or view.gripper_m is None):
            return False
        rise = float(self.target.centre_m[2] + c.approach_height_m - np.asarray(view.gripper_m, float)[2])
        if rise > c.line_done_m:
            if not self._send_line(motion, view, Phase.APPROACH, actions, rise):
                return False
        else:  # still at the approach height (the gripper opening): no descent, and nothing to undo
            self.phase, self.moving = Phase.APPROACH, False
        self.flag = Flag.AVOID
        self.target, self._gripper_step, self.wait_until_s = None, "", self._now_s
        self._after_avoid = True
        self._corrected_at_s = self._now_s
        self.escapes += 1
        self.reason = f"the gripper's area {view.arm_area} is occupied: up from the descent"
        return True

    def _time_worker(self, now_s: float, apples: Sequence[Apple], taken: set[int]) -> None:
        """Note the apples the worker took (``worker_pace_n``): those gone from the bench, no arm's target, and
        still gone ``WORKER_TOOK_S`` later (the detector misses an apple now and then, and hands hide them),
        each timed from when it went."""
        ids = frozenset(a.object_id for a in apples)
        before, self._bench_ids = self._bench_ids, ids
        # The arm's own target leaves the bench in its fingers only after the grasp.
        mine = set() if self.target is None or self.phase < Phase.RETREAT else {self.target.object_id}
        for i in before - ids - taken - mine:
            self._bench_gone_s.setdefault(i, now_s)
        if self._stall_from_s is None:
            self._stall_from_s = now_s
        for i in ids:
            self._bench_gone_s.pop(i, None)
        for i, gone_s in sorted(self._bench_gone_s.items(), key=lambda kv: kv[1]):
            if now_s - gone_s < WORKER_TOOK_S:
                break
            del self._bench_gone_s[i]
            if self._worker_took_s is not None and gone_s > self._worker_took_s:
                self._worker_intervals.append(gone_s - self._worker_took_s)
                del self._worker_intervals[:-max(1, self.config.worker_pace_n)]
            self._worker_took_s = self._stall_from_s = gone_s

    @property
    def worker_intervals(self) -> int:
        """How many intervals between the worker's apples ``worker_apple_s`` is measured from."""
        return len(self._worker_intervals)

    def worker_apple_s(self) -> float:
        """The worker's time an apple, s: measured (``CycleConfig.worker_pace_n``), else the configured one."""
        c = self.config
        if c.worker_pace_n <= 0 or not self._worker_intervals:
            return c.worker_apple_s
        k = PACE_PRIOR_INTERVALS
        return (k * c.worker_apple_s + sum(self._worker_intervals)) / (k + len(self._worker_intervals))

    def _worker_busy_s(self, apples: Sequence[Apple], taken: set[int], target_id: int) -> float:
        """How long the apples the worker has besides ``target_id`` (on the bench, no arm's target) would keep
        it busy, s; infinite when the rule is off, the worker is not in view (no ``avoid_m``: also under
        detection), or it has taken none for ``worker_stall_s`` (``worker_apple_s``)."""
        c = self.config
        stalled = self._stall_from_s is not None and self._now_s - self._stall_from_s >= c.worker_stall_s
        if c.worker_apple_s <= 0 or not self.avoid_m or stalled:
            return float("inf")
        others = sum(1 for a in apples if a.object_id != target_id and a.object_id not in taken)
        return others * self.worker_apple_s()

    def _leave_target(self, apples: Sequence[Apple], taken: set[int], motion: Motion, actions: list[Action]) -> bool:
        """On the way to a target (phase 0), the worker running out of other apples before the pick would be
        done (``worker_apple_s``): leave the target to the worker and go home (HOME); True when sent."""
        t = self.target
        if self.phase != Phase.APPROACH or t is None or self._after_avoid:
            return False
        busy_s = self._worker_busy_s(apples, taken, t.object_id)
        if busy_s >= self.config.pick_s or not self._send(motion.home(self.arm), Phase.HOME, actions, ("home", None)):
            return False
        self.target, self.flag = None, Flag.HOME
        self.left_to_worker += 1
        self.reason = f"target {t.object_id} left to the worker (its other apples: {busy_s:.1f} s)"
        return True

    def _correct(self, view: ArmView, apples, occupied, taken, motion: Motion, actions: list[Action]) -> None:
        """While moving toward a target that can still change: the strategy's flag."""
        open_phase = self.phase in (Phase.APPROACH, Phase.DESCEND) and not self._committed(view)
        alternative = self._choose(apples, occupied, taken)
        flag = corrective_flag(self.layout, self.arm, target=self.target, target_phase_open=open_phase,
                               arm_in_area=view.arm_area, occupied=occupied, alternative=alternative)  # fmt: skip
        if (flag is Flag.GO and self.phase == Phase.HOME and self.target is None and alternative is not None
                and not self._homing_away):
            flag = Flag.SWITCH  # homing (after a pick) while a target became free: take it
        self.flag = flag
        if flag is Flag.SWITCH:
            self._start_pick(apples, occupied, taken, motion, actions)
        elif flag is Flag.AVOID:
            rise, away = self.config.approach_height_m, self._away_from_worker(view)
            if (self._send_line(motion, view, Phase.APPROACH, actions, rise, away)
                    or (away != (0.0, 0.0) and self._send_line(motion, view, Phase.APPROACH, actions, rise))):
                self.target = None
                self._after_avoid = True
        elif flag is Flag.HOME:
            if self._send(motion.home(self.arm), Phase.HOME, actions, ("home", None)):
                self.target = None
                self._homing_away = self.config.home_before_retarget

    def _committed(self, view: ArmView) -> bool:
        """Whether the arm is near enough its target to keep it (``CycleConfig.commit_m``)."""
        c = self.config
        if c.commit_m <= 0 or self.target is None or self._after_avoid:
            return False
        if self.phase == Phase.DESCEND:
            return True
        if self.phase != Phase.APPROACH or view.gripper_m is None:
            return False
        above = self.target.centre_m + np.array([0.0, 0.0, c.approach_height_m])
        return float(np.linalg.norm(np.asarray(view.gripper_m, float) - above)) <= c.commit_m

    def _away_from_worker(self, view: ArmView) -> tuple[float, float]:
        """The evasion's horizontal part: ``evade_m`` from the nearest wrist's side of the gripper (m)."""
        if view.gripper_m is None or not self.avoid_m or self.config.evade_m <= 0:
            return (0.0, 0.0)
        g = np.asarray(view.gripper_m, float)[:2]
        nearest = min((np.asarray(w, float)[:2] for w in self.avoid_m), key=lambda w: float(np.linalg.norm(g - w)))
        d = g - nearest
        n = float(np.linalg.norm(d))
        if n < 1e-6:
            return (0.0, 0.0)
        d *= self.config.evade_m / n
        return (float(d[0]), float(d[1]))

    def _arrived(self, now_s: float, view: ArmView, actions: list[Action]) -> None:
        """The trajectory of the current phase has finished."""
        c = self.config
        self._homing_away = False
        if self.phase == Phase.APPROACH and self.target is not None and not self._after_avoid:
            self.phase = Phase.DESCEND
            self._open_now(now_s, actions)
        elif self.phase == Phase.DESCEND:
            self._gripper(c.closed_width_m, "close", now_s, actions)
        elif self.phase == Phase.RETREAT:
            self._gripper_step = "check"
        elif self.phase == Phase.TO_BUFFER:
            self._pending_line = c.release_height_m - c.approach_height_m
            self.phase = Phase.RELEASE
            self._gripper_step = "descend_to_release"
        elif self.phase == Phase.RELEASE:
            self._gripper(c.open_width_m, "release", now_s, actions)
        elif self.phase == Phase.RAISE:
            self.buffer_count += 1
            self.picks_done += 1
            self.target = None

    def _gripper_done(self, now_s: float, view: ArmView, motion: Motion, actions: list[Action]) -> None:
        c = self.config
        step, self._gripper_step = self._gripper_step, ""
        if step == "open_for_grasp":
            dz, dxy = self._descent(view)
            if not self._send_line(motion, view, Phase.DESCEND, actions, dz, dxy):
                self._send(motion.home(self.arm), Phase.HOME, actions, ("home", None))
        elif step == "close":
            self._send_line(motion, view, Phase.RETREAT, actions, c.approach_height_m - c.grasp_height_m)
        elif step == "check":
            if view.holding:
                above = self.buffer_place() + np.array([0.0, 0.0, c.approach_height_m])
                if not self._send(motion.to_point(self.arm, above), Phase.TO_BUFFER, actions, ("point", above)):
                    self._gripper(c.open_width_m, "dropped", now_s, actions)
            else:
                self.reason = "grasp check failed: the gripper closed on nothing"
                self._gripper(c.open_width_m, "failed", now_s, actions)
        elif step == "failed" or step == "dropped":
            self.target = None
            self.phase = Phase.APPROACH  # the paper: a failed check goes back to phase 0
        elif step == "descend_to_release":
            self._send_line(motion, view, Phase.RELEASE, actions, self._pending_line)
        elif step == "release":
            self._send_line(motion, view, Phase.RAISE, actions, c.approach_height_m - c.release_height_m)

    # --- watching the running motion against the worker
    def _watch(self, now_s: float, view: ArmView, motion: Motion, actions: list[Action]) -> bool:
        """Check the running motion's next stretch against the worker; True when it was replaced (planned
        again around the worker, or held)."""
        if self._goal is None or self._held_since_s is not None or self.trajectory is None or view.progress_s is None:
            return False
        what = motion.blocked_ahead(self.arm, self.trajectory, view.progress_s)
        if not what:
            return False
        kind, _ = self._goal
        if kind in ("point", "home"):
            plan = motion.around_only(self.arm, self._goal)
            if plan.trajectory is not None and not motion.blocked_ahead(self.arm, plan.trajectory, 0.0):
                self._send(plan, self.phase, actions, self._goal)
                self.watch_replans += 1
                self.reason = f"planned again around the worker ({what})"
                return True
            if self._switch_blocked(motion, actions, plan.reason, what):
                return True
        return self._hold(now_s, view, motion, actions, f"the worker is in the way: {what}")

    def _switch_blocked(self, motion: Motion, actions: list[Action], refusal: str, what: str) -> bool:
        """On the way to a target the worker is at (no motion around it ends there: the planner's
        ``refusal``): give it up for ``blocked_target_s`` and take another (or go home); False when the
        arm is not approaching a target, the worker is only in the way, or nothing could be sent."""
        if self.phase != Phase.APPROACH or self.target is None or self._after_avoid or self.config.blocked_target_s <= 0:
            return False
        if not refusal.startswith(str(PlanFailure.GOAL_IN_COLLISION)):
            return False
        gone = self.target.object_id
        self._blocked_until[gone] = self._now_s + self.config.blocked_target_s
        self.target = None
        self._start_pick(*self._seen, motion, actions)
        if not actions:
            return False
        self.flag = Flag.SWITCH
        self.watch_switches += 1
        self.reason = f"target {gone} blocked by the worker ({what})"
        return True

    def _hold(self, now_s: float, view: ArmView, motion: Motion, actions: list[Action], why: str) -> bool:
        """Stay where the arm is (the goal kept), or retreat from the worker when staying would meet it
        (``CycleConfig.retreat_m``); False if the arm cannot be held (no joint state)."""
        plan = motion.hold(self.arm)
        if plan.trajectory is None:
            return False
        met = motion.blocked_ahead(self.arm, plan.trajectory, 0.0) if self._may_retreat(view) else ""
        retreat = self._retreat(view, motion) if met else None
        since, goal = self._held_since_s, self._goal
        self._send(retreat or plan, self.phase, actions)
        # The evasion of AVOID (or of a descent) was to leave the worker's way: a retreat does that, so it
        # ends the evasion (not watched, as a hold is not: it goes away from the worker, whom its start is near).
        if not (retreat is not None and goal is not None and goal[0] == "line" and self._after_avoid):
            self._goal, self._held_since_s = goal, now_s if since is None else since
            self.watch_holds += since is None
        self.watch_retreats += retreat is not None
        self.reason = f"retreating from the worker ({met})" if retreat is not None else f"holding ({why})"
        return True

    def _may_retreat(self, view: ArmView) -> bool:
        c = self.config
        return (c.retreat_m > 0 and view.gripper_m is not None
                and float(view.gripper_m[2]) >= self.layout.table_height_m + c.approach_height_m)  # fmt: skip

    def _retreat(self, view: ArmView, motion: Motion) -> Plan | None:
        """A level line ``retreat_m`` away from the worker whose end keeps clear of it, or None."""
        g = np.asarray(view.gripper_m, float)
        stand = g[:2] - np.asarray(self.layout.worker_stand_xy_m, float)
        ways = [stand / n] if (n := float(np.linalg.norm(stand))) > 1e-6 else []
        for way in [*ways, np.array([0.0, 1.0])]:
            dxy = way * self.config.retreat_m
            plan = motion.line(self.arm, 0.0, (float(dxy[0]), float(dxy[1])))
            t = plan.trajectory
            if t is None:
                continue
            end_s = t.points[-1].time_from_start_s if t.points else 0.0
            if not motion.blocked_ahead(self.arm, t, max(end_s - 1e-6, 0.0), from_now=False):  # its end, as it will be held
                return plan
        return None

    def _resume(self, now_s: float, view: ArmView, motion: Motion, actions: list[Action]) -> None:
        """A hold ended: the rest of the motion, kept clear of the worker (while ``max_hold_s`` lasts)."""
        kind, end = self._goal
        patient = now_s - self._held_since_s < self.config.max_hold_s
        if kind == "line":
            left = end - np.asarray(view.gripper_m, float) if view.gripper_m is not None else np.zeros(3)
            if self.phase == Phase.RETREAT:
                # The lift is for height: after a hold, or a retreat from the worker, what is left of it goes
                # straight up, not back over the apple's place (where the worker's hands are).
                left = np.array([0.0, 0.0, max(float(left[2]), 0.0)])
            if float(np.linalg.norm(left)) < self.config.line_done_m:  # done (or, without joints, taken as done)
                self._held_since_s = None
                self._arrived(now_s, view, actions)
                return
            plan = motion.line(self.arm, float(left[2]), (float(left[0]), float(left[1])))
        elif patient:
            plan = motion.around_only(self.arm, self._goal)
            if plan.trajectory is None and self._switch_blocked(motion, actions, plan.reason, plan.reason):
                return
        else:
            plan = motion.to_point(self.arm, end) if kind == "point" else motion.home(self.arm)
        if plan.trajectory is not None and (not patient or not motion.blocked_ahead(self.arm, plan.trajectory, 0.0)):
            self._send(plan, self.phase, actions, self._goal if patient else None)
            return
        if patient and self._hold(now_s, view, motion, actions, plan.reason or "the worker is in the way"):
            return
        # No way on: the motion is given up as a failed plan is (the gripper opens, the pick starts again).
        self._held_since_s = None
        if self.target is not None:
            self._plan_failed(self.target.object_id, plan)
        self.target = None
        self._gripper(self.config.open_width_m, "failed", now_s, actions)
        self.reason = f"phase {int(self.phase)}: {plan.reason or 'the arm could not be held'}"
