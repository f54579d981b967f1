"""``hrcell experiment picking``: HIP's collaborative picking experiment, reproduced in the twin.

Consumes the settings from the command line; produces, in ``--out`` (default ``runs/experiment-picking``,
``-quick`` for ``--quick``): ``results.jsonl`` (one finished run a line, written as it finishes),
``settings.json``, ``report.md`` and ``report.json`` with the box plots, and each session's run folder
under ``cells/``; ``--json PATH`` writes the report there too.

Participant-major order (participant 0 with every strategy, then participant 1, ...), so that a partial
experiment compares strategies on the same people. A run cut off (``max_run_s``) ends its session; a new
one continues the participant's runs. An interrupted experiment (Ctrl-C, a crash) resumes from its
finished sessions when run again with the same settings (a session interrupted midway is run again);
other settings in the same folder are refused unless ``--fresh``; ``--report-only`` writes the report of
what is done (keeping the wall time of the report it replaces). An interrupted run writes the report of its
whole sessions too, and a resumed one adds the wall time of the report it finds to its own, so that the
report's ``wall_s`` is the experiment's over all its invocations.

``--jobs N`` runs N sessions at once, each its own cell on a loopback port of its own (their order is still
participant-major; results are written as each run finishes); the default is one a core this process may
use, at most ``MAX_DEFAULT_JOBS``. A session in lockstep keeps 1.3-1.5 of this machine's 2 cores busy
(its services answer each step in turn, some of them in parallel), so 2 jobs here finish sooner but not
twice as soon (1.59 simulated seconds a wall second on seed 7, 2026-12-24, against 1.26-1.45 for one).
The planners' search budgets are wall time, so on a loaded machine more motions around the worker fall
back to being planned without it (each session's ``task.log`` counts them): compare strategies within
one experiment, run with one number of jobs.

``hrcell experiment pool DIR DIR ... --out DIR``: the report of several such folders' runs together (they
must share the cell, strategies, perception, safety and cut-off; folders of the worker alone join those of
the same scenes as their reference), each experiment's own figures beside it; the sources are read, never
written.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import json
import logging
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

from common.signals import StopSignal
from services.experiment.kpi import RunResult
from services.experiment.report import box_plots, markdown, pool, summarise, with_defaults
from services.experiment.runner import ALONE, SAFETY, STRATEGIES, SessionError, Settings, provenance, run_session
from services.perception.config import DETECTORS

QUICK = {"participants": (0,), "runs": 1, "max_run_s": 90.0}
"""``--quick``: one participant, one run a strategy, cut off after 90 simulated seconds."""


def _int_list(text: str) -> tuple[int, ...]:
    """``0-15`` or ``0,3,5`` or ``4``."""
    out: list[int] = []
    for part in text.split(","):
        a, dash, b = part.strip().partition("-")
        try:
            out += list(range(int(a), int(b) + 1)) if dash else [int(a)]
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: participants are numbers and ranges, like 0-15 or 0,2,5") from None
    return tuple(out)


MAX_DEFAULT_JOBS = 4
"""At most this many sessions at once unless ``--jobs`` asks for more (each cell takes about 1.6 GB)."""


def default_jobs() -> int:
    """Sessions at once without ``--jobs``: one a core that this process may run on, at most ``MAX_DEFAULT_JOBS``."""
    return max(1, min(len(os.sched_getaffinity(0)), MAX_DEFAULT_JOBS))


def _jobs(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: jobs is a number of sessions at once, 1 or more")
    return n


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    exp = subparsers.add_parser("experiment", help="the collaborative picking experiment (HIP §IV)")
    verbs = exp.add_subparsers(dest="experiment_command", required=True, metavar="EXPERIMENT")
    p = verbs.add_parser("picking", help="3 strategies x participants x runs in lockstep; KPIs collisions and cycle time",
                         description=__doc__.split("\n\n")[0])  # fmt: skip
    p.add_argument("--quick", action="store_true", help="a small version for CI: one participant, one run each, 90 s")
    p.add_argument("--json", default=None, metavar="PATH", help="write the report's JSON here too")
    p.add_argument("--out", default=None, metavar="DIR", help="the experiment's folder (results, report, plots)")
    p.add_argument("--deploy", default=Settings.deploy, metavar="FILE", help="the cell (default: %(default)s)")
    p.add_argument("--participants", type=_int_list, default=None, metavar="LIST", help="twin participants (default 0-15)")
    p.add_argument("--runs", type=int, default=None, help="runs a participant (default 4)")
    p.add_argument("--strategies", default=",".join(STRATEGIES),
                   help=f"comma-separated (default: %(default)s); {ALONE}: the worker alone, the arms at home (a "
                        "reference)")
    p.add_argument("--perception", choices=DETECTORS, default="oracle",
                   help="the perception's detector: ground truth with noise (default), or the classical one or the learned "
                        "network on the rendered camera")
    p.add_argument("--safety", choices=SAFETY, default=Settings.safety,
                   help="monitor: the cell's separation monitor and virtual force act (default); contact: neither, "
                        "only the protective stop at a contact, as on HIP's YuMi")
    p.add_argument("--max-run-s", type=float, default=None, help="cut a run off after this much simulated time (default 300)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--jobs", type=_jobs, default=None, metavar="N",
                   help=f"sessions at once, each its own cell on its own port (default: one a core, at most "
                        f"{MAX_DEFAULT_JOBS}; see the module's doc)")
    p.add_argument("--fresh", action="store_true", help="discard the folder's earlier results")
    p.add_argument("--report-only", action="store_true",
                   help="write the report of the folder's finished sessions, and run nothing (a partial experiment)")
    p.set_defaults(func=cmd_picking)
    q = verbs.add_parser("pool", help="the report of several experiments' runs together (same cell and conditions)",
                         description="The report of several picking experiments' runs together: the same tables, "
                                     "reductions and rank-sum tests over all their runs, each experiment's own beside "
                                     "them. The folders must share the cell, strategies, perception, safety and "
                                     f"cut-off (folders of the worker alone, --strategies {ALONE}, join those of the "
                                     "same scenes as their reference); they are only read.")  # fmt: skip
    q.add_argument("folders", nargs="+", metavar="DIR", help="experiment folders (settings.json and results.jsonl each)")
    q.add_argument("--out", required=True, metavar="DIR", help="the pooled report's folder (report.md, report.json, plots)")
    q.add_argument("--json", default=None, metavar="PATH", help="write the report's JSON here too")
    q.set_defaults(func=cmd_pool)
    c = verbs.add_parser("collisions", help="what led to each collision of an experiment (its sessions' timelines)",
                         description="Each collision episode of the experiments' sessions (cells/*/events.jsonl): "
                                     "where, the worker's and the robot's links, the touching hand's wrist, the arm's "
                                     "phase, flag and target, and whether the hand's intent named the area before; "
                                     "then the counts per strategy.")  # fmt: skip
    c.add_argument("folders", nargs="+", metavar="DIR", help="experiment folders (with cells/)")
    c.add_argument("--window-s", type=float, default=3.0, help="how far back the intent is read, s (default %(default)s)")
    c.add_argument("--layout", default="picking-v1", help="the bench layout the areas are named by (default %(default)s)")
    c.add_argument("--json", default=None, metavar="PATH", help="write the rows and counts here")
    c.set_defaults(func=cmd_collisions)
    return exp


def settings_from(args: argparse.Namespace) -> Settings:
    quick = QUICK if args.quick else {}
    kw: dict[str, Any] = {"deploy": args.deploy, "perception": args.perception, "seed": args.seed, "safety": args.safety,
                          "strategies": tuple(s.strip() for s in args.strategies.split(",") if s.strip())}  # fmt: skip
    for name, value in (("participants", args.participants), ("runs", args.runs), ("max_run_s", args.max_run_s)):
        if value is not None:
            kw[name] = value
        elif name in quick:
            kw[name] = quick[name]
    return Settings(**kw)


def _load(folder: Path, settings: Settings, fresh: bool) -> list[RunResult]:
    folder.mkdir(parents=True, exist_ok=True)
    stored = folder / "settings.json"
    results_path = folder / "results.jsonl"
    if fresh:
        results_path.unlink(missing_ok=True)
    elif not stored.exists() and results_path.exists():  # whose runs they are is unknown: keep them
        raise SystemExit(f"hrcell experiment: {results_path} has no settings.json beside it, so which experiment its "
                         "runs belong to is unknown; use --fresh to discard them, or --out for another folder")  # fmt: skip
    if fresh or not stored.exists():
        stored.write_text(json.dumps(settings.identity(), indent=1) + "\n")
        return []
    before = with_defaults(json.loads(stored.read_text()))
    if before != settings.identity():
        diff = sorted(k for k in set(before) | set(settings.identity()) if before.get(k) != settings.identity().get(k))
        raise SystemExit(f"hrcell experiment: {folder} holds an experiment with other settings ({', '.join(diff)}); "
                         "use --fresh to discard it, or --out for another folder")  # fmt: skip
    return _read_results(results_path) if results_path.exists() else []


def _read_results(path: Path) -> list[RunResult]:
    """The runs of a ``results.jsonl``; a line that is not a run is skipped with its reason."""
    results = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        try:
            results.append(RunResult(**json.loads(line)))
        except (ValueError, TypeError) as exc:
            print(f"hrcell experiment: {path}:{n}: skipped ({exc})", file=sys.stderr)
    return results


def _kept(results: list[RunResult], settings: Settings, sessions: list[tuple[int, str]]) -> list[RunResult]:
    """Whole sessions' runs: a session interrupted midway is run again from its last cut-off (a session cut
    off ends with an unfinished run, and the next one continues)."""
    kept = []
    for p, s in sessions:
        mine = _mine(results, s, p)
        while mine and mine[-1].finished and len(mine) < settings.runs:
            mine.pop()
        kept += mine
    return kept


def _mine(results: list[RunResult], strategy: str, participant: int) -> list[RunResult]:
    return sorted((r for r in results if r.strategy == strategy and r.participant == participant), key=lambda r: r.run)


def _complete(results: list[RunResult], settings: Settings, strategy: str, participant: int) -> list[RunResult] | None:
    """The participant's results with the strategy if all its runs are done; else None."""
    mine = _mine(results, strategy, participant)
    return mine if len(mine) >= settings.runs else None


