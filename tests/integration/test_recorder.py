"""The recorder: a cell's bus into a rerun .rrd that the ``rerun`` CLI accepts, with the entities it logs.

Two ways in: the recorder service in a cell (``hrcell up`` with a ticker and the recorder), and
``hrcell record`` against a running cell. Unit tests check that RerunLogger has a view for every proto
message and logs an example of each, and that the skeleton's bones name real body joints.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import msgspec
import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

import proto
from proto import topics
from proto.sensors import BODY_JOINTS
from services.recorder.core import BONES, RerunLogger
from tests.contract.examples import example

pytestmark = pytest.mark.timeout(120)

BIN = Path(sys.executable).parent
HRCELL = str(BIN / "hrcell")
RERUN = str(BIN / "rerun")


def verify(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run([RERUN, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)


def entities(path: Path) -> set[str]:
    """The entity paths of the first recording in an .rrd (rerun-sdk 0.41: rerun.chunk.RrdReader)."""
    schema = RrdReader(path).store().schema()
    return {str(c.entity_path) for c in schema.component_columns()}


def components(path: Path) -> set[tuple[str, str]]:
    schema = RrdReader(path).store().schema()
    return {(str(c.entity_path), str(c.component)) for c in schema.component_columns()}


def printed_entities(path: Path) -> set[str]:
    """Entity paths as ``rerun rrd print`` lists them (one chunk a line: ``... - /path - data columns``)."""
    r = subprocess.run([RERUN, "rrd", "print", str(path)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return set(re.findall(r" - (/\S+) - data columns", r.stdout))


JOINT_ENTITIES = {"/cell/robot/left/position_rad", "/cell/robot/right/position_rad"}  # the ticker's JointState


def health_entities(service: str) -> set[str]:
    """What core.py logs for a service's Health."""
    return {f"/cell/services/{service}/{leaf}" for leaf in ("messages_out", "rejected", "state")}


def joint_and_health_entities(service: str) -> set[str]:
    return JOINT_ENTITIES | health_entities(service)


def ticker(name="ticker"):
    return {"name": name, "module": "tests.fixtures.ticker", "restart": "never", "config": {"rate_hz": 20}}


# --------------------------------------------------------------------------------------------------
# The recorder service in a cell


def test_a_short_run_of_ticker_and_recorder_writes_a_valid_rrd_with_their_entities(cell_file, spawn):
    cf = cell_file([
        ticker(),
        {"name": "recorder", "module": "services.recorder", "restart": "never", "inputs": {"all": "*"}},
    ])  # fmt: skip
    p = spawn([HRCELL, "up", cf.path, "--for", "5"], name="up")
    assert p.wait(60) == 0, p.out() + p.err()
    [run_dir] = list(cf.run_dir.iterdir())
    rrd = run_dir / "recording.rrd"
    assert rrd.stat().st_size > 0

    r = verify(rrd)
    assert r.returncode == 0, r.stdout + r.stderr

    found = entities(rrd)
    want = joint_and_health_entities("ticker") | health_entities("recorder")
    assert want <= found, f"missing {sorted(want - found)}; found {sorted(found)}"
    assert ("/cell/robot/left/position_rad", "Scalars:scalars") in components(rrd)
    assert ("/cell/services/ticker/state", "TextLog:text") in components(rrd)
    assert printed_entities(rrd) >= want

    # Per-service recordings of one run merge: the recording id is the supervisor's.
    [store] = RrdReader(rrd).recordings()
    summary = json.loads((run_dir / "run.json").read_text())
    assert store.recording_id == summary["recording_id"]
    assert store.application_id == "hrcell"
    assert "wrote" in (run_dir / "recorder.log").read_text()


# --------------------------------------------------------------------------------------------------
# hrcell record


