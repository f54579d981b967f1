"""The service lifecycle: configure, activate, run, deactivate, shutdown; heartbeat, liveliness, health.

A service is a subclass of ``Service`` in ``services/<name>/main.py`` whose ``Config`` dataclass and
``PORTS`` live in ``services/<name>/config.py``. ``run_service`` turns it into a process: it parses the
standard flags, loads the service's entry from a deploy file (or defaults), applies dotted overrides,
opens the bus, and drives the lifecycle until SIGINT or SIGTERM.
"""

from __future__ import annotations

import argparse
import faulthandler
import logging
import os
import signal
import sys
import threading
import time
from typing import Any, ClassVar, Generic, TypeVar

import zenoh

from common.bus import Bus, BusOptions, Subscriber, add_bus_arguments, options_from_args
from common.config import ConfigError, build_config, config_to_dict
from common.deploy import DeployError, load_deployment, resolve_input
from common.ports import Ports
from common.signals import StopSignal
from proto import Header, Health, LifecycleState, StepDone, topics

C = TypeVar("C")
log = logging.getLogger("hrcell.service")

RECORDING_ID_ENV = "HRCELL_RECORDING_ID"
RUN_DIR_ENV = "HRCELL_RUN_DIR"
SUPERVISOR_PID_ENV = "HRCELL_SUPERVISOR_PID"
"""The pid of the supervisor that started this service; the service stops when it is no longer its parent."""
STACKS_SIGNAL = signal.SIGUSR1
"""A service writes the stacks of all its threads to stderr (its log, under the supervisor) on this signal,
whatever its main thread is stuck in (``faulthandler``): the supervisor sends it before it kills one."""
APPLICATION_ID = "hrcell"


class Service(Generic[C]):
    """Base class of every service. Override the lifecycle hooks you need.

    ``configure`` declares publishers and loads what the service needs; ``activate`` starts its inputs;
    ``run`` is the main loop (the default waits for stop); ``deactivate`` stops its inputs; ``shutdown``
    releases resources. ``self.stop`` is set when the service must return from ``run``.
    """

    ports: ClassVar[Ports] = Ports()
    Config: ClassVar[type]

    def __init__(self, *, name: str, cell: str, module: str, bus: Bus, config: C, inputs: dict[str, str]):
        self.name = name
        self.cell = cell
        self.module = module
        self.bus = bus
        self.config = config
        self.wiring = inputs
        self.stop = threading.Event()
        self.log = logging.getLogger(f"hrcell.{name}")
        self.rerun: Any = None  # a rerun RecordingStream when the process was asked to log to rerun
        self.detail = ""
        self._step_done: Any = None

    # --- lifecycle hooks
    def configure(self) -> None: ...

    def activate(self) -> None: ...

    def run(self) -> None:
        self.stop.wait()

    def deactivate(self) -> None: ...

    def shutdown(self) -> None: ...

    # --- helpers for subclasses
    def input_key(self, input_name: str) -> str | None:
        """The key expression an input is wired to, or None when the deploy file leaves it unwired."""
        wiring = self.wiring.get(input_name)
        return None if wiring is None else resolve_input(self.cell, wiring)

    def answer_step(self, step: int) -> None:
        """Tell a lockstep twin that this service has handled clock step ``step`` (and published what it
        makes of it); declare ``topics.STEP_DONE`` among the service's outputs."""
        if self._step_done is None:
            self._step_done = self.bus.publisher(topics.STEP_DONE)
        self._step_done.publish(StepDone(header=Header(), step=step))

    def subscribe_input(self, input_name: str, callback=None) -> Subscriber | None:
        """Subscribe an input port to what it is wired to, with its stream's type and QoS."""
        port = self.ports.inputs[input_name]
        key_expr = self.input_key(input_name)
        if key_expr is None:
            return None
        if port.stream is None:
            return self.bus.subscribe(key_expr, None, qos=topics.Qos.COMMAND, callback=callback)
        return self.bus.subscribe(
            key_expr, port.stream.type, qos=port.stream.qos, callback=callback, history=port.stream.latched
        )