def cmd_picking(args: argparse.Namespace) -> int:
    try:
        settings = settings_from(args)
    except ValueError as exc:
        print(f"hrcell experiment: {exc}", file=sys.stderr)
        return 2
    folder = Path(args.out or ("runs/experiment-picking-quick" if args.quick else "runs/experiment-picking"))
    if args.jobs is None:
        args.jobs = default_jobs()
    if args.report_only and args.fresh:
        print("hrcell experiment: --report-only reports what is there; --fresh would discard it", file=sys.stderr)
        return 2
    results = _load(folder, settings, args.fresh)
    ran_with = {} if args.report_only else provenance(settings)  # each new run records them
    sessions = [(p, s) for p in settings.participants for s in settings.strategies]
    results = _kept(results, settings, sessions)
    todo = [(p, s) for p, s in sessions if _complete(results, settings, s, p) is None]
    if args.report_only:
        print(f"hrcell experiment: the report of {len(sessions) - len(todo)} of {len(sessions)} sessions ({len(results)} runs)")
        todo = []
    resumed = bool(results) and not args.report_only
    if resumed:
        print(f"hrcell experiment: resuming in {folder}: {len(sessions) - len(todo)} of {len(sessions)} sessions done")
    total_runs = len(sessions) * settings.runs
    if todo:
        print(f"hrcell experiment: {len(todo)} sessions to run, {min(args.jobs, len(todo))} at once (--jobs)", flush=True)
    console = [h for h in logging.getLogger().handlers if isinstance(h, logging.StreamHandler)]
    for h in console:
        h.setLevel(logging.WARNING)  # the sessions' supervisors log to their run folders
    started = time.monotonic()
    stop = threading.Event()
    results_path = folder / "results.jsonl"
    if not args.report_only:
        results_path.write_text("".join(json.dumps(r.to_json()) + "\n" for r in results))  # only the finished sessions
    failures = []
    interrupted = False
    lock = threading.Lock()  # results, results.jsonl, failures

    def on_run(r: RunResult) -> None:
        r = dataclasses.replace(r, **ran_with)
        with lock:
            with results_path.open("a") as f:
                f.write(json.dumps(r.to_json()) + "\n")
            results.append(r)
            done = len(results)
        rtf = r.cycle_time_s / max(r.wall_s, 1e-9)
        who = f"participant {r.participant}, {r.strategy}, " if args.jobs > 1 else ""
        print(f"  {who}run {r.run}: {r.collisions} collisions ({r.contacts} contacts), {r.safety_stops} safety stops, "
              f"{r.robot_apples} apples by the robot, cycle {r.cycle_time_s:.1f} s{'' if r.finished else ' (cut off)'}; "
              f"{r.wall_s:.0f} s wall ({rtf:.1f}x real time); {done}/{total_runs} runs", flush=True)  # fmt: skip

    def session(k: int, participant: int, strategy: str) -> None:
        """One participant's runs with one strategy: sessions until they are done (a run cut off ends one)."""
        if stop.is_set():
            return
        t0 = time.monotonic()
        print(f"[session {k}/{len(todo)}] participant {participant}, {strategy}: starting the cell", flush=True)
        who = f" (participant {participant}, {strategy})" if args.jobs > 1 else ""

        def mine() -> list[RunResult]:
            with lock:
                return _mine(results, strategy, participant)

        try:
            while not stop.is_set() and (first := len(mine()) + 1) <= settings.runs:
                if first > 1 and not mine()[-1].finished:
                    print(f"  run {first - 1} was cut off{who}: a new session goes on from run {first}", flush=True)
                got = run_session(settings, strategy, participant, folder / "cells", on_run=on_run, stop=stop, first_run=first)
                if not got and not stop.is_set():  # (stopped while its cell came up: interrupted)
                    raise SessionError("the session ended without a run", folder / "cells")
        except SessionError as exc:
            with lock:
                failures.append(f"participant {participant}, {strategy}: {exc}")
            print(f"  failed{who}: {exc}", file=sys.stderr, flush=True)
            return
        if not stop.is_set():
            print(f"  session{who} took {time.monotonic() - t0:.0f} s", flush=True)

    with StopSignal(stop):  # SIGTERM as Ctrl-C: the sessions' cells are stopped, not left running
        try:
            if args.jobs == 1:
                for k, (participant, strategy) in enumerate(todo, 1):
                    if stop.is_set():
                        raise KeyboardInterrupt
                    session(k, participant, strategy)
            else:
                with concurrent.futures.ThreadPoolExecutor(args.jobs, thread_name_prefix="experiment-session") as pool_:
                    futures = [pool_.submit(session, k, p, s) for k, (p, s) in enumerate(todo, 1)]
                    try:
                        for f in futures:
                            while not f.done():  # a wait with a timeout, so that Ctrl-C reaches this thread
                                concurrent.futures.wait([f], timeout=0.5)
                            f.result()
                    except BaseException:
                        stop.set()  # before the pool waits for its sessions: they stop their cells
                        raise
            if stop.is_set():
                raise KeyboardInterrupt
        except KeyboardInterrupt:
            stop.set()
            interrupted = True
            print(f"hrcell experiment: interrupted; {len(results)} runs kept in {results_path}; run again to resume", file=sys.stderr)
            results = _kept(results, settings, sessions)  # the report of the whole sessions, which a resume keeps
    # A resumed experiment's wall time is its earlier invocations' (the report each leaves, interrupted or
    # not) and this one's.
    wall_s = earlier_wall_s(folder) if args.report_only or resumed else None
    jobs = earlier_jobs(folder) if args.report_only or resumed else []
    if not args.report_only:
        wall_s = (wall_s or 0.0) + time.monotonic() - started
        if todo:
            jobs.append(min(args.jobs, len(todo)))
    try:  # a Ctrl-C now stops the report, not the runs: they are in results.jsonl already
        summary = summarise(results, settings.identity(), wall_s=wall_s)
        summary["failures"] = failures
        summary["sessions_done"] = sum(_complete(results, settings, s, p) is not None for p, s in sessions)
        summary["sessions_planned"] = len(sessions)
        summary["jobs"] = jobs
        _write_report(summary, folder, args.json)
    except KeyboardInterrupt:
        print(f"hrcell experiment: interrupted while writing the report; {len(results)} runs kept in {results_path}; "
              "the same command with --report-only writes it", file=sys.stderr)  # fmt: skip
        return 130
    print(f"hrcell experiment: report in {folder / 'report.md'}")
    return 130 if interrupted else 1 if failures else 0


