"""The ``hrcell`` command: bring a cell up, validate deploy files, inspect the bus, record, route, bench."""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import zenoh

from common.bus import Bus, BusOptions, add_bus_arguments, info, options_from_args
from common.deploy import LOCAL, DeployError, load_deployment
from common.signals import StopSignal
from proto import topics
from proto.base import DecodeError, decode_any
from proto.display import readable

log = logging.getLogger("hrcell")

DEFAULT_DEPLOY = "deploy/cell.sim.yaml"
BENCHMARKS = ("bus", "twin", "intent", "safety", "planner", "pipeline", "recorder", "lockstep")


def _positive(value: str) -> float:
    try:
        f = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a number") from None
    if f <= 0:
        raise argparse.ArgumentTypeError(f"{value!r} must be above 0")
    return f


def _count(value: str) -> int:
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a whole number") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"{value!r} must be 0 or more")
    return n


def _cli_bus(args: argparse.Namespace, name: str) -> Bus:
    """A session for a CLI tool: the flags given, else a peer connecting to the local cell."""
    opts = options_from_args(args).with_default_connect()
    return Bus(opts, cell=args.cell or "cell", service=name)


# --------------------------------------------------------------------------------------------------
# up / validate


def cmd_validate(args: argparse.Namespace) -> int:
    try:
        d = load_deployment(args.file, args.overrides)
    except DeployError as exc:
        print(exc, file=sys.stderr)
        return 1
    print(f"{args.file}: ok: cell {d.cell!r}, {len(d.services)} services ({', '.join(s.name for s in d.services)})")
    return 0


def cmd_up(args: argparse.Namespace) -> int:
    from common.supervisor import Supervisor

    try:
        d = load_deployment(args.file, args.overrides)
    except DeployError as exc:
        print(exc, file=sys.stderr)
        return 1
    if args.machine not in d.machines:
        print(f"{args.file}: machine {args.machine!r} is not in machines ({', '.join(d.machines)})", file=sys.stderr)
        return 1
    section = d.bus_for(args.machine)
    bus_opts = options_from_args(args, section.supervisor_options())
    sup = Supervisor(
        d,
        machine=args.machine,
        run_dir=args.run_dir,
        bus_options=bus_opts,
        hang_timeout_s=args.hang_timeout,
    )
    print(f"hrcell: cell {d.cell!r} from {args.file}; logs in {sup.run_dir}; Ctrl-C stops it", flush=True)
    try:
        code = sup.run(duration_s=args.duration)
    except zenoh.ZError as exc:
        print(f"hrcell: cannot open the bus ({', '.join(bus_opts.listen)}): {exc}", file=sys.stderr)
        return 1
    print(f"hrcell: run folder {sup.run_dir} ({'ok' if code == 0 else 'with failures'})", flush=True)
    return code


# --------------------------------------------------------------------------------------------------
# bus inspection


def cmd_bus_list(args: argparse.Namespace) -> int:
    counts: dict[str, list] = defaultdict(lambda: [0, 0, ""])  # key -> [messages, bytes, schema]
    lock = threading.Lock()
    with StopSignal() as stop, _cli_bus(args, "cli") as bus:

        def on_sample(sample) -> None:
            key = str(sample.key_expr)
            with lock:
                c = counts[key]
                c[0] += 1
                c[1] += len(sample.payload)
                c[2] = str(sample.encoding).partition(";")[2] or str(sample.encoding)

        alive: set[str] = set()

        def on_alive(key: str, up: bool) -> None:
            with lock:
                (alive.add if up else alive.discard)(key)

        sub = bus.session.declare_subscriber(topics.cell_pattern(args.cell), on_sample)
        try:
            bus.watch_alive(topics.alive_pattern(args.cell), on_alive)
            stop.wait(args.duration)
        finally:
            sub.undeclare()
    services = sorted(p for p in (topics.parse_alive_key(k) for k in alive) if p)
    print(f"live services ({len(services)}):")
    for cell, name in services:
        print(f"  {cell}/{name}")
    rows = sorted(counts.items())
    print(f"streams seen in {args.duration:.1f} s ({len(rows)}):")
    if rows:
        width = max(len(k) for k, _ in rows)
        print(f"  {'key'.ljust(width)}  {'rate_hz':>8}  {'kB/msg':>8}  schema")
        for key, (n, size, schema) in rows:
            print(f"  {key.ljust(width)}  {n / args.duration:8.1f}  {size / n / 1e3:8.2f}  {schema}")
    if args.json:
        _write_json(args.json, {
            "services": [f"{c}/{n}" for c, n in services],
            "streams": {k: {"rate_hz": n / args.duration, "bytes_per_msg": size / n, "schema": s} for k, (n, size, s) in rows},
        })  # fmt: skip
    return 0


