"""The picking cycle's phases through a pick, a failed grasp check, a full buffer and a reset, and the
strategy's corrective flags while an arm approaches."""

from __future__ import annotations

import numpy as np
import pytest

from common.layout import PICKING_V1 as L
from proto import ExecutionState, Flag, Header, Trajectory
from services.task.core import ArmCycle, ArmView, CycleConfig, Phase, Plan
from services.task.strategy import Apple

DONE, MOVING = ExecutionState.DONE, ExecutionState.MOVING


class ScriptedMotion:
    """Answers every request with a placeholder trajectory and remembers what was asked: the phase
    machine is under test here, not the planner (tests/unit/planner covers it)."""

    def __init__(self):
        self.calls: list[tuple] = []
        self.fail_to_point = False
        self.fail_across = False
        self.unanswered = False
        """No planner answers (``Plan.answered``): none is up yet, or it is restarting."""

    def _plan(self, *call) -> Plan:
        self.calls.append(call)
        return Plan(Trajectory(header=Header(), arm=call[1], planner=call[0]))

    def to_point(self, arm, point_m):
        if self.unanswered:
            self.calls.append(("to_point", arm, tuple(point_m)))
            return Plan(None, "planner: no reply within 2.0 s", answered=False)
        if self.fail_to_point:
            self.calls.append(("to_point", arm, tuple(point_m)))
            return Plan(None, "unreachable")
        return self._plan("to_point", arm, tuple(np.round(point_m, 3)))

    def line(self, arm, dz_m, dxy_m=(0.0, 0.0)):
        if any(dxy_m):
            if self.fail_across:
                self.calls.append(("line", arm, round(dz_m, 3), "blocked"))
                return Plan(None, "approach_blocked")
            return self._plan("line", arm, round(dz_m, 3), tuple(round(v, 3) for v in dxy_m))
        return self._plan("line", arm, round(dz_m, 3))

    def home(self, arm):
        return self._plan("home", arm)


def apple(i, x, y):
    return Apple(i, np.array([x, y, L.table_height_m + 0.035]))


APPLES = [apple(1, 0.40, 0.05), apple(2, 0.10, 0.0)]


class Run:
    """Drives one arm's cycle: each tick the arm has finished what it was sent (``finish``) or not."""

    def __init__(self, cycle: ArmCycle):
        self.c = cycle
        self.m = ScriptedMotion()
        self.t = 0.0
        self.grip: tuple[float, float] | None = None
        self.width = 0.08

    def tick(self, apples=APPLES, occupied=frozenset(), finish=True, holding_width=None, area=None):
        self.t += 1.0  # longer than the gripper's settle time
        view = ArmView(execution=DONE if finish else MOVING, gripper_width_m=self.width, arm_area=area,
                       holding=self.width > 0.01 and self.grip is not None and self.grip[0] < 0.01)
        actions = self.c.tick(self.t, view, apples, set(occupied), set(), self.m)
        for a in actions:
            if a.gripper is not None:
                self.grip = a.gripper
                closed = a.gripper[0] < 0.01
                self.width = (holding_width if holding_width is not None else 0.0) if closed else a.gripper[0]
        return actions


def test_a_full_pick_goes_through_phases_0_to_5_and_fills_the_buffer():
    run = Run(ArmCycle("left", L))
    phases = []
    for _ in range(14):
        run.tick(holding_width=0.07)
        phases.append(int(run.c.phase))
        if run.c.picks_done:
            break
    assert run.c.picks_done == 1 and run.c.buffer_count == 1
    assert [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]] == [0, 1, 2, 3, 4, 5]
    kinds = [c[0] for c in run.m.calls]
    assert kinds == ["to_point", "line", "line", "to_point", "line", "line"]
    first = run.m.calls[0][2]
    assert np.allclose(first, APPLES[0].centre_m + [0, 0, 0.12], atol=1e-3)  # above the apple nearest the buffer
    assert run.m.calls[1][2] == -0.12 and run.m.calls[2][2] == 0.12  # down to it, back up
    buffer0 = np.asarray(L.robot_buffers["left"][0]) + [0, 0, 0.12]
    assert np.allclose(run.m.calls[3][2], buffer0, atol=1e-3)


def test_a_gripper_open_since_the_last_release_goes_down_to_the_next_apple_at_once():
    """The first grasp opens the gripper and waits ``gripper_settle_s``; the second goes on down, the
    gripper open since the release."""
    run = Run(ArmCycle("left", L))
    grips = []
    for _ in range(30):
        phase = run.c.phase
        grips += [(int(phase), a.gripper[0]) for a in run.tick(holding_width=0.07) if a.gripper is not None]
        if run.c.picks_done == 2:
            break
    assert run.c.picks_done == 2
    open_w = CycleConfig().open_width_m
    # Open on arrival over the first apple, close on it, open at its release, close on the second, open.
    assert [(p, w == open_w) for p, w in grips] == [(0, True), (1, False), (4, True), (1, False), (4, True)]


def test_a_failed_grasp_check_opens_the_gripper_and_starts_again_at_phase_0():
    run = Run(ArmCycle("left", L))
    for _ in range(10):
        run.tick(holding_width=0.0)  # the fingers close on nothing
        if run.c.reason:
            break
    assert "grasp check failed" in run.c.reason and run.c.phase == Phase.RETREAT
    assert run.grip[0] == CycleConfig().open_width_m
    for _ in range(2):
        run.tick(holding_width=0.0)
    assert run.c.phase == Phase.APPROACH and [c[0] for c in run.m.calls].count("to_point") == 2
    assert run.c.picks_done == 0


