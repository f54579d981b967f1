"""``hrcell experiment picking``: HIP's collaborative picking experiment, reproduced in the twin.

Consumes the settings from the command line; produces, in ``--out`` (default ``runs/experiment-picking``,
``-quick`` for ``--quick``): ``results.jsonl`` (one finished run a line, written as it finishes),
``settings.json``, ``report.md`` and ``report.json`` with the box plots, and each session's run folder
under ``cells/``; ``--json PATH`` writes the report there too.

Participant-major order (participant 0 with every strategy, then participant 1, ...), so that a partial
experiment compares strategies on the same people. An interrupted experiment (Ctrl-C, a crash) resumes
from its finished sessions when run again with the same settings (a session, one participant with one
strategy, is rerun whole if it did not finish); other settings in the same folder are refused unless
``--fresh``.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time
from pathlib import Path
from typing import Any

from services.experiment.kpi import RunResult
from services.experiment.report import box_plots, markdown, summarise
from services.experiment.runner import STRATEGIES, SessionError, Settings, run_session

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
    p.add_argument("--strategies", default=",".join(STRATEGIES), help="comma-separated (default: %(default)s)")
    p.add_argument("--perception", choices=("oracle", "classical"), default="oracle",
                   help="the perception's detector: ground truth with noise (default), or the classical one on the camera")
    p.add_argument("--max-run-s", type=float, default=None, help="cut a run off after this much simulated time (default 300)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fresh", action="store_true", help="discard the folder's earlier results")
    p.set_defaults(func=cmd_picking)
    return exp


def settings_from(args: argparse.Namespace) -> Settings:
    quick = QUICK if args.quick else {}
    kw: dict[str, Any] = {"deploy": args.deploy, "perception": args.perception, "seed": args.seed,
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
    if fresh or not stored.exists():
        results_path.unlink(missing_ok=True)
        stored.write_text(json.dumps(settings.identity(), indent=1) + "\n")
        return []
    before = json.loads(stored.read_text())
    if before != settings.identity():
        diff = sorted(k for k in set(before) | set(settings.identity()) if before.get(k) != settings.identity().get(k))
        raise SystemExit(f"hrcell experiment: {folder} holds an experiment with other settings ({', '.join(diff)}); "
                         "use --fresh to discard it, or --out for another folder")  # fmt: skip
    results = []
    if results_path.exists():
        for n, line in enumerate(results_path.read_text().splitlines(), 1):
            try:
                results.append(RunResult(**json.loads(line)))
            except (ValueError, TypeError) as exc:
                print(f"hrcell experiment: {results_path}:{n}: skipped ({exc})", file=sys.stderr)
    return results


def _complete(results: list[RunResult], settings: Settings, strategy: str, participant: int) -> list[RunResult] | None:
    """The session's results if it finished (all its runs, or ended by a cut-off run); else None."""
    mine = sorted((r for r in results if r.strategy == strategy and r.participant == participant), key=lambda r: r.run)
    if len(mine) >= settings.runs or (mine and not mine[-1].finished):
        return mine
    return None


def cmd_picking(args: argparse.Namespace) -> int:
    try:
        settings = settings_from(args)
    except ValueError as exc:
        print(f"hrcell experiment: {exc}", file=sys.stderr)
        return 2
    folder = Path(args.out or ("runs/experiment-picking-quick" if args.quick else "runs/experiment-picking"))
    results = _load(folder, settings, args.fresh)
    sessions = [(p, s) for p in settings.participants for s in settings.strategies]
    kept = []
    for p, s in sessions:
        done = _complete(results, settings, s, p)
        if done is not None:
            kept += done
    results = kept
    todo = [(p, s) for p, s in sessions if _complete(results, settings, s, p) is None]
    total_runs = len(sessions) * settings.runs
    if results:
        print(f"hrcell experiment: resuming in {folder}: {len(sessions) - len(todo)} of {len(sessions)} sessions done")
    console = [h for h in logging.getLogger().handlers if isinstance(h, logging.StreamHandler)]
    for h in console:
        h.setLevel(logging.WARNING)  # the sessions' supervisors log to their run folders
    started = time.monotonic()
    stop = threading.Event()
    results_path = folder / "results.jsonl"
    results_path.write_text("".join(json.dumps(r.to_json()) + "\n" for r in results))  # only the finished sessions
    failures = []
    try:
        for k, (participant, strategy) in enumerate(todo, 1):
            t0 = time.monotonic()
            print(f"[session {k}/{len(todo)}] participant {participant}, {strategy}: starting the cell", flush=True)

            def on_run(r: RunResult) -> None:
                with results_path.open("a") as f:
                    f.write(json.dumps(r.to_json()) + "\n")
                results.append(r)
                rtf = r.cycle_time_s / max(r.wall_s, 1e-9)
                print(f"  run {r.run}: {r.collisions} collisions ({r.contacts} contacts), {r.safety_stops} safety stops, "
                      f"{r.robot_apples} apples by the robot, cycle {r.cycle_time_s:.1f} s{'' if r.finished else ' (cut off)'}; "
                      f"{r.wall_s:.0f} s wall ({rtf:.1f}x real time); {len(results)}/{total_runs} runs", flush=True)  # fmt: skip

            try:
                run_session(settings, strategy, participant, folder / "cells", on_run=on_run, stop=stop)
            except SessionError as exc:
                failures.append(f"participant {participant}, {strategy}: {exc}")
                print(f"  failed: {exc}", file=sys.stderr, flush=True)
                continue
            print(f"  session took {time.monotonic() - t0:.0f} s", flush=True)
    except KeyboardInterrupt:
        stop.set()
        print(f"hrcell experiment: interrupted; {len(results)} runs kept in {results_path}; run again to resume", file=sys.stderr)
        return 130
    summary = summarise(results, settings.identity(), wall_s=time.monotonic() - started)
    summary["failures"] = failures
    summary["plots"] = box_plots(summary, folder)
    (folder / "report.md").write_text(markdown(summary, summary["plots"]))
    text = json.dumps(summary, indent=1) + "\n"
    (folder / "report.json").write_text(text)
    if args.json:
        Path(args.json).write_text(text)
    _print_table(summary)
    print(f"hrcell experiment: report in {folder / 'report.md'}")
    return 1 if failures else 0


def _print_table(summary: dict) -> None:
    print(f"{'strategy':<10} {'runs':>5} {'collisions':>10} {'per run':>8} {'cycle med s':>11}")
    for name, st in summary["strategies"].items():
        if st["runs"]:
            print(f"{name:<10} {st['runs']:>5} {st['collisions_total']:>10} {st['collisions_mean']:>8.2f} {st['cycle_time_median_s']:>11.1f}")
    for other in ("tracking", "detection"):
        red, p = summary[f"reduction_vs_{other}"], summary[f"p_value_vs_{other}"]
        print(f"intent vs {other}: reduction {'n/a' if red is None else f'{100 * red:.0f}%'}, p {'n/a' if p is None else f'{p:.3g}'}")
