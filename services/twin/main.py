"""The twin service: runs the simulated cell and puts on the bus what its sensors and robot would.

Consumes joint and gripper commands per arm; produces the clock, camera images and info, the
body-tracking skeleton and hand keypoints, joint and gripper states, collision and reset events.
"""

from __future__ import annotations

import collections
import threading
import time

import proto
from common.service import Service, run_service
from proto import topics
from services.twin.config import PORTS, Config
from services.twin.core import TwinCore
from twin.hardware import CommandError

MAX_LAG_S = 0.05
"""In real time, the simulation may fall this far behind the wall clock and catch up; further behind (the
machine is busy), it slips instead: simulated time goes on from now, so that what the twin publishes is
never stamped older than this, and consumers' deadlines (safety's 0.1-0.2 s) judge the bus, not the
machine's load. Slips are counted and reported in the health message."""
BEHIND_WARNING_S = 0.5
"""Once this much time has slipped in all, the twin warns (once) that it runs slower than real time."""
RETICK_S = 0.5
DETAIL_PERIOD_S = 1.0
"""The health detail's count of dropped camera frames is brought up to date at most this often (each
new detail is a new line in a recording's state log)."""


class Twin(Service[Config]):
    ports = PORTS
    Config = Config

    def configure(self) -> None:
        if self.config.mode not in ("realtime", "lockstep"):
            raise ValueError(f"mode {self.config.mode!r} must be realtime or lockstep")
        self.core = TwinCore(self.config, cell_id=self.cell)
        if self.config.render and not self.core.rendering:
            self.log.warning("no renderer: %s. Running physics and body tracking only, no camera images.",
                             self.core.render_problem)  # fmt: skip
            self.detail = "physics only (no renderer)"
        else:
            self.detail = f"{self.config.scene} with {self.config.robot}"
        self.log.info("scene %s, robot %s, participant %d, rendering %s",
                      self.config.scene, self.config.robot, self.config.participant_seed, self.core.rendering)  # fmt: skip
        self._base_detail = self.detail
        self.slipped_s, self.slips = 0.0, 0
        self._publishers: dict[tuple[str, str | None], object] = {}
        self._commands: collections.deque[proto.Message] = collections.deque(maxlen=1024)
        self._answered: dict[str, int] = {}
        self._answers = threading.Condition()
        self._alive: set[str] = set()

    def _on_step_done(self, key: str, msg: proto.StepDone) -> None:
        with self._answers:
            self._answered[msg.header.source] = max(msg.step, self._answered.get(msg.header.source, -1))
            self._answers.notify_all()

    def _queue(self, key: str, msg: proto.Message) -> None:
        self._commands.append(msg)

    def activate(self) -> None:
        self._subs = [self.subscribe_input(name, callback=self._queue) for name in ("joint_command", "gripper_command")]
        self._subs.append(self.subscribe_input("step_done", callback=self._on_step_done))
        if self.config.mode == "lockstep" and self.config.lockstep_services and self.input_key("step_done") is None:
            raise ValueError("lockstep mode waits for step_done answers: wire the twin's step_done input")
        if self.core.worker_waiting:
            self.log.info("the worker waits for %s", ", ".join(self.config.worker_waits_for))
            self.detail = f"{self._base_detail}; the worker waits for {', '.join(self.config.worker_waits_for)}"
            self.bus.watch_alive(topics.alive_pattern(self.cell), self._on_alive)

    def _on_alive(self, key: str, up: bool) -> None:
        parsed = topics.parse_alive_key(key)
        if parsed is None or parsed[0] != self.cell:
            return
        (self._alive.add if up else self._alive.discard)(parsed[1])
        if self.core.worker_waiting and set(self.config.worker_waits_for) <= self._alive:
            self.log.info("%s alive: the worker starts", ", ".join(self.config.worker_waits_for))
            self.detail = self._base_detail
            self.core.start_worker()

    def deactivate(self) -> None:
        for sub in self._subs:
            if sub is not None:
                sub.close()

    def shutdown(self) -> None:
        self.core.close()

    def _publish(self, out) -> None:
        k = (out.stream.name, out.instance)
        pub = self._publishers.get(k)
        if pub is None:
            pub = self._publishers[k] = self.bus.publisher(out.stream, out.instance)
        pub.publish(out.msg)

    def _apply_commands(self) -> None:
        while self._commands:
            msg = self._commands.popleft()
            try:
                self.core.command(msg)
            except (CommandError, ValueError) as exc:
                self.bus.stats.reject(f"{msg.arm} command", str(exc))

    def run(self) -> None:
        if self.config.mode == "lockstep":
            self._run_lockstep()
        else:
            self._run_realtime()

    def _wait_for_answers(self, step: int, tick) -> bool:
        """Block until every lockstep service has answered ``step``; False if the service must stop.

        ``tick`` publishes the step's clock again; a service that joins late, or missed the tick, sees it
        within ``RETICK_S``.
        """
        waiting_since = last_tick = time.monotonic()
        with self._answers:
            while not self.stop.is_set():
                missing = [s for s in self.config.lockstep_services if self._answered.get(s, -1) < step]
                if not missing:
                    return True
                now = time.monotonic()
                if now - last_tick > RETICK_S:
                    tick()
                    last_tick = now
                if now - waiting_since > self.config.lockstep_warn_s:
                    self.log.warning("lockstep step %d waits for %s", step, ", ".join(missing))
                    self.detail = f"lockstep step {step} waits for {', '.join(missing)}"
                    waiting_since = now
                self._answers.wait(0.05)
        return False

    def _run_lockstep(self) -> None:
        core = self.core
        steps_per_tick = max(1, round(self.config.lockstep_period_s * self.config.physics_hz))
        clock = self.bus.publisher(topics.CLOCK)
        tick = 0
        t0 = time.monotonic()
        def publish_tick() -> None:
            clock.publish(proto.Clock(
                header=proto.Header(sim_step=core.step_count), sim_time_ns=core.sim_time_ns, step=tick,
                mode="lockstep", real_time_factor=core.sim_time_ns / 1e9 / max(time.monotonic() - t0, 1e-9),
            ))  # fmt: skip

        while not self.stop.is_set():
            publish_tick()
            if not self._wait_for_answers(tick, publish_tick):
                return
            self._apply_commands()
            for _ in range(steps_per_tick):
                for out in core.step():
                    self._publish(out)
            tick += 1

    def _run_realtime(self) -> None:
        core = self.core
        t0 = time.monotonic()
        sim0 = core.sim_time_ns
        core.wall_epoch_ns = time.time_ns() - sim0
        core.pace_frames = True
        warned = False
        dropped, said_at = 0, 0.0
        wall0 = time.monotonic()
        while not self.stop.is_set():
            self._apply_commands()
            for out in core.step():
                self._publish(out)
            if core.frames_dropped != dropped and time.monotonic() - said_at >= DETAIL_PERIOD_S:
                dropped, said_at = core.frames_dropped, time.monotonic()
                self._say_how_real_time_goes()
            ahead_s = (core.sim_time_ns - sim0) / 1e9 - (time.monotonic() - t0)
            if ahead_s > 0.002:
                self.stop.wait(ahead_s)
            elif ahead_s < -MAX_LAG_S:
                self.slipped_s += -ahead_s
                self.slips += 1
                self._say_how_real_time_goes()
                if not warned and self.slipped_s > BEHIND_WARNING_S:
                    self.log.warning("the simulation runs slower than real time: %.1f s slipped so far", self.slipped_s)
                    warned = True
                t0 = time.monotonic() - (core.sim_time_ns - sim0) / 1e9  # go on from now: no catching up
                core.wall_epoch_ns = time.time_ns() - core.sim_time_ns
        sim_s, wall_s = (core.sim_time_ns - sim0) / 1e9, time.monotonic() - wall0
        self.log.info("simulated %.1f s in %.1f s (real-time factor %.2f, %.1f s slipped); camera: %d frames, "
                      "%d dropped", sim_s, wall_s, sim_s / max(wall_s, 1e-9), self.slipped_s, core.frames_rendered,
                      core.frames_dropped)  # fmt: skip

    def _say_how_real_time_goes(self) -> None:
        """The health detail: how far the simulation has slipped behind the wall clock, and how many
        camera frames the renderer could not keep up with."""
        parts = [self._base_detail]
        if self.slips:
            parts.append(f"{self.slipped_s:.1f} s behind real time in {self.slips} slips")
        if self.core.frames_dropped:
            parts.append(f"{self.core.frames_dropped} camera frames dropped (renderer busy)")
        self.detail = "; ".join(parts)


def main(argv: list[str] | None = None) -> int:
    return run_service(Twin, argv)


if __name__ == "__main__":
    raise SystemExit(main())