def test_a_full_buffer_goes_home_and_waits_for_the_reset():
    run = Run(ArmCycle("left", L))
    run.c.buffer_count = 2
    for _ in range(14):
        run.tick(holding_width=0.07)
        if run.c.picks_done:
            break
    run.tick()
    assert run.c.phase == Phase.BUFFER_FULL and run.m.calls[-1][0] == "home"
    n = len(run.m.calls)
    for _ in range(3):
        run.tick()
    assert run.c.phase == Phase.BUFFER_FULL and len(run.m.calls) == n  # waiting
    run.c.reset()
    run.tick()
    assert run.c.buffer_count == 0 and run.c.phase == Phase.APPROACH and run.m.calls[-1][0] == "to_point"


def test_an_occupied_target_area_switches_or_avoids_or_sends_the_arm_home():
    run = Run(ArmCycle("left", L))
    run.tick()
    assert run.c.target.object_id == 1  # in A
    run.tick(occupied={"A"}, finish=False)
    assert run.c.flag is Flag.SWITCH and run.c.target.object_id == 2
    run.tick(occupied={"BL"}, finish=False, area="BL")  # over the occupied area now, apple 1 free again
    assert run.c.flag is Flag.AVOID and run.m.calls[-1] == ("line", "left", 0.12)
    run.tick(occupied={"BL"}, finish=True)  # evaded: re-target
    run.tick(occupied={"BL"}, finish=False)
    assert run.c.target.object_id == 1
    run.tick(occupied={"A", "BL"}, finish=False)
    assert run.c.flag is Flag.HOME and run.c.phase == Phase.HOME and run.c.target is None


def test_avoid_evades_up_and_away_from_the_nearest_wrist_or_straight_up_when_that_is_blocked():
    for blocked in (False, True):
        run = Run(ArmCycle("left", L, config=CycleConfig(worker_apple_s=0.0)))  # both apples the arm's to take
        run.m.fail_across = blocked
        run.tick()
        assert run.c.target.object_id == 1
        gripper = np.array([0.40, 0.05, L.table_height_m + 0.10])
        near, far = gripper + [0.0, -0.20, 0.0], gripper + [0.5, 0.5, 0.0]  # the nearer wrist is at -y
        view = ArmView(execution=MOVING, arm_area="A", gripper_m=gripper)
        run.c.tick(run.t + 1.0, view, APPLES, {"A"}, set(), run.m, avoid_m=[far, near])
        assert run.c.flag is Flag.AVOID and run.c.target is None
        if blocked:  # the way across is blocked: straight up, still out of the area
            assert run.m.calls[-2:] == [("line", "left", 0.12, "blocked"), ("line", "left", 0.12)]
        else:
            assert run.m.calls[-1] == ("line", "left", 0.12, (0.0, 0.10))


def test_a_descent_into_an_area_that_becomes_occupied_goes_back_up_at_once_and_takes_another_target():
    above = APPLES[0].centre_m + [0.0, 0.0, CycleConfig().approach_height_m]
    for where, expect in (("settling", None), ("descending", 0.08), ("closing", "kept"), ("free", "kept"), ("off", "kept")):
        run = Run(ArmCycle("left", L, config=CycleConfig(escape_descent=where != "off"), correction_interval_s=10.0))
        run.tick()
        run.tick()  # at the approach point: phase 1, the gripper opening
        assert run.c.phase == Phase.DESCEND and run.c.target.object_id == 1
        run.c._corrected_at_s = run.t  # a correction just now: the escape does not wait for the interval
        gripper, moving = above, False
        if where in ("descending", "closing"):
            run.tick()  # the descent is sent
            gripper, moving = above - [0.0, 0.0, 0.08], True
        if where == "closing":
            run.c.moving, run.c._gripper_step, moving = False, "close", False
        n = len(run.m.calls)
        occupied = set() if where == "free" else {"A"}
        view = ArmView(execution=MOVING if moving else DONE, arm_area="A", gripper_m=gripper)
        run.c.tick(run.t + 0.1, view, APPLES, occupied, set(), run.m)
        if expect == "kept":
            assert run.c.target is not None and run.c.flag is Flag.GO and run.c.escapes == 0, where
            continue
        assert run.c.flag is Flag.AVOID and run.c.target is None and run.c.phase == Phase.APPROACH and run.c.escapes == 1
        assert run.m.calls[n:] == ([] if expect is None else [("line", "left", expect)])  # up what it went down
        # Once up (or at once when it had not gone down), the next apple outside the occupied area.
        run.c.tick(run.t + 0.2, ArmView(execution=DONE, arm_area="A", gripper_m=above), APPLES, occupied, set(), run.m)
        if expect is not None:
            run.c.tick(run.t + 0.3, ArmView(execution=DONE, arm_area="A", gripper_m=above), APPLES, occupied, set(), run.m)
        assert run.c.target.object_id == 2 and run.m.calls[-1][0] == "to_point", where


