"""Recorded skeletons to the intent dataset: a short recording made with the recorder's own RerunLogger,
converted, checked frame by frame against what was fed in."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
import rerun as rr

import proto
from common.layout import PICKING_V1
from proto import Header
from proto.intent import INTENT_AREAS
from proto.sensors import BODY_JOINTS
from services.intent import convert as C
from services.intent.dataset import load_dataset
from services.recorder.core import RerunLogger

T0_NS = 1_700_000_000_000_000_000
# Wrist places, one per class, in PICKING_V1: A, B (BL), C, D, E.
PLACES = {"A": (0.375, 0.0), "B": (0.125, 0.0), "C": (-0.375, 0.0), "D": (0.275, -0.235), "E": (-0.275, -0.235)}
LEFT_WRIST_UNTRACKED = range(30, 36)
RIGHT_ELBOW_UNTRACKED = {54}


def frame_times_ns() -> list[int]:
    """30 Hz for 3 s (frames 0..89), a 1 s gap, 30 Hz again from 4.0 s to 5.0 s (frames 90..120)."""
    first = [round(j * 1e9 / 30) for j in range(90)]
    second = [4_000_000_000 + round(j * 1e9 / 30) for j in range(31)]
    return first + second


def left_area(j: int) -> str:
    return INTENT_AREAS[(j // 10) % 5]


def skeleton(j: int, t_ns: int) -> proto.Skeleton:
    """Frame j: joint k at (0.01 k, -0.5, 1 + 0.001 k) except the wrists: the left one moves area to area
    every 10 frames, the right one stays in D; odd frames list the joints in reverse order."""
    joints = []
    for k, name in enumerate(BODY_JOINTS):
        xyz = (0.01 * k, -0.5, 1.0 + 0.001 * k)
        tracked = True
        if name == "wrist_left":
            xyz = (*PLACES[left_area(j)], 0.85)
            tracked = j not in LEFT_WRIST_UNTRACKED
        elif name == "wrist_right":
            xyz = (*PLACES["D"], 0.85)
        elif name == "elbow_right":
            tracked = j not in RIGHT_ELBOW_UNTRACKED
        joints.append(proto.SkeletonJoint(name=name, xyz_m=xyz, tracked=tracked, confidence=1.0 if tracked else 0.3))
    if j % 2:
        joints.reverse()
    return proto.Skeleton(header=Header(capture_time_ns=T0_NS + t_ns, sim_step=round(t_ns * 240 / 1e9)),
                          body_id=3, joints=joints)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "recording.rrd"
    rec = rr.RecordingStream("hrcell", recording_id="intent-convert-test")
    rec.save(str(path))
    logger = RerunLogger(rec, image_rate_hz=0)
    for j, t in enumerate(frame_times_ns()):
        logger.log("hrc/sim/twin/skeleton", skeleton(j, t))
        # Other messages of the cell on the way (hand keypoints share world/human/...).
        logger.log("hrc/sim/twin/hand_keypoints/left", proto.HandKeypoints(
            header=Header(capture_time_ns=T0_NS + t), hand="left",
            keypoints=[proto.Keypoint(name="wrist", xyz_m=(0.0, 0.0, 1.0))]))
    logger.flush()
    rec.disconnect()
    return path


def expected_frames() -> list[tuple[int, int]]:
    """(segment, source frame) of every 150 ms tick: the newest frame at or before it, per stretch."""
    times = frame_times_ns()
    out = []
    for seg, (a, b) in enumerate(((0, 90), (90, 121))):
        t0, t_end = times[a], times[b - 1]
        k = 0
        while t0 + k * 150_000_000 <= t_end:
            tick = t0 + k * 150_000_000
            out.append((seg, max(j for j in range(a, b) if times[j] <= tick)))
            k += 1
    return out


def test_a_recording_converts_to_150_ms_frames_in_segments_split_at_the_gap(recording):
    ds = C.convert_recording(recording, PICKING_V1)
    want = expected_frames()
    assert len(want) == 20 + 7  # 0 .. 2.85 s, then 4.0 .. 4.9 s
    assert len(ds) == len(want)
    assert ds.segment.tolist() == [s for s, _ in want]
    source = [j for _, j in want]
    # Each row's time is its source frame's capture time, from the recording's first frame.
    times = np.array(frame_times_ns())
    assert np.allclose(ds.time_s, times[source] / 1e9, atol=1e-9)
    assert (ds.participant == 3).all()
    # Features: the joints fed in, in feature order, whatever order the message listed them in.
    k = {n: i for i, n in enumerate(BODY_JOINTS)}
    for row, j in enumerate(source):
        left = ds.features[row, 0]
        assert left[0:3] == pytest.approx((0.01 * k["shoulder_left"], -0.5, 1.0 + 0.001 * k["shoulder_left"]))
        assert left[3:6] == pytest.approx((0.01 * k["shoulder_right"], -0.5, 1.0 + 0.001 * k["shoulder_right"]))
        assert left[6:9] == pytest.approx((0.01 * k["elbow_left"], -0.5, 1.0 + 0.001 * k["elbow_left"]))
        assert left[9:12] == pytest.approx((*PLACES[left_area(j)], 0.85))
        elbow_right = k["elbow_right"]
        assert ds.features[row, 1, 6:9] == pytest.approx((0.01 * elbow_right, -0.5, 1.0 + 0.001 * elbow_right))
        assert ds.features[row, 1, 9:12] == pytest.approx((*PLACES["D"], 0.85))
    # Labels: the area of each fed wrist.
    assert [INTENT_AREAS[c] for c in ds.labels[:, 0]] == [left_area(j) for j in source]
    assert set(ds.labels[:, 1].tolist()) == {INTENT_AREAS.index("D")}
    # Valid: from the tracked flags of that hand's four joints only.
    assert ds.valid[:, 0].tolist() == [j not in LEFT_WRIST_UNTRACKED for j in source]
    assert ds.valid[:, 1].tolist() == [j not in RIGHT_ELBOW_UNTRACKED for j in source]
    assert not all(ds.valid[:, 0]) and not all(ds.valid[:, 1])  # the test picks untracked frames
    meta = ds.meta
    assert meta["format"] == "hrcell-intent-dataset/1" and meta["source"] == f"recording:{recording}"
    assert meta["recording"]["bodies"] == [3] and meta["recording"]["frames_in"] == {"3": 121}
    assert meta["recording"]["time_origin_ns"] == T0_NS


def test_the_sim_step_timeline_gives_the_same_frames(recording):
    by_capture = C.convert_recording(recording)
    by_step = C.convert_recording(recording, timeline="sim_step", sim_step_s=1 / 240)
    assert np.array_equal(by_capture.features, by_step.features)
    assert np.array_equal(by_capture.segment, by_step.segment)
    assert np.allclose(by_capture.time_s, by_step.time_s, atol=1e-6)


def test_allow_inferred_counts_untracked_joints_as_valid(recording):
    ds = C.convert_recording(recording, require_tracked=False)
    assert ds.valid.all()


def test_a_larger_max_gap_keeps_one_segment(recording):
    ds = C.convert_recording(recording, max_gap_s=2.0)
    assert set(ds.segment.tolist()) == {0}
    # One stretch from 0 to 5 s: ticks 0, 0.15, ..., 4.95.
    assert len(ds) == 34


def test_resample_picks_the_newest_frame_at_or_before_each_tick():
    t = np.array([0, 100, 140, 150, 310, 2000, 2100]) * 1_000_000  # ns
    index, piece, ticks = C.resample(t, max_gap_s=0.3)
    # Stretch 0 .. 310 ms: ticks 0, 150, 300 -> frames 0, 3 (at 150 exactly), 3; then 2000 .. 2100: tick 2000.
    assert index.tolist() == [0, 3, 3, 5]
    assert piece.tolist() == [0, 0, 0, 1]
    assert (ticks // 1_000_000).tolist() == [0, 150, 300, 2000]


def test_a_skeleton_coloured_otherwise_than_by_the_recorder_is_refused(tmp_path):
    path = tmp_path / "odd.rrd"
    rec = rr.RecordingStream("hrcell", recording_id="odd")
    rec.save(str(path))
    rec.set_time("capture_time", timestamp=np.datetime64(T0_NS, "ns"))
    rec.log("world/human/1/joints", rr.Points3D(np.zeros((25, 3)), colors=[(1, 2, 3)] * 25, labels=list(BODY_JOINTS)))
    rec.flush()
    rec.disconnect()
    with pytest.raises(ValueError, match="colour"):
        C.convert_recording(path)
    empty = tmp_path / "empty.rrd"
    rec = rr.RecordingStream("hrcell", recording_id="empty")
    rec.save(str(empty))
    rec.log("world/x", rr.Points3D([[0, 0, 0]]))
    rec.flush()
    rec.disconnect()
    with pytest.raises(ValueError, match="no skeleton"):
        C.convert_recording(empty)


def test_the_convert_command_writes_the_dataset_and_a_json_summary(recording, tmp_path):
    parser = argparse.ArgumentParser()
    C.add_convert_arguments(parser)
    out, js = tmp_path / "x.npz", tmp_path / "x.json"
    assert C.run_convert(parser.parse_args([str(recording), "--out", str(out), "--json", str(js)])) == 0
    ds = load_dataset(out)
    assert len(ds) == 27 and ds.meta["source"].startswith("recording:")
    summary = json.loads(js.read_text())
    assert summary["frames"] == 27 and summary["segments"] == 2
    assert sum(summary["label_counts"]["left"].values()) == 27
    assert C.run_convert(parser.parse_args([str(tmp_path / "missing.rrd"), "--out", str(out)])) == 1
