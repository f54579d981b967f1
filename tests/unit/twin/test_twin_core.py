"""The twin's simulation core: commands are followed, worker-robot contacts become collision events."""

from __future__ import annotations

import numpy as np
import pytest
import sapien

import proto
from proto import topics
from proto.robot import CommandMode
from services.twin.config import Config
from services.twin.core import TwinCore
from twin.worker import Capsule


def _core(robot: str = "baxter", worker: bool = True) -> TwinCore:
    return TwinCore(Config(robot=robot, worker=worker, render=False))


@pytest.mark.parametrize("robot", ["baxter", "yumi"])
def test_a_commanded_joint_trajectory_is_followed(robot):
    core = _core(robot, worker=False)
    arm = core.arms["left"]
    q0 = arm.target.copy()
    amplitude = np.array([0.3, 0.2, 0.3, 0.25, 0.3, 0.3, 0.4])
    errors = []
    for k in range(int(2.0 * core.config.physics_hz)):  # 2 s of a slow sine, a new set point every step
        t = k * core.dt_s
        w = 2 * np.pi * 0.5
        q = q0 + amplitude * np.sin(w * t)
        qd = amplitude * w * np.cos(w * t)
        assert np.all((q >= arm.lower) & (q <= arm.upper))
        core.command(proto.JointCommand(header=proto.Header(), arm="left", position_rad=list(q), velocity_rad_s=list(qd)))
        outs = core.step()
        states = [o.msg for o in outs if o.stream is topics.JOINT_STATE and o.instance == "left"]
        if states and t > 0.3:
            errors.append(np.abs(np.array(states[0].position_rad) - q).max())
    assert errors and max(errors) < 0.05, max(errors)


def test_commands_are_clipped_to_the_joint_limits_and_bad_ones_refused():
    core = _core(worker=False)
    arm = core.arms["right"]
    core.command(proto.JointCommand(header=proto.Header(), arm="right", position_rad=[10.0] * 7))
    assert np.allclose(arm.target, arm.upper)
    with pytest.raises(ValueError, match="positions for 7 joints"):
        core.command(proto.JointCommand(header=proto.Header(), arm="right", position_rad=[0.0] * 3))
    with pytest.raises(ValueError, match="no arm"):
        core.command(proto.JointCommand(header=proto.Header(), arm="middle", position_rad=[0.0] * 7))
    core.command(proto.JointCommand(header=proto.Header(), arm="right", mode=CommandMode.VELOCITY,
                                    velocity_rad_s=[100.0] + [0.0] * 6))  # fmt: skip
    assert arm.velocity_target[0] == pytest.approx(arm.max_velocity[0])


@pytest.mark.parametrize("withdraws", [True, False])
def test_a_worker_hand_driven_into_a_robot_link_is_a_collision_event(withdraws):
    core = TwinCore(Config(robot="baxter", render=False, worker_withdraws=withdraws))
    gripper = next(link for link in core.cell.articulation.links if link.entity.name == "left_lower_forearm")
    target = np.asarray(gripper.entity.pose.p, dtype=float)
    hand = next(c for c in core.worker_state.capsules if c.link.startswith("hand"))
    # Hold the worker's own motion and sweep its hand capsule through the gripper.
    core.worker_waiting = True
    events = []
    for s in np.linspace(0.0, 1.0, 120):
        a = target + np.array([0.0, -0.3 + 0.4 * s, 0.0])
        core.worker_body.move([Capsule(hand.link, a, a + np.array([0.0, 0.05, 0.0]), hand.radius_m)])
        events += [o.msg for o in core.step() if o.stream is topics.COLLISION]
    assert events, "the hand passed through the gripper without a contact"
    first = events[0]
    assert first.human_link == hand.link and first.robot_link in core.robot_links
    assert first.arm == "left" and first.impulse_n_s >= 0.0
    assert np.linalg.norm(np.array(first.position_m) - target) < 0.3
    # One touch is one event, not one a step.
    assert len({(e.human_link, e.robot_link) for e in events}) == len(events)
    # The worker is told of each (it draws back a reaching hand), unless the twin is set not to.
    assert core.worker.touches == (len(events) if withdraws else 0)