def test_an_arm_near_its_target_keeps_it_when_its_area_becomes_occupied_if_so_configured():
    above = APPLES[0].centre_m + [0.0, 0.0, CycleConfig().approach_height_m]
    for commit_m, offset_m, kept in ((0.2, 0.15, True), (0.2, 0.25, False), (0.0, 0.05, False)):
        run = Run(ArmCycle("left", L, config=CycleConfig(commit_m=commit_m)))
        run.tick()
        assert run.c.target.object_id == 1  # in A
        n = len(run.m.calls)
        view = ArmView(execution=MOVING, arm_area="A", gripper_m=above + [0.0, -offset_m, 0.0])
        run.c.tick(run.t + 1.0, view, APPLES, {"A", "BL"}, set(), run.m)
        if kept:  # no flag acts: the arm goes on to its target (the safety service still slows it)
            assert run.c.flag is Flag.GO and run.c.target.object_id == 1 and len(run.m.calls) == n
        else:  # over its target's area, occupied, with no apple free: up and out of it (then home)
            assert run.c.flag is Flag.AVOID and run.c.target is None and run.m.calls[-1][0] == "line"


def test_an_arm_sent_home_goes_all_the_way_before_it_takes_a_target_again():
    run = Run(ArmCycle("left", L, config=CycleConfig(home_before_retarget=True)))
    run.tick()
    run.tick(occupied={"A", "BL"}, finish=False)
    assert run.c.flag is Flag.HOME and run.m.calls[-1][0] == "home"
    n = len(run.m.calls)
    for _ in range(3):  # the areas are free again while the arm is on its way: it does not turn back
        run.tick(finish=False)
    assert len(run.m.calls) == n and run.c.phase == Phase.HOME and run.c.target is None
    run.tick(finish=True)  # home
    run.tick()
    assert run.c.phase == Phase.APPROACH and run.c.target.object_id == 1 and run.m.calls[-1][0] == "to_point"
    # Without the rule (the default; and after a pick, with it) a target that becomes free is taken on
    # the way home.
    run = Run(ArmCycle("left", L))
    run.tick()
    run.tick(occupied={"A", "BL"}, finish=False)
    run.tick(finish=False)
    assert run.c.flag is Flag.SWITCH and run.c.target.object_id == 1


def test_a_target_the_planner_cannot_reach_is_given_up_after_a_few_tries():
    run = Run(ArmCycle("left", L))
    run.m.fail_to_point = True
    for _ in range(8):
        run.tick(apples=APPLES[:1])
    assert "unreachable" in run.c.reason and run.c.target is None
    assert sum(c[0] == "to_point" for c in run.m.calls) == CycleConfig().max_plan_failures


def test_a_planner_that_does_not_answer_yet_costs_the_targets_nothing():
    """A planner not up yet (or restarting) is no reason to give an apple up: the arm waits at home and
    takes the first apple once the planner answers, however long it took."""
    run = Run(ArmCycle("left", L))
    run.m.unanswered = True
    for _ in range(5 * CycleConfig().max_plan_failures):
        run.tick(apples=APPLES[:1])
        assert run.c.phase == Phase.HOME and run.c.target is None
    run.m.unanswered = False
    assert "no reply" in run.c.reason
    run.tick(apples=APPLES[:1], finish=False)
    assert run.c.phase == Phase.APPROACH and run.c.target.object_id == 1


def test_a_refused_trajectory_gives_the_pick_up_and_starts_again():
    run = Run(ArmCycle("left", L))
    run.tick()  # phase 0 sent
    run.tick()  # arrived: open for the grasp
    run.tick()  # descend sent
    assert run.c.phase == Phase.DESCEND and run.c.moving
    view = ArmView(execution=ExecutionState.ABORTED)
    actions = run.c.tick(run.t + 1, view, APPLES, set(), set(), run.m)
    assert [a.gripper[0] for a in actions if a.gripper] == [CycleConfig().open_width_m]
    assert run.c.reason == "the arm refused the trajectory" and run.c.target is None
    run.t += 1
    run.tick()  # the gripper opened: back to phase 0
    run.tick()
    assert run.c.phase == Phase.APPROACH and run.m.calls[-1][0] == "to_point"


def test_a_target_taken_before_the_grasp_is_given_up_for_another_or_for_home():
    run = Run(ArmCycle("left", L))
    run.tick(finish=False)
    assert run.c.phase == Phase.APPROACH and run.c.target.object_id == 1
    # Seen where it lay, even for a moment not seen: the arm goes on.
    run.c.tick(run.t + 0.1, ArmView(execution=MOVING), [APPLES[1]], set(), set(), run.m)
    run.tick(finish=False)
    assert run.c.target.object_id == 1 and run.c.flag is Flag.GO
    # Gone (the worker took it) for longer than target_lost_s: SWITCH to the other apple.
    run.tick(apples=[APPLES[1]], finish=False)
    assert run.c.target is not None and run.c.target.object_id == 2 and run.c.flag is Flag.SWITCH
    assert run.c.reason == "target 1 gone" and run.m.calls[-1][0] == "to_point"
    # That one pushed 5 cm away: approached again where it is now.
    run.tick(apples=[apple(2, 0.15, 0.0)], finish=False)
    assert run.c.target.object_id == 2 and run.m.calls[-1][:2] == ("to_point", "left") and run.m.calls[-1][2][0] == 0.15
    # And taken too, with nothing else left: home.
    run.tick(apples=[], finish=False)
    assert run.c.target is None and run.m.calls[-1] == ("home", "left")


