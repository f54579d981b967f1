"""``hrcell experiment picking``'s command line, parsed into the experiment's settings."""

from __future__ import annotations

import argparse

import pytest

from services.experiment.cli import add_parser, settings_from


def parse(*args: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="hrcell")
    add_parser(parser.add_subparsers(dest="command"))
    return parser.parse_args(["experiment", "picking", *args])


@pytest.mark.parametrize("detector", ["oracle", "classical", "learned"])
def test_every_detector_of_the_perception_service_is_offered(detector: str) -> None:
    assert settings_from(parse("--quick", "--perception", detector)).perception == detector


def test_the_default_detector_is_the_oracle() -> None:
    assert settings_from(parse()).perception == "oracle"


def test_the_safety_condition_is_chosen_on_the_command_line_and_the_monitor_is_the_default() -> None:
    assert settings_from(parse()).safety == "monitor"
    assert settings_from(parse("--safety", "contact")).safety == "contact"
    with pytest.raises(SystemExit):
        parse("--safety", "none")


def test_report_only_keeps_the_wall_time_of_the_report_it_replaces(tmp_path) -> None:
    from services.experiment.cli import earlier_wall_s

    assert earlier_wall_s(tmp_path) is None, "no report yet"
    (tmp_path / "report.json").write_text('{"wall_s": 2816.6, "strategies": {}}')
    assert earlier_wall_s(tmp_path) == 2816.6
    for text in ('{"wall_s": null}', '{"wall_s": true}', "[1, 2]", "not json"):
        (tmp_path / "report.json").write_text(text)
        assert earlier_wall_s(tmp_path) is None, text


def test_runs_without_their_settings_are_kept_and_refused_not_discarded(tmp_path) -> None:
    """A folder with results but no settings.json (copied by hand, say): neither a run nor ``--report-only``
    deletes them; ``--fresh`` does, as asked."""
    from services.experiment.cli import _load

    line = ('{"strategy": "intent", "participant": 0, "run": 1, "collisions": 0, "contacts": 0, "safety_stops": 0, '
            '"cycle_time_s": 24.0, "finished": true}\n')
    results = tmp_path / "results.jsonl"
    results.write_text(line)
    settings = settings_from(parse("--participants", "0", "--runs", "1"))
    for _ in range(2):
        with pytest.raises(SystemExit, match="no settings.json beside it"):
            _load(tmp_path, settings, fresh=False)
        assert results.read_text() == line and not (tmp_path / "settings.json").exists()
    assert _load(tmp_path, settings, fresh=True) == [] and not results.exists()
    assert (tmp_path / "settings.json").exists()
    # With its settings beside it, the runs are read back.
    results.write_text(line)
    assert [r.strategy for r in _load(tmp_path, settings, fresh=False)] == ["intent"]
