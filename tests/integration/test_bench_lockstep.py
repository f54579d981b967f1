"""The lockstep benchmark runs one experiment session through the CLI and accounts for its CPU by service."""

from __future__ import annotations

import json
import subprocess
import sys

SERVICES = {"twin", "perception", "intent", "safety", "planner", "arm", "task"}


def test_bench_lockstep_quick_measures_each_service_of_a_session(tmp_path):
    out = tmp_path / "lockstep.json"
    done = subprocess.run(
        [sys.executable, "-m", "common.cli", "bench", "lockstep", "--quick", "--json", str(out), "--out", str(tmp_path / "cells")],
        capture_output=True, text=True, timeout=400,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    report = json.loads(out.read_text())
    (session,) = report["sessions"]
    assert session["runs"] == 1 and session["steady"] is None, "one run: no steady part"
    assert 20.0 <= session["sim_s"] < 25.0, "cut off at 20 s of simulated time after the start signal"
    assert set(session["services"]) == SERVICES
    assert all(s["cpu_s"] > 0.5 for s in session["services"].values()), session["services"]
    sampled = sum(s["cpu_s"] for s in session["services"].values())
    assert 0.8 * session["cpu_s"] <= sampled <= session["cpu_s"] + 1e-6, (sampled, session["cpu_s"])
    assert abs(report["cpu_s_per_sim_s"] - session["cpu_s"] / session["sim_s"]) < 1e-9
    assert "CPU / sim" in done.stdout and "twin" in done.stdout
