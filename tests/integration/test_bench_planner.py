"""The planner benchmark runs through the CLI and writes the figures the issue names, for the planner's IK, its baseline
and pick planning."""

from __future__ import annotations

import json
import subprocess
import sys


def test_bench_planner_quick_writes_every_figure(tmp_path):
    out = tmp_path / "planner.json"
    done = subprocess.run(
        [sys.executable, "-m", "common.cli", "bench", "planner", "--quick", "--json", str(out)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads(out.read_text())
    for arm in ("left", "right"):
        ik = report["ik"][arm]
        assert ik["success_rate"] >= 0.95 and ik["median_ms"] > 0
        assert 0 <= ik["baseline"]["success_rate"] < ik["success_rate"] and ik["baseline"]["median_ms"] > 0
        # The Python run of the same IK takes the same steps: the same successes and iterations.
        assert ik["compiled"] is True
        assert ik["python"]["success_rate"] == ik["success_rate"]
        assert ik["python"]["median_iterations"] == ik["median_iterations"]
        assert ik["speedup_vs_python"] > 0 and ik["speedup_vs_baseline"] > 0
    planning = report["planning"]
    assert planning["success_rate"] >= 0.8 and planning["median_ms"] > 0 and planning["path_length_rad"] > 0
    assert set(report["targets"]) == {"ik_success_rate_min", "ik_median_ms_max", "planning_median_ms_max"}
    assert report["machine"]["cpu_count"] and report["robot"] == "baxter"
    check = report["path_check"]
    assert check["n"] == planning["success_rate"] * planning["n"] and 0 < check["median_ms"] <= check["p99_ms"]
    assert 0 <= check["blocked"] <= 1 and check["median_obstacles"] > 20, "the worker's limbs, now and ahead"
    assert check["same_answers"] is True, "the bounding capsules change no answer"
    assert check["exact"]["median_ms"] > 0 and check["speedup_vs_exact"] > 0
    assert "IK left" in done.stdout and "pick planning" in done.stdout and "path check" in done.stdout
