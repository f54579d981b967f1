"""The supervisor over real processes and real Zenoh on loopback: start, watch, restart, give up, stop.

Each test writes its own deploy file (a unique cell, ``bus.listen`` on a free loopback port, the run
folder in tmp_path). Most run the Supervisor in a thread of the test (the ``supervise`` fixture); the
``hrcell up`` tests run the CLI as a subprocess. A probe bus (``cell_bus``) connects to the cell to see
liveliness tokens and Health messages (their ``pid`` says which process is which).
"""

from __future__ import annotations

import json
import logging
import os
import re
import signal
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

import pytest

import proto
from proto import topics

pytestmark = pytest.mark.timeout(120)

HRCELL = str(Path(sys.executable).parent / "hrcell")
TICKER = "tests.fixtures.ticker"
RECORDER = "services.recorder"


def ticker(name="ticker", *, policy="on-failure", max_restarts=3, delay_s=0.2, **config):
    return {
        "name": name,
        "module": TICKER,
        "restart": {"policy": policy, "max_restarts": max_restarts, "delay_s": delay_s},
        "config": {"rate_hz": 10, **config},
    }


def recorder(name="recorder"):
    return {"name": name, "module": RECORDER, "restart": {"policy": "on-failure", "delay_s": 0.2}, "inputs": {"all": "*"}}


# --------------------------------------------------------------------------------------------------
# Helpers: the supervisor's log, run.json, liveliness and health


LOG_LINE = re.compile(r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) (\w+) (\S+): (.*)$")


def log_lines(run_dir: Path) -> list[tuple[float, str, str]]:
    """(wall-clock time, level, message) of each line of supervisor.log."""
    out = []
    for line in (run_dir / "supervisor.log").read_text().splitlines():
        m = LOG_LINE.match(line)
        if m:
            t = datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp()  # local time, as logged
            out.append((t, m.group(2), m.group(4)))
    return out


def messages(run_dir: Path) -> list[str]:
    return [msg for _, _, msg in log_lines(run_dir)]


def run_json(run_dir: Path) -> dict:
    return json.loads((run_dir / "run.json").read_text())


def alive_names(bus, cell: str) -> set[str]:
    return {p[1] for p in (topics.parse_alive_key(k) for k in bus.alive(topics.alive_pattern(cell), timeout_s=0.5)) if p}


class HealthWatch:
    """Every Health of the cell, by service: the pids seen and their states."""

    def __init__(self, bus, cell: str):
        self.seen: list[proto.Health] = []
        bus.subscribe(topics.stream_pattern(cell, None, topics.HEALTH), proto.Health, callback=self._on)

    def _on(self, key: str, msg: proto.Health) -> None:
        self.seen.append(msg)

    def pids(self, service: str, state=proto.LifecycleState.ACTIVE) -> list[int]:
        out = []
        for m in list(self.seen):
            if m.service == service and m.state == state and m.pid not in out:
                out.append(m.pid)
        return out


