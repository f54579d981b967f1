"""The pipeline benchmark runs the default cell through the CLI and writes every stage's figures, for the
detectors asked for (all three by default, the oracle alone with ``--quick``)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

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
    # The twin's clock over the window's wall time: a real-time twin never runs ahead of the wall clock
    # (1.5: the window's edges), and it advances. How far below 1 it falls is the benchmark's figure,
    # not asserted: the busy 2-core CI machine once gave 0.496, where 0.8 is usual.
    assert 0.1 < report["real_time_factor"] < 1.5
    if render_error() is None:
        assert report["camera_hz"] > 0 and stages["camera"]["p50"] > 0
    for stage in ("camera", "perception", "skeleton", "intent", "safety"):
        assert {"rate_hz", "p50", "p99", "n"} <= set(stages[stage]), stage


def _ran(monkeypatch, *args: str, overrides: list | None = None) -> list[str]:
    """The detectors ``bench.pipeline`` brings a cell up for (and the overrides it passes, into
    ``overrides``), with the cell itself left out."""
    from bench import pipeline

    ran: list[str] = []

    def fake_cell(detector: str, seconds: float, cell_overrides: list[str] = ()) -> dict:
        ran.append(detector)
        if overrides is not None:
            overrides.append(list(cell_overrides))
        stage = {"rate_hz": 1.0, "p50": 1.0, "p99": 2.0, "n": 1}
        return {"detector": detector, "stages": dict.fromkeys(pipeline.STAGES, stage), "camera_hz": 1.0,
                "frame_to_flag_p50_ms": 1.0, "frame_to_flag_p99_ms": 2.0, "real_time_factor": 1.0,
                "run_dir": ""}  # fmt: skip

    monkeypatch.setattr(pipeline, "run_cell", fake_cell)
    assert pipeline.main(list(args)) == 0
    return ran


def test_a_full_run_measures_every_detector_and_quick_the_oracle_only(monkeypatch, capsys):
    assert _ran(monkeypatch) == ["oracle", "classical", "learned"]
    assert _ran(monkeypatch, "--quick") == ["oracle"]
    assert _ran(monkeypatch, "--detectors", "learned") == ["learned"]


def test_an_unknown_detector_is_refused_with_the_choices(monkeypatch, capsys):
    with pytest.raises(SystemExit) as stopped:
        _ran(monkeypatch, "--detectors", "oracle,psychic")
    assert stopped.value.code == 2
    assert "--detectors: psychic is not oracle, classical or learned" in capsys.readouterr().err


def test_set_passes_config_overrides_to_the_cell_and_a_bad_one_is_refused_with_its_reason(monkeypatch, capsys):
    passed: list = []
    _ran(monkeypatch, "--quick", "--set", "twin.render_niceness=0", "--set", "twin.camera.rate_hz=30",
         overrides=passed)  # fmt: skip
    assert passed == [["twin.render_niceness=0", "twin.camera.rate_hz=30"]]
    with pytest.raises(SystemExit) as stopped:
        _ran(monkeypatch, "--quick", "--set", "twin.render_niceness=25")
    assert stopped.value.code == 2
    assert "render_niceness must be 0 to 19" in capsys.readouterr().err
