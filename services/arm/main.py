"""The arm service: runs each arm's trajectory through its driver, never without a fresh safety permit.

Consumes trajectories and gripper set points per arm, the safety state (the permits), emergency-stop
events and, for the ``sim`` driver, the twin's joint and gripper states; produces joint and gripper
commands (through the driver) and an ``arm_status`` per arm.

A permit is the arm's entry in the newest ``SafetyState``, valid until its capture time plus
``valid_for_s``; its ``speed_scale`` scales the trajectory's speed along its path (``core.Executor``).
No valid permit, or the emergency stop, and the arm holds where it is within one control period. A
contact of the worker with an arm (a ``collision`` event) holds it for ``collision_stop_s``, as a
robot's collision detection makes a protective stop, and then it continues.

Time base: the wall clock, until a lockstep clock arrives; then each step of the twin is one control
period (the step's length of simulated time), handled once and answered with ``step_done`` after its set
points are sent, and a permit expires ``valid_for_s`` of simulated time after its ``sim_step``. A lockstep
safety service judges each step (its verdict carries the step's ``sim_step``): the arm waits for that
verdict before it sets the step's points, up to ``VERDICT_WAIT_S``, so that they follow the step's own
verdict whichever service handles the tick first. Verdicts without a ``sim_step`` (a source off the
clock) are not waited for.
"""

from __future__ import annotations

import threading
import time

import numpy as np

import proto
from common.service import Service, run_service
from common.stepclock import Step, StepClock
from proto import topics
from services.arm.config import PORTS, Config
from services.arm.core import Executor, TrajectoryError
from services.arm.drivers import ArmAction, ArmDriver, DriverError, JointLimits, make_driver

VERDICT_WAIT_S = 1.0
"""In lockstep, how long (wall clock) a step waits for the safety verdict judged at it before it goes on
with the permits it has (which expire as usual), s."""


def _limits(robot: str, arm: str) -> tuple[list[str], JointLimits]:
    from twin.robots import robot_spec

    spec = robot_spec(robot).arms[arm]
    return list(spec.joint_names), JointLimits(
        lower_rad=np.asarray(spec.lower_rad, float),
        upper_rad=np.asarray(spec.upper_rad, float),
        max_velocity_rad_s=np.asarray(spec.max_velocity_rad_s, float),
        gripper_width_m=(spec.gripper_min_width_m, spec.gripper_max_width_m),
        gripper_max_force_n=spec.gripper_max_force_n,
    )


