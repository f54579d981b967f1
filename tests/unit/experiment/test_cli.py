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