def test_a_target_unseen_under_the_gripper_is_hidden_not_gone():
    run = Run(ArmCycle("left", L))
    run.tick(finish=False)
    target = run.c.target
    assert target.object_id == 1
    above = target.centre_m + np.array([0.03, 0.0, 0.10])  # 3 cm off, 10 cm up: the camera cannot see it
    for k in range(3):
        run.c.tick(run.t + 0.2 * (k + 1), ArmView(execution=MOVING, gripper_m=above), [APPLES[1]], set(), set(), run.m)
    assert run.c.target is target and run.c.flag is Flag.GO
    # Seen elsewhere with the same id: it moved, hidden or not.
    moved = apple(1, 0.30, 0.05)
    run.c.tick(run.t + 0.8, ArmView(execution=MOVING, gripper_m=above), [moved, APPLES[1]], set(), set(), run.m)
    run.c.tick(run.t + 1.2, ArmView(execution=MOVING, gripper_m=above), [moved, APPLES[1]], set(), set(), run.m)
    assert run.c.reason == "target 1 gone"
    # Unseen with the gripper away from it (or below it): gone.
    run2 = Run(ArmCycle("left", L))
    run2.tick(finish=False)
    away = run2.c.target.centre_m + np.array([0.15, 0.0, 0.10])
    run2.c.tick(run2.t + 0.2, ArmView(execution=MOVING, gripper_m=away), [APPLES[1]], set(), set(), run2.m)
    run2.c.tick(run2.t + 0.6, ArmView(execution=MOVING, gripper_m=away), [APPLES[1]], set(), set(), run2.m)
    assert run2.c.reason == "target 1 gone"


class WatchingMotion(ScriptedMotion):
    """ScriptedMotion that also watches: ``blocked`` names the trajectories (by what made them) whose
    stretch ahead meets the worker; ``around_fails`` makes every motion around the worker fail."""

    def __init__(self):
        super().__init__()
        self.blocked: set[str] = set()
        self.around_fails = False
        self.refusal = "goal_in_collision: all 60 solutions found were refused (in collision): l_gripper / obstacle:hand_right"

    def around_only(self, arm, goal):
        if self.around_fails:
            self.calls.append(("around_only", arm, goal[0], "failed"))
            return Plan(None, self.refusal)
        return self._plan("around_only", arm, goal[0])

    def blocked_ahead(self, arm, trajectory, from_s, *, from_now=True):
        return "l_wrist / obstacle:hand_right" if trajectory.planner in self.blocked else ""

    def hold(self, arm):
        return self._plan("hold", arm)


def _watched(config: CycleConfig | None = None, *, full: bool = False, motion: WatchingMotion | None = None):
    """An arm on its way to apple 1 (``full``: home, its buffer full), its motion watched; and a way to
    tick it."""
    c = ArmCycle("left", L, config=config or CycleConfig())
    if full:
        c.buffer_count = c.buffer_capacity
    m = motion or WatchingMotion()
    c.tick(0.0, ArmView(), APPLES, set(), set(), m)
    if full:
        assert c.phase == Phase.BUFFER_FULL and m.calls[-1][0] == "home"
    else:
        assert c.phase == Phase.APPROACH and c.target.object_id == 1 and m.calls[-1][0] == "to_point"

    def tick(t, execution=MOVING, progress=0.2, gripper=None, apples=APPLES):
        return c.tick(t, ArmView(execution=execution, progress_s=progress, gripper_m=gripper), apples, set(), set(), m)

    return c, m, tick


def test_a_running_motion_that_meets_the_worker_is_planned_again_around_it():
    c, m, tick = _watched()
    tick(0.1)
    assert m.calls[-1][0] == "to_point", "a clear stretch ahead changes nothing"
    m.blocked = {"to_point"}
    actions = tick(0.2)
    assert m.calls[-1] == ("around_only", "left", "point") and actions[0].trajectory.planner == "around_only"
    assert c.phase == Phase.APPROACH and c.target.object_id == 1 and c.watch_replans == 1
    assert "planned again around the worker" in c.reason and "hand_right" in c.reason
    tick(0.3, execution=DONE)  # the new motion arrives: on with the pick as before
    assert c.phase == Phase.DESCEND
    # Without a progress report (the arm has not started the motion sent) nothing is checked.
    c2, m2, tick2 = _watched()
    m2.blocked = {"to_point"}
    tick2(0.1, progress=None)
    assert m2.calls[-1][0] == "to_point"


def test_an_approach_the_worker_blocks_with_no_way_around_takes_another_target_for_a_while():
    c, m, tick = _watched(CycleConfig(blocked_target_s=3.0))
    m.blocked, m.around_fails = {"to_point"}, True
    tick(0.2)
    assert m.calls[-2][0] == "around_only" and m.calls[-1][:2] == ("to_point", "left")
    assert c.target.object_id == 2 and c.flag is Flag.SWITCH and c.watch_switches == 1
    assert "target 1 blocked by the worker" in c.reason
    # Apple 2 blocked too: none is left for now, so home.
    tick(0.4)
    assert c.target is None and m.calls[-1] == ("home", "left") and c.phase == Phase.HOME
    # Once blocked_target_s has passed, apple 1 is a target again.
    tick(2.0, execution=DONE)
    assert c.target is None
    tick(3.3, execution=DONE)
    assert c.target is not None and c.target.object_id == 1 and m.calls[-1][0] == "to_point"
    # The worker only in the way (no path around it in time), not at the target: the arm holds for it.
    m.refusal = "no_path: rrtconnect found no collision-free path within 0.48 s"
    tick(3.4)
    assert m.calls[-1][0] == "hold" and c.target.object_id == 1 and c.watch_switches == 2


