"""The supervisor: starts a deploy file's services as processes, watches them, restarts, stops in order.

Consumes a validated Deployment; produces a run folder with each service's log, ``supervisor.log``,
the deploy file and ``run.json`` (what ran, restarts, exit codes). Liveliness tokens tell it which
services are up; a crashed process is restarted within its policy's delay (at most 1.5 s), a hung one
(no health message for ``hang_timeout_s``) is killed and restarted.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from common.bus import Bus, BusOptions
from common.deploy import LOCAL, Deployment, ServiceSpec, reachable
from common.service import RECORDING_ID_ENV, RUN_DIR_ENV, STACKS_SIGNAL, SUPERVISOR_PID_ENV
from common.signals import StopSignal
from proto import Clock, Health, topics

log = logging.getLogger("hrcell.supervisor")

POLL_S = 0.05
START_LIMIT_S = 120.0
"""``run``'s duration counts from when every service is alive, or from this long after the start at the latest."""
STACKS_WAIT_S = 0.5
"""A service about to be killed is first sent ``STACKS_SIGNAL`` (its threads' stacks into its log)
and given this long to write them, s."""
SLOW_CLOCK_LIMIT = 4.0
"""A duration counted on a simulated clock ends after at most this many times as long on the wall clock
(a twin slower than that, or one whose clock stopped, is not waited for)."""


class CellTime:
    """The cell's time as ``run`` counts a duration: the simulated clock when the cell has one (the
    twin's ``clock`` stream: on a machine too busy for real time it runs slower than the wall clock,
    and the cell does in simulated time what it would do in real time), the wall clock otherwise."""

    def __init__(self) -> None:
        self._sim_ns: int | None = None
        self._since: tuple[float, int | None] | None = None  # wall (s), simulated (ns) at the start

    def on_clock(self, key: str, msg: Clock) -> None:
        self._sim_ns = msg.sim_time_ns

    def start(self, wall_s: float) -> None:
        self._since = (wall_s, self._sim_ns)

    @property
    def simulated(self) -> bool:
        return self._sim_ns is not None

    def elapsed_s(self, wall_s: float) -> float:
        """Time since ``start``: simulated if a clock has come (counted from its first tick after the
        start when none had come before), else the wall clock's."""
        wall0, sim0 = self._since
        if self._sim_ns is None:
            return wall_s - wall0
        if sim0 is None:
            self._since = (wall0, sim0 := self._sim_ns)
        return (self._sim_ns - sim0) / 1e9

    def ran_for(self, duration_s: float, wall_s: float, now: float, log: logging.Logger | logging.LoggerAdapter) -> bool:
        """Whether the cell has run ``duration_s`` on its clock (``wall_s`` on the wall clock), said in
        ``log`` when it has; on a simulated clock, also once ``SLOW_CLOCK_LIMIT`` times that has passed."""
        elapsed_s = self.elapsed_s(now)
        if elapsed_s >= duration_s:
            if self.simulated:
                log.info("ran for %.1f s of simulated time in %.1f s (real-time factor %.2f): stopping",
                         elapsed_s, wall_s, elapsed_s / max(wall_s, 1e-9))  # fmt: skip
            else:
                log.info("ran for %.1f s: stopping", wall_s)
            return True
        if self.simulated and wall_s >= SLOW_CLOCK_LIMIT * duration_s:
            log.warning("the cell's clock ran %.1f s of the %.1f s asked for in %.1f s: stopping",
                        elapsed_s, duration_s, wall_s)  # fmt: skip
            return True
        return False


RUN_ATTRIBUTE = "hrcell_run"
"""The log record attribute that names the supervisor's run a record belongs to."""


class _OwnRecords(logging.Filter):
    """Lets a run's ``supervisor.log`` take the records of its own supervisor, and those of no supervisor
    (the rest of the process's ``hrcell`` loggers), but not another supervisor's."""

    def __init__(self, run: str):
        super().__init__()
        self.run = run

    def filter(self, record: logging.LogRecord) -> bool:
        return getattr(record, RUN_ATTRIBUTE, self.run) == self.run


