"""Where a lockstep session's CPU goes: one session of the picking experiment, service by service.

Run ``python -m bench.lockstep [--quick] [--json PATH]`` (or ``hrcell bench lockstep``). Each repeat is
one session as ``hrcell experiment picking`` runs it (``services.experiment.runner.run_session``: the same
deploy file, overrides and services on the bus, in lockstep), for one participant and strategy, while
this process samples the CPU time of each of its children (the services, ``/proc/<pid>/stat`` every
``SAMPLE_S``). With ``--jobs 2`` on two cores the experiment is CPU-bound, so its wall time goes with the
CPU a simulated second that this measures. Figures, per repeat and as the mean:

- ``sim_s``: simulated seconds from the clock's start to the end of the last run; ``wall_s``: the
  session's wall time, bringing the cell up and down included;
- ``cpu_s``: the services' CPU seconds in all (their exact total from ``getrusage`` once they have
  exited); ``cpu_s_per_sim_s``: that a simulated second;
- ``services``: each service's CPU seconds (sampled: its last sample, at most ``SAMPLE_S`` before it
  exited) and a simulated second;
- ``steady``: the same from the end of the first run to the end of the last (two runs or more), which
  leaves out bringing the cell up (some 10-20 CPU seconds of imports and set-up) and down: the rate at
  which a longer session spends.

Compare two versions of the cell by running this in each checkout, alternately, on the same machine: the
ratio of their ``cpu_s_per_sim_s``.
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import threading
import time
from pathlib import Path

from bench.report import machine_info, print_table, write_json
from services.experiment.runner import SAFETY, STRATEGIES, Settings, run_session

SAMPLE_S = 0.2
"""How often each service's CPU time is read, s."""
RESCAN_S = 1.0
"""How often the children are looked for again (services start one after the other), s."""


def _stat(pid: int) -> tuple[int, float] | None:
    """(parent pid, CPU seconds) of a process, or None once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            text = f.read()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()  # after the command's name, which may hold spaces
    return int(fields[1]), (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _service(pid: int) -> str | None:
    """The service a child runs (``python -m services.NAME.main``), or None."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            args = f.read().decode(errors="replace").split("\0")
    except OSError:
        return None
    module = next((a for a in args if a.startswith("services.")), "")
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


