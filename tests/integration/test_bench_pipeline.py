"""The pipeline benchmark runs the default cell through the CLI and writes every stage's figures."""

from __future__ import annotations

import json
import subprocess
import sys

from twin.render import render_error


def test_bench_pipeline_quick_writes_every_stage(tmp_path):
    out = tmp_path / "pipeline.json"
    done = subprocess.run(
        [sys.executable, "-m", "common.cli", "bench", "pipeline", "--quick", "--json", str(out)],
        capture_output=True, text=True, timeout=400,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads(out.read_text())
    cell = report["detectors"]["oracle"]
    stages = cell["stages"]
    # Every skeleton frame measured is followed by a verdict, later than its capture (rates are the
    # benchmark's figures, not asserted: the machine may be busy).
    assert stages["skeleton"]["n"] > 0 and stages["safety"]["n"] >= stages["skeleton"]["n"] * 0.9
    assert 0.0 < report["frame_to_flag_p50_ms"] <= report["frame_to_flag_p99_ms"]
    assert stages["intent"]["n"] > 0 and stages["perception"]["n"] > 0
    if render_error() is None:
        assert report["camera_hz"] > 0 and stages["camera"]["p50"] > 0
    for stage in ("camera", "perception", "skeleton", "intent", "safety"):
        assert {"rate_hz", "p50", "p99", "n"} <= set(stages[stage]), stage