def cmd_bus_echo(args: argparse.Namespace) -> int:
    seen = 0
    t0 = time.monotonic()
    done = threading.Event()
    with StopSignal(done), _cli_bus(args, "cli") as bus:

        def on_sample(sample) -> None:
            nonlocal seen
            if done.is_set():
                return
            key = str(sample.key_expr)
            try:
                msg = decode_any(sample.payload.to_bytes())
                body = readable(msg)
            except DecodeError as exc:
                body = {"error": exc.reason, "bytes": len(sample.payload)}
            seen += 1
            rate = seen / max(time.monotonic() - t0, 1e-6)
            text = json.dumps(body) if args.compact else json.dumps(body, indent=2)
            print(f"--- {key}  #{seen}  {rate:.1f} Hz\n{text}", flush=True)
            if args.count and seen >= args.count:
                done.set()

        sub = bus.session.declare_subscriber(args.key, on_sample)
        try:
            done.wait(args.duration)
        finally:
            sub.undeclare()
    elapsed = time.monotonic() - t0
    print(f"--- {seen} messages in {elapsed:.1f} s ({seen / max(elapsed, 1e-6):.1f} Hz)", file=sys.stderr)
    return 0 if seen or not args.count else 1


def cmd_bus_info(args: argparse.Namespace) -> int:
    with _cli_bus(args, "cli") as bus:
        time.sleep(0.3)  # let the session meet its neighbours
        data = info(bus)
        data["alive"] = bus.alive(topics.alive_pattern(args.cell), timeout_s=1.0)
    print(json.dumps(data, indent=2))
    return 0


# --------------------------------------------------------------------------------------------------
# record / router / bench


def cmd_record(args: argparse.Namespace) -> int:
    from services.recorder.core import RerunLogger
    from services.recorder.main import open_recording

    out = Path(args.out)
    rec = open_recording(out)
    logger = RerunLogger(rec, args.image_rate_hz)
    with StopSignal() as stop, _cli_bus(args, "record") as bus:
        sub = bus.subscribe(topics.cell_pattern(args.cell), None, callback=logger.log, history=True)
        print(f"recording {topics.cell_pattern(args.cell)} to {out}; Ctrl-C stops", file=sys.stderr, flush=True)
        stop.wait(args.duration)
        sub.close()
        rejected = bus.stats.rejected
    logger.flush()
    rec.disconnect()
    print(f"wrote {out}: {logger.logged} messages logged, {rejected} rejected", file=sys.stderr)
    return 0


def cmd_router(args: argparse.Namespace) -> int:
    opts = options_from_args(args, BusOptions(mode="router", listen=["tcp/0.0.0.0:7447"]))
    opts.mode = "router"
    with StopSignal() as stop:
        session = zenoh.open(opts.to_zenoh())
        try:
            print(f"hrcell router {session.zid()} listening on {', '.join(opts.listen)}; Ctrl-C stops", flush=True)
            while not stop.wait(args.status_every or None):
                i = session.info
                print(f"routers {len(i.routers_zid())}, peers {len(i.peers_zid())}", flush=True)
        finally:
            session.close()
    return 0


def cmd_bench(args: argparse.Namespace, rest: list[str]) -> int:
    module = importlib.import_module(f"bench.{args.name}")
    return module.main(rest)


def _write_json(path: str, obj: object) -> None:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(obj, indent=2) + "\n")


