"""The intent dataset generator: participant splits, a simulated session (worker, tracking noise, phantom
robot), determinism, the .npz format and the ``hrcell intent dataset`` command."""

from __future__ import annotations

import argparse
import json
from types import SimpleNamespace

import numpy as np
import pytest

from common.layout import PICKING_V1
from proto.intent import INTENT_AREAS
from services.intent import dataset as D
from services.intent.features import COLLABORATIVE_CLASSES, HANDS, area_labels, windows


@pytest.fixture(scope="module")
def session():
    """One minute (400 frames) of the first training participant."""
    p = D.train_participants(1)[0]
    ds, stats = D.simulate_session(p, 400, seed=2)
    return p, ds, stats


def test_training_and_evaluation_participants_are_different_people():
    train, ev = D.train_participants(10), D.eval_participants(16)
    assert len(train) == 10 and len(ev) == 16
    assert not {p.seed for p in train} & {p.seed for p in ev}
    assert len({p.seed for p in train}) == 10 and len({p.seed for p in ev}) == 16
    # Participant i is the same person whatever n is asked for.
    assert D.eval_participants(3) == ev[:3]
    assert D.train_participants(12)[:10] == train


def test_evaluation_participant_i_is_the_twins_participant_seed_i():
    from services.twin.core import TwinCore

    ev = D.eval_participants(16)
    for i in (0, 1, 15):
        assert TwinCore.participant(SimpleNamespace(config=SimpleNamespace(participant_seed=i))) == ev[i]


def test_the_generator_uses_the_twins_apple_tracking_rate_and_camera():
    from services.twin.config import Config
    from twin.scenes.picking import APPLE_RADIUS_M, N_APPLES

    assert D.APPLE_RADIUS_M == APPLE_RADIUS_M and D.APPLES_PER_RUN == N_APPLES
    assert D.WORKER_HZ == Config().skeleton_hz


def test_the_camera_comes_from_a_deploy_files_twin_and_a_file_without_one_is_refused(tmp_path, capsys):
    from twin.camera_config import CameraConfig

    assert D.deploy_camera("deploy/cell.sim.yumi.yaml").eye_m == CameraConfig().eye_m  # no override there
    assert D.deploy_camera("deploy/cell.sim.yaml").eye_m == (0.0, 1.0, 2.8)
    no_twin = tmp_path / "no_twin.yaml"
    no_twin.write_text("cell: x\nservices:\n  - name: r\n    module: services.recorder\n")
    with pytest.raises(ValueError, match="no twin"):
        D.deploy_camera(str(no_twin))
    parser = argparse.ArgumentParser()
    D.add_arguments(parser)
    args = parser.parse_args(["--quick", "--camera-from", str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "x.npz")])
    assert D.run(args) == 2
    assert "--camera-from" in capsys.readouterr().err
    assert not (tmp_path / "x.npz").exists()


def test_a_session_is_a_stream_of_150_ms_frames_with_labels_of_the_reported_wrist(session):
    p, ds, _ = session
    assert len(ds) == 400
    assert (ds.segment == 0).all() and (ds.participant == p.seed).all()
    # The newest 30 Hz frame at or before each 150 ms tick: 133 or 167 ms apart, 150 ms on average.
    gaps = np.round(np.diff(ds.time_s) * 30).astype(int)
    assert set(gaps.tolist()) == {4, 5}
    assert ds.time_s[0] == pytest.approx(1 / 30)
    assert (ds.time_s[-1] - ds.time_s[0]) / 399 == pytest.approx(0.15, abs=0.001)
    assert np.isfinite(ds.features).all()
    for k, h in enumerate(HANDS):
        wrist = ds.features[:, k, 9:12]
        assert ds.labels[:, k].tolist() == area_labels(PICKING_V1, wrist).tolist()
        # Shoulder features are the same for both hands.
        assert ds.features[:, k, :6].tolist() == ds.features[:, 0, :6].tolist()
    # The tracker's noise moves a few labels near area borders, not many.
    agree = (ds.labels == ds.true_labels).mean()
    assert 0.85 < agree < 1.0


def test_a_session_does_the_picking_task_with_the_phantom_robot(session):
    p, ds, stats = session
    # A minute of picking: apples go to the worker and to the robot, the worker presses reset, runs restart.
    assert stats["worker_picks"] >= 5 and stats["robot_picks"] >= 5
    assert stats["resets"] >= 1 and stats["runs"] >= 2
    assert stats["simulated_s"] == pytest.approx(400 * 0.15, abs=0.2)
    # The working hand visits the collaborative areas and the worker's own.
    k = HANDS.index(p.preferred_hand)
    visited = set(ds.true_labels[:, k].tolist())
    assert visited & set(COLLABORATIVE_CLASSES)
    assert visited & {INTENT_AREAS.index("D"), INTENT_AREAS.index("E")}
    # Tracker dropouts make a few frames invalid, most stay valid.
    assert 0.8 < ds.valid.mean() <= 1.0


