"""The recorder's cost: CPU time a message through ``RerunLogger.log`` into an .rrd file, per message type
the cell publishes often, and what that comes to at the default cell's rates.

Run ``python -m bench.recorder [--quick] [--json PATH]`` (or ``hrcell bench recorder``). Each type's
messages are made ahead of time with the shapes the cell gives them (the body tracker's 25 joints, a
hand's 21 keypoints, both arms' safety figures with their closest points, Baxter's 7 joints), logged one
after another and flushed; ``cpu_us`` is the process's CPU time over them (``time.process_time``: rerun's
encoding and writing threads included, as they are the recorder's too) divided by their number. ``rate_hz``
is the type's rate in ``hrcell up`` (``RATES_HZ``), ``core_percent`` the share of one core the recorder
spends on it at that rate.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import rerun as rr

import proto
from bench.report import machine_info, print_table, write_json
from proto.sensors import BODY_JOINTS, HAND_KEYPOINTS
from services.recorder.core import RerunLogger

RATES_HZ = {"skeleton": 30.0, "hand_keypoints": 60.0, "safety_state": 50.0, "joint_state": 200.0,
            "joint_command": 190.0, "gripper_state": 50.0, "arm_status": 43.0}  # fmt: skip
"""Messages a second in ``hrcell up`` (``hrcell bus list``): the skeleton at 30 Hz, both hands, the safety
verdict at 50 Hz, both arms' joint states at 100 Hz, commands at ~95 Hz, gripper states at 25 Hz, arm status."""

ARMS = ("left", "right")


def _messages(rng: np.random.Generator) -> dict[str, Callable[[int], proto.Message]]:
    t0 = time.time_ns()

    def header(i: int) -> proto.Header:
        return proto.Header(capture_time_ns=t0 + i * 10_000_000, sim_step=i)

    def skeleton(i: int) -> proto.Skeleton:
        return proto.Skeleton(header=header(i), body_id=1, joints=[
            proto.SkeletonJoint(name=n, xyz_m=tuple(rng.normal(size=3)), tracked=bool(rng.random() > 0.1)) for n in BODY_JOINTS])  # fmt: skip

    def hand(i: int) -> proto.HandKeypoints:
        return proto.HandKeypoints(header=header(i), hand=ARMS[i % 2], keypoints=[
            proto.Keypoint(name=n, xyz_m=tuple(rng.normal(size=3))) for n in HAND_KEYPOINTS])  # fmt: skip

    def safety(i: int) -> proto.SafetyState:
        return proto.SafetyState(header=header(i), arms=[proto.ArmSafety(
            arm=a, min_distance_m=float(rng.uniform(0.1, 1.0)), protective_distance_m=0.4, virtual_force_n=2.0,
            speed_scale=1.0, flag=proto.Flag.GO, closest_points_m=(tuple(rng.normal(size=3)), tuple(rng.normal(size=3))))
            for a in ARMS])  # fmt: skip

    names = [f"joint_{k}" for k in range(7)]

    def joint_state(i: int) -> proto.JointState:
        return proto.JointState(header=header(i), arm=ARMS[i % 2], names=names, position_rad=rng.normal(size=7).tolist(),
                                velocity_rad_s=rng.normal(size=7).tolist(), effort_nm=rng.normal(size=7).tolist())  # fmt: skip

    def joint_command(i: int) -> proto.JointCommand:
        return proto.JointCommand(header=header(i), arm=ARMS[i % 2], names=names, position_rad=rng.normal(size=7).tolist(),
                                  velocity_rad_s=rng.normal(size=7).tolist())  # fmt: skip

    def gripper_state(i: int) -> proto.GripperState:
        return proto.GripperState(header=header(i), arm=ARMS[i % 2], width_m=float(rng.uniform(0, 0.04)))

    def arm_status(i: int) -> proto.ArmStatus:
        return proto.ArmStatus(header=header(i), arm=ARMS[i % 2], state=proto.ExecutionState.MOVING)

    return {"skeleton": skeleton, "hand_keypoints": hand, "safety_state": safety, "joint_state": joint_state,
            "joint_command": joint_command, "gripper_state": gripper_state, "arm_status": arm_status}  # fmt: skip


def measure(n: int, folder: Path) -> list[dict]:
    rng = np.random.default_rng(0)
    rows = []
    for name, make in _messages(rng).items():
        msgs = [make(i) for i in range(n)]
        rec = rr.RecordingStream("hrcell-bench", recording_id=f"bench-{name}")
        rec.save(str(folder / f"{name}.rrd"))
        logger = RerunLogger(rec, image_rate_hz=0)
        start = time.process_time()
        for m in msgs:
            logger.log(f"hrc/bench/twin/{name}", m)
        logger.flush()
        cpu_us = (time.process_time() - start) / n * 1e6
        rec.disconnect()
        rate = RATES_HZ[name]
        rows.append({"message": name, "cpu_us": cpu_us, "rate_hz": rate, "core_percent": cpu_us * rate / 1e4, "n": n})
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="hrcell bench recorder", description=__doc__.split("\n\n")[0])
    p.add_argument("--json", default=None, metavar="PATH")
    p.add_argument("--quick", action="store_true", help="200 messages a type (for tests)")
    p.add_argument("--messages", type=int, default=None, help="messages a type (default 3000)")
    args = p.parse_args(argv)
    n = args.messages if args.messages is not None else 200 if args.quick else 3000
    if n < 1:
        p.error("--messages must be 1 or more")
    with tempfile.TemporaryDirectory(prefix="hrcell-bench-recorder-") as tmp:
        rows = measure(n, Path(tmp))
    total = sum(r["core_percent"] for r in rows)
    print_table(rows, ["message", "cpu_us", "rate_hz", "core_percent", "n"])
    print(f"at the cell's rates: {total:.1f} % of one core for these messages")
    if args.json:
        write_json(args.json, {"benchmark": "recorder", "machine": machine_info(), "messages": rows,
                               "core_percent_total": total})  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