class ChildCpu(threading.Thread):
    """Samples the CPU seconds of this process's service children until stopped."""

    def __init__(self) -> None:
        super().__init__(name="bench-cpu", daemon=True)
        self.done = threading.Event()
        self.cpu_s: dict[int, tuple[str, float]] = {}
        """pid -> (service, its CPU seconds at the last sample)."""

    def run(self) -> None:
        me, children, scanned = os.getpid(), {}, 0.0
        while not self.done.wait(SAMPLE_S):
            if time.monotonic() - scanned >= RESCAN_S:
                scanned = time.monotonic()
                for entry in os.scandir("/proc"):
                    if entry.name.isdigit() and int(entry.name) not in children:
                        pid = int(entry.name)
                        st = _stat(pid)
                        if st is not None and st[0] == me and (name := _service(pid)) is not None:
                            children[pid] = name
            for pid, name in list(children.items()):
                st = _stat(pid)
                if st is None or st[0] != me:
                    del children[pid]
                else:
                    self.cpu_s[pid] = (name, st[1])

    def by_service(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for name, seconds in self.cpu_s.values():  # a service restarted counts all its processes
            out[name] = out.get(name, 0.0) + seconds
        return out


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _figures(sim_s: float, wall_s: float, cpu_s: float, services: dict[str, float]) -> dict:
    return {
        "sim_s": sim_s, "wall_s": wall_s, "wall_s_per_sim_s": wall_s / sim_s, "cpu_s": cpu_s,
        "cpu_s_per_sim_s": cpu_s / sim_s,
        "services": {k: {"cpu_s": v, "cpu_s_per_sim_s": v / sim_s} for k, v in sorted(services.items())},
    }  # fmt: skip


def session(settings: Settings, strategy: str, participant: int, run_dir: Path) -> dict:
    """One session, measured (``steady``: between the ends of its first and last runs)."""
    sampler = ChildCpu()
    ends: list[tuple[float, float, dict[str, float]]] = []  # each run's end: simulated s, wall, CPU by service

    def on_run(r) -> None:
        ends.append((r.start_s + r.cycle_time_s, time.monotonic(), sampler.by_service()))

    cpu0, wall0 = _children_cpu_s(), time.monotonic()
    sampler.start()
    try:
        results = run_session(settings, strategy, participant, run_dir, on_run=on_run)
    finally:
        sampler.done.set()
        sampler.join()
    wall_s, cpu_s = time.monotonic() - wall0, _children_cpu_s() - cpu0
    if not results:
        raise SystemExit(f"bench lockstep: the session finished no run (see its logs in {run_dir})")
    out = {"runs": len(results), "collisions": sum(r.collisions for r in results),
           **_figures(results[-1].start_s + results[-1].cycle_time_s, wall_s, cpu_s, sampler.by_service())}  # fmt: skip
    out["steady"] = None
    if len(ends) >= 2 and ends[-1][0] > ends[0][0]:
        (s0, w0, c0), (s1, w1, c1) = ends[0], ends[-1]
        between = {k: v - c0.get(k, 0.0) for k, v in c1.items()}
        out["steady"] = _figures(s1 - s0, w1 - w0, sum(between.values()), between)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="hrcell bench lockstep", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="one run cut off at 20 s of simulated time")
    p.add_argument("--json", metavar="PATH", help="write the figures here")
    p.add_argument("--participant", type=int, default=0, help="the twin's participant (default 0)")
    p.add_argument("--strategy", choices=STRATEGIES, default="intent")
    p.add_argument("--safety", choices=SAFETY, default="contact", help="as the experiment's --safety (default contact)")
    p.add_argument("--runs", type=int, default=3, help="runs in each session (default 3; 1 with --quick)")
    p.add_argument("--seed", type=int, default=6, help="the experiment's --seed (default 6)")
    p.add_argument("--repeat", type=int, default=2, help="sessions, one after the other (default 2; 1 with --quick)")
    p.add_argument("--out", metavar="DIR", help="keep the sessions' run folders here (default: a temporary folder)")
    args = p.parse_args(argv)
    if args.runs < 1 or args.repeat < 1:
        p.error("--runs and --repeat must be 1 or more")
    repeat = 1 if args.quick else args.repeat
    settings = Settings(strategies=(args.strategy,), participants=(args.participant,), runs=1 if args.quick else args.runs,
                        max_run_s=20.0 if args.quick else Settings.max_run_s, safety=args.safety, seed=args.seed)  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="hrcell-bench-lockstep-") as tmp:
        root = Path(args.out or tmp)
        sessions = [session(settings, args.strategy, args.participant, root / f"session-{i}") for i in range(repeat)]
    names = sorted({n for s in sessions for n in s["services"]})
    rows = []
    for i, s in enumerate(sessions):
        for part, f in (("whole", s), ("steady", s["steady"])):
            if f is None:
                continue
            row = {"session": i + 1, "part": part, "sim s": f["sim_s"], "wall s": f["wall_s"],
                   "wall / sim": f["wall_s_per_sim_s"], "CPU / sim": f["cpu_s_per_sim_s"]}  # fmt: skip
            rows.append(row | {n: f["services"].get(n, {}).get("cpu_s_per_sim_s") for n in names})
    print(f"lockstep session: participant {args.participant}, {args.strategy}, --safety {args.safety}, "
          f"{settings.runs} run(s); CPU seconds a simulated second")  # fmt: skip
    print_table(rows, list(rows[0]))
    steady = [s["steady"] for s in sessions if s["steady"] is not None]

    def mean(key: str, items: list[dict]) -> float | None:
        return sum(x[key] for x in items) / len(items) if items else None

    def summary(items: list[dict]) -> dict:
        return {"wall_s_per_sim_s": mean("wall_s_per_sim_s", items), "cpu_s_per_sim_s": mean("cpu_s_per_sim_s", items),
                "services": {n: mean("cpu_s_per_sim_s", [x["services"][n] for x in items if n in x["services"]])
                             for n in names} if items else {}}  # fmt: skip

    report = {
        "benchmark": "lockstep", "machine": machine_info(), "quick": args.quick,
        "settings": {"participant": args.participant, "strategy": args.strategy, "safety": args.safety,
                     "runs": settings.runs, "seed": args.seed, "max_run_s": settings.max_run_s},
        "sessions": sessions, "sim_s": mean("sim_s", sessions), **summary(sessions), "steady": summary(steady) if steady else None,
    }  # fmt: skip
    if args.json:
        write_json(args.json, report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
