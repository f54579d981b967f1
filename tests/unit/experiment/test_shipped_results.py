"""The experiment results shipped in the repository: each folder's report says what its runs say (a
report written again from its ``results.jsonl`` gives the same table, reductions and p-values), and each
folder holds every run its settings planned."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from services.experiment.kpi import RunResult
from services.experiment.report import summarise

ROOT = Path(__file__).resolve().parents[3] / "services" / "experiment"
FOLDERS = sorted(p.parent for p in ROOT.glob("results*/report.json"))


def test_the_shipped_folders_are_found():
    assert {p.name for p in FOLDERS} >= {"results", "results-contact", "results-classical"}


@pytest.mark.parametrize("folder", FOLDERS, ids=lambda p: p.name)
def test_a_shipped_report_is_what_its_runs_say(folder: Path):
    report = json.loads((folder / "report.json").read_text())
    settings = json.loads((folder / "settings.json").read_text())
    results = [RunResult(**json.loads(line)) for line in (folder / "results.jsonl").read_text().splitlines() if line]
    planned = {(s, p, r) for s in settings["strategies"] for p in settings["participants"] for r in range(1, settings["runs"] + 1)}
    assert {(r.strategy, r.participant, r.run) for r in results} == planned, "every planned run, once"
    assert len(results) == len(planned)
    assert {r.perception for r in results} == {settings["perception"]} == {report["perception"]}
    again = summarise(results, settings)
    assert again["settings"] == report["settings"] == settings
    for name, s in again["strategies"].items():
        for key in ("collisions", "cycle_time_s", "safety_stops", "robot_apples", "collision_parts"):
            assert report["strategies"][name][key] == s[key], (name, key)
    for key in ("reduction_vs_tracking", "reduction_vs_detection", "p_value_vs_tracking", "p_value_vs_detection",
                "cycle_time_p_value_vs_tracking", "cycle_time_p_value_vs_detection"):
        assert report[key] == pytest.approx(again[key], rel=1e-9), key
    assert report["sessions_done"] == report["sessions_planned"] and not report["failures"]
    for path in report["plots"].values():
        assert (ROOT.parents[1] / path).is_file(), path