def test_an_arm_with_no_way_around_the_worker_holds_then_goes_on_when_the_way_clears():
    c, m, tick = _watched(full=True)
    m.blocked, m.around_fails = {"home"}, True
    tick(0.2)
    assert [k[0] for k in m.calls[-2:]] == ["around_only", "hold"] and c.watch_holds == 1
    assert c.phase == Phase.BUFFER_FULL and "holding" in c.reason
    tick(0.3)  # the hold runs: not checked again
    assert m.calls[-1][0] == "hold"
    tick(0.5, execution=DONE)  # the hold ends, still no way around: hold again
    assert [k[0] for k in m.calls[-2:]] == ["around_only", "hold"] and c.watch_holds == 1
    m.around_fails = False
    tick(0.8, execution=DONE)
    assert m.calls[-1] == ("around_only", "left", "home") and c.phase == Phase.BUFFER_FULL
    n = len(m.calls)
    tick(1.0, execution=DONE)
    assert len(m.calls) == n and not c.moving, "home: waiting for the reset"


def test_an_arm_held_longer_than_max_hold_takes_its_motion_as_the_planner_gives_it():
    c, m, tick = _watched(CycleConfig(max_hold_s=1.0), full=True)
    m.blocked, m.around_fails = {"home"}, True
    tick(0.2)
    tick(0.6, execution=DONE)
    assert m.calls[-1][0] == "hold"
    tick(1.3, execution=DONE)  # held 1.1 s
    assert m.calls[-1] == ("home", "left")
    n = len(m.calls)
    tick(1.4)  # that motion is no longer watched
    assert len(m.calls) == n and c.phase == Phase.BUFFER_FULL


def test_a_held_descent_goes_on_with_what_is_left_of_it():
    c, m, tick = _watched()
    tick(0.1, execution=DONE)  # above the apple: open the gripper
    above = APPLES[0].centre_m + [0.0, 0.0, 0.12]
    tick(1.0, execution=None, gripper=above)  # opened: the descent
    assert c.phase == Phase.DESCEND and m.calls[-1] == ("line", "left", -0.12)
    m.blocked = {"line"}
    tick(1.1, gripper=above - [0, 0, 0.04])
    assert m.calls[-1][0] == "hold", "a line is not planned around the worker: it holds"
    assert not any(k[0] == "around_only" for k in m.calls)
    m.blocked = set()
    tick(1.5, execution=DONE, gripper=above - [0, 0, 0.04])
    assert m.calls[-1][:3] == ("line", "left", -0.08) and c.phase == Phase.DESCEND
    # Held again with 3 mm left: done, the gripper closes.
    m.blocked = {"line"}
    tick(1.6, gripper=above - [0, 0, 0.117])
    actions = tick(2.0, execution=DONE, gripper=above - [0, 0, 0.117])
    assert [a.gripper[0] for a in actions if a.gripper] == [CycleConfig().closed_width_m]



def test_a_held_lift_goes_on_straight_up_from_wherever_the_gripper_is():
    """Phase 2 lifts the apple to the approach height. After a hold, and after a retreat from the worker,
    what is left of it is height only: it does not go back over the apple's place, where the worker is."""
    c, m, tick = _watched()
    at = APPLES[0].centre_m.copy()
    tick(0.1, execution=DONE)  # above the apple: open the gripper
    tick(1.0, execution=None, gripper=at + [0, 0, 0.12])  # opened: the descent
    tick(1.5, execution=DONE, gripper=at)  # down: close
    tick(2.5, execution=None, gripper=at)  # closed on the apple: the lift
    assert c.phase == Phase.RETREAT and m.calls[-1] == ("line", "left", 0.12)
    m.blocked = {"line"}
    tick(2.6, gripper=at + [0, 0, 0.05])
    assert m.calls[-1][0] == "hold"
    m.blocked = set()
    aside = at + [0.06, 0.08, 0.05]  # moved off the line while it held (the worker pushed, a retreat)
    tick(3.0, execution=DONE, gripper=aside)
    assert m.calls[-1] == ("line", "left", 0.07), "up by what is left, nothing across"
    # Held again at the approach height, off to the side: the lift is done, the grasp check follows.
    m.blocked = {"line"}
    tick(3.1, gripper=at + [0.1, 0.1, 0.12])
    n = len(m.calls)
    tick(3.5, execution=DONE, gripper=at + [0.1, 0.1, 0.12])
    assert len(m.calls) == n and c._gripper_step == "check" and c.phase == Phase.RETREAT

class CorneredMotion(WatchingMotion):
    """WatchingMotion where the worker is coming into the arm where it stands (a hold meets it, as does
    the way home), and the ends of the first ``blocked_retreats`` level lines asked meet it too."""

    def __init__(self, blocked_retreats: int = 0):
        super().__init__()
        self.blocked, self.around_fails, self.blocked_retreats = {"home", "hold"}, True, blocked_retreats
        self.ends_checked = 0

    def blocked_ahead(self, arm, trajectory, from_s, *, from_now=True):
        if trajectory.planner == "line" and not from_now:  # a retreat's end, without the arm's joints now
            self.ends_checked += 1
            self.blocked_retreats -= 1
            return "l_wrist / obstacle:upper_arm_right" if self.blocked_retreats >= 0 else ""
        assert from_now, "only a retreat's end is checked without where the arm is now"
        return super().blocked_ahead(arm, trajectory, from_s)


