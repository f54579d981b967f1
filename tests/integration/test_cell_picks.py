"""Issue 5's check, as a new user would run it: the default cell, worker and all, for 120 s (of the twin's
simulated clock), and the recording shows an apple that the robot put into one of its buffers. (60 s
were enough until the arms held for the worker in the way of their running motions: then 3 of 5 runs
picked one in 60 s, 3 of 4 in 90 s.)"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from common.layout import PICKING_V1
from tests.fixtures.recording import apples_in_robot_buffers, object_positions

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.timeout(700)
def test_the_default_cell_picks_an_apple_into_a_robot_buffer_next_to_the_worker(tmp_path, free_port):
    done = subprocess.run(
        [sys.executable, "-m", "common.cli", "up", "deploy/cell.sim.yaml", "--for", "120",
         "--listen", f"tcp/127.0.0.1:{free_port()}", "--run-dir", str(tmp_path)],
        cwd=REPO, capture_output=True, text=True, timeout=600,  # 120 s of simulated time: longer on a busy machine
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    [run] = list(tmp_path.iterdir())
    assert json.loads((run / "run.json").read_text())["ok"]
    states = object_positions(run / "recording.rrd")
    assert len(states) > 100  # the scene, all along
    in_buffers = [apples_in_robot_buffers(centres, PICKING_V1) for _, centres in states]
    assert in_buffers[0] == 0 and max(in_buffers) >= 1, (run / "task.log").read_text()[-3000:]
    # The worker was there and picking too: apples reached the worker's buffer.
    mine = PICKING_V1.worker_buffer
    assert any((((c[:, :2] - mine[:2]) ** 2).sum(axis=1) < 0.12**2).any() for _, c in states)
