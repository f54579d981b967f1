"""The ``intent`` commands as a user runs them: ``eval --quick`` on the shipped model, in a process of its own."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from services.intent.evaluate import DEFAULT_MODEL_DIR

pytestmark = pytest.mark.timeout(180)

ROOT = Path(__file__).resolve().parents[2]


def intent(*args: str, timeout_s: float = 150.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.intent.cli", "intent", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout_s)


def test_eval_quick_on_the_shipped_model(tmp_path: Path) -> None:
    data, out, report = tmp_path / "eval-quick.npz", tmp_path / "eval.json", tmp_path / "report" / "eval.md"
    r = intent("eval", "--quick", "--data", data, "--json", out, "--report", report)
    assert r.returncode == 0, r.stderr
    assert data.exists()  # the small evaluation set was generated where asked
    result = json.loads(out.read_text())
    assert (ROOT / result["model_dir"]).resolve() == DEFAULT_MODEL_DIR
    assert result["command"].startswith("python -m services.intent.cli intent eval --quick")
    for method in ("model", "current_area", "constant_velocity"):
        m = result[method]
        assert len(m["per_horizon"]) == 7 and all(0.0 <= a <= 1.0 for a in m["per_horizon"])
        assert 0.0 <= m["squeezed"] <= 1.0 and 0.0 <= m["squeezed_balanced"] <= 1.0
        assert set(m["squeezed_recall"]) == {"A", "B", "C", "non-collaborative"}
        assert sum(map(sum, m["confusion"])) == 7 * result["windows"]
        assert sum(map(sum, m["squeezed_confusion"])) == result["windows"]
        assert len(m["confusion_per_horizon"]) == 7
    for hand in ("left", "right"):
        assert set(result["per_hand"][hand]) == {"model", "current_area", "constant_velocity"}
    assert result["windows"] == sum(result["per_hand"][h]["model"]["windows"] for h in ("left", "right")) > 0
    assert len(result["participants"]) == 3 and len(result["per_participant"]) == 3
    assert result["participants_seen_in_training"] == []  # evaluation people are never training people
    # The current area is right at t+1 far more often than at t+7 (the hand moves): numbers of real windows.
    assert result["current_area"]["per_horizon"][0] > result["current_area"]["per_horizon"][-1]
    assert {"squeezed_met", "beats_baselines_met"} <= set(result["targets"])
    counts = result["true_squeezed_counts"]
    assert sum(counts.values()) == result["windows"]
    assert result["non_collaborative_share"] == pytest.approx(counts["non-collaborative"] / result["windows"])
    # How early the rules name the area a hand enters: looser rules name more entries, and more false ones.
    warn = result["entry_warning"]
    assert warn["lead_s"] == pytest.approx([0.15 * k for k in range(1, 8)]) and sum(warn["entries_by_lead"]) > 0
    early = [warn[r]["recall_by_lead"][1] for r in ("likely_1.6", "likely_1", "likely_0.8")]
    false = [warn[r]["false_alarm"] for r in ("likely_1.6", "likely_1", "likely_0.8")]
    assert early == sorted(early) and false == sorted(false)
    assert early[-1] > warn["squeezed"]["recall_by_lead"][1]  # 0.3 s ahead, the probabilities tell sooner
    text = report.read_text()
    assert "| HIP model |" in text and "## Targets" in text and "| likely 1 |" in text
    for line in text.splitlines():
        if line.startswith("!["):
            for name in line.replace(")", "(").split("(")[1::2]:
                assert (report.parent / name).stat().st_size > 0
    assert "squeezed" in r.stdout and "HIP model" in r.stdout


def test_the_intent_verbs_are_listed() -> None:
    r = intent("--help", timeout_s=30)
    assert r.returncode == 0
    for verb in ("dataset", "train", "eval", "search"):
        assert verb in r.stdout