def _watch_supervisor(stop: threading.Event, period_s: float = 0.5) -> threading.Thread | None:
    """When a supervisor started this process (``SUPERVISOR_PID_ENV``), stop the service once that
    supervisor is gone (this process is re-parented): a supervisor killed outright (SIGKILL, a crash)
    cannot stop its services itself, and they would otherwise run on, still on the bus."""
    value = os.environ.get(SUPERVISOR_PID_ENV)
    if not value:
        return None
    try:
        parent = int(value)
    except ValueError:
        log.warning("%s=%r is not a pid: not watching the supervisor", SUPERVISOR_PID_ENV, value)
        return None

    def watch() -> None:
        while not stop.wait(period_s):
            if os.getppid() != parent:
                log.warning("the supervisor (pid %d) is gone: stopping", parent)
                stop.set()
                return

    thread = threading.Thread(target=watch, name="supervisor-watch", daemon=True)
    thread.start()
    return thread


class _Heartbeat(threading.Thread):
    """Publishes the service's Health once a period: state, counters, output rates."""

    def __init__(self, service: Service, period_s: float):
        super().__init__(name=f"{service.name}-heartbeat", daemon=True)
        self.service = service
        self.period_s = period_s
        self.state = LifecycleState.UNCONFIGURED
        self.started_at = time.monotonic()
        self._halt = threading.Event()
        self._pub = service.bus.publisher(topics.HEALTH)

    def beat(self, last_out: dict[str, int], last_t: float) -> tuple[dict[str, int], float]:
        bus = self.service.bus
        now = time.monotonic()
        out = bus.stats.snapshot_out()
        dt = max(now - last_t, 1e-6)
        rates = {k: round((n - last_out.get(k, 0)) / dt, 2) for k, n in out.items() if k != self._pub.key}
        self._pub.publish(
            Health(
                header=Header(),
                service=self.service.name,
                module=self.service.module,
                state=self.state,
                pid=os.getpid(),
                uptime_s=now - self.started_at,
                period_s=self.period_s,
                messages_in=bus.stats.messages_in,
                messages_out=bus.stats.messages_out,
                rejected=bus.stats.rejected,
                output_rates_hz=rates,
                detail=self.service.detail,
            )
        )
        return out, now

    def run(self) -> None:
        last_out, last_t = {}, time.monotonic()
        while not self._halt.is_set():
            try:
                last_out, last_t = self.beat(last_out, last_t)
            except Exception:  # the bus closing under us ends the thread; anything else is logged
                if self._halt.is_set():
                    return
                log.exception("heartbeat failed")
            self._halt.wait(self.period_s)

    def halt(self) -> None:
        self._halt.set()


def _start_rerun(service: Service, save: str | None, connect: str | None) -> None:
    if not (save or connect):
        return
    import rerun as rr  # imported only when asked: it is a heavy import

    rec = rr.RecordingStream(APPLICATION_ID, recording_id=os.environ.get(RECORDING_ID_ENV))
    if save:
        rec.save(save)
    else:
        rec.connect_grpc(connect)
    service.rerun = rec


def build_parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        allow_abbrev=False,  # an abbreviated flag must not swallow a config override
        description="Run one hrcell service. Unknown --a.b=VALUE flags override its config fields.",
    )
    p.add_argument("--deploy", help="a deploy file: load this service's config and wiring from it")
    p.add_argument("--name", help="the service's name (its entry in the deploy file)")
    p.add_argument("--cell", help="the cell's name (default: the deploy file's, else 'cell')")
    p.add_argument("--machine", default=None, help="the machine whose bus settings to use")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config field")
    p.add_argument("--input", action="append", default=[], metavar="NAME=SERVICE/STREAM", help="wire an input")
    p.add_argument("--heartbeat-s", type=float, default=0.5, help="period of the health message")
    p.add_argument("--rerun-save", default=None, metavar="FILE.rrd", help="log this service's data to a recording")
    p.add_argument("--rerun-connect", default=None, metavar="URL", help="log to a running rerun viewer")
    p.add_argument("--log-level", default=os.environ.get("HRCELL_LOG_LEVEL", "INFO"))
    add_bus_arguments(p)
    return p


def split_overrides(extra: list[str]) -> list[str]:
    """``--a.b=1 --c 2`` (the flags argparse did not know) as ``["a.b=1", "c=2"]``."""
    out, i = [], 0
    while i < len(extra):
        item = extra[i]
        if not item.startswith("--") or len(item) <= 2:
            raise ConfigError(f"unexpected argument {item!r} (config overrides look like --field=value)")
        body = item[2:]
        if "=" in body:
            out.append(body)
        elif i + 1 < len(extra) and not extra[i + 1].startswith("--"):
            out.append(f"{body}={extra[i + 1]}")
            i += 1
        else:
            raise ConfigError(f"override --{body} needs a value")
        i += 1
    return out