def test_generation_is_deterministic_and_independent_of_the_process_count():
    people = D.train_participants(2)
    a = D.generate(people, 60, seed=5)
    b = D.generate(people, 60, seed=5, workers=2)
    for name in ("features", "labels", "valid", "segment", "participant", "time_s", "true_labels"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.segment.tolist() == [0] * 60 + [1] * 60
    assert a.meta["generator"]["participant_seeds"] == [p.seed for p in people]
    c = D.generate(people[:1], 60, seed=6)
    assert not np.array_equal(c.features, a.features[:60])
    # A participant's session does not depend on who else is in the dataset.
    assert np.array_equal(D.generate(people[1:], 60, seed=5).features, a.features[60:])


def test_save_and_load_keep_every_array_and_the_meta(tmp_path):
    ds = D.generate(D.eval_participants(1), 40, seed=1, meta={"generator": {"split": "eval"}})
    path = D.save_dataset(ds, tmp_path / "sub" / "eval.npz")
    back = D.load_dataset(path)
    dtypes = {"features": np.float32, "labels": np.int8, "valid": np.bool_, "segment": np.int32,
              "participant": np.uint64, "time_s": np.float64, "true_labels": np.int8}
    for name, dtype in dtypes.items():
        assert getattr(back, name).dtype == dtype, name
        assert np.array_equal(getattr(back, name), getattr(ds, name)), name
    assert back.features.shape == (40, 2, 12)
    assert back.meta == json.loads(json.dumps(ds.meta))
    assert back.meta["format"] == "hrcell-intent-dataset/1" and back.meta["period_s"] == 0.15
    assert back.meta["source"] == "twin" and back.meta["generator"]["split"] == "eval"
    assert back.meta["feature_joints"]["left"] == ["shoulder_left", "shoulder_right", "elbow_left", "wrist_left"]
    # The hand view and its windows are features.windows on that hand's columns.
    right = back.hand("right")
    X, Y, cur = right.windows()
    X2, Y2, cur2 = windows(back.features[:, 1], back.labels[:, 1], back.segment, valid=back.valid[:, 1])
    assert np.array_equal(X, X2) and np.array_equal(Y, Y2) and np.array_equal(cur, cur2)
    # Another format is refused.
    bad = tmp_path / "bad.npz"
    np.savez(bad, meta=np.array(json.dumps({"format": "something-else/1"})))
    with pytest.raises(ValueError, match="format"):
        D.load_dataset(bad)


def test_the_dataset_refuses_arrays_of_the_wrong_shape_or_class():
    ok = dict(features=np.zeros((3, 2, 12)), labels=np.zeros((3, 2)), valid=np.ones((3, 2)), segment=np.zeros(3),
              participant=np.zeros(3), time_s=np.arange(3.0))
    D.IntentDataset(**ok)
    with pytest.raises(ValueError, match="features"):
        D.IntentDataset(**{**ok, "features": np.zeros((3, 12))})
    with pytest.raises(ValueError, match="labels"):
        D.IntentDataset(**{**ok, "labels": np.full((3, 2), 5)})


def test_concatenate_renumbers_segments_so_parts_never_share_one():
    def part(segs):
        n = len(segs)
        return D.IntentDataset(features=np.zeros((n, 2, 12)), labels=np.zeros((n, 2)), valid=np.ones((n, 2)),
                               segment=np.array(segs), participant=np.zeros(n), time_s=np.arange(n, dtype=float))

    ds = D.concatenate([part([0, 0, 3, 3]), part([0, 1])], {"format": D.FORMAT})
    assert ds.segment.tolist() == [0, 0, 1, 1, 2, 3]


def test_the_dataset_command_writes_the_file_and_a_json_summary(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    D.add_arguments(parser)
    out, js = tmp_path / "eval.npz", tmp_path / "summary.json"
    args = parser.parse_args(["--split", "eval", "--participants", "2", "--frames-per-participant", "30",
                              "--seed", "4", "--out", str(out), "--json", str(js), "--workers", "1"])
    assert D.run(args) == 0
    ds = D.load_dataset(out)
    assert len(ds) == 60
    assert ds.meta["generator"]["split"] == "eval"
    assert ds.meta["generator"]["population_seed"] == D.EVAL_POPULATION_SEED
    assert ds.meta["generator"]["participant_indices"] == [0, 1]
    assert set(ds.participant.tolist()) == {p.seed for p in D.eval_participants(2)}
    # The tracker's camera is the default cell's (its deploy file puts the twin's camera 2.8 m up).
    assert ds.meta["generator"]["tracking"]["camera_eye_m"] == list(D.deploy_camera("deploy/cell.sim.yaml").eye_m)
    assert ds.meta["generator"]["tracking"]["camera_eye_m"][2] == pytest.approx(2.8)
    summary = json.loads(js.read_text())
    assert summary["frames"] == 60 and summary["participants"] == 2
    for h in HANDS:
        assert sum(summary["label_counts"][h].values()) == 60
        assert list(summary["label_counts"][h]) == list(INTENT_AREAS)
    # Each session runs from its first frame (t = 1/30 s) to the tick of its 30th, 29 x 150 ms later.
    assert summary["simulated_s"] == pytest.approx(2 * (1 / 30 + 29 * 0.15), abs=2 / 30)
    assert summary["frames_per_s"] > 0 and summary["simulated_s_per_wall_s"] > 0
    err = capsys.readouterr().err
    assert "participant 1/2" in err and "participant 2/2" in err
    # --quick defaults to 3 x 600 frames in a file of its own.
    quick = parser.parse_args(["--quick"])
    assert quick.quick and quick.out is None
