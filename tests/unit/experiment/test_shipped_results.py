"""The experiment results shipped in the repository: each folder's report says what its runs say (a
report written again from its ``results.jsonl`` gives the same table, reductions and p-values), and each
folder holds every run its settings planned; a pooled report is the pool of the shipped folders it names."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from services.experiment.kpi import RunResult
from services.experiment.report import pool, summarise

ROOT = Path(__file__).resolve().parents[3] / "services" / "experiment"
REPO = ROOT.parents[1]
FOLDERS = sorted(p.parent for p in ROOT.glob("results*/report.json") if (p.parent / "results.jsonl").exists())
POOLS = sorted(p.parent for p in ROOT.glob("results*/report.json") if not (p.parent / "results.jsonl").exists())
KEYS = ("reduction_vs_tracking", "reduction_vs_detection", "p_value_vs_tracking", "p_value_vs_detection",
        "reduction_interval_vs_tracking", "reduction_interval_vs_detection", "cycle_time_p_value_vs_tracking",
        "cycle_time_p_value_vs_detection")


def _runs(folder: Path) -> list[RunResult]:
    return [RunResult(**json.loads(line)) for line in (folder / "results.jsonl").read_text().splitlines() if line]


def test_the_shipped_folders_are_found():
    assert {p.name for p in FOLDERS} >= {"results", "results-contact", "results-contact-0", "results-contact-2",
                                         "results-classical"}
    assert {p.name for p in POOLS} >= {"results-contact-pooled"}


@pytest.mark.parametrize("folder", FOLDERS, ids=lambda p: p.name)
def test_a_shipped_report_is_what_its_runs_say(folder: Path):
    report = json.loads((folder / "report.json").read_text())
    settings = json.loads((folder / "settings.json").read_text())
    results = _runs(folder)
    planned = {(s, p, r) for s in settings["strategies"] for p in settings["participants"] for r in range(1, settings["runs"] + 1)}
    assert {(r.strategy, r.participant, r.run) for r in results} == planned, "every planned run, once"
    assert len(results) == len(planned)
    assert {r.perception for r in results} == {settings["perception"]} == {report["perception"]}
    again = summarise(results, settings)
    assert again["settings"] == report["settings"] == settings
    for name, s in again["strategies"].items():
        for key in ("collisions", "cycle_time_s", "safety_stops", "robot_apples", "collision_parts"):
            assert report["strategies"][name][key] == s[key], (name, key)
    for key in KEYS:
        assert report[key] == pytest.approx(again[key], rel=1e-9), key
    assert report["sessions_done"] == report["sessions_planned"] and not report["failures"]
    for path in report["plots"].values():
        assert (REPO / path).is_file(), path


@pytest.mark.parametrize("folder", POOLS, ids=lambda p: p.name)
def test_a_shipped_pool_is_the_pool_of_the_shipped_experiments_it_names(folder: Path):
    report = json.loads((folder / "report.json").read_text())
    names = [s["experiment"] for s in report["pooled_from"]]
    assert len(names) >= 2 and all(n in {str(f.relative_to(REPO)) for f in FOLDERS} for n in names), names
    again = pool([(n, json.loads((REPO / n / "settings.json").read_text()), _runs(REPO / n)) for n in names])
    assert report["pooled_from"] == again["pooled_from"] and report["repeated_runs"] == again["repeated_runs"]
    for name, s in again["strategies"].items():
        assert report["strategies"][name]["collisions"] == s["collisions"], name
    for key in KEYS:
        assert report[key] == pytest.approx(again[key], rel=1e-9), key
    assert report.get("cycle_time_vs_alone") == again.get("cycle_time_vs_alone")  # with the worker alone pooled in
    assert report["by_scene"]["scenes"] == again["by_scene"]["scenes"]
    for key in KEYS[:6]:
        assert report["by_scene"][key] == pytest.approx(again["by_scene"][key], rel=1e-9), key
    for path in report["plots"].values():
        assert (REPO / path).is_file(), path