def run_service(service_cls: type[Service], argv: list[str] | None = None, *, module: str | None = None) -> int:
    """Run ``service_cls`` as this process's service; return the process's exit code."""
    module = module or _service_package(service_cls)
    parser = build_parser(f"python -m {module}.main")
    args, extra = parser.parse_known_args(argv)
    logging.basicConfig(
        level=args.log_level.upper(),
        stream=sys.stdout,
        format=f"%(asctime)s %(levelname)s [{args.name or module}] %(name)s: %(message)s",
    )
    try:
        overrides = list(args.set) + split_overrides(extra)
        name, cell, config_data, inputs, bus_opts = _resolve(args, module)
        config = build_config(service_cls.Config, config_data, overrides)
        for item in args.input:
            port, sep, wiring = item.partition("=")
            if not sep or port not in service_cls.ports.inputs:
                raise ConfigError(f"--input {item!r}: inputs are {', '.join(service_cls.ports.inputs) or 'none'}")
            inputs[port] = wiring
    except (ConfigError, DeployError, ValueError) as exc:
        parser.error(str(exc))

    if hasattr(faulthandler, "register"):  # the supervisor asks for the stacks of a service it must kill
        faulthandler.register(STACKS_SIGNAL, all_threads=True)
    with StopSignal() as stop:
        try:
            bus = Bus(bus_opts, cell=cell, service=name)
        except zenoh.ZError as exc:
            log.error("cannot open the bus (%s): %s", bus_opts, exc)
            return 1
        service = service_cls(name=name, cell=cell, module=module, bus=bus, config=config, inputs=inputs)
        service.stop = stop.event
        _watch_supervisor(stop.event)
        heartbeat = _Heartbeat(service, args.heartbeat_s)
        token = None
        code = 0
        configured = activated = False
        try:
            heartbeat.start()
            _start_rerun(service, args.rerun_save, args.rerun_connect)
            service.log.info("configuring: %s", config_to_dict(config))
            service.configure()
            configured = True
            heartbeat.state = LifecycleState.INACTIVE
            service.activate()
            activated = True
            token = bus.declare_token(topics.alive_key(cell, name))
            heartbeat.state = LifecycleState.ACTIVE
            service.log.info("active")
            service.run()
        except Exception:
            service.log.exception("failed")
            heartbeat.state = LifecycleState.ERROR
            code = 1
        finally:
            if token is not None:
                token.undeclare()
            try:  # undo only the steps that were done
                if activated:
                    service.deactivate()
                if configured:
                    service.shutdown()
            except Exception:
                service.log.exception("failed while stopping")
                code = 1
            if code == 0:
                heartbeat.state = LifecycleState.FINALIZED
            heartbeat.halt()
            heartbeat.join(timeout=2.0)
            if service.rerun is not None:
                service.rerun.flush()
            bus.close()
            reason = f"signal {stop.signum}" if stop.signum else "its own accord"
            service.log.info("stopped (%s), exit code %d", reason, code)
    return code


def _service_package(service_cls: type[Service]) -> str:
    """``services.recorder`` for a class in services/recorder/main.py, also when run with ``-m``."""
    name = service_cls.__module__
    if name == "__main__":
        spec = getattr(sys.modules["__main__"], "__spec__", None)
        name = spec.name if spec is not None else name
    return name.rsplit(".", 1)[0]


def _resolve(args: argparse.Namespace, module: str) -> tuple[str, str, dict, dict[str, str], BusOptions]:
    if args.deploy:
        deployment = load_deployment(args.deploy)
        if not args.name:
            raise ConfigError("--deploy needs --name: which of its services to run")
        spec = deployment.service(args.name)
        if spec.module != module:
            raise ConfigError(f"service {args.name!r} runs {spec.module}, not {module}")
        section = deployment.bus_for(args.machine or spec.machine)
        bus_opts = options_from_args(args, section.service_options())
        return spec.name, args.cell or deployment.cell, dict(spec.config), dict(spec.inputs), bus_opts
    name = args.name or module.rsplit(".", 1)[-1]
    return name, args.cell or "cell", {}, {}, options_from_args(args).with_default_connect()