def test_hrcell_record_against_a_running_cell_writes_a_valid_rrd(ticker_cell, tmp_path):
    cell, ep = ticker_cell.cell.cell, ticker_cell.cell.endpoint
    out = tmp_path / "sub" / "x.rrd"
    r = subprocess.run(
        [HRCELL, "record", "--out", str(out), "--for", "2", "--connect", ep, "--cell", cell],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    m = re.search(r"wrote .*: (\d+) messages logged, (\d+) rejected", r.stderr)
    assert m, r.stderr
    assert int(m.group(1)) > 0 and int(m.group(2)) == 0
    v = verify(out)
    assert v.returncode == 0, v.stdout + v.stderr
    assert joint_and_health_entities("ticker") <= entities(out)


def test_hrcell_record_of_every_cell_by_default(ticker_cell, tmp_path):
    out = tmp_path / "all.rrd"
    r = subprocess.run(
        [HRCELL, "record", "--out", str(out), "--for", "1.5", "--connect", ticker_cell.cell.endpoint],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert verify(out).returncode == 0
    assert "/cell/robot/left/position_rad" in entities(out)


# --------------------------------------------------------------------------------------------------
# RerunLogger, unit


def valid_example(cls: type[proto.Message]) -> proto.Message:
    """``example(cls)`` with pixel buffers the size its width and height say (examples know no images)."""
    msg = example(cls)
    n = msg.width_px * msg.height_px if hasattr(msg, "width_px") else 0
    if cls is proto.Image:
        return msgspec.structs.replace(msg, data=bytes(3 * n))
    if cls in (proto.DepthImage,):
        return msgspec.structs.replace(msg, depth_mm=bytes(2 * n))
    if cls is proto.SegmentationImage:
        return msgspec.structs.replace(msg, ids=bytes(2 * n))
    if cls is proto.RgbdFrame:
        return msgspec.structs.replace(msg, rgb=bytes(3 * n), depth_mm=bytes(2 * n))
    return msg


# What streams carry (query requests and replies are answered, never published, so never recorded).
ALL_TYPES = sorted({s.type for s in topics.STREAMS.values()}, key=lambda c: proto.schema_of(c))


def test_rerun_logger_has_a_view_for_every_message_type(tmp_path):
    rec = rr.RecordingStream("hrcell-test", recording_id="views")
    rec.save(str(tmp_path / "views.rrd"))
    logger = RerunLogger(rec)  # raises if a proto type has no view
    assert set(logger._handlers) == set(ALL_TYPES)
    queries = {t for q in topics.QUERIES.values() for t in (q.request, q.reply)}
    assert set(proto.registry().values()) == set(ALL_TYPES) | queries
    logger.flush()
    rec.disconnect()


def test_rerun_logger_logs_an_example_of_every_message_type(tmp_path):
    path = tmp_path / "examples.rrd"
    rec = rr.RecordingStream("hrcell-test", recording_id="examples")
    rec.save(str(path))
    logger = RerunLogger(rec, image_rate_hz=0)
    for cls in ALL_TYPES:
        msg = valid_example(cls)
        assert logger.log(f"hrc/c/s/{cls.__name__.lower()}", msg) is True, cls.__name__
    assert logger.logged == len(ALL_TYPES)
    logger.flush()
    rec.disconnect()
    assert verify(path).returncode == 0
    found = entities(path)
    for expected in (
        "/world",
        "/cell/robot/left/position_rad",
        "/cell/services/example/state",
        "/world/cameras/cam0/image/rgb",
        "/world/cameras/cam0/image/depth",
        "/world/cameras/cam0/image/segmentation",
        "/cell/events",
        "/cell/clock/real_time_factor",
    ):
        assert expected in found, (expected, sorted(found))


def test_a_planned_trajectory_is_drawn_as_its_tool_path_in_the_world(tmp_path):
    path = tmp_path / "path.rrd"
    rec = rr.RecordingStream("hrcell-test", recording_id="path")
    rec.save(str(path))
    logger = RerunLogger(rec)
    points = [proto.TrajectoryPoint(time_from_start_s=t, position_rad=[0.0], velocity_rad_s=[0.0], acceleration_rad_s2=[0.0])
              for t in (0.0, 0.5, 1.0)]  # fmt: skip
    tool = [(0.3, 0.0, 1.0), (0.3, 0.0, 0.9), (0.3, 0.0, 0.8)]
    logger.log("hrc/c/task/trajectory", proto.Trajectory(header=proto.Header(), arm="left", joint_names=["j"], points=points,
                                                          tool_path_m=tool))  # fmt: skip
    logger.log("hrc/c/task/trajectory", proto.Trajectory(header=proto.Header(), arm="right", joint_names=["j"], points=points))
    logger.flush()
    rec.disconnect()
    found = entities(path)
    assert "/world/robot/left/planned_path" in found and "/cell/robot/left/trajectory" in found
    assert "/world/robot/right/planned_path" not in found, "no tool path, nothing to draw"


def test_a_hands_predicted_destination_is_drawn_over_its_area_and_cleared_when_there_is_none(tmp_path):
    path = tmp_path / "intent.rrd"
    rec = rr.RecordingStream("hrcell-test", recording_id="intent")
    rec.save(str(path))
    logger = RerunLogger(rec)
    areas = {"A": (0.375, 0.125), "BL": (0.125, 0.125), "BR": (-0.125, 0.125)}  # centre x, half x; y +-0.12
    shapes = [proto.Shape(name=f"area_{n}", group="areas", kind=proto.ShapeKind.BOX, size_m=(hx, 0.12, 0.0005),
                          pose=proto.Pose(position_m=(cx, 0.0, 0.751))) for n, (cx, hx) in areas.items()]  # fmt: skip
    logger.log("hrc/c/twin/scene/static", proto.SceneState(header=proto.Header(), static=True, shapes=shapes))
    logger.log("hrc/c/intent/intent/left", proto.HandIntent(header=proto.Header(), hand="left", squeezed="B"))
    logger.log("hrc/c/intent/intent/right", proto.HandIntent(header=proto.Header(), hand="right", squeezed="non-collaborative"))
    logger.flush()
    rec.disconnect()
    found = components(path)
    assert ("/world/intent/left", "Boxes3D:half_sizes") in found
    assert not any(e == "/world/intent/right" for e, _ in found), "no destination, no box"
    [chunk] = list(RrdReader(path).stream().filter(content="/world/intent/left").to_chunks())
    rb = chunk.to_record_batch()
    [[centre]] = rb.column("Boxes3D:centers").to_pylist()
    [[half]] = rb.column("Boxes3D:half_sizes").to_pylist()
    assert np.allclose(centre[:2], (0.0, 0.0), atol=1e-6) and np.allclose(half[:2], (0.25, 0.12), atol=1e-6), "B is BL and BR"


def test_time_series_are_batched_but_every_sample_keeps_its_own_times_and_values(tmp_path):
    path = tmp_path / "series.rrd"
    rec = rr.RecordingStream("hrcell-test", recording_id="series")
    rec.save(str(path))
    logger = RerunLogger(rec, scalar_flush_s=3600.0)  # nothing goes out until flush()
    t0 = 1_800_000_000_000_000_000
    for i in range(5):
        header = proto.Header(capture_time_ns=t0 + i * 10_000_000, sim_step=100 + i)
        logger.log("hrc/c/twin/joint_state/left", proto.JointState(
            header=header, arm="left", names=["a", "b"], position_rad=[0.1 * i, -0.1 * i]))  # fmt: skip
    logger.log("hrc/c/arm/status/left", proto.ArmStatus(header=proto.Header(capture_time_ns=t0), arm="left",
                                                        state=proto.ExecutionState.IDLE))  # fmt: skip
    logger.flush()
    rec.disconnect()
    rows = []
    for chunk in RrdReader(path).stream().filter(content="/cell/robot/left/position_rad").to_chunks():
        rb = chunk.to_record_batch()
        if "Scalars:scalars" not in rb.schema.names:
            continue
        times = rb.column("capture_time").cast("int64").to_pylist()
        steps = rb.column("sim_step").to_pylist()
        rows += zip(times, steps, rb.column("Scalars:scalars").to_pylist(), strict=True)
    rows.sort()
    assert [t for t, _, _ in rows] == [t0 + i * 10_000_000 for i in range(5)]
    assert [s for _, s, _ in rows] == [100 + i for i in range(5)]
    assert np.allclose([v for _, _, v in rows], [[0.1 * i, -0.1 * i] for i in range(5)])
    assert "/cell/robot/left/execution/progress_s" in entities(path), "a message without a sim step too"


def test_rerun_logger_thins_images_to_their_rate(tmp_path):
    rec = rr.RecordingStream("hrcell-test", recording_id="thin")
    rec.save(str(tmp_path / "thin.rrd"))
    logger = RerunLogger(rec, image_rate_hz=1.0)
    image = valid_example(proto.Image)
    assert logger.log("hrc/c/cam/rgb/cam0", image) is True
    assert logger.log("hrc/c/cam/rgb/cam0", image) is False, "a second image within 1 s is thinned out"
    assert logger.log("hrc/c/cam/rgb/cam1", image) is True, "per key"
    assert logger.log("hrc/c/s/joint_state/left", valid_example(proto.JointState)) is True, "only images"
    logger.flush()
    rec.disconnect()


def test_every_bone_joins_two_body_joints():
    names = set(BODY_JOINTS)
    assert BONES
    for a, b in BONES:
        assert a in names, a
        assert b in names, b
        assert a != b
    assert len(set(BONES)) == len(BONES), "no bone twice"
    # The bones make one tree over the joints they touch (no islands, no cycles).
    touched = {j for bone in BONES for j in bone}
    assert len(BONES) == len(touched) - 1


def test_a_skeleton_is_logged_at_its_times_with_its_bones_colours_and_labels_once(tmp_path):
    """Each frame's joints and bones at its capture time and sim step; an occluded joint in the inferred
    colour; the joint names logged with the first frame only (they stay with the points), again when they
    change; a message of time series alone between two frames leaves their times alone."""
    from services.recorder.core import INFERRED_RGB, TRACKED_RGB

    path = tmp_path / "skeleton.rrd"
    rec = rr.RecordingStream("hrcell-test", recording_id="skeleton")
    rec.save(str(path))
    logger = RerunLogger(rec)
    t0 = 1_800_000_000_000_000_000
    frames = []
    for i in range(3):
        xyz = np.arange(len(BODY_JOINTS) * 3, dtype=np.float32).reshape(-1, 3) / 100 + i
        joints = [proto.SkeletonJoint(name=n, xyz_m=tuple(map(float, p)), tracked=(n != "wrist_left" or i != 1))
                  for n, p in zip(BODY_JOINTS, xyz, strict=True)]  # fmt: skip
        logger.log("hrc/c/twin/skeleton", proto.Skeleton(header=proto.Header(capture_time_ns=t0 + i * 33_000_000, sim_step=10 + i),
                                                         body_id=1, joints=joints))  # fmt: skip
        logger.log("hrc/c/twin/joint_state/left", proto.JointState(header=proto.Header(capture_time_ns=t0 + 5), arm="left",
                                                                   names=["a"], position_rad=[0.0]))  # fmt: skip
        frames.append(xyz)
    logger.log("hrc/c/twin/skeleton", proto.Skeleton(header=proto.Header(capture_time_ns=t0 + 99_000_000, sim_step=13), body_id=1,
                                                     joints=[proto.SkeletonJoint(name="head", xyz_m=(0.0, 0.0, 1.7))]))  # fmt: skip
    logger.flush()
    rec.disconnect()

    def rows(entity: str, component: str) -> list[tuple[int, int, object]]:
        out = []
        for chunk in RrdReader(path).stream().filter(content=entity).to_chunks():
            rb = chunk.to_record_batch()
            if component in rb.schema.names and "capture_time" in rb.schema.names:
                out += zip(rb.column("capture_time").cast("int64").to_pylist(), rb.column("sim_step").to_pylist(),
                           rb.column(component).to_pylist(), strict=True)  # fmt: skip
        return sorted((t, s, v) for t, s, v in out if v is not None)

    bones = rows("/world/human/1/bones", "LineStrips3D:strips")
    assert [(t - t0, s) for t, s, _ in bones] == [(i * 33_000_000, 10 + i) for i in range(3)], "one head: no bones"
    at = {n: k for k, n in enumerate(BODY_JOINTS)}
    for (_, _, strips), xyz in zip(bones, frames, strict=True):
        assert len(strips) == len(BONES)
        for (a, b), strip in zip(BONES, strips, strict=True):
            assert np.allclose(strip, [xyz[at[a]], xyz[at[b]]])
    positions = rows("/world/human/1/joints", "Points3D:positions")
    assert [s for _, s, _ in positions] == [10, 11, 12, 13]
    assert np.allclose(positions[2][2], frames[2])
    colours = rows("/world/human/1/joints", "Points3D:colors")
    wrist = at["wrist_left"]
    rgb = [[(c >> 24, (c >> 16) & 255, (c >> 8) & 255) for c in v] for _, _, v in colours]
    assert rgb[1][wrist] == INFERRED_RGB and rgb[0][wrist] == rgb[2][wrist] == TRACKED_RGB
    labels = rows("/world/human/1/joints", "Points3D:labels")
    assert [(s, v) for _, s, v in labels] == [(10, list(BODY_JOINTS)), (13, ["head"])]
