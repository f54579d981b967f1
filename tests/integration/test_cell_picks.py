"""Issue 5's check, as a new user would run it: the default cell, worker and all, until the robot has put
an apple into one of its buffers (at most ``MAX_S`` of the twin's simulated clock), then stopped with
Ctrl-C; the recording shows that apple, and the worker picking too.

How long that takes depends on the worker: under the intent strategy the arms keep off the areas its
hands are in or headed for, and the worker, as fast as a person, clears a run of 10 apples in about 25 s.
With the default deploy file's worker (participant 3), in four real-time runs (2026-12-24), the robot's
first apple came 30-35 s after the start (wall clock), and 4-5 came in 75 s of simulated time; with
participant 1 (the default before) it came after 35-130 s in 5 of 11 runs and not at all in the other 6.
The test waits for it rather than for a fixed time."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import proto
from common.layout import PICKING_V1
from proto import topics
from tests.fixtures.recording import apples_in_robot_buffers, object_positions
from tests.fixtures.runs import killed_services_logs

REPO = Path(__file__).resolve().parents[2]
MAX_S = 600.0
"""The cell's longest run, s of simulated time (then the test fails: no pick): many times the 30-35 s
that the first pick took."""
SETTLE_S = 1.5
"""After the pick, the cell runs this much longer before it is stopped (wall clock, s)."""
SCENE_GAP_S = 5.0
"""The longest hole in the recorded scene states (capture time, s): 50 of the twin's 10 Hz periods; 1.6 s
was the longest in a run on 2 cores (2026-12-24)."""


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


@pytest.mark.timeout(1200)
def test_the_default_cell_picks_an_apple_into_a_robot_buffer_next_to_the_worker(tmp_path, free_port, cell_bus, wait_until):
    port = free_port()
    up = subprocess.Popen(
        [sys.executable, "-m", "common.cli", "up", "deploy/cell.sim.yaml", "--for", str(MAX_S),
         "--listen", f"tcp/127.0.0.1:{port}", "--run-dir", str(tmp_path)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        assert wait_until(lambda: _listening(port) or up.poll() is not None, timeout_s=60), "no supervisor endpoint"
        picked: list[proto.ArmTask] = []
        bus = cell_bus("sim", f"tcp/127.0.0.1:{port}")
        bus.subscribe(bus.key(topics.TASK_STATUS, service="task"), proto.TaskStatus, qos=topics.Qos.COMMAND,
                      callback=lambda k, m: picked.extend(a for a in m.arms if a.picks_done >= 1))  # fmt: skip
        while up.poll() is None and not picked:
            time.sleep(0.5)
        if picked:
            time.sleep(SETTLE_S)
            up.send_signal(signal.SIGINT)
        out, _ = up.communicate(timeout=900)
    finally:
        if up.poll() is None:
            up.kill()
            up.communicate()
    assert up.returncode == 0, out + killed_services_logs(tmp_path)
    [run] = list(tmp_path.iterdir())
    task_log = (run / "task.log").read_text()
    assert picked, f"no pick in {MAX_S:.0f} s: {task_log[-3000:]}"
    assert json.loads((run / "run.json").read_text())["ok"]
    states = object_positions(run / "recording.rrd")
    # The scene, all along: the twin sends it at 10 Hz of its clock, fewer when it runs behind real time
    # (a slow machine), so the check is on coverage, not on a count: no hole of SCENE_GAP_S, at least 1 Hz.
    times_s = np.array([t for t, _ in states], float) * 1e-9
    span_s = times_s[-1] - times_s[0] if len(states) else 0.0
    assert span_s > 5.0 and len(states) >= span_s, (len(states), span_s)
    assert np.diff(times_s).max() < SCENE_GAP_S, np.diff(times_s).max()
    in_buffers = [apples_in_robot_buffers(centres, PICKING_V1) for _, centres in states]
    assert in_buffers[0] == 0 and max(in_buffers) >= 1, task_log[-3000:]
    # The worker was there and picking too: apples reached the worker's buffer.
    mine = PICKING_V1.worker_buffer
    assert any((((c[:, :2] - mine[:2]) ** 2).sum(axis=1) < 0.12**2).any() for _, c in states)
