"""The task service: runs the control strategy and each arm's picking cycle.

Consumes the detected objects, the arms' status and grippers, the worker's skeleton and intents, and the
reset button; asks the planner service for the motions; produces the trajectories and gripper set
points for the arm service, and the ``task_status``.

Time base: the wall clock (monotonic), until a lockstep clock arrives; then simulated time: a decision
every ``1 / decision_hz`` of it, at the first step after, and every step answered with ``step_done`` once
its decision is made. A plan asked of the planner takes no simulated time then (the twin waits for it).
"""

from __future__ import annotations

import collections
import threading
import time

import numpy as np

import proto
from common.layout import layout as get_layout
from common.service import Service, run_service
from common.stepclock import StepClock
from proto import topics
from proto.intent import UNKNOWN
from services.task.config import PORTS, Config
from services.task.core import ArmCycle, ArmView
from services.task.motion import BusMotion, area_below
from services.task.strategy import (Apple, Hand, OccupancyStats, likely_areas, likely_task_areas, limbs_horizon_s,
                                   occupied_areas, predicted_areas)
from services.task.worker import BadSkeleton, Bodies, area_obstacles, body_obstacles

WRISTS = {"left": "wrist_left", "right": "wrist_right"}
TIPS = {"left": "hand_tip_left", "right": "hand_tip_right"}
TIMED_DECISIONS = 36_000
"""The durations of the last this many real-time decisions are kept for the summary at the stop (an hour)."""


