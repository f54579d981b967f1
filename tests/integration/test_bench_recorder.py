"""The recorder benchmark runs end to end and writes its figures."""

from __future__ import annotations

import json
import subprocess
import sys

from bench.recorder import RATES_HZ


def test_bench_recorder_quick_writes_the_cost_of_every_message_type(tmp_path):
    out = tmp_path / "recorder.json"
    done = subprocess.run([sys.executable, "-m", "bench.recorder", "--quick", "--json", str(out)],
                          capture_output=True, text=True, timeout=240)  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads(out.read_text())
    assert report["benchmark"] == "recorder" and report["machine"]["cpu_count"] >= 1
    rows = {r["message"]: r for r in report["messages"]}
    assert set(rows) == set(RATES_HZ)
    for name, r in rows.items():
        assert r["n"] == 200 and r["cpu_us"] > 0 and r["rate_hz"] == RATES_HZ[name]
        assert abs(r["core_percent"] - r["cpu_us"] * r["rate_hz"] / 1e4) < 1e-9
    assert abs(report["core_percent_total"] - sum(r["core_percent"] for r in rows.values())) < 1e-9
    # A skeleton (25 joints and their bones) costs more than a joint state, which gives samples alone.
    assert rows["skeleton"]["cpu_us"] > rows["joint_state"]["cpu_us"]
    assert "% of one core" in done.stdout


def test_bench_recorder_refuses_no_messages():
    done = subprocess.run([sys.executable, "-m", "bench.recorder", "--messages", "0"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "--messages must be 1 or more" in done.stderr