def _write_report(summary: dict, folder: Path, json_path: str | None) -> None:
    """The box plots, ``report.md`` and ``report.json`` in ``folder`` (and the JSON at ``json_path``); the table."""
    summary["plots"] = box_plots(summary, folder)
    (folder / "report.md").write_text(markdown(summary, summary["plots"]))
    text = json.dumps(summary, indent=1) + "\n"
    (folder / "report.json").write_text(text)
    if json_path:
        Path(json_path).write_text(text)
    _print_table(summary)


def cmd_pool(args: argparse.Namespace) -> int:
    out = Path(args.out)
    sources = []
    for folder in map(Path, args.folders):
        if not (folder / "settings.json").is_file() or not (folder / "results.jsonl").is_file():
            print(f"hrcell experiment: {folder} is not an experiment folder (settings.json and results.jsonl)", file=sys.stderr)
            return 2
        if out.resolve() == folder.resolve():
            print(f"hrcell experiment: --out {out} is one of the experiments; the pool goes in a folder of its own", file=sys.stderr)
            return 2
        try:
            settings = json.loads((folder / "settings.json").read_text())
        except ValueError as exc:
            print(f"hrcell experiment: {folder / 'settings.json'}: {exc}", file=sys.stderr)
            return 2
        sources.append((str(folder), settings, _read_results(folder / "results.jsonl")))
    walls = [earlier_wall_s(Path(name)) for name, _, _ in sources]
    try:
        summary = pool(sources, wall_s=sum(walls) if None not in walls else None)  # type: ignore[arg-type]
    except ValueError as exc:
        print(f"hrcell experiment: {exc}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    _write_report(summary, out, args.json)
    print(f"hrcell experiment: the pool of {len(sources)} experiments ({sum(len(r) for _, _, r in sources)} runs) in {out / 'report.md'}")
    return 0


def cmd_collisions(args: argparse.Namespace) -> int:
    from common.layout import layout
    from services.experiment import timeline

    folders = [Path(f) for f in args.folders]
    for folder in folders:
        if not (folder / "cells").is_dir():
            print(f"hrcell experiment: {folder} has no cells/ folder (the sessions' run folders)", file=sys.stderr)
            return 2
    if not args.window_s >= 0:
        print(f"hrcell experiment: --window-s must be >= 0, got {args.window_s}", file=sys.stderr)
        return 2
    try:
        bench = layout(args.layout)
    except KeyError as exc:
        print(f"hrcell experiment: {exc.args[0]}", file=sys.stderr)
        return 2
    found = timeline.read(folders, bench, window_s=args.window_s)
    print(timeline.table(found))
    if args.json:
        Path(args.json).write_text(json.dumps(found.to_json(), indent=1) + "\n")
    return 0


def _earlier_report(folder: Path) -> dict:
    """The folder's report.json, {} when there is none to read."""
    try:
        report = json.loads((folder / "report.json").read_text())
    except (OSError, ValueError):
        return {}
    return report if isinstance(report, dict) else {}


def earlier_wall_s(folder: Path) -> float | None:
    """The wall time in the folder's report (the run that made its results: ``--report-only`` writes the
    report again, with another test, say, and keeps it); None when there is none to read."""
    wall = _earlier_report(folder).get("wall_s")
    return float(wall) if isinstance(wall, (int, float)) and not isinstance(wall, bool) else None


def earlier_jobs(folder: Path) -> list[int]:
    """The ``--jobs`` of each invocation that ran sessions for the folder's report, in order ([] when its
    report has none: no report, or one from before reports recorded it)."""
    jobs = _earlier_report(folder).get("jobs")
    if not isinstance(jobs, list) or not all(isinstance(j, int) and not isinstance(j, bool) and j > 0 for j in jobs):
        return []
    return jobs


def _print_table(summary: dict) -> None:
    print(f"{'strategy':<10} {'runs':>5} {'collisions':>10} {'per run':>8} {'cycle med s':>11}")
    for name, st in summary["strategies"].items():
        if st["runs"]:
            print(f"{name:<10} {st['runs']:>5} {st['collisions_total']:>10} {st['collisions_mean']:>8.2f} {st['cycle_time_median_s']:>11.1f}")
    for other in ("tracking", "detection"):
        for what, of in (("", summary), (" scene by scene", summary.get("by_scene"))):
            if of is None:
                continue
            red, p = of[f"reduction_vs_{other}"], of[f"p_value_vs_{other}"]
            print(f"intent vs {other}{what}: reduction {'n/a' if red is None else f'{100 * red:.0f}%'}, "
                  f"p {'n/a' if p is None else f'{p:.3g}'}")