# --------------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hrcell", description="A human-robot collaborative cell on a Zenoh bus.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    up = sub.add_parser("up", help="start a deploy file's services and supervise them")
    up.add_argument("file", nargs="?", default=DEFAULT_DEPLOY)
    up.add_argument("--for", dest="duration", type=_positive, default=None, metavar="SECONDS",
                    help="stop after the cell has run this long, counted from when every service is alive, on the "
                         "twin's simulated clock when there is one (a busy machine runs it slower than real time)")
    up.add_argument("--machine", default=LOCAL, help="start the services of this machine of the deploy file")
    up.add_argument("--run-dir", default=None, help="parent folder of the run folder (default: the file's run_dir)")
    up.add_argument("--hang-timeout", type=_positive, default=10.0, help="kill a service silent this long (s)")
    up.add_argument("--set", dest="overrides", action="append", default=[], metavar="SERVICE.FIELD=VALUE",
                    help="override a service's config, e.g. --set twin.robot=yumi (repeatable)")
    add_bus_arguments(up)
    up.set_defaults(func=cmd_up)

    val = sub.add_parser("validate", help="check a deploy file against proto/ without starting anything")
    val.add_argument("file")
    val.add_argument("--set", dest="overrides", action="append", default=[], metavar="SERVICE.FIELD=VALUE",
                     help="check with this override too (as hrcell up --set)")
    val.set_defaults(func=cmd_validate)

    bus = sub.add_parser("bus", help="inspect a running cell")
    bsub = bus.add_subparsers(dest="bus_command", required=True, metavar="VERB")
    lst = bsub.add_parser("list", help="live services and streams with rates")
    lst.add_argument("--duration", type=_positive, default=2.0, help="how long to listen (s)")
    lst.add_argument("--json", default=None, metavar="PATH")
    lst.set_defaults(func=cmd_bus_list)
    echo = bsub.add_parser("echo", help="print decoded messages of a key expression, with their rate")
    echo.add_argument("key", help="a key or key expression, e.g. hrc/sim/recorder/health or 'hrc/sim/**'")
    echo.add_argument("--count", "-n", type=_count, default=0, help="stop after N messages (0: never)")
    echo.add_argument("--duration", type=_positive, default=None, help="stop after this long (s)")
    echo.add_argument("--compact", action="store_true", help="one line a message")
    echo.set_defaults(func=cmd_bus_echo)
    inf = bsub.add_parser("info", help="this session's Zenoh id, neighbours and live services")
    inf.set_defaults(func=cmd_bus_info)
    for sp in (lst, echo, inf):
        sp.add_argument("--cell", default=None, help="one cell only (default: every cell)")
        add_bus_arguments(sp)

    rec = sub.add_parser("record", help="record a running cell to a rerun .rrd file")
    rec.add_argument("--out", required=True, help="the .rrd file to write")
    rec.add_argument("--for", dest="duration", type=_positive, default=None, metavar="SECONDS")
    rec.add_argument("--cell", default=None, help="one cell only (default: every cell)")
    rec.add_argument("--image-rate-hz", type=float, default=5.0)
    add_bus_arguments(rec)
    rec.set_defaults(func=cmd_record)

    rt = sub.add_parser("router", help="run a Zenoh router so that services on several machines join one cell")
    rt.add_argument("--status-every", type=float, default=0.0, metavar="SECONDS", help="print neighbours this often")
    add_bus_arguments(rt)
    rt.set_defaults(func=cmd_router)

    from services.intent.cli import add_parser as add_intent_parser

    add_intent_parser(sub)
    from services.perception.cli import add_parser as add_perception_parser

    add_perception_parser(sub)
    from services.experiment.cli import add_parser as add_experiment_parser

    add_experiment_parser(sub)

    bench = sub.add_parser("bench", help="run a benchmark (flags after the name go to it, e.g. --json out.json)")
    bench.add_argument("name", choices=BENCHMARKS)
    bench.set_defaults(func=None)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    parser = build_parser()
    if argv[:1] == ["bench"]:
        args, rest = parser.parse_known_args(argv)
        return cmd_bench(args, rest)
    args = parser.parse_args(argv)
    if getattr(args, "cell", None):
        try:
            topics.check_name(args.cell, "cell")
        except ValueError as exc:
            parser.error(str(exc))
    try:
        return args.func(args)
    except ValueError as exc:  # a bad --cfg, endpoint or mode: refused with the reason
        parser.error(str(exc))
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
