"""``hrcell experiment picking``'s command line, parsed into the experiment's settings, and ``hrcell experiment
pool``'s."""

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


def test_a_resumed_experiment_keeps_the_jobs_of_the_invocations_before_it(tmp_path) -> None:
    from services.experiment.cli import earlier_jobs

    assert earlier_jobs(tmp_path) == [], "no report yet"
    (tmp_path / "report.json").write_text('{"wall_s": 60.0, "jobs": [1, 2]}')
    assert earlier_jobs(tmp_path) == [1, 2]
    for text in ('{"wall_s": 60.0}', '{"jobs": [0]}', '{"jobs": [true]}', '{"jobs": 2}', "[1, 2]", "not json"):
        (tmp_path / "report.json").write_text(text)
        assert earlier_jobs(tmp_path) == [], text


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


def test_a_ctrl_c_while_the_report_is_written_says_how_to_write_it_and_keeps_the_runs(tmp_path, monkeypatch, capsys) -> None:
    from services.experiment import cli

    folder = tmp_path / "e"
    _experiment(folder)
    kept = (folder / "results.jsonl").read_bytes()

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_write_report", interrupted)
    args = parse("--participants", "0", "--runs", "1", "--strategies", "tracking,intent", "--out", str(folder),
                 "--report-only")  # fmt: skip
    assert cli.cmd_picking(args) == 130
    err = capsys.readouterr().err
    assert "interrupted while writing the report; 2 runs kept in" in err and "with --report-only writes it" in err
    assert (folder / "results.jsonl").read_bytes() == kept


def pool(*args: str) -> int:
    parser = argparse.ArgumentParser(prog="hrcell")
    add_parser(parser.add_subparsers(dest="command"))
    parsed = parser.parse_args(["experiment", "pool", *args])
    return parsed.func(parsed)


def _experiment(folder, perception: str = "oracle") -> None:
    import json

    folder.mkdir()
    settings = settings_from(parse("--participants", "0", "--runs", "1", "--strategies", "tracking,intent",
                                   "--perception", perception)).identity()  # fmt: skip
    (folder / "settings.json").write_text(json.dumps(settings))
    (folder / "results.jsonl").write_text("".join(
        json.dumps({"strategy": s, "participant": 0, "run": 1, "collisions": c, "contacts": c, "safety_stops": 0,
                    "cycle_time_s": 24.0, "finished": True}) + "\n" for s, c in (("tracking", 2), ("intent", 1))))  # fmt: skip


def test_pool_writes_the_report_of_the_folders_together_and_leaves_them_as_they_were(tmp_path) -> None:
    import json

    a, b = tmp_path / "a", tmp_path / "b"
    _experiment(a)
    _experiment(b)
    before = {p: p.read_bytes() for p in sorted(tmp_path.rglob("*")) if p.is_file()}
    assert pool(str(a), str(b), "--out", str(tmp_path / "pool")) == 0
    assert {p: p.read_bytes() for p in before} == before
    report = json.loads((tmp_path / "pool" / "report.json").read_text())
    assert report["strategies"]["intent"]["collisions"] == [1, 1] and report["reduction_vs_tracking"] == 0.5
    assert [s["experiment"] for s in report["pooled_from"]] == [str(a), str(b)] and report["repeated_runs"] == 2
    assert (tmp_path / "pool" / "report.md").read_text().startswith("# Collaborative picking experiments, pooled")


def test_pool_refuses_what_it_cannot_pool_with_the_reason(tmp_path, capsys) -> None:
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    _experiment(a)
    _experiment(b, perception="classical")
    c.mkdir()
    assert pool(str(a), str(b), "--out", str(tmp_path / "pool")) == 2
    assert "differ in perception" in capsys.readouterr().err
    assert pool(str(a), str(c), "--out", str(tmp_path / "pool")) == 2
    assert "is not an experiment folder" in capsys.readouterr().err
    assert pool(str(a), str(a), "--out", str(a)) == 2
    assert "is one of the experiments" in capsys.readouterr().err
    assert not (tmp_path / "pool").exists()