class Task(Service[Config]):
    ports = PORTS
    Config = Config

    def configure(self) -> None:
        c = self.config
        self.layout = get_layout(c.layout)
        self.cycles = {arm: ArmCycle(arm, self.layout, c.cycle, len(self.layout.robot_buffers[arm]),
                                     correction_interval_s=c.correction_interval_s) for arm in c.arms}  # fmt: skip
        self.motion = BusMotion(self.bus, self.cell, c.planner, c.robot, timeout_s=c.plan_timeout_s, layout=c.layout,
                                watch_horizon_s=c.watch_horizon_s, watch_clearance_m=c.watch_clearance_m)  # fmt: skip
        self._lock = threading.Lock()
        self._objects: proto.DetectedObjects | None = None
        self._status: dict[str, proto.ArmStatus] = {}
        self._gripper: dict[str, proto.GripperState] = {}
        self._skeletons: list[tuple[float, proto.Skeleton, float]] = []
        """The two newest skeletons: (when they arrived, the frame, when it was captured), s."""
        self._bodies = Bodies()
        self._intent: dict[str, tuple[float, str, frozenset[str]]] = {}
        self._resets = 0
        self._sent_seq: dict[str, int] = {}
        self._sent_duration: dict[str, float] = {}
        self._occupied_at: dict[str, float] = {}
        self._traj_pubs = {arm: self.bus.publisher(topics.TRAJECTORY, arm) for arm in c.arms}
        self._grip_pubs = {arm: self.bus.publisher(topics.GRIPPER_COMMAND, arm) for arm in c.arms}
        self._status_pub = self.bus.publisher(topics.TASK_STATUS)
        self.clock = StepClock()
        self.run_started = time.monotonic()
        self.detail = f"strategy {c.strategy}"
        self.occupancy = OccupancyStats()
        self._decide_s: collections.deque[float] = collections.deque(maxlen=TIMED_DECISIONS)

    def activate(self) -> None:
        self._subs = [
            self.subscribe_input("objects", callback=self._keep("_objects")),
            self.subscribe_input("arm_status", callback=self._on_status),
            self.subscribe_input("gripper_state", callback=self._on_gripper),
            self.subscribe_input("skeleton", callback=self._on_skeleton),
            self.subscribe_input("intent", callback=self._on_intent),
            self.subscribe_input("reset", callback=self._on_reset),
            self.subscribe_input("joint_state", callback=self.motion.on_joint_state),
            self.subscribe_input("clock", callback=self.clock.on_clock),
        ]

    def deactivate(self) -> None:
        m = self.motion
        if m.detours_planned or m.detours_refused:
            why = ", ".join(f"{k} {n}" for k, n in m.refusals.most_common())
            self.log.info("motions around the worker: %d planned, %d planned without it (%s; the last: %s)",
                          m.detours_planned, m.detours_refused, why or "-", m.last_refusal or "-")  # fmt: skip
        if m.watch_checks or m.watch_errors:
            replans = sum(c.watch_replans for c in self.cycles.values())
            holds = sum(c.watch_holds for c in self.cycles.values())
            retreats = sum(c.watch_retreats for c in self.cycles.values())
            self.log.info("running motions checked against the worker %d times (%d failed to answer): %d met it (the "
                          "last: %s); %d planned again around it, %d holds, %d retreats from it", m.watch_checks,
                          m.watch_errors, m.watch_blocked, m.last_block or "-", replans, holds, retreats)  # fmt: skip
        escapes = sum(c.escapes for c in self.cycles.values())
        if escapes:
            self.log.info("descents given up for an occupied area: %d", escapes)
        left = sum(c.left_to_worker for c in self.cycles.values())
        if left:
            self.log.info("approaches given up to leave the apple to the worker: %d", left)
        if self.config.strategy != "detection":
            self.log.info("the worker's time an apple, as measured: %s", ", ".join(
                f"{arm} {c.worker_apple_s():.2f} s ({c.worker_intervals} intervals)" for arm, c in self.cycles.items()))
            if self.occupancy.decisions:
                self.log.info("%s", self.occupancy.summary(self.config.occupied_hold_s))
        if self._decide_s:
            d = np.asarray(self._decide_s) * 1e3
            self.log.info("decisions took %.0f / %.0f / %.0f ms (p50 / p99 / max of the last %d)",
                          *np.percentile(d, [50, 99]), d.max(), len(d))  # fmt: skip
        for sub in self._subs:
            if sub is not None:
                sub.close()

    def _now(self) -> float:
        """The service's time, s: monotonic wall time, or simulated time in lockstep."""
        return self.clock.now_s if self.clock.active else time.monotonic()

    # --- inputs
    def _keep(self, attr: str):
        def on_msg(key: str, msg) -> None:
            with self._lock:
                setattr(self, attr, msg)

        return on_msg

    def _on_status(self, key: str, msg: proto.ArmStatus) -> None:
        with self._lock:
            self._status[msg.arm] = msg

    def _on_gripper(self, key: str, msg: proto.GripperState) -> None:
        with self._lock:
            self._gripper[msg.arm] = msg

    def _time_of(self, header: proto.Header) -> float:
        """When a message's state was current, s: its simulated time in lockstep, else its capture time
        (the arrival when it has none)."""
        if self.clock.active:
            return self.clock.time_of(header)
        return header.capture_time_ns / 1e9 if header.capture_time_ns else self._now()

    def _on_skeleton(self, key: str, msg: proto.Skeleton) -> None:
        with self._lock:
            captured = self._time_of(msg.header)
            self._skeletons = (self._skeletons + [(self._now(), msg, captured)])[-2:]
            if not self.config.plan_around_worker:
                return
            try:
                self._bodies.update(msg, captured)
            except BadSkeleton as exc:
                self.bus.stats.reject(key, exc.reason)  # the wrists may still serve the strategy

    def _on_intent(self, key: str, msg: proto.HandIntent) -> None:
        likely = likely_areas(msg.probabilities, msg.areas, self.config.intent_likely_frames)
        with self._lock:
            self._intent[msg.hand] = (self._now(), msg.squeezed, likely)

    def _on_reset(self, key: str, msg: proto.ResetEvent) -> None:
        with self._lock:
            self._resets += 1

    # --- what a decision sees
    def hands(self, now: float) -> dict[str, Hand | None]:
        """The worker's wrists with their velocity (from the two newest skeletons), hand tips and intents."""
        out: dict[str, Hand | None] = {"left": None, "right": None}
        if not self._skeletons or now - self._skeletons[-1][0] > self.config.skeleton_max_age_s:
            return out
        _, newest, t_newest = self._skeletons[-1]
        _, older, t_older = self._skeletons[0] if len(self._skeletons) == 2 else (None, None, t_newest)
        for hand, joint in WRISTS.items():
            p = _joint(newest, joint)
            if p is None:
                continue
            v = np.zeros(3)
            q = _joint(older, joint) if older is not None else None
            dt = t_newest - t_older
            if q is not None and dt > 0:
                v = (p - q) / dt
            t, label, likely = self._intent.get(hand, (0.0, UNKNOWN, frozenset()))
            fresh = now - t <= self.config.intent_max_age_s
            out[hand] = Hand(p, v, label if fresh else UNKNOWN, likely if fresh else frozenset(),
                             tip_m=_joint(newest, TIPS[hand]))  # fmt: skip
        return out

    def apples(self) -> list[Apple]:
        """Detected apples resting on the bench in a collaborative area (not held, not in a buffer)."""
        if self._objects is None:
            return []
        rest_z = self.layout.table_height_m
        out = []
        for o in self._objects.objects:
            if o.class_name != "apple":
                continue
            c = np.asarray(o.centroid_m, float)
            radius = (o.size_m[0] / 2) if o.size_m else 0.035
            if abs(c[2] - (rest_z + radius)) > self.config.object_height_tolerance_m:
                continue
            area = self.layout.task_area_of(c)
            if self.layout.intent_name(area) in ("A", "B", "C") and self.layout.area(area).contains_xy(c[0], c[1]):
                out.append(Apple(o.object_id, c))
        return out

    def _view(self, arm: str) -> ArmView:
        st = self._status.get(arm)
        g = self._gripper.get(arm)
        sent = self._sent_seq.get(arm)
        ours = st is not None and sent is not None and st.trajectory_seq == sent and st.trajectory_source == self.name
        # Progress along the trajectory sent: the arm's timing may begin with a connection to its start.
        progress = max(0.0, st.progress_s - max(0.0, st.duration_s - self._sent_duration[arm])) if ours else None
        gripper = self.motion.gripper_position(arm)  # one forward kinematics for both
        return ArmView(execution=st.state if ours else None, gripper_width_m=None if g is None else g.width_m,
                       holding=False if g is None else g.holding, arm_area=area_below(gripper, self.layout),
                       gripper_m=gripper, progress_s=progress)  # fmt: skip

    # --- the loop
    def decide(self) -> None:
        now = self._now()
        with self._lock:
            resets, self._resets = self._resets, 0
            hands = self.hands(now)
            apples = self.apples()
            views = {arm: self._view(arm) for arm in self.cycles}
        if resets:
            for cycle in self.cycles.values():
                cycle.reset()
        seen = occupied_areas(self.layout, hands, self.config.strategy, distance_m=self.config.presence_distance_m,
                              speed_m_s=self.config.presence_speed_m_s, margin_m=self.config.occupied_margin_m)  # fmt: skip
        for area in seen:
            self._occupied_at[area] = now
        occupied = {a for a, t in self._occupied_at.items() if now - t <= self.config.occupied_hold_s}
        if self.config.strategy == "intent":  # while the prediction lasts, no hold
            occupied |= likely_task_areas(self.layout, hands, distance_m=self.config.presence_distance_m,
                                          speed_m_s=self.config.presence_speed_m_s)  # fmt: skip
        avoid = [] if self.config.strategy == "detection" else [p for h in hands.values() if h is not None for p in h.points(2)]
        self.occupancy.count(self.layout, seen, occupied, apples, self.cycles)
        self._plan_around_worker(now, hands)
        for arm, cycle in self.cycles.items():
            taken = {c.target.object_id for a, c in self.cycles.items() if a != arm and c.target is not None}
            before = (cycle.phase, cycle.flag, cycle.reason)
            actions = cycle.tick(now, views[arm], apples, occupied, taken, self.motion, avoid_m=avoid)
            if (cycle.phase, cycle.flag, cycle.reason) != before:
                target = "" if cycle.target is None else f", target {cycle.target.object_id} in {self.layout.task_area_of(cycle.target.centre_m)}"
                self.log.info("%s: phase %d, %s%s%s", arm, cycle.phase, cycle.flag, target, f" ({cycle.reason})" if cycle.reason else "")
            for action in actions:
                if action.trajectory is not None:
                    self._traj_pubs[arm].publish(action.trajectory)
                    self._sent_seq[arm] = action.trajectory.header.seq
                    self._sent_duration[arm] = action.trajectory.duration_s
                if action.gripper is not None:
                    self._grip_pubs[arm].publish(proto.GripperCommand(header=proto.Header(), arm=arm,
                                                                      width_m=action.gripper[0], force_n=action.gripper[1]))  # fmt: skip
        self._status_pub.publish(proto.TaskStatus(
            header=proto.Header(), strategy=self.config.strategy, arms=[c.status() for c in self.cycles.values()],
            objects_remaining=len(apples), run_time_s=now - self.run_started,
        ))  # fmt: skip

    def _plan_around_worker(self, now: float, hands: dict[str, Hand | None]) -> None:
        """The worker's shapes for this decision's motions (none: detection, or no fresh skeleton), made
        only if a motion is asked for, from the bodies as they are now."""
        c = self.config
        bodies = []
        if c.plan_around_worker and c.strategy != "detection":
            with self._lock:
                fresh = bool(self._skeletons) and now - self._skeletons[-1][0] <= c.skeleton_max_age_s
                bodies = self._bodies.shapes() if fresh else []

        made: dict[float, list[proto.Shape]] = {}

        def limbs_ahead(horizon_s: float) -> list[proto.Shape]:  # made once a decision for each horizon
            if horizon_s not in made:
                made[horizon_s] = [s for body in bodies for s in body_obstacles(body, horizon_s)]
            return made[horizon_s]

        def shapes() -> list[proto.Shape]:
            out = list(limbs_ahead(limbs_horizon_s(c.strategy, c.worker_horizon_s)))
            if c.strategy == "intent" and bodies:
                areas = predicted_areas(self.layout, hands, distance_m=c.presence_distance_m,
                                        speed_m_s=c.presence_speed_m_s)  # fmt: skip
                out += area_obstacles(self.layout, areas, height_m=c.predicted_height_m, clearance_m=c.worker_clearance_m)
            return out

        def limbs() -> list[proto.Shape]:
            return limbs_ahead(limbs_horizon_s(c.strategy, c.watch_worker_horizon_s))

        self.motion.around(shapes, c.worker_clearance_m, c.worker_time_budget_s, watch=limbs if c.watch_horizon_s > 0 else ())

    def run(self) -> None:
        period = 1.0 / self.config.decision_hz
        while not self.stop.wait(period):
            if self.clock.active:
                self._run_lockstep(period)
                return
            started = time.monotonic()
            self.decide()
            self._decide_s.append(time.monotonic() - started)

    def _run_lockstep(self, period: float) -> None:
        self.log.info("lockstep clock: decisions on simulated time")
        self.run_started = self.clock.now_s
        last = None
        while not self.stop.is_set():
            step = self.clock.next(timeout_s=0.1)
            if step is None:
                continue
            if last is not None and step.now_s < last:
                last = None  # the twin started again
            if not step.repeat and (last is None or step.now_s - last >= period - 1e-9):
                self.decide()
                last = step.now_s
            self.answer_step(step.step)


def _joint(skeleton: proto.Skeleton, name: str) -> np.ndarray | None:
    for j in skeleton.joints:
        if j.name == name:
            p = np.asarray(j.xyz_m, float)
            return p if np.all(np.isfinite(p)) else None
    return None


def main(argv: list[str] | None = None) -> int:
    return run_service(Task, argv)


if __name__ == "__main__":
    raise SystemExit(main())
