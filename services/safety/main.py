"""The safety service: judges each arm against the worker and publishes the permit to move.

Consumes the body-tracking skeleton, each arm's joint state, optionally the hand intents (their
freshness) and a lockstep clock, and the liveliness tokens of the services it depends on; produces
``SafetyState`` (one ``ArmSafety`` per arm: distance, virtual force, level, protective distance, flag,
speed scale) at every skeleton frame and at least ``rate_hz`` times a second (in lockstep: once a step).
The logic and its fail-safe policies are those of ``services.safety.core``.

Time base: in realtime, a message's time is the earlier of its capture stamp and its arrival (a stamp
from a clock ahead of this one cannot make old data look fresh), and deadlines run on this machine's
wall clock. Once a lockstep clock arrives, times are simulated: a message's ``sim_step`` times the
clock's step length, deadlines against the newest tick; each tick is answered with ``step_done`` after
the verdict it leads to is published. In lockstep that verdict, stamped with the tick's ``sim_step``, is
the only one a step: a skeleton frame between ticks is taken in but not judged on its own, since the arms
act at the tick, on the tick's verdict (``services.arm`` waits for it).
"""

from __future__ import annotations

import threading
import time

from common import geometry
from common.layout import layout as layout_by_name
from common.service import Service, run_service
from proto import Clock, HandIntent, Header, JointState, SafetyState, Skeleton, topics
from services.safety.config import PORTS, Config
from services.safety.core import BadJointState, BadSkeleton, SafetyCore
from services.safety.robot import RobotGeometry

FOLLOWED_INPUTS = ("skeleton", "joint_state", "intent")


def wired_services(wiring: dict[str, str]) -> list[str]:
    """The services that the wired inputs name (``twin`` of ``twin/skeleton``; none for ``*/...``)."""
    out = []
    for port in FOLLOWED_INPUTS:
        source = wiring.get(port)
        if source and source != "*":
            name = source.split("/", 1)[0]
            if name != "*" and name not in out:
                out.append(name)
    return out


class Safety(Service[Config]):
    ports = PORTS
    Config = Config

    def configure(self) -> None:
        from twin.robots import robot_spec

        cfg = self.config
        self.robot = RobotGeometry.from_spec(robot_spec(cfg.robot), layout_by_name(cfg.layout))
        geometry.warm_up()  # compiled, or loaded from numba's cache, before the first verdict, not in it
        required = cfg.required_services
        self.required = list(required) if required is not None else wired_services(self.wiring)
        self.core = self._new_core()
        self.publisher = self.bus.publisher(topics.SAFETY)
        # Inputs arrive on Zenoh's threads and the rate timer runs on the main one: one lock serialises
        # every change and every verdict.
        self._lock = threading.Lock()
        self._last_publish = 0.0
        self._alive: set[str] = set()
        self._lockstep = False
        self._step_ns: float | None = None
        self._sim_now_s = 0.0
        self._sim_step: int | None = None
        self.detail = "waiting for skeletons and joint states"
        self.log.info("robot %s in %s, arms %s; requires %s", cfg.robot, cfg.layout, cfg.arms,
                      ", ".join(self.required) or "no service")  # fmt: skip

    def _new_core(self) -> SafetyCore:
        return SafetyCore(self.config, self.robot, required_services=self.required,
                          intent_wired=self.input_key("intent") is not None)  # fmt: skip

    def activate(self) -> None:
        self.subs = [
            self.subscribe_input("skeleton", callback=self._on_skeleton),
            self.subscribe_input("joint_state", callback=self._on_joint_state),
            self.subscribe_input("intent", callback=self._on_intent),
            self.subscribe_input("clock", callback=self._on_clock),
        ]
        if self.subs[0] is None or self.subs[1] is None:
            raise ValueError("the skeleton and joint_state inputs must be wired")
        if self.required:
            self.bus.watch_alive(topics.alive_pattern(self.cell), self._on_alive)

    def deactivate(self) -> None:
        for sub in self.subs:
            if sub is not None:
                sub.close()

    # --- time
    def _time_of(self, header: Header) -> float:
        """A message's time on the service's time base, s."""
        if self._lockstep:
            if header.sim_step is not None and self._step_ns is not None:
                return header.sim_step * self._step_ns / 1e9
            return self._sim_now_s
        arrival = time.time_ns()
        capture = header.capture_time_ns or arrival
        return min(capture, arrival) / 1e9

    def _now(self) -> float:
        return self._sim_now_s if self._lockstep else time.time()

    # --- inputs
    def _on_skeleton(self, key: str, msg: Skeleton) -> None:
        with self._lock:
            try:
                self.core.on_skeleton(msg, self._time_of(msg.header))
            except BadSkeleton as exc:
                self.bus.stats.reject(key, exc.reason)  # counted in the health message, logged once a second
                return
            if not self._lockstep:  # in lockstep the step's tick judges it, with the step's arm states
                self._publish()

    def _on_joint_state(self, key: str, msg: JointState) -> None:
        with self._lock:
            try:
                self.core.on_joint_state(msg, self._time_of(msg.header))
            except BadJointState as exc:
                self.bus.stats.reject(key, exc.reason)

    def _on_intent(self, key: str, msg: HandIntent) -> None:
        with self._lock:
            self.core.on_intent(msg, self._time_of(msg.header))

    def _on_alive(self, key: str, up: bool) -> None:
        parsed = topics.parse_alive_key(key)
        if parsed is None or parsed[0] != self.cell:
            return
        with self._lock:
            (self._alive.add if up else self._alive.discard)(parsed[1])
            self.core.set_alive(parsed[1], up)
            if not up and parsed[1] in self.required:
                self._publish()  # the loss of a required service stops the arms now, not at the next tick

    def _on_clock(self, key: str, tick: Clock) -> None:
        if tick.mode != "lockstep":
            return
        with self._lock:
            if not self._lockstep:
                self.log.info("lockstep clock: deadlines now run in simulated time")
                self._lockstep = True
                self.core = self._new_core()
                for service in self._alive:
                    self.core.set_alive(service, True)
            if tick.header.sim_step:
                self._step_ns = tick.sim_time_ns / tick.header.sim_step
            self._sim_now_s = tick.sim_time_ns / 1e9
            self._sim_step = tick.header.sim_step
            self._publish()
        self.answer_step(tick.step)

    # --- output
    def _publish(self) -> None:
        """Judge every arm now and publish the verdict (the caller holds the lock)."""
        verdicts = self.core.evaluate(self._now())
        self.publisher.publish(SafetyState(header=Header(sim_step=self._sim_step), arms=verdicts,
                                           valid_for_s=self.config.valid_for_s))  # fmt: skip
        self._last_publish = time.monotonic()
        self.detail = self.core.summary(verdicts)

    def run(self) -> None:
        period = 1.0 / self.config.rate_hz
        while not self.stop.is_set():
            with self._lock:
                wait = self._last_publish + period - time.monotonic()
                if wait <= 0:
                    # In lockstep simulated time stands still between ticks, and each tick brings its
                    # verdict: one more now would judge the same moment again.
                    if not self._lockstep:
                        self._publish()
                    wait = period
            self.stop.wait(wait)


def main(argv: list[str] | None = None) -> int:
    return run_service(Safety, argv)


if __name__ == "__main__":
    raise SystemExit(main())