def test_the_worker_keeps_clear_of_points_all_along_the_robot_s_links_over_the_bench():
    core = _core("yumi")  # (at home more of YuMi's arms lie over the bench's far edge than of Baxter's)
    try:
        segments = core._robot_segments.now()
        points = core._robot_segments.points(0.05)
        for _, a, b in segments:  # each link's ends, and points along it no more than 5 cm apart
            on = points[np.linalg.norm(np.cross(points - a, b - a), axis=1) < 1e-6 * np.linalg.norm(b - a)]
            along = np.sort((on - a) @ (b - a) / np.dot(b - a, b - a))
            along = along[(along >= -1e-9) & (along <= 1 + 1e-9)]
            assert along[0] < 1e-9 and along[-1] > 1 - 1e-9
            assert np.diff(along).max() * np.linalg.norm(b - a) <= 0.05 + 1e-9
        layout = core.cell.layout
        over = core._robot_over_bench()
        (cx, cy), (sx, sy) = layout.bench_centre_xy_m, layout.bench_size_m[:2]
        assert len(over) and np.all(np.abs(over[:, 0] - cx) <= sx / 2) and np.all(np.abs(over[:, 1] - cy) <= sy / 2)
        assert np.all(over[:, 2] > layout.table_height_m)
        # More than the links' origins: the points between them are what the worker's way must clear.
        origins = np.array([link.entity.pose.p for link in core.cell.articulation.links])
        assert np.linalg.norm(over[:, None] - origins[None], axis=2).min(axis=1).max() > 0.04
        assert np.array_equal(core.worker.layout.robot_now(), over)
    finally:
        core.close()


def _run(seed: int, steps: int = 240 * 3) -> list[tuple]:
    core = TwinCore(Config(robot="yumi", render=False, seed=seed, participant_seed=2))
    trace = []
    for _ in range(steps):
        for o in core.step():
            if o.stream is topics.SKELETON:
                trace.append(tuple(j.xyz_m for j in o.msg.joints))
            elif o.stream is topics.JOINT_STATE:
                trace.append(tuple(o.msg.position_rad))
    trace.append(tuple(tuple(p) for p in core.cell.object_positions().values()))
    return trace


def test_one_seed_twice_runs_the_same_and_another_seed_differently():
    a, b, c = _run(5), _run(5), _run(6)
    assert a == b
    assert a != c


@pytest.mark.parametrize(("robot", "physics_hz", "expected_hz"), [("baxter", 240.0, 100), ("yumi", 500.0, 250), ("yumi", 240.0, 240)])
def test_joint_states_come_at_the_robot_s_own_rate(robot, physics_hz, expected_hz):
    core = TwinCore(Config(robot=robot, worker=False, render=False, physics_hz=physics_hz))
    n = sum(o.instance == "left" for _ in range(int(physics_hz)) for o in core.step() if o.stream is topics.JOINT_STATE)
    assert abs(n - expected_hz) <= 1, n


@pytest.mark.parametrize(("gripper_state_hz", "expected_hz"), [(25.0, 25), (0.0, 100)])
def test_gripper_states_come_at_their_own_rate_or_with_every_joint_state(gripper_state_hz, expected_hz):
    core = TwinCore(Config(robot="baxter", worker=False, render=False, gripper_state_hz=gripper_state_hz))
    outs = [o for _ in range(int(core.config.physics_hz)) for o in core.step() if o.instance == "right"]
    grippers = [o.msg for o in outs if o.stream is topics.GRIPPER_STATE]
    assert abs(len(grippers) - expected_hz) <= 1, len(grippers)
    assert abs(sum(o.stream is topics.JOINT_STATE for o in outs) - 100) <= 1, "joint states at Baxter's 100 Hz"
    assert all(g.arm == "right" and g.width_m >= 0 for g in grippers)


def test_closing_the_core_waits_for_a_frame_in_flight():
    from twin.render import render_error

    if render_error() is not None:
        pytest.skip(f"no renderer: {render_error()}")
    core = TwinCore(Config(worker=False, render=True))
    while core._pending_frame is None:  # a frame is rendering in the renderer's threads
        core.step()
    core.close()
    assert core._pending_frame is None
    core.close()  # closing twice is harmless


def test_in_real_time_messages_are_stamped_with_the_simulated_clock():
    core = _core(worker=True)
    skeletons = [o.msg for _ in range(120) for o in core.step() if o.stream is topics.SKELETON]
    assert skeletons and all(m.header.capture_time_ns == 0 for m in skeletons)  # lockstep: the bus stamps
    import time

    core.wall_epoch_ns = time.time_ns() - core.sim_time_ns - 10_000_000_000  # simulated time 10 s behind
    stamped = [(o.msg, core.sim_time_ns) for _ in range(120) for o in core.step() if o.stream is topics.SKELETON]
    # Each frame carries the wall time at which its simulated state was current: 1/30 s apart exactly,
    # whatever the loop's jitter; never in the future.
    stamps = np.array([m.header.capture_time_ns for m, _ in stamped])
    np.testing.assert_allclose(np.diff(stamps) / 1e9, 1 / 30, atol=1.5 / core.config.physics_hz)
    assert np.all(stamps - core.wall_epoch_ns == [t for _, t in stamped])
    assert stamps[-1] <= time.time_ns()