HIGH = np.array([0.40, 0.0, L.table_height_m + 0.30])
"""A gripper at travel height over area A."""


def _away(gripper, metres=0.12):
    way = gripper[:2] - np.asarray(L.worker_stand_xy_m)
    return tuple(np.round(way / np.linalg.norm(way) * metres, 3))


def test_an_arm_that_the_worker_would_come_into_where_it_holds_retreats_away_from_the_worker():
    c, m, tick = _watched(full=True, motion=CorneredMotion())
    tick(0.2, gripper=HIGH)
    assert m.calls[-1] == ("line", "left", 0.0, _away(HIGH)), "level, away from where the worker stands"
    assert c.watch_retreats == 1 and c.watch_holds == 1 and "retreating from the worker" in c.reason
    assert c.phase == Phase.BUFFER_FULL and c._goal == ("home", None), "the motion home is kept"
    tick(0.3, gripper=HIGH)  # retreating: not checked again (its start is next to the worker)
    assert m.calls[-1][0] == "line" and m.ends_checked == 1
    # There, the worker no longer comes into the arm: it holds for the way home, then takes it.
    m.blocked = {"home"}
    there = HIGH + [*_away(HIGH), 0.0]
    tick(1.0, execution=DONE, gripper=there)
    assert [k[0] for k in m.calls[-2:]] == ["around_only", "hold"] and c.watch_retreats == 1
    m.around_fails = False
    tick(1.4, execution=DONE, gripper=there)
    assert m.calls[-1] == ("around_only", "left", "home")


def test_a_retreat_goes_back_toward_the_robot_when_away_from_the_worker_meets_it_and_else_the_arm_holds():
    c, m, tick = _watched(full=True, motion=CorneredMotion(blocked_retreats=1))
    tick(0.2, gripper=HIGH)
    assert m.calls[-2:] == [("line", "left", 0.0, _away(HIGH)), ("line", "left", 0.0, (0.0, 0.12))]
    assert c.watch_retreats == 1
    c, m, tick = _watched(full=True, motion=CorneredMotion(blocked_retreats=2))
    sent = tick(0.2, gripper=HIGH)
    assert [a.trajectory.planner for a in sent] == ["hold"] and c.watch_retreats == 0 and m.ends_checked == 2
    # Low over the bench a level line would sweep the apples: the arm holds, nothing else is asked.
    c, m, tick = _watched(full=True, motion=CorneredMotion())
    tick(0.2, gripper=HIGH - [0, 0, 0.25])
    assert [k[0] for k in m.calls[-2:]] == ["around_only", "hold"] and m.ends_checked == 0
    # Off (retreat_m 0): it holds.
    c, m, tick = _watched(CycleConfig(retreat_m=0.0), full=True, motion=CorneredMotion())
    tick(0.2, gripper=HIGH)
    assert m.calls[-1][0] == "hold" and m.ends_checked == 0


def test_an_evasion_that_the_worker_corners_ends_in_a_retreat_and_the_arm_takes_another_target():
    c, m, _ = _watched(motion=CorneredMotion())
    m.blocked, m.around_fails = set(), False
    view = ArmView(execution=MOVING, progress_s=0.2, arm_area="A", gripper_m=HIGH - [0, 0, 0.2])
    c.tick(0.2, view, APPLES, {"A"}, set(), m)  # its target's area occupied, the arm over it: AVOID
    assert c.flag is Flag.AVOID and m.calls[-1] == ("line", "left", 0.12) and c._goal[0] == "line"
    m.blocked = {"line", "hold"}  # the evasion meets the worker, and so would a hold
    c.tick(0.3, ArmView(execution=MOVING, progress_s=0.2, arm_area="A", gripper_m=HIGH), APPLES, {"A"}, set(), m)
    assert m.calls[-1] == ("line", "left", 0.0, _away(HIGH)) and c.watch_retreats == 1
    assert c._goal is None, "the evasion is done: the retreat is not watched and not resumed"
    m.blocked = set()
    c.tick(0.9, ArmView(execution=DONE, gripper_m=HIGH + [*_away(HIGH), 0.0]), APPLES, {"A"}, set(), m)
    c.tick(1.0, ArmView(execution=None, gripper_m=HIGH + [*_away(HIGH), 0.0]), APPLES, {"A"}, set(), m)
    assert c.target is not None and c.target.object_id == 2 and m.calls[-1][0] == "to_point"


def test_an_unwatched_cycle_never_asks():
    c = ArmCycle("left", L, config=CycleConfig(watch_worker=False))
    m = WatchingMotion()
    m.blocked = {"to_point"}
    c.tick(0.0, ArmView(), APPLES, set(), set(), m)
    c.tick(0.1, ArmView(execution=MOVING, progress_s=0.2), APPLES, set(), set(), m)
    assert [k[0] for k in m.calls] == ["to_point"]