def pid_exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def status(pid: int) -> str:
    """The state letter of /proc/PID/stat (R, S, T for stopped, Z for zombie), or '' if gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return ""


def find_run_dir(stdout: str) -> Path:
    m = re.search(r"logs in (\S+);", stdout)
    assert m, f"hrcell up did not say where its run folder is:\n{stdout}"
    return Path(m.group(1))


# --------------------------------------------------------------------------------------------------
# (a) start, alive, stop in reverse order


def test_a_cell_starts_becomes_alive_and_stops_cleanly_in_reverse_order(cell_file, supervise, cell_bus, wait_until):
    cf = cell_file([ticker(), recorder()])
    run = supervise(cf)
    bus = cell_bus(cf.cell, cf.endpoint)
    health = HealthWatch(bus, cf.cell)
    assert wait_until(lambda: alive_names(bus, cf.cell) >= {"ticker", "recorder"}, 30.0, 0.1), messages(run.run_dir)
    assert wait_until(lambda: health.pids("ticker") and health.pids("recorder"), 10.0)
    pids = {name: health.pids(name) for name in ("ticker", "recorder")}
    assert pids == {"ticker": [run.proc("ticker").popen.pid], "recorder": [run.proc("recorder").popen.pid]}
    time.sleep(1.5)  # run a little while, both up
    assert run.finish() == 0

    d = run.run_dir
    assert d.parent == cf.run_dir and cf.cell in d.name
    names = {p.name for p in d.iterdir()}
    assert {"ticker.log", "recorder.log", "supervisor.log", "deploy.yaml", "run.json"} <= names
    assert (d / "deploy.yaml").read_text() == cf.path.read_text()
    assert "active" in (d / "ticker.log").read_text()
    assert "recording" in (d / "recorder.log").read_text()

    log = messages(d)
    started = [m for m in log if m.startswith("started ")]
    stopped = [m for m in log if m.startswith("stopped ")]
    assert [m.split()[1] for m in started] == ["ticker", "recorder"], "started in the order of the file"
    assert [m.split()[1] for m in stopped] == ["recorder", "ticker"], "stopped in reverse order"
    assert all("cleanly" in m for m in stopped), stopped
    assert not [m for m in log if "giving up" in m or "restarting" in m]

    summary = run_json(d)
    assert summary["cell"] == cf.cell
    assert summary["ok"] is True
    assert summary["recording_id"] == run.sup.recording_id
    assert set(summary["services"]) == {"ticker", "recorder"}
    for name, s in summary["services"].items():
        assert s == {"module": TICKER if name == "ticker" else RECORDER, "log": f"{name}.log", "restarts": 0,
                     "gave_up": False, "exit_codes": [0]}  # fmt: skip
    for pid in pids["ticker"] + pids["recorder"]:
        assert not pid_exists(pid), f"pid {pid} still there after the run"
    assert wait_until(lambda: not alive_names(bus, cf.cell), 5.0)


def test_supervisor_log_is_complete_whatever_the_host_process_logging(cell_file, supervise, wait_until):
    # supervisor.log is a run artifact: its "started" and "stopped" lines belong in it even when the
    # Supervisor runs inside a program that never configured logging (Python's default: WARNING).
    cf = cell_file([ticker()])
    root, hrcell_log = logging.getLogger(), logging.getLogger("hrcell")
    root_level = root.level
    hrcell_log.setLevel(logging.NOTSET)  # undo what the fixture did: a host that configured nothing
    root.setLevel(logging.WARNING)
    try:
        run = supervise(cf)
        assert wait_until(lambda: run.is_alive("ticker"), 30.0, 0.05)
        assert run.finish() == 0
    finally:
        root.setLevel(root_level)
    log = messages(run.run_dir)
    assert any(m.startswith("started ticker") for m in log), log
    assert any(m.startswith("stopped ticker") for m in log), log


def test_supervisors_running_at_once_in_one_process_each_log_their_own_run(cell_file, supervise, wait_until):
    # hrcell experiment --jobs 2 runs two Supervisors in threads of one process, on the same "hrcell"
    # logger: each supervisor.log must hold its own run's lines, not the other's as well.
    runs = [supervise(cell_file([ticker()])) for _ in range(2)]
    assert wait_until(lambda: all(r.is_alive("ticker") for r in runs), 30.0, 0.05)
    logging.getLogger("hrcell.elsewhere").warning("a line of no supervisor's")
    pids = [r.proc("ticker").popen.pid for r in runs]
    assert [r.finish() for r in runs] == [0, 0]
    for r, pid, other in zip(runs, pids, reversed(runs)):
        log = messages(r.run_dir)
        assert f"run folder {r.run_dir}" in log and not any(str(other.run_dir) in m for m in log), log
        assert [m for m in log if m.startswith("started ticker")] == [f"started ticker (pid {pid}): {TICKER}"], log
        assert sum(m.startswith("stopped ticker") for m in log) == 1, log
        assert "a line of no supervisor's" in log, log  # nothing the process logs elsewhere is lost


# --------------------------------------------------------------------------------------------------
# (b)-(e) crashes, give-up, policy never, hangs


def test_a_killed_service_is_restarted_within_2_s_and_becomes_alive_again(cell_file, supervise, cell_bus, wait_until):
    cf = cell_file([ticker(policy="on-failure", delay_s=0.2)])
    run = supervise(cf)
    bus = cell_bus(cf.cell, cf.endpoint)
    health = HealthWatch(bus, cf.cell)
    assert wait_until(lambda: health.pids("ticker"), 30.0, 0.05), messages(run.run_dir)
    [old] = health.pids("ticker")
    assert wait_until(lambda: "ticker" in alive_names(bus, cf.cell), 10.0, 0.1)

    killed_at = time.time()
    os.kill(old, signal.SIGKILL)
    assert wait_until(lambda: len(health.pids("ticker")) == 2, 20.0, 0.05), messages(run.run_dir)
    new = health.pids("ticker")[1]
    assert new != old and pid_exists(new) and not pid_exists(old)
    assert wait_until(lambda: "ticker" in alive_names(bus, cf.cell), 10.0, 0.1), "not alive again"
    assert run.proc("ticker").restarts == 1

    lines = log_lines(run.run_dir)
    ended = [(t, m) for t, _, m in lines if m.startswith("ticker ended")]
    starts = [(t, m) for t, _, m in lines if m.startswith("started ticker")]
    assert len(ended) == 1 and "signal 9" in ended[0][1] and "restarting" in ended[0][1], ended
    assert len(starts) == 2 and f"(pid {new})" in starts[1][1]
    # The log has milliseconds, truncated: a restart logged at t happened before t + 0.001.
    assert starts[1][0] - ended[0][0] <= 2.0
    assert starts[1][0] - killed_at <= 2.0, f"restarted {starts[1][0] - killed_at:.2f} s after the kill"

    assert run.finish() == 0
    s = run_json(run.run_dir)["services"]["ticker"]
    assert s["restarts"] == 1 and s["gave_up"] is False
    assert s["exit_codes"] == [-9, 0]


def test_a_service_that_keeps_crashing_is_given_up_after_max_restarts(cell_file, supervise, wait_until):
    cf = cell_file([ticker(crash_after_s=0.5, max_restarts=2, delay_s=0.2)])
    run = supervise(cf, duration_s=60)
    code = run.wait(60)  # every service ended: the run ends by itself
    assert code != 0
    log = messages(run.run_dir)
    giving_up = [m for m in log if "giving up" in m]
    assert len(giving_up) == 1, log
    assert giving_up[0].startswith("ticker ended (exit code 3); giving up after 2 restarts")
    assert len([m for m in log if m.startswith("started ticker")]) == 3
    assert len([m for m in log if "restarting in" in m]) == 2
    summary = run_json(run.run_dir)
    assert summary["ok"] is False
    assert summary["services"]["ticker"]["restarts"] == 2
    assert summary["services"]["ticker"]["gave_up"] is True
    assert summary["services"]["ticker"]["exit_codes"] == [3, 3, 3]
    assert "crashing on purpose" in (run.run_dir / "ticker.log").read_text()


def test_restart_policy_never_leaves_a_crashed_service_down(cell_file, supervise):
    cf = cell_file([ticker(policy="never", crash_after_s=0.5)])
    run = supervise(cf, duration_s=60)
    assert run.wait(60) != 0
    log = messages(run.run_dir)
    assert len([m for m in log if m.startswith("started ticker")]) == 1
    assert [m for m in log if "not restarting" in m] == ["ticker ended (exit code 3); restart policy never: not restarting"]
    s = run_json(run.run_dir)["services"]["ticker"]
    assert s["restarts"] == 0 and s["gave_up"] is False and s["exit_codes"] == [3]


def test_policy_always_restarts_a_clean_exit_and_on_failure_does_not(cell_file, supervise, cell_bus, wait_until):
    # SIGTERM to a service itself: it stops cleanly (exit code 0), as if it had finished its work.
    cf = cell_file([ticker("keeper", policy="always"), ticker("quitter", policy="on-failure")])
    run = supervise(cf)
    bus = cell_bus(cf.cell, cf.endpoint)
    health = HealthWatch(bus, cf.cell)
    assert wait_until(lambda: health.pids("keeper") and health.pids("quitter"), 30.0, 0.05), messages(run.run_dir)
    os.kill(health.pids("keeper")[0], signal.SIGTERM)
    os.kill(health.pids("quitter")[0], signal.SIGTERM)
    assert wait_until(lambda: len(health.pids("keeper")) == 2, 20.0, 0.05), messages(run.run_dir)
    assert wait_until(lambda: run.proc("quitter").popen is None, 5.0, 0.05)
    time.sleep(0.5)  # well past quitter's restart delay: it stays down
    assert len(health.pids("quitter")) == 1 and run.proc("quitter").restarts == 0
    assert run.thread.is_alive(), "keeper still runs: so does the supervisor"
    assert run.finish() == 0, "clean exits are no failure"
    log = messages(run.run_dir)
    assert "quitter ended (exit code 0); restart policy on-failure: not restarting" in log
    assert any(m.startswith("keeper ended (exit code 0); restarting in 0.2 s") for m in log), log
    services = run_json(run.run_dir)["services"]
    assert services["keeper"]["restarts"] == 1 and services["keeper"]["exit_codes"] == [0, 0]
    assert services["quitter"]["restarts"] == 0 and services["quitter"]["exit_codes"] == [0]


def test_on_failure_restarts_only_the_crashed_service(cell_file, supervise, cell_bus, wait_until):
    cf = cell_file([ticker("steady"), ticker("crashy", crash_after_s=0.5, max_restarts=1)])
    run = supervise(cf)
    bus = cell_bus(cf.cell, cf.endpoint)
    health = HealthWatch(bus, cf.cell)
    assert wait_until(lambda: run.proc("crashy") is not None and run.proc("crashy").gave_up, 30.0, 0.05), messages(run.run_dir)
    assert run.thread.is_alive(), "a service still runs: so does the supervisor"
    assert wait_until(lambda: health.pids("steady"), 10.0, 0.05)
    assert len(health.pids("steady")) == 1, "never restarted"
    assert wait_until(lambda: "steady" in alive_names(bus, cf.cell), 10.0, 0.1)
    assert run.finish() != 0, "a service given up makes the run fail"
    services = run_json(run.run_dir)["services"]
    assert services["steady"]["restarts"] == 0 and services["steady"]["exit_codes"] == [0]
    assert services["crashy"]["restarts"] == 1 and services["crashy"]["exit_codes"] == [3, 3]


def test_a_hung_service_is_killed_for_missing_health_and_restarted(cell_file, supervise, cell_bus, wait_until):
    cf = cell_file([ticker(hang_after_s=1.0, max_restarts=1, delay_s=0.2)])
    run = supervise(cf, duration_s=60, hang_timeout_s=1.5, stop_timeout_s=1.0)
    bus = cell_bus(cf.cell, cf.endpoint)
    health = HealthWatch(bus, cf.cell)
    assert wait_until(lambda: health.pids("ticker"), 30.0, 0.05), messages(run.run_dir)
    [first] = health.pids("ticker")
    assert wait_until(lambda: status(first) == "T", 10.0, 0.05), "the ticker never hung (SIGSTOP)"
    # Killed, restarted, healthy again: a second process reports ACTIVE.
    assert wait_until(lambda: len(health.pids("ticker")) == 2, 20.0, 0.05), messages(run.run_dir)
    assert not pid_exists(first)
    # The restarted one hangs too; max_restarts 1: killed again and given up, and the run ends.
    assert run.wait(30) != 0
    log = messages(run.run_dir)
    silent = [m for m in log if m.startswith("ticker sent no health for")]
    assert len(silent) == 2, log
    assert all("killing it" in m for m in silent)
    assert len([m for m in log if m.startswith("ticker ended (signal 9)")]) == 2
    s = run_json(run.run_dir)["services"]["ticker"]
    assert s["restarts"] == 1 and s["gave_up"] is True and s["exit_codes"] == [-9, -9]
    assert "hanging on purpose" in (run.run_dir / "ticker.log").read_text()


def test_a_service_that_does_not_stop_is_killed_once_it_has_written_its_threads_stacks(cell_file, supervise):
    cf = cell_file([ticker(stuck_on_stop=True)])
    run = supervise(cf, duration_s=1.0, stop_timeout_s=1.0)
    assert run.wait(30) != 0, "a service killed at the stop makes the run fail"
    log = messages(run.run_dir)
    assert "stopped ticker by SIGKILL after 1 s (its threads' stacks at the end of ticker.log)" in " ".join(log), log
    text = (run.run_dir / "ticker.log").read_text()
    stuck = text[text.index("stuck on purpose"):]
    assert "most recent call first" in stuck and "_stuck_until_killed" in stuck, text[-2000:]
    assert run_json(run.run_dir)["services"]["ticker"]["exit_codes"] == [-9]


def test_a_hung_service_is_killed_even_after_its_session_lease_expired(cell_file, supervise, wait_until):
    # A SIGSTOPped service stops answering Zenoh keep-alives too: once its lease (here 1 s, Zenoh's
    # default is 10 s, as is hrcell up's --hang-timeout) expires, its liveliness token goes. It is still
    # hung, and still has to be killed and restarted when hang_timeout_s passes without health.
    lease = ["transport/link/tx/lease:1000", "transport/link/tx/keep_alive:4"]
    cf = cell_file([ticker(hang_after_s=1.0, max_restarts=1, delay_s=0.2)], bus={"cfg": lease})
    run = supervise(cf, duration_s=60, hang_timeout_s=3.0, stop_timeout_s=1.0)
    assert wait_until(lambda: run.is_alive("ticker"), 30.0, 0.05), messages(run.run_dir)
    first = run.proc("ticker").popen.pid
    assert wait_until(lambda: status(first) == "T", 10.0, 0.05), "the ticker never hung (SIGSTOP)"
    killed = wait_until(lambda: not pid_exists(first), 3.0 + 4.0, 0.1)
    log = messages(run.run_dir)
    assert killed, f"the hung ticker (pid {first}) was never killed; supervisor.log:\n" + "\n".join(log)
    assert any(m.startswith("ticker sent no health") for m in log)
    assert wait_until(lambda: run.proc("ticker").restarts == 1, 5.0, 0.05)


# --------------------------------------------------------------------------------------------------
# (f), (g) hrcell up


def test_hrcell_up_for_a_while_exits_0(cell_file, spawn):
    cf = cell_file([ticker()])
    p = spawn([HRCELL, "up", cf.path, "--for", "3"], name="up")
    assert p.wait(60) == 0, p.out() + p.err()
    run_dir = find_run_dir(p.out())
    assert run_dir.parent == cf.run_dir
    assert "(ok)" in p.out()
    assert any(m == "ran for 3.0 s: stopping" for m in messages(run_dir))
    assert run_json(run_dir)["services"]["ticker"]["exit_codes"] == [0]


def test_hrcell_up_for_counts_from_when_every_service_is_alive(cell_file, spawn):
    cf = cell_file([ticker(), ticker("slow", configure_s=3.0)])
    p = spawn([HRCELL, "up", cf.path, "--for", "2"], name="up")
    assert p.wait(60) == 0, p.out() + p.err()
    run_dir = find_run_dir(p.out())
    said = messages(run_dir)
    assert any(m.startswith("every service is alive after ") and m.endswith("running for 2.0 s") for m in said), said
    assert run_json(run_dir)["duration_s"] >= 5.0, "the slow start-up is not part of the 2 s"


def test_hrcell_up_run_dir_flag_chooses_the_parent_folder(cell_file, spawn, tmp_path):
    cf = cell_file([ticker()])
    elsewhere = tmp_path / "elsewhere"
    p = spawn([HRCELL, "up", cf.path, "--for", "1", "--run-dir", elsewhere], name="up")
    assert p.wait(60) == 0, p.out() + p.err()
    assert find_run_dir(p.out()).parent == elsewhere
    assert (find_run_dir(p.out()) / "run.json").exists()


def test_hrcell_up_refuses_a_broken_file_with_file_line_reason_and_starts_nothing(cell_file, spawn, leftover_pids, tmp_path):
    cf = cell_file([ticker(), recorder()])
    text = cf.path.read_text()
    lines = text.splitlines()
    bad_policy = next(i for i, line in enumerate(lines) if "policy: on-failure" in line) + 1
    text = text.replace("policy: on-failure", "policy: sometimes", 1)
    text = text.replace("module: services.recorder", "module: services.nonexistent")
    bad_module = next(i for i, line in enumerate(text.splitlines()) if "services.nonexistent" in line) + 1
    cf.path.write_text(text)

    p = spawn([HRCELL, "up", cf.path, "--for", "5"], name="up")
    assert p.wait(60) not in (0, None)
    err = p.err()
    assert f"{cf.path}:{bad_policy}: " in err and "'sometimes'" in err, err
    assert f"{cf.path}:{bad_module}: " in err and "services.nonexistent" in err, err
    assert not cf.run_dir.exists(), "no run folder: nothing was started"
    assert leftover_pids(f"{tmp_path}/") == []


def test_hrcell_up_refuses_bad_flags(cell_file):
    cf = cell_file([ticker()])
    for args, word in ((["--for", "0"], "--for"), (["--for", "-3"], "--for"), (["--hang-timeout", "0"], "--hang-timeout"),
                       (["--machine", "nowhere"], "'nowhere'")):  # fmt: skip
        r = subprocess.run([HRCELL, "up", str(cf.path), *args], capture_output=True, text=True, timeout=60)
        assert r.returncode != 0, args
        assert word in r.stderr, (args, r.stderr)
    assert not cf.run_dir.exists()


def up_with_ticker_and_recorder(cell_file, spawn, cell_bus, wait_until):
    """``hrcell up`` of a ticker and a recorder, once both are active: the process and the services' pids."""
    cf = cell_file([ticker(), recorder()])
    p = spawn([HRCELL, "up", cf.path], name="up")
    health = HealthWatch(cell_bus(cf.cell, cf.endpoint), cf.cell)
    assert wait_until(lambda: health.pids("ticker") and health.pids("recorder"), 30.0, 0.1), p.out() + p.err()
    return p, health.pids("ticker") + health.pids("recorder")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_to_hrcell_up_stops_everything_cleanly(cell_file, spawn, cell_bus, wait_until, leftover_pids, tmp_path, sig):
    p, pids = up_with_ticker_and_recorder(cell_file, spawn, cell_bus, wait_until)
    assert len(pids) == 2 and all(pid_exists(pid) for pid in pids)
    assert sorted(leftover_pids(f"{tmp_path}/")) == sorted([p.pid, *pids])

    p.send_signal(sig)
    assert p.wait(30) == 0, p.out() + p.err()
    for pid in pids:
        assert not pid_exists(pid), f"service pid {pid} outlived hrcell up"
    assert leftover_pids(f"{tmp_path}/") == []
    run_dir = find_run_dir(p.out())
    log = messages(run_dir)
    assert f"signal {int(sig)}: stopping" in log
    assert [m.split()[1] for m in log if m.startswith("stopped ")] == ["recorder", "ticker"]
    summary = run_json(run_dir)
    assert summary["ok"] is True
    assert all(s["exit_codes"] == [0] for s in summary["services"].values())
    assert (run_dir / "recording.rrd").stat().st_size > 0


def test_services_stop_when_their_supervisor_is_killed_outright(cell_file, spawn, cell_bus, wait_until, leftover_pids,
                                                                 tmp_path):  # fmt: skip
    p, pids = up_with_ticker_and_recorder(cell_file, spawn, cell_bus, wait_until)
    p.kill()  # SIGKILL: the supervisor cannot stop them
    p.wait(10)
    assert wait_until(lambda: not any(pid_exists(pid) and status(pid) != "Z" for pid in pids), 15.0, 0.2), (
        f"services outlived their killed supervisor: {[pid for pid in pids if pid_exists(pid)]}")
    assert leftover_pids(f"{tmp_path}/") == []