def test_when_every_apple_is_in_a_buffer_a_reset_press_starts_the_next_run():
    core = _core(worker=False)
    layout = core.cell.layout
    oids = sorted(core.cell.objects)
    assert not core.run_finished() and not core.reset_wanted()
    places = [p for ps in layout.robot_buffers.values() for p in ps]
    for k, oid in enumerate(oids):  # two in the robot's buffers, the rest in the worker's
        p = places[k] if k < 2 else layout.worker_buffer
        core.cell.objects[oid].entity.set_pose(sapien.Pose([p[0], p[1], layout.table_height_m + 0.02]))
    assert core.run_finished() and core.reset_wanted()
    core._restart()
    assert core.runs == 2 and not core.run_finished()
    on_bench = [np.asarray(core.cell.objects[o].entity.pose.p) for o in oids]
    assert all(any(a.contains_xy(p[0], p[1]) for a in layout.collaborative_areas()) for p in on_bench)


def test_the_worker_alone_puts_a_run_s_apples_in_the_tray_side_by_side_and_presses_reset():
    core = TwinCore(Config(render=False, participant_seed=0))
    layout = core.cell.layout
    resets = []
    for _ in range(int(60 * core.config.physics_hz)):
        resets += [out.msg for out in core.step() if out.stream is topics.RESET]
        if resets:
            break
    assert resets, "the worker did not finish a run in 60 s"
    first = resets[0]
    assert first.finished and first.run == 2 and first.robot_apples == 0 and core.runs == 2
    # The press put the apples back on the bench: none was lost off it, none is still in the tray.
    p = np.array([o.entity.pose.p for o in core.cell.objects.values()])
    assert (p[:, 2] > layout.table_height_m).all()
    assert all(any(a.contains_xy(x, y) for a in layout.collaborative_areas()) for x, y, _ in p)


def test_apples_put_down_over_the_tray_take_its_free_places():
    from twin.scenes.picking import worker_tray_slots

    core = _core(worker=False)
    layout = core.cell.layout
    over = np.asarray(layout.worker_buffer, float) + [0.01, -0.02, 0.06]
    places = []
    for oid in sorted(core.cell.objects):
        places.append(core._put_down(oid, over))
        core.cell.objects[oid].entity.set_pose(sapien.Pose(places[-1]))
    slots = worker_tray_slots(layout, next(iter(core.cell.objects.values())).radius_m)
    assert np.allclose(places, slots[: len(places)])
    # Away from the tray an apple stays where it was let go.
    elsewhere = np.array([0.0, 0.1, layout.table_height_m + 0.05])
    assert np.allclose(core._put_down(1, elsewhere), elsewhere)


def test_a_waiting_worker_stands_still_until_the_start_signal():
    core = TwinCore(Config(render=False, participant_seed=0, worker_waits_for=["task"]))

    def wrist_after(seconds):
        resets = []
        for _ in range(int(seconds * core.config.physics_hz)):
            resets += [o.msg for o in core.step() if o.stream is topics.RESET]
        return np.array(core.worker_state.joint("wrist_right")), resets

    before, _ = wrist_after(0.1)
    still, resets = wrist_after(2.0)
    assert np.allclose(before, still) and not resets
    core.start_worker()
    moved, resets = wrist_after(2.0)
    assert [(r.reason, r.run, r.finished) for r in resets] == [("start", 1, False)]
    assert np.linalg.norm(moved - still) > 0.05


@pytest.mark.parametrize("robot, links", [
    ("baxter", {"r_gripper_l_finger": "right", "l_gripper_r_finger_tip": "left", "left_wrist": "left", "torso": ""}),
    ("yumi", {"gripper_r_finger_l": "right", "gripper_l_finger_r": "left", "yumi_link_3_l": "left", "yumi_body": ""}),
])  # fmt: skip
def test_a_contact_names_the_arm_whose_link_was_touched(robot, links):
    core = TwinCore(Config(render=False, worker=False, robot=robot))
    assert {name: core._link_sides[name] for name in links} == links
