"""``hrcell experiment picking`` as a user runs it: the three strategies through the services on the bus
(``--quick``), the report it writes, resuming from its finished sessions, the worker alone as the reference, and
refused settings; and ``hrcell experiment collisions`` on what it left."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from services.experiment.runner import code_commit, model_digest
from services.intent.config import SHIPPED_MODEL_DIR

pytestmark = pytest.mark.timeout(600)

ROOT = Path(__file__).resolve().parents[2]


def experiment_cli(verb: str, *args: str, timeout_s: float = 500.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "common.cli", "experiment", verb, *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout_s)


def experiment(*args: str, timeout_s: float = 500.0) -> subprocess.CompletedProcess:
    return experiment_cli("picking", *args, timeout_s=timeout_s)


def test_a_quick_experiment_runs_every_strategy_over_the_bus_writes_its_report_and_resumes(tmp_path: Path) -> None:
    out, folder = tmp_path / "out.json", tmp_path / "exp"
    r = experiment("--quick", "--json", out, "--out", folder, "--jobs", "2")  # two sessions at once, each its own cell
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.count("starting the cell") == 3 and r.stdout.count("took") == 3
    assert "3 sessions to run, 2 at once (--jobs)" in r.stdout
    report = json.loads(out.read_text())
    assert report["perception"] == "oracle" and report["failures"] == []
    for name in ("detection", "tracking", "intent"):
        st = report["strategies"][name]
        assert st["runs"] == 1 and st["participants"] == [0]
        assert len(st["collisions"]) == 1 and st["collisions"][0] >= 0
        # A run lasts until every apple is in a buffer, or is cut off at 90 s of simulated time.
        assert len(st["cycle_time_s"]) == 1 and 5.0 < st["cycle_time_s"][0] <= 91.0
        assert st["finished"] == (st["cycle_time_s"][0] < 90.0)
    for key in ("reduction_vs_tracking", "reduction_vs_detection", "p_value_vs_tracking", "p_value_vs_detection"):
        assert key in report
    for path in report["plots"].values():
        assert Path(path).read_bytes()[:4] == b"\x89PNG"
    assert "| intent | 1 |" in (folder / "report.md").read_text()
    assert report["jobs"] == [2] and "2 sessions at once (`--jobs`)" in (folder / "report.md").read_text()
    # Every session's cell left its run folder, and the services stopped cleanly.
    cells = sorted((folder / "cells").iterdir())
    assert len(cells) == 3 and all(json.loads((c / "run.json").read_text())["ok"] for c in cells)
    lines = (folder / "results.jsonl").read_text().splitlines()
    assert len(lines) == 3
    # Each run records the code and the intent model it ran with, and the report counts them.
    ran = {(json.loads(x)["commit"], json.loads(x)["intent_model"]) for x in lines}
    assert ran == {(code_commit(), model_digest(SHIPPED_MODEL_DIR))} and len(code_commit().split("+")[0]) == 40
    assert report["provenance"]["commits"] == {code_commit(): 3}
    # Each session's timeline, as the probe saw it on the bus: the arms' phases, the intents, the reset.
    for c in cells:
        events = [json.loads(x) for x in (c / "events.jsonl").read_text().splitlines()]
        kinds = {e["kind"] for e in events}
        assert {"task", "intent", "reset"} <= kinds and kinds <= {"task", "intent", "reset", "collision"}
        assert all(e["t_s"] >= 0 for e in events)
        assert {e["arm"] for e in events if e["kind"] == "task"} == {"left", "right"}
        assert {e["hand"] for e in events if e["kind"] == "intent"} == {"left", "right"}
        assert all(set(e["likely"]) <= {"A", "B", "C"} for e in events if e["kind"] == "intent")
        assert sum(e["kind"] == "collision" for e in events) >= json.loads(lines[cells.index(c)])["contacts"]
    # What led to the collisions, from those timelines: every collision the KPIs counted is there.
    seen = experiment_cli("collisions", folder, "--json", tmp_path / "collisions.json")
    assert seen.returncode == 0, seen.stderr
    found = json.loads((tmp_path / "collisions.json").read_text())
    assert found["sessions"] == 3 and found["without_timeline"] == 0
    for name in ("detection", "tracking", "intent"):
        counted = sum(report["strategies"][name]["collisions"])
        assert found["summary"].get(name, {"collisions": 0})["collisions"] >= counted
    assert "3 sessions, 0 without a timeline" in seen.stdout

    # Run again: every session is done, so nothing runs and the same results come out.
    again = experiment("--quick", "--json", out, "--out", folder, timeout_s=60.0)
    assert again.returncode == 0, again.stderr
    assert "3 of 3 sessions done" in again.stdout and "starting the cell" not in again.stdout
    assert json.loads(out.read_text())["strategies"] == report["strategies"]
    assert json.loads(out.read_text())["wall_s"] >= report["wall_s"], "a resumed run adds the wall time before it"
    assert json.loads(out.read_text())["jobs"] == [2], "the invocation that ran the sessions; this one ran none"

    # --report-only reports what is there and runs nothing.
    only = experiment("--quick", "--report-only", "--out", folder, timeout_s=60.0)
    assert only.returncode == 0 and "the report of 3 of 3 sessions (3 runs)" in only.stdout, only.stderr

    # Other settings in the same folder are refused with the reason.
    other = experiment("--quick", "--runs", "2", "--out", folder, timeout_s=60.0)
    assert other.returncode != 0 and "other settings (runs)" in other.stderr


def test_the_worker_alone_picks_every_apple_with_the_arms_at_home_as_the_reference(tmp_path: Path) -> None:
    out, folder = tmp_path / "out.json", tmp_path / "exp"
    r = experiment("--quick", "--strategies", "detection,alone", "--json", out, "--out", folder, "--jobs", "2")
    assert r.returncode == 0, r.stdout + r.stderr
    report = json.loads(out.read_text())
    alone = report["strategies"]["alone"]
    assert alone["runs"] == 1 and alone["robot_apples"] == [0] and alone["collisions"] == [0]
    assert alone["finished"] == 1 and 5.0 < alone["cycle_time_s"][0] < 90.0, "the worker picks all 10 apples"
    saved = report["cycle_time_vs_alone"]
    assert set(saved) == {"detection"}
    detection = report["strategies"]["detection"]["cycle_time_s"][0]
    assert saved["detection"]["median_saved_s"] == pytest.approx(alone["cycle_time_s"][0] - detection, abs=2e-3)
    assert "Cycle time saved against the worker alone" in (folder / "report.md").read_text()
    # The arms never left home: the probe saw no arm's phase at all in the session of the worker alone.
    (cell,) = [c for c in (folder / "cells").iterdir()
               if "arms=[]" in json.loads((c / "run.json").read_text())["overrides"]["task"]]
    events = [json.loads(x) for x in (cell / "events.jsonl").read_text().splitlines()]
    assert not [e for e in events if e["kind"] == "task"] and [e for e in events if e["kind"] == "reset"]


@pytest.mark.parametrize("args, reason", [
    (["--strategies", "detection,psychic"], "strategies must be among detection, tracking, intent"),
    (["--participants", "a-b"], "participants are numbers and ranges"),
    (["--runs", "0"], "runs must be 1 or more"),
    (["--jobs", "0"], "jobs is a number of sessions at once, 1 or more"),
    (["--perception", "psychic"], "argument --perception: invalid choice: 'psychic'"),
])  # fmt: skip
def test_bad_settings_are_refused_with_the_reason(tmp_path: Path, args, reason) -> None:
    r = experiment(*args, "--out", tmp_path / "exp", timeout_s=60.0)
    assert r.returncode == 2 and reason in r.stderr, r.stderr


def test_a_run_cut_off_ends_its_session_and_a_new_one_continues_the_participant_s_runs(tmp_path: Path) -> None:
    folder = tmp_path / "exp"
    r = experiment("--participants", "1", "--runs", "2", "--strategies", "detection", "--max-run-s", "12", "--out", folder)
    assert r.returncode == 0, r.stdout + r.stderr
    runs = [json.loads(line) for line in (folder / "results.jsonl").read_text().splitlines()]
    # 12 s is too short for any run: each is cut off, and the second comes from a new session, seeded anew.
    assert [(x["run"], x["finished"]) for x in runs] == [(1, False), (2, False)]
    assert runs[0]["seed"] != runs[1]["seed"] and all(12.0 <= x["cycle_time_s"] < 12.2 for x in runs), runs
    assert "a new session goes on from run 2" in r.stdout and len(list((folder / "cells").iterdir())) == 2


def test_a_cell_whose_port_was_taken_before_it_bound_it_comes_up_on_another(tmp_path: Path, monkeypatch) -> None:
    import socket

    from services.experiment import runner

    # The race made certain: the first port the session picks is already another listener's.
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    picks = [f"tcp/127.0.0.1:{taken.getsockname()[1]}"]
    pick = runner.free_loopback_endpoint
    monkeypatch.setattr(runner, "free_loopback_endpoint", lambda: picks.pop() if picks else pick())
    settings = runner.Settings(deploy=str(ROOT / "deploy/cell.sim.yaml"), strategies=("detection",), participants=(0,),
                               runs=1, max_run_s=5.0)  # fmt: skip
    try:
        got = runner.run_session(settings, "detection", 0, tmp_path / "cells")
    finally:
        taken.close()
    assert [(r.run, r.finished) for r in got] == [(1, False)] and got[0].cycle_time_s >= 5.0
    first, second = sorted((tmp_path / "cells").iterdir())  # the cell that could not bind, and the one that ran
    assert not (first / "twin.log").exists() and (second / "twin.log").exists()


def _processes_of(run_dir: Path) -> list[int]:
    """Processes whose environment names ``run_dir`` as their run folder (the cell's services)."""
    from common.service import RUN_DIR_ENV

    needle = f"{RUN_DIR_ENV}={run_dir.resolve()}".encode()
    pids = []
    for env in Path("/proc").glob("[0-9]*/environ"):
        try:
            if needle in env.read_bytes().split(b"\0"):
                pids.append(int(env.parent.name))
        except OSError:
            continue
    return pids


def test_sigterm_stops_the_session_s_cell_and_keeps_what_is_done(tmp_path: Path) -> None:
    import signal
    import time

    folder = tmp_path / "exp"
    proc = subprocess.Popen([sys.executable, "-m", "common.cli", "experiment", "picking", "--quick", "--out", str(folder)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 180.0
        cell = None
        while time.monotonic() < deadline:  # until the first session's services are up
            cells = list((folder / "cells").glob("*")) if (folder / "cells").exists() else []
            if cells and (cells[0] / "task.log").exists() and "active" in (cells[0] / "task.log").read_text():
                cell = cells[0]
                break
            time.sleep(0.5)
        assert cell is not None, "the first session's cell did not come up"
        assert _processes_of(cell), "the cell's services are not found by their run folder"
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 130, out + err
    assert "interrupted" in err and "run again to resume" in err
    assert "failed" not in err  # stopped while its first run had not ended: nothing failed
    report = json.loads((folder / "report.json").read_text())  # the report of what a resume keeps: nothing yet
    assert report["sessions_done"] == 0 and report["strategies"]["detection"]["runs"] == 0 and report["wall_s"] > 0
    assert (cell / "run.json").exists() and _processes_of(cell) == []