@dataclass
class _Proc:
    spec: ServiceSpec
    log_path: Path
    popen: subprocess.Popen | None = None
    started_at: float = 0.0
    restarts: int = 0
    restart_at: float | None = None
    gave_up: bool = False
    alive: bool = False
    seen_alive: bool = False  # its token appeared since its start (a hung process may lose it)
    last_health: float = 0.0
    exit_codes: list[int] = field(default_factory=list)
    stopping: bool = False


class Supervisor:
    """Runs the services of ``deployment`` that belong to ``machine``."""

    def __init__(
        self,
        deployment: Deployment,
        *,
        machine: str = LOCAL,
        run_dir: str | Path | None = None,
        bus_options: BusOptions | None = None,
        service_bus_args: list[str] = (),
        hang_timeout_s: float = 10.0,
        stop_timeout_s: float = 5.0,
        python: str = sys.executable,
    ):
        self.deployment = deployment
        self.machine = machine
        self.section = deployment.bus_for(machine)
        self.bus_options = bus_options or self.section.supervisor_options()
        # Services connect to wherever this supervisor really listens (a --listen flag may have moved it).
        reach = [reachable(e) for e in self.bus_options.listen] + list(self.bus_options.connect)
        self.service_bus_args = [arg for e in reach for arg in ("--connect", e)] + list(service_bus_args)
        self.hang_timeout_s = hang_timeout_s
        self.stop_timeout_s = stop_timeout_s
        self.python = python
        stamp = time.strftime("%Y%m%d-%H%M%S")
        base = Path(run_dir) if run_dir is not None else Path(deployment.run_dir)
        self.run_dir = base / f"{stamp}-{deployment.cell}-{uuid.uuid4().hex[:6]}"
        self.recording_id = str(uuid.uuid4())
        self.procs: list[_Proc] = []
        self._lock = threading.Lock()
        self.failed = False
        self._log = logging.LoggerAdapter(log, {RUN_ATTRIBUTE: self.run_dir.name})
        """This supervisor's log: its records name its run, so that its ``supervisor.log`` takes no other
        supervisor's (several run at once in one process: ``hrcell experiment --jobs``)."""

    # --- processes
    def _command(self, spec: ServiceSpec) -> list[str]:
        cmd = [
            self.python, "-m", f"{spec.module}.main",
            "--deploy", str(self.deployment.path), "--name", spec.name, "--machine", self.machine,
            *self.service_bus_args,
        ]  # fmt: skip
        for item in spec.overrides:
            cmd += ["--set", item]
        if spec.rerun:
            cmd += ["--rerun-save", str((self.run_dir / f"{spec.name}.rrd").resolve())]
        return cmd

    def _start(self, proc: _Proc) -> None:
        env = dict(os.environ)
        env[RUN_DIR_ENV] = str(self.run_dir.resolve())
        env[RECORDING_ID_ENV] = self.recording_id
        env[SUPERVISOR_PID_ENV] = str(os.getpid())
        env["PYTHONUNBUFFERED"] = "1"
        with open(proc.log_path, "ab") as out:
            proc.popen = subprocess.Popen(
                self._command(proc.spec),
                stdout=out,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                env=env,
                start_new_session=True,  # Ctrl-C reaches the supervisor only; it stops them in order
            )
        proc.started_at = time.monotonic()
        proc.last_health = proc.started_at
        proc.seen_alive = False
        proc.restart_at = None
        self._log.info("started %s (pid %d): %s", proc.spec.name, proc.popen.pid, proc.spec.module)

    def _on_exit(self, proc: _Proc, code: int, now: float) -> None:
        proc.exit_codes.append(code)
        proc.alive = False
        policy = proc.spec.restart
        wants = policy.policy == "always" or (policy.policy == "on-failure" and code != 0)
        how = f"exit code {code}" if code >= 0 else f"signal {-code}"
        if not wants:
            level = logging.INFO if code == 0 else logging.ERROR
            self._log.log(level, "%s ended (%s); restart policy %s: not restarting", proc.spec.name, how, policy.policy)
            if code != 0:
                self.failed = True
            return
        if proc.restarts >= policy.max_restarts:
            proc.gave_up = True
            self.failed = True
            self._log.error(
                "%s ended (%s); giving up after %d restarts (max_restarts %d); see %s",
                proc.spec.name, how, proc.restarts, policy.max_restarts, proc.log_path,
            )  # fmt: skip
            return
        proc.restart_at = now + policy.delay_s
        self._log.warning(
            "%s ended (%s); restarting in %.1f s (restart %d of %d)",
            proc.spec.name, how, policy.delay_s, proc.restarts + 1, policy.max_restarts,
        )  # fmt: skip

    def _watch(self, now: float) -> None:
        for proc in self.procs:
            if proc.popen is not None and not proc.stopping:
                code = proc.popen.poll()
                if code is not None:
                    proc.popen = None
                    self._on_exit(proc, code, now)
                elif proc.seen_alive and now - proc.last_health > self.hang_timeout_s:
                    self._log.error("%s sent no health for %.1f s: killing it (%s)", proc.spec.name, now - proc.last_health,
                                    self._stacks_then_kill(proc))  # fmt: skip
            if proc.popen is None and proc.restart_at is not None and now >= proc.restart_at:
                proc.restarts += 1
                self._start(proc)

    # --- bus callbacks
    def _by_name(self, name: str) -> _Proc | None:
        return next((p for p in self.procs if p.spec.name == name), None)

    def _on_alive(self, key: str, alive: bool) -> None:
        parsed = topics.parse_alive_key(key)
        if parsed is None or parsed[0] != self.deployment.cell:
            return
        proc = self._by_name(parsed[1])
        if proc is None:
            self._log.info("%s service %s (not started by this supervisor)", "live:" if alive else "gone:", parsed[1])
            return
        with self._lock:
            proc.alive = alive
            proc.seen_alive = proc.seen_alive or alive
            proc.last_health = time.monotonic()
        self._log.info("%s is %s", parsed[1], "alive" if alive else "no longer alive")

    def _on_health(self, key: str, msg: Health) -> None:
        proc = self._by_name(msg.service)
        if proc is not None and proc.popen is not None and msg.pid == proc.popen.pid:
            proc.last_health = time.monotonic()

    # --- stopping
    def _stop(self, proc: _Proc) -> None:
        popen = proc.popen
        if popen is None:
            return
        proc.stopping = True
        t0 = time.monotonic()
        popen.send_signal(signal.SIGTERM)
        try:
            code = popen.wait(self.stop_timeout_s)
            how = "cleanly" if code == 0 else f"with exit code {code}"
        except subprocess.TimeoutExpired:
            where = self._stacks_then_kill(proc)
            code = popen.wait()
            how = f"by SIGKILL after {self.stop_timeout_s:.0f} s ({where})"
            self.failed = True
        if code != 0:
            self.failed = True
        proc.exit_codes.append(code)
        proc.popen = None
        self._log.info("stopped %s %s in %.2f s", proc.spec.name, how, time.monotonic() - t0)

    @staticmethod
    def _stacks_then_kill(proc: _Proc) -> str:
        """SIGKILL, once the process has had ``STACKS_WAIT_S`` to write its threads' stacks to its log
        (``STACKS_SIGNAL``: what a stuck service was doing); says where they are."""
        try:
            proc.popen.send_signal(STACKS_SIGNAL)
            proc.popen.wait(STACKS_WAIT_S)
        except subprocess.TimeoutExpired:
            pass
        proc.popen.kill()
        return f"its threads' stacks at the end of {proc.log_path.name}"

    def _write_summary(self, started: float) -> None:
        summary = {
            "cell": self.deployment.cell,
            "deploy": str(self.deployment.path),
            "overrides": {s.name: list(s.overrides) for s in self.deployment.services if s.overrides},
            "machine": self.machine,
            "recording_id": self.recording_id,
            "duration_s": round(time.monotonic() - started, 3),
            "ok": not self.failed,
            "services": {
                p.spec.name: {
                    "module": p.spec.module,
                    "log": p.log_path.name,
                    "restarts": p.restarts,
                    "gave_up": p.gave_up,
                    "exit_codes": p.exit_codes,
                }
                for p in self.procs
            },
        }
        (self.run_dir / "run.json").write_text(json.dumps(summary, indent=2) + "\n")

    # --- main

    def run(self, duration_s: float | None = None, stop: threading.Event | None = None) -> int:
        """Run until ``duration_s`` passes, ``stop`` is set, or SIGINT/SIGTERM; return the exit code.

        ``duration_s`` is how long the cell runs once it is up: it counts from the moment every service
        of this machine is alive (their start-up, seconds for a rendering twin, is not part of it), or
        from ``START_LIMIT_S`` after the start if that moment has not come by then, on the cell's
        clock (``CellTime``: simulated time when a twin publishes it, at most ``SLOW_CLOCK_LIMIT``
        times as long on the wall clock)."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        handler = logging.FileHandler(self.run_dir / "supervisor.log")
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        handler.addFilter(_OwnRecords(self.run_dir.name))
        hrcell_log = logging.getLogger("hrcell")
        previous_level = hrcell_log.level
        if hrcell_log.getEffectiveLevel() > logging.INFO:
            hrcell_log.setLevel(logging.INFO)  # the run folder's log is complete whatever the host set
        hrcell_log.addHandler(handler)
        shutil.copyfile(self.deployment.path, self.run_dir / "deploy.yaml")
        self._log.info("run folder %s", self.run_dir)
        mine = self.deployment.on_machine(self.machine)
        for spec in self.deployment.services:
            if spec.machine != self.machine:
                self._log.info("%s runs on machine %s: start it there with --machine %s", spec.name, spec.machine, spec.machine)
        self.procs = [_Proc(spec, self.run_dir / f"{spec.name}.log") for spec in mine]
        started = time.monotonic()
        with StopSignal(stop) as signals:
            bus = Bus(self.bus_options, cell=self.deployment.cell, service="supervisor")
            try:
                bus.watch_alive(topics.alive_pattern(self.deployment.cell), self._on_alive)
                bus.subscribe(
                    topics.stream_pattern(self.deployment.cell, None, topics.HEALTH),
                    Health,
                    callback=self._on_health,
                )
                cell_time = CellTime()
                bus.subscribe(topics.stream_pattern(self.deployment.cell, None, topics.CLOCK), Clock,
                              callback=cell_time.on_clock)  # fmt: skip
                for proc in self.procs:
                    self._start(proc)
                counting_since = None
                while not signals.wait(POLL_S):
                    now = time.monotonic()
                    if duration_s is not None and counting_since is None:
                        with self._lock:
                            up = all(p.alive for p in self.procs)
                        if up:
                            self._log.info("every service is alive after %.1f s: running for %.1f s", now - started, duration_s)
                        elif now - started >= START_LIMIT_S:
                            self._log.warning("not every service is alive after %.0f s: running for %.1f s from now",
                                              START_LIMIT_S, duration_s)  # fmt: skip
                        if up or now - started >= START_LIMIT_S:
                            counting_since = now
                            cell_time.start(now)
                    if counting_since is not None and cell_time.ran_for(duration_s, now - counting_since, now, self._log):
                        break
                    with self._lock:
                        self._watch(now)
                    if self.procs and all(p.popen is None and p.restart_at is None for p in self.procs):
                        self._log.info("every service has ended: stopping")
                        break
                if signals.signum is not None:
                    self._log.info("signal %d: stopping", signals.signum)
                for proc in reversed(self.procs):
                    self._stop(proc)
            finally:
                for proc in self.procs:  # a crash of the supervisor itself leaves no orphans behind
                    if proc.popen is not None and proc.popen.poll() is None:
                        proc.popen.kill()
                bus.close()
                self._write_summary(started)
                self._log.info("done: %s", "ok" if not self.failed else "with failures (see the logs above)")
                hrcell_log.removeHandler(handler)
                hrcell_log.setLevel(previous_level)
                handler.close()
        return 1 if self.failed else 0
