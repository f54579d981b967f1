"""The twin benchmark runs through the CLI and writes the figures the issue names."""

from __future__ import annotations

import json
import subprocess
import sys

from twin.render import render_error


def test_bench_twin_quick_writes_every_figure(tmp_path):
    out = tmp_path / "twin.json"
    done = subprocess.run(
        [sys.executable, "-m", "common.cli", "bench", "twin", "--quick", "--json", str(out)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads(out.read_text())
    # Figures, not speeds: how fast is the benchmark's to say (a test on a loaded machine must not fail on it).
    assert report["physics_steps_per_s"] > 0
    assert report["freerun_realtime_factor"] > 0
    assert report["lockstep_realtime_factor"] > 0
    if render_error() is None:
        assert report["render_fps_320x240"] > 0 and report["render_fps_640x480"] > 0
        for key in ("robot_render_fps_full_meshes", "robot_render_fps_simplified_meshes", "rendered_realtime_factor",
                    "render_cpu_ms_project_shader", "render_cpu_ms_sapien_minimal"):
            assert report[key] > 0, key
        ratio = report["robot_render_fps_simplified_meshes"] / report["robot_render_fps_full_meshes"]
        assert abs(report["render_speedup_simplified_meshes"] - ratio) < 1e-9
        ratio = report["render_cpu_ms_project_shader"] / report["render_cpu_ms_sapien_minimal"]
        assert abs(report["render_cpu_ratio_project_to_sapien"] - ratio) < 1e-9
    else:
        assert report["render_fps_320x240"] is None and report["render_error"]