def test_the_descent_goes_from_where_the_gripper_is_to_the_mean_of_the_target_s_detections():
    """A detector's frame is off by millimetres (the oracle's: 4 mm a axis), more than Baxter's right gripper
    allows across its fingers (core's docstring): the grasp aims at the mean of the frames since the choice,
    each frame once, none that lies farther than ``target_moved_m`` from that mean."""
    c, m = ArmCycle("left", L), ScriptedMotion()
    true = np.array([0.40, 0.05, L.table_height_m + 0.035])
    off = [(0.004, -0.004, 0.002), (-0.002, 0.002, 0.0), (-0.002, 0.002, 0.0), (0.05, 0.0, 0.0), (0.0, 0.005, -0.003),
           (-0.002, -0.003, 0.001)]  # fmt: skip
    frames = [true + d for d in off]  # the third is the second seen again; the fourth lies 5 cm away
    t = 0.0

    def tick(frame, execution, gripper_m=None):
        nonlocal t
        t += 0.1
        view = ArmView(execution=execution, gripper_width_m=0.08, gripper_m=gripper_m)
        return c.tick(t, view, [Apple(1, frame)], set(), set(), m)

    tick(frames[0], None)
    assert c.target.object_id == 1 and np.allclose(m.calls[0][2], frames[0] + [0, 0, 0.12], atol=1e-3)
    for f in frames[1:]:
        tick(f, MOVING)
    np.testing.assert_allclose(c.target.centre_m, true, atol=1e-9)  # the four frames' errors add up to 0
    end = frames[0] + [0.001, -0.002, 0.12]  # where the approach ended: the first frame, give or take the IK's mm
    tick(frames[-1], DONE, end)
    assert c.phase == Phase.DESCEND and len(m.calls) == 1  # the gripper opens first
    t += CycleConfig().gripper_settle_s
    tick(frames[-1], DONE, end)
    assert m.calls[-1] == ("line", "left", -0.122, (-0.005, 0.006))  # from the gripper to the mean
    np.testing.assert_allclose(c.target.centre_m, true, atol=1e-9)


def test_a_target_chosen_again_is_aimed_at_from_its_new_detections_only():
    c, m = ArmCycle("left", L), ScriptedMotion()
    first, later = apple(1, 0.40, 0.05), apple(1, 0.30, 0.05)  # the same apple, knocked 10 cm away
    c.tick(0.1, ArmView(), [first], set(), set(), m)
    c.tick(0.2, ArmView(execution=MOVING), [first], set(), set(), m)
    c.target, c.phase, c.moving = None, Phase.HOME, False  # the pick given up (a failed grasp check, say)
    c.tick(5.0, ArmView(), [later], set(), set(), m)
    c.tick(5.1, ArmView(execution=MOVING), [apple(1, 0.301, 0.05)], set(), set(), m)
    np.testing.assert_allclose(c.target.centre_m, [0.3005, 0.05, L.table_height_m + 0.035])


WORKER = (np.array([0.0, -0.45, 0.95]),)
"""A wrist of the worker, in view at the bench's near edge (``avoid_m``)."""

