"""``hrcell experiment collisions``: collision episodes read from sessions' timelines, with the touching
hand's wrist, the arm's phase and target, and how early the hand's intent named the area."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from common.cli import main
from common.layout import PICKING_V1 as L
from services.experiment import timeline

Z = 0.9


def _events() -> list[dict]:
    return [
        {"t_s": 0.0, "kind": "task", "arm": "left", "phase": 6, "flag": "GO", "target_area": ""},
        {"t_s": 1.0, "kind": "task", "arm": "left", "phase": 0, "flag": "GO", "target_area": "A"},
        {"t_s": 2.0, "kind": "intent", "hand": "right", "squeezed": "non-collaborative", "likely": ["A"]},
        {"t_s": 2.5, "kind": "task", "arm": "left", "phase": 1, "flag": "GO", "target_area": "A"},
        {"t_s": 2.8, "kind": "intent", "hand": "right", "squeezed": "A", "likely": ["A"]},
        {"t_s": 2.9, "kind": "intent", "hand": "left", "squeezed": "A", "likely": []},  # the other hand
        # The worker's right hand touches the left gripper in A, the wrist 20 cm back, in D.
        {"t_s": 3.0, "kind": "collision", "arm": "left", "human_link": "hand_right", "robot_link": "l_gripper_r_finger",
         "position_m": [0.35, -0.05, Z], "wrists_m": {"wrist_right": [0.35, -0.25, Z], "wrist_left": [-0.3, -0.3, Z]}},
        {"t_s": 3.4, "kind": "collision", "arm": "left", "human_link": "hand_right", "robot_link": "left_wrist",
         "position_m": [0.36, -0.05, Z], "wrists_m": {}},  # the same episode
        {"t_s": 9.0, "kind": "task", "arm": "right", "phase": 0, "flag": "AVOID", "target_area": ""},
        {"t_s": 9.5, "kind": "collision", "arm": "right", "human_link": "head", "robot_link": "right_lower_forearm",
         "position_m": [-0.1, 0.0, 1.4], "wrists_m": {}},
    ]  # fmt: skip


def test_episodes_carry_the_hand_the_arm_and_how_early_the_intent_named_the_area():
    hits = timeline.session_collisions(_events(), L, strategy="intent", participant=3, window_s=3.0)
    assert len(hits) == 2, "contacts less than 1 s apart are one collision"
    first, second = hits
    assert (first.t_s, first.area, first.hand, first.human_link) == (3.0, "A", "right", "hand_right")
    assert first.wrist_area == "D" and first.wrist_outside and first.wrist_distance_m == pytest.approx(0.2)
    assert (first.phase, first.flag, first.target_area) == ("descend_and_grasp", "GO", "A")
    assert first.target_for_s == pytest.approx(2.0)  # going for A since 1.0 s
    assert first.labels == ("non-collaborative", "A")  # the right hand's only
    assert first.named_ahead_s == pytest.approx(1.0)  # the likely area at 2.0 s
    # A shorter window does not reach the likely area's first naming; a squeezed label alone counts too.
    short = timeline.session_collisions(_events(), L, window_s=0.5)[0]
    assert short.named_ahead_s == pytest.approx(0.2) and short.labels == ("A",)
    assert (second.hand, second.wrist_area, second.wrist_outside) == (None, None, False)
    assert (second.phase, second.flag, second.target_area, second.named_ahead_s) == ("approach", "AVOID", "", None)
    assert second.area == "BR"


def _folder(root: Path, name: str, strategy: str, events: list[dict] | None) -> None:
    cell = root / "cells" / name
    cell.mkdir(parents=True)
    (cell / "run.json").write_text(json.dumps({"overrides": {"twin": ["mode=lockstep", "participant_seed=7"],
                                                             "task": [f"strategy={strategy}"]}}))  # fmt: skip
    if events is not None:
        (cell / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events) + '{"t_s": 12.0, "ki')


def test_the_command_reads_every_session_and_counts_per_strategy(tmp_path, capsys):
    _folder(tmp_path, "a", "intent", _events())
    _folder(tmp_path, "b", "tracking", _events()[:7])
    _folder(tmp_path, "c", "tracking", None)  # no timeline
    out = tmp_path / "c.json"
    assert main(["experiment", "collisions", str(tmp_path), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "3 sessions, 1 without a timeline" in text
    found = json.loads(out.read_text())
    assert found["summary"]["intent"]["collisions"] == 2 and found["summary"]["tracking"]["collisions"] == 1
    assert found["summary"]["intent"]["by_body_part"] == {"hand": 1, "head": 1}
    assert found["summary"]["tracking"]["wrist_outside"] == 1 and found["summary"]["tracking"]["named_ahead"] == 1
    assert {c["participant"] for c in found["collisions"]} == {7}
    assert "intent: 2 collisions" in text


def test_a_folder_without_sessions_or_a_bad_flag_is_refused_with_the_reason(tmp_path, capsys):
    assert main(["experiment", "collisions", str(tmp_path)]) == 2
    assert "has no cells/ folder" in capsys.readouterr().err
    (tmp_path / "cells").mkdir()
    assert main(["experiment", "collisions", str(tmp_path), "--window-s", "-1"]) == 2
    assert "--window-s must be >= 0" in capsys.readouterr().err
    assert main(["experiment", "collisions", str(tmp_path), "--layout", "nowhere"]) == 2
    assert "no layout 'nowhere'" in capsys.readouterr().err