class Arm(Service[Config]):
    ports = PORTS
    Config = Config

    def configure(self) -> None:
        cfg = self.config
        self._lock = threading.Lock()
        self._verdict = threading.Condition(self._lock)
        self._verdict_step: int | None = None  # the newest safety verdict's sim_step (None: none, or unstamped)
        self._late_verdicts = 0
        self.drivers: dict[str, ArmDriver] = {}
        self.executors: dict[str, Executor] = {}
        self._gripper: dict[str, tuple[float, float]] = {}
        self._permits: dict[str, tuple[float, int]] = {}  # arm -> (speed scale, valid until, Unix ns)
        self._estop = False
        self._protective_until: dict[str, int] = {}  # arm -> end of its protective stop (ns, the time base)
        self.protective_stops = 0
        self._status_pubs = {}
        self.clock = StepClock()
        for arm in cfg.arms:
            names, limits = _limits(cfg.robot, arm)
            kwargs = {}
            if cfg.driver == "sim":
                key = self.input_key("joint_state")
                if key is None:
                    raise ValueError("the sim driver reads the twin's joint states: wire the joint_state input")
                kwargs = {"bus": self.bus, "joint_state_key": key, "gripper_state_key": self.input_key("gripper_state")}
            self.drivers[arm] = make_driver(cfg.driver, module=cfg.driver_module, arm=arm, joint_names=names,
                                            limits=limits, **kwargs)  # fmt: skip
            self.executors[arm] = Executor(names, max_decel_per_s=cfg.max_decel_per_s, max_accel_per_s=cfg.max_accel_per_s)
            self._status_pubs[arm] = self.bus.publisher(topics.ARM_STATUS, arm)
        self.detail = f"{cfg.driver} driver, {', '.join(cfg.arms)}"

    def activate(self) -> None:
        for driver in self.drivers.values():
            driver.connect()
        self._subs = [
            self.subscribe_input("safety", callback=self._on_safety),
            self.subscribe_input("trajectory", callback=self._on_trajectory),
            self.subscribe_input("gripper", callback=self._on_gripper),
            self.subscribe_input("estop", callback=self._on_estop),
            self.subscribe_input("clock", callback=self.clock.on_clock),
            self.subscribe_input("collision", callback=self._on_collision),
        ]

    def deactivate(self) -> None:
        for sub in self._subs:
            if sub is not None:
                sub.close()
        for driver in self.drivers.values():
            try:
                driver.disconnect()
            except DriverError as exc:
                self.log.warning("%s", exc)

    # --- inputs
    def _now_ns(self) -> int:
        return int(round(self.clock.now_s * 1e9)) if self.clock.active else time.time_ns()

    def _on_safety(self, key: str, msg: proto.SafetyState) -> None:
        issued_ns = int(round(self.clock.time_of(msg.header) * 1e9)) if self.clock.active else msg.header.capture_time_ns
        until = issued_ns + int(msg.valid_for_s * 1e9)
        with self._lock:
            for entry in msg.arms:
                if entry.arm in self.executors:
                    scale = 0.0 if entry.flag == proto.Flag.STOP else float(np.clip(entry.speed_scale, 0.0, 1.0))
                    self._permits[entry.arm] = (scale, until)
            self._verdict_step = msg.header.sim_step
            self._verdict.notify_all()

    def _on_trajectory(self, key: str, msg: proto.Trajectory) -> None:
        ex = self.executors.get(msg.arm)
        if ex is None:
            self.bus.stats.reject(key, f"trajectory for arm {msg.arm!r}, which this service does not drive")
            return
        obs = self.drivers[msg.arm].observation()
        with self._lock:
            try:
                ex.load(msg, None if obs is None else obs.position_rad, start_tolerance_rad=self.config.start_tolerance_rad)
            except TrajectoryError as exc:
                ex.trajectory = msg
                ex.cancel(f"refused: {exc}")
                self.bus.stats.reject(key, f"trajectory refused: {exc}")
        self._publish_status(msg.arm)

    def _on_gripper(self, key: str, msg: proto.GripperCommand) -> None:
        if msg.arm in self.executors:
            with self._lock:
                self._gripper[msg.arm] = (msg.width_m, msg.force_n)

    def _on_estop(self, key: str, msg: proto.EStopEvent) -> None:
        with self._lock:
            self._estop = bool(msg.engaged)
        self.log.warning("emergency stop %s (%s)", "engaged" if msg.engaged else "released", msg.reason or msg.header.source)

    def _on_collision(self, key: str, msg: proto.CollisionEvent) -> None:
        if self.config.collision_stop_s <= 0:
            return
        arms = [msg.arm] if msg.arm in self.executors else list(self.executors) if not msg.arm else []
        until = self._now_ns() + int(self.config.collision_stop_s * 1e9)
        with self._lock:
            for arm in arms:
                if self._protective_until.get(arm, 0) < self._now_ns():
                    self.protective_stops += 1
                    self.log.warning("%s arm: protective stop for %.1f s (the worker's %s touched %s)", arm,
                                     self.config.collision_stop_s, msg.human_link, msg.robot_link)  # fmt: skip
                self._protective_until[arm] = until

    # --- the control loop
    def permit(self, arm: str, now_ns: int) -> float | None:
        got = self._permits.get(arm)
        if got is None or now_ns > got[1] or now_ns < self._protective_until.get(arm, 0):
            return None
        return got[0]

    def _publish_status(self, arm: str) -> None:
        ex = self.executors[arm]
        st = ex.status()
        traj = ex.trajectory
        now = self._now_ns()
        self._status_pubs[arm].publish(proto.ArmStatus(
            header=proto.Header(), arm=arm, state=st.state, progress_s=st.progress_s, duration_s=st.duration_s,
            speed_scale=st.scale, permit=self.permit(arm, now) is not None, estop=self._estop, reason=st.reason,
            trajectory_seq=traj.header.seq if traj else 0, trajectory_source=traj.header.source if traj else "",
        ))  # fmt: skip

    def control_step(self, dt_s: float) -> None:
        now = self._now_ns()
        for arm, ex in self.executors.items():
            driver = self.drivers[arm]
            obs = driver.observation()
            with self._lock:
                before = ex.state
                point = ex.step(dt_s, self.permit(arm, now), estop=self._estop,
                                measured_rad=None if obs is None else obs.position_rad)  # fmt: skip
                if now < self._protective_until.get(arm, 0) and not self._estop:
                    ex.reason = "protective stop after a contact with the worker"
                grip = self._gripper.get(arm)
            if point is not None:
                try:
                    driver.send_action(ArmAction(point.position_rad, point.velocity_rad_s,
                                                 None if grip is None else grip[0], None if grip is None else grip[1]))  # fmt: skip
                except DriverError as exc:
                    self.bus.stats.reject(f"{arm} driver", str(exc))
            if ex.state != before:
                self._publish_status(arm)

    def run(self) -> None:
        period = 1.0 / self.config.control_hz
        status_every = max(1, round(self.config.control_hz / self.config.status_hz))
        next_t = time.monotonic()
        k = 0
        while not self.stop.is_set():
            if self.clock.active:
                self._run_lockstep()
                return
            self.control_step(period)
            k += 1
            if k % status_every == 0:
                for arm in self.executors:
                    self._publish_status(arm)
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                self.stop.wait(delay)
            else:
                next_t = time.monotonic()  # late: do not try to catch up with a burst

    def _run_lockstep(self) -> None:
        self.log.info("lockstep clock: one control period a step, permits in simulated time")
        while not self.stop.is_set():
            step = self.clock.next(timeout_s=0.1)
            if step is None:
                continue
            if not step.repeat:
                self._await_verdict(step)
                self.control_step(step.dt_s)
                for arm in self.executors:
                    self._publish_status(arm)
            self.answer_step(step.step)

    def _await_verdict(self, step: Step) -> None:
        """Wait until the safety verdict judged at ``step`` has come (see the module's doc)."""
        if step.sim_step is None:
            return
        with self._verdict:
            came = self._verdict.wait_for(lambda: self._verdict_step is None or self._verdict_step >= step.sim_step
                                          or self.stop.is_set(), VERDICT_WAIT_S)  # fmt: skip
        if not came:
            self._late_verdicts += 1
            if self._late_verdicts == 1 or self._late_verdicts % 100 == 0:
                self.log.warning("lockstep step %d: no safety verdict for it after %.1f s (%d steps so far); going "
                                 "on with the permits the arm has", step.step, VERDICT_WAIT_S, self._late_verdicts)  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    return run_service(Arm, argv)


if __name__ == "__main__":
    raise SystemExit(main())
