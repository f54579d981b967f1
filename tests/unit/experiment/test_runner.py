"""The experiment's settings: which detectors it takes, and the deploy overrides each one gets."""

from __future__ import annotations

import pytest

from services.experiment.runner import Settings, deployment_for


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
