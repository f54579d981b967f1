"""The README's first command, as a new user runs it: the default cell comes up, records, and stops."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from rerun.chunk import RrdReader

from tests.fixtures.runs import killed_services_logs
from twin.render import render_error

REPO = Path(__file__).resolve().parents[2]


SERVICES = {"twin", "perception", "intent", "safety", "planner", "arm", "task", "recorder"}


@pytest.mark.parametrize(("robot", "deploy", "extra"), [
    ("baxter", "deploy/cell.sim.yaml", []),
    ("yumi", "deploy/cell.sim.yumi.yaml", ["--set", "twin.participant_seed=2"]),
    ("baxter", "deploy/cell.sim.yaml", ["--set", "perception.detector=classical"]),
])  # fmt: skip
def test_the_default_cell_runs_and_records_the_scene_worker_cameras_and_robot(robot, deploy, extra, tmp_path, free_port):
    port = free_port()
    done = subprocess.run(
        [sys.executable, "-m", "common.cli", "up", deploy, "--for", "20",
         "--listen", f"tcp/127.0.0.1:{port}", "--run-dir", str(tmp_path), *extra],
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr + killed_services_logs(tmp_path)
    [run] = list(tmp_path.iterdir())
    summary = json.loads((run / "run.json").read_text())
    assert summary["ok"] and set(summary["services"]) == SERVICES
    assert all(s["restarts"] == 0 for s in summary["services"].values())
    overrides = {}
    if extra:
        service, _, setting = extra[1].partition(".")
        overrides = {service: [setting]}
    assert summary.get("overrides", {}) == overrides
    twin_log = (run / "twin.log").read_text()
    assert f"robot {robot}, participant {2 if 'twin' in overrides else 3}," in twin_log
    for name in ("twin.log", "recorder.log", "supervisor.log", "recording.rrd"):
        assert (run / name).exists(), name
    paths = {str(c.entity_path) for c in RrdReader(run / "recording.rrd").store().schema().component_columns()}
    expected = {
        "/world/scene/bench/boxes", "/world/scene/areas/boxes", "/world/scene/objects/spheres",
        "/world/scene/robot/links", "/world/scene/worker/links",
        "/world/human/1/joints", "/world/human/hands/left",
        "/cell/robot/left/position_rad", "/cell/robot/right/position_rad",
    }  # fmt: skip
    detector = "classical" if "perception" in overrides else "oracle"
    if render_error() is None:
        expected |= {"/world/cameras/kinect/image/rgb", "/world/cameras/kinect/image/depth", "/world/cameras/kinect",
                     f"/world/objects/{detector}"}  # fmt: skip
    else:
        assert "no renderer" in (run / "twin.log").read_text()
        expected |= {"/world/objects/oracle"} if detector == "oracle" else set()
    assert expected <= paths, sorted(expected - paths)