LEFT_APPLES = [apple(i, 0.33 + 0.04 * (i % 3), -0.02 + 0.05 * (i // 3)) for i in range(1, 7)]
"""Six apples in the left arm's area A."""


def _sharing(worker_apple_s: float = 2.0):
    c = ArmCycle("left", L, config=CycleConfig(worker_apple_s=worker_apple_s, pick_s=8.0))
    m = ScriptedMotion()

    def tick(t, apples, taken=frozenset(), execution=None, avoid=WORKER):
        return c.tick(t, ArmView(execution=execution), apples, set(), set(taken), m, avoid_m=avoid)

    return c, m, tick


def test_an_arm_leaves_the_run_s_last_apples_to_the_worker():
    """With ``worker_apple_s`` 2 s and a pick of 8 s, a pick starts only if the worker has 4 other apples to
    take meanwhile; an approach is given up (HOME) when the worker has fewer left."""
    c, m, tick = _sharing()
    tick(0.0, LEFT_APPLES[:4])  # the target and 3 others: 6 s of the worker's, less than a pick
    assert c.target is None and m.calls == [] and c.phase == Phase.HOME
    tick(0.1, LEFT_APPLES[:5])
    assert c.target is not None and m.calls[-1][0] == "to_point" and c.phase == Phase.APPROACH
    mine = c.target.object_id
    others = [a for a in LEFT_APPLES[:5] if a.object_id != mine]
    tick(0.2, [c.target, *others[:3]], execution=MOVING)  # the worker took one: 3 left besides
    assert c.target is None and c.flag is Flag.HOME and m.calls[-1] == ("home", "left") and c.left_to_worker == 1
    assert f"target {mine} left to the worker" in c.reason
    # The other arm's target is not the worker's: 4 others, one of them taken, is too few.
    c, m, tick = _sharing()
    tick(0.0, LEFT_APPLES[:5], taken={LEFT_APPLES[4].object_id})
    assert c.target is None


def test_the_last_apples_are_the_robot_s_too_under_detection_without_the_worker_in_view_or_with_the_rule_off():
    c, m, tick = _sharing(worker_apple_s=0.0)
    tick(0.0, LEFT_APPLES[:1])
    assert c.target is not None
    c, m, tick = _sharing()
    tick(0.0, LEFT_APPLES[:1], avoid=())  # detection passes no point of the worker, as when none is in view
    assert c.target is not None, "no worker in view: nobody to leave the apple to"
    tick(0.1, LEFT_APPLES[:1], execution=MOVING)  # the worker comes into view: the approach is given up
    assert c.target is None and c.left_to_worker == 1


def test_apples_the_worker_does_not_take_are_the_robot_s_after_all():
    """The worker takes no apple for ``worker_stall_s`` (5 s): they are out of its reach, or it keeps off
    them for the robot's arms; waiting on would never end the run."""
    c, m, tick = _sharing()
    tick(0.0, LEFT_APPLES[:3])
    assert c.target is None
    tick(4.9, LEFT_APPLES[:3])
    assert c.target is None
    tick(5.0, LEFT_APPLES[:3])
    assert c.target is not None and m.calls[-1][0] == "to_point"
    # One leaves the bench (the worker is at work again): gone for ``WORKER_TOOK_S``, it is the worker's, the
    # rule holds again, and the approach is given up.
    rest = [c.target, *[a for a in LEFT_APPLES[:3] if a.object_id != c.target.object_id][:1]]
    tick(5.1, rest, execution=MOVING)
    assert c.target is not None
    tick(6.1, rest, execution=MOVING)
    assert c.target is None and c.flag is Flag.HOME


def test_the_detector_missing_an_apple_now_and_then_does_not_keep_the_last_apples_on_the_bench():
    """The stall is timed from the worker's last apple: an apple the detector misses for a tick and sees
    again is none (timed from changes in the apples' number, the arms waited on while the worker took
    nothing)."""
    c, m, tick = _sharing()
    for t in np.arange(0.0, 5.0, 0.1):
        tick(float(t), LEFT_APPLES[:3] if int(round(t * 10)) % 10 else LEFT_APPLES[:2])  # one missed a tick a second
        assert c.target is None
    tick(5.0, LEFT_APPLES[:3])
    assert c.target is not None


EIGHT = [apple(i, 0.30 + 0.05 * (i % 4), -0.06 + 0.08 * (i // 4)) for i in range(8)]
"""Eight apples in the left arm's area A."""


def _timed(pace_n: int, took_s: float, until_s: float | None = None):
    """A cycle ticking at 2 Hz that sees the worker take four of ``EIGHT`` (none an arm's target), at
    ``took_s``, 2 ``took_s``, .., while the arm's areas are occupied; returns it, its motion and the apples
    left (one to take and three others) and the time of the last tick."""
    c = ArmCycle("left", L, config=CycleConfig(worker_apple_s=2.0, pick_s=10.0, worker_pace_n=pace_n))
    m = ScriptedMotion()
    t = 0.0
    until_s = 4 * took_s + 1.5 if until_s is None else until_s
    while t <= until_s:
        c.tick(t, ArmView(), EIGHT[min(4, int(t / took_s + 1e-9)):], {"A", "BL"}, set(), m, avoid_m=WORKER)
        t += 0.5
    assert c.target is None and m.calls == []
    return c, m, EIGHT[4:], t


def test_the_worker_s_time_an_apple_is_measured_as_it_works():
    """A worker taking an apple every 5 s: 3 intervals (from the first apple it took) with the configured
    2 s as two more make 3.8 s an apple, and 3 other apples (11.4 s) outlast a pick of 10 s; at the
    configured 2 s (6 s) they do not."""
    c, m, left, t = _timed(8, 5.0)
    assert c._worker_intervals == pytest.approx([5.0, 5.0, 5.0])
    assert c.worker_apple_s() == pytest.approx((2 * 2.0 + 3 * 5.0) / 5)
    c.tick(t, ArmView(), left, set(), set(), m, avoid_m=WORKER)
    assert c.target is not None and m.calls[-1][0] == "to_point"
    c, m, left, t = _timed(0, 5.0)
    assert c.worker_apple_s() == 2.0
    c.tick(t, ArmView(), left, set(), set(), m, avoid_m=WORKER)
    assert c.target is None and m.calls == []
    # Only the last ``worker_pace_n`` intervals count.
    c, m, left, t = _timed(2, 5.0)
    assert c._worker_intervals == pytest.approx([5.0, 5.0])
    # An apple is the worker's once it has been gone ``WORKER_TOOK_S``: the last one, gone at 20 s, is not
    # counted at 20.5 s.
    c, m, left, t = _timed(8, 5.0, until_s=20.5)
    assert c._worker_intervals == pytest.approx([5.0, 5.0])


def test_what_is_not_the_worker_s_apple_is_not_timed():
    """An apple the detector misses for a moment, the other arm's target, and intervals across a press of
    the reset button are not the worker's time."""
    c, m, left, t = _timed(8, 1.0)
    assert c._worker_intervals == pytest.approx([1.0, 1.0, 1.0])
    for dt, apples in ((0.0, left[1:]), (0.5, left[1:]), (1.0, left)):  # missed for 0.5 s... then seen again
        c.tick(t + dt, ArmView(), apples, {"A", "BL"}, set(), m, avoid_m=WORKER)
    # The other arm's target leaves the bench.
    for dt in (1.5, 2.0, 2.5, 3.0):
        c.tick(t + dt, ArmView(), left[1:], {"A", "BL"}, {left[0].object_id}, m, avoid_m=WORKER)
    assert c._worker_intervals == pytest.approx([1.0, 1.0, 1.0])
    # The reset button: the next apple the worker takes starts the intervals again.
    c.reset()
    for dt in (3.5, 4.0, 4.5, 5.0, 5.5, 6.0):
        c.tick(t + dt, ArmView(), left[2:] if dt >= 4.0 else left[1:], {"A", "BL"}, set(), m, avoid_m=WORKER)
    assert c._worker_intervals == pytest.approx([1.0, 1.0, 1.0])
    for dt in (6.5, 7.0, 7.5, 8.0):
        c.tick(t + dt, ArmView(), left[3:] if dt >= 7.0 else left[2:], {"A", "BL"}, set(), m, avoid_m=WORKER)
    assert c._worker_intervals == pytest.approx([1.0, 1.0, 1.0, 3.0])
