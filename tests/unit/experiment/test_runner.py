"""The experiment's settings: which detectors it takes, and the deploy overrides each one gets; what each run
records beyond them (the commit, the intent model)."""

from __future__ import annotations

import shutil
import subprocess

import pytest

from services.experiment.runner import Settings, code_commit, deployment_for, model_digest, provenance
from services.intent.config import SHIPPED_MODEL_DIR


@pytest.mark.parametrize("perception, render", [("oracle", "false"), ("classical", "true"), ("learned", "true")])
def test_the_camera_is_rendered_for_the_detectors_that_read_it(perception: str, render: str) -> None:
    overrides = Settings(perception=perception).overrides("detection", 0)
    assert f"twin.render={render}" in overrides and f"perception.detector={perception}" in overrides


def test_the_learned_detector_s_session_wires_the_camera_into_perception() -> None:
    d = {s.name: s for s in deployment_for(Settings(perception="learned"), "detection", 0).services}
    assert d["twin"].config["render"] is True and d["perception"].config["detector"] == "learned"
    assert {"rgb", "depth", "camera_info"} <= set(d["perception"].inputs)


def test_an_unknown_detector_is_refused_with_the_choices() -> None:
    with pytest.raises(ValueError, match="perception must be oracle, classical or learned, not 'psychic'"):
        Settings(perception="psychic")


def test_the_contact_condition_switches_off_the_separation_monitor_and_the_virtual_force() -> None:
    # As on HIP's YuMi; the cell's own safety (the default) is left as the deploy file has it.
    monitor = {s.name: s for s in deployment_for(Settings(), "intent", 0).services}["safety"].config
    contact = {s.name: s for s in deployment_for(Settings(safety="contact"), "intent", 0).services}["safety"].config
    assert monitor.get("separation", {}).get("enabled", True) is True and monitor.get("force", {}).get("enabled", True) is True
    assert contact["separation"]["enabled"] is False and contact["force"]["enabled"] is False
    assert Settings(safety="contact").identity()["safety"] == "contact"
    with pytest.raises(ValueError, match="safety must be monitor or contact, not 'off'"):
        Settings(safety="off")


def test_the_worker_alone_runs_the_cell_with_a_task_service_of_no_arm() -> None:
    services = {s.name: s for s in deployment_for(Settings(strategies=("intent", "alone")), "alone", 3).services}
    assert services["task"].config["arms"] == [] and services["task"].config["strategy"] == "detection"
    assert services["twin"].config["participant_seed"] == 3 and "arm" in services  # the robot is there, at home
    intent = {s.name: s for s in deployment_for(Settings(), "intent", 3).services}["task"].config
    assert intent["strategy"] == "intent" and "arms" not in intent  # the deploy file's arms


@pytest.mark.parametrize("strategies", [(), ("intent", "psychic"), ("intent", "intent")])
def test_strategies_are_known_ones_each_named_once(strategies) -> None:
    with pytest.raises(ValueError, match="strategies must be among detection, tracking, intent, alone, each once"):
        Settings(strategies=strategies)


def test_a_session_s_twin_gives_each_arm_s_state_once_a_step_at_the_step_s_end() -> None:
    # The services act once a lockstep step and read the newest states: those at the step's end.
    from common.config import build_config
    from proto import topics
    from services.twin.config import Config
    from services.twin.core import TwinCore

    settings = Settings()
    twin = {s.name: s for s in deployment_for(settings, "intent", 0).services}["twin"].config
    core = TwinCore(build_config(Config, twin | {"worker": False}))
    per_step = round(settings.lockstep_period_s * core.config.physics_hz)
    at: dict[tuple, list[int]] = {}
    for _ in range(4 * per_step):
        for out in core.step():
            if out.stream in (topics.JOINT_STATE, topics.GRIPPER_STATE):
                at.setdefault((out.stream.name, out.instance), []).append(core.step_count)
    assert set(at) == {(s.name, side) for s in (topics.JOINT_STATE, topics.GRIPPER_STATE) for side in ("left", "right")}
    for steps in at.values():  # the first comes with the first physics step, before any tick was handled
        assert steps == [1] + [k * per_step for k in range(1, 5)], steps


@pytest.mark.parametrize("cores, jobs", [(1, 1), (2, 2), (16, 4)])
def test_without_jobs_the_experiment_runs_a_session_a_core_at_most_four(monkeypatch, cores: int, jobs: int) -> None:
    import os

    from services.experiment import cli

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(cores)))
    assert cli.default_jobs() == jobs == min(cores, cli.MAX_DEFAULT_JOBS)


def _git(repo, *args: str) -> None:
    subprocess.run(["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t.invalid", *args],
                   check=True, capture_output=True)  # fmt: skip


def test_each_run_records_the_commit_and_marks_a_checkout_with_changes_dirty(tmp_path) -> None:
    assert code_commit(tmp_path) == ""  # not a git checkout
    _git(tmp_path, "init", "-q")
    (tmp_path / "a.py").write_text("x = 1\n")
    _git(tmp_path, "add", "a.py")
    _git(tmp_path, "commit", "-q", "-m", "one")
    head = subprocess.run(["git", "-C", str(tmp_path), "rev-parse", "HEAD"], capture_output=True, text=True)
    head = head.stdout.strip()
    assert code_commit(tmp_path) == head and len(head) == 40
    (tmp_path / "notes.txt").write_text("untracked files change no result\n")
    assert code_commit(tmp_path) == head
    (tmp_path / "a.py").write_text("x = 2\n")
    assert code_commit(tmp_path) == head + "+dirty"


def test_the_intent_model_is_named_by_the_digest_of_its_networks_and_normaliser(tmp_path) -> None:
    model = tmp_path / "model"
    shutil.copytree(SHIPPED_MODEL_DIR, model)
    shipped = model_digest(SHIPPED_MODEL_DIR)
    assert len(shipped) == 12 and int(shipped, 16) >= 0 and model_digest(model) == shipped
    (model / "model.json").write_text("{}")  # how it was made: not what it predicts
    assert model_digest(model) == shipped
    (model / "normaliser.json").write_text((model / "normaliser.json").read_text() + " ")
    assert model_digest(model) not in ("", shipped)
    (model / "right.onnx").unlink()
    assert model_digest(model) == ""
    # The experiment's own: the deploy file's intent service, which runs the shipped model.
    assert provenance(Settings())["intent_model"] == shipped
