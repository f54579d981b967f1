"""The twin's simulation, without I/O: the scene, the robot's hardware, the worker and the sensors.

Consumes joint and gripper commands; produces, at each sensor's rate, the messages a real cell would
publish: joint and gripper states, the body-tracking skeleton and hand keypoints, camera frames and
camera info, worker-robot collision events, reset presses, and the clock.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from dataclasses import dataclass

import msgspec
import numpy as np
import sapien

import proto
from proto import Header, topics
from proto.sensors import BODY_JOINTS, HAND_KEYPOINTS
from proto.topics import Stream
from services.twin.config import Config
from twin import scene_view
from twin.hardware import ArmHardware
from twin.occlusion import occluded_joints
from twin.render import lower_priority_of_threads_since, render_error, thread_ids
from twin.scenes import Cell, build_scene
from twin.scenes.picking import worker_tray_slots
from twin.worker import LayoutView, Participant, TrackingNoise, Worker, population
from twin.worker_body import WorkerBody

log = logging.getLogger("hrcell.twin")

ROBOT_POINT_SPACING_M = 0.05
"""The spacing of the points along the robot's links that the worker keeps clear of (``_robot_over_bench``)."""
WORKER_HZ = 30.0  # the body tracker's rate; the motion model is smooth and the physics moves the capsules to its targets
CAMERA_READOUT_S = 1.0 / 60.0
"""A frame is rendered from the scene at its capture time and published this much later: the renderer
works in its own threads meanwhile, in parallel with physics (a real RGB-D camera has tens of ms of
latency too). The frame's ``capture_time_ns`` and ``sim_step`` are those of the rendered state.

In real time (``pace_frames``, which the twin service sets when it follows the wall clock), a frame is
fetched once the renderer has also had ``readout_wall_s`` of wall-clock time for it: fetching holds
the interpreter until the renderer is done (SAPIEN keeps the GIL), so an early fetch would stop
physics for the rest of the render. ``readout_wall_s`` adapts to what this machine takes (longer
after a fetch that had to wait, a little shorter after one that did not), within ``READOUT_WALL_S``.
A frame that falls due while one is being rendered is taken late, as soon as the renderer is free;
any more are dropped and counted (``frames_dropped``), as a real camera drops frames: the simulation
keeps to the wall clock and the camera runs as fast as this machine renders, up to its rate.
Otherwise (lockstep, or the core stepped on its own) each frame is waited for at its readout, so
that the frames are the same from run to run."""
READOUT_WALL_S = (0.03, 0.3)
"""Bounds of the adaptive wall-clock readout time, s."""
FETCH_WAITED_S = 0.003
"""A fetch that took longer than this waited for the renderer: the readout time was too short."""
WORKER_BUFFER_RADIUS_M = 0.12
"""An apple resting this close (horizontally) to the worker's buffer point is in the worker's tray."""
ROBOT_PLACE_RADIUS_M = 0.045
"""An apple this close (horizontally) to a place of the robot's buffers is in that place."""
LOST_BELOW_M = 0.1
"""An apple this far below the bench top has fallen off it: lost for the run (nobody picks it up)."""
CONTACT_GAP_S = 0.25  # a contact pair apart this long counts as a new collision when it touches again


@dataclass
class Out:
    """A message for the bus: its stream, instance and body."""

    stream: Stream
    msg: proto.Message
    instance: str | None = None


class _Every:
    """True once a period of simulated time."""

    def __init__(self, rate_hz: float):
        self.period_ns = int(1e9 / rate_hz) if rate_hz > 0 else 0
        self.next_ns = 0

    def due(self, now_ns: int) -> bool:
        if not self.period_ns or now_ns < self.next_ns:
            return False
        self.next_ns = max(self.next_ns + self.period_ns, now_ns - self.period_ns)
        return True


class TwinCore:
    """The simulated cell, stepped by ``step()``; each step yields the messages due."""

    def __init__(self, config: Config, cell_id: str = "sim"):
        self.config = config
        threads_before_rendering = thread_ids()  # the render device starts threads of its own
        self.render_problem = render_error() if config.render else "rendering turned off in the config"
        self.rendering = config.render and self.render_problem is None
        self.cell: Cell = build_scene(config.scene, robot=config.robot, render=self.rendering, seed=config.seed)
        self.scene = self.cell.scene
        self.dt_s = 1.0 / config.physics_hz
        self.scene.set_timestep(self.dt_s)
        self.step_count = 0
        self.sim_time_ns = 0
        self.wall_epoch_ns: int | None = None
        """In real time: the wall-clock time (ns since the Unix epoch) at simulated time 0, kept by the
        pacing loop, so that a message's ``capture_time_ns`` is when its state was current. The twin's loop
        steps physics in bursts when the machine is busy, so the publish time, which the bus would stamp
        otherwise, jitters by tens of ms against the 33 ms between tracker frames and makes speeds read
        from successive frames several times too high. None (lockstep): the bus stamps, ``sim_step`` times."""
        self.arms = {side: ArmHardware(self.cell.articulation, self.cell.robot, side) for side in self.cell.robot.arms}
        self._link_sides = self.cell.robot.link_sides(self.cell.articulation)
        self.robot_links = {link.entity.name for link in self.cell.articulation.links}
        self._robot_segments = scene_view.RobotSegments(self.cell.articulation)
        joint_state_hz = config.joint_state_hz or self.cell.robot.joint_state_hz
        self._rates = {
            "joint_state": _Every(joint_state_hz),
            "gripper_state": _Every(config.gripper_state_hz or joint_state_hz),
            "skeleton": _Every(config.skeleton_hz),
            "camera": _Every(config.camera.rate_hz),
            "camera_info": _Every(1.0),
            "clock": _Every(50.0 if config.mode == "realtime" else 0.0),  # lockstep: the service ticks
            "worker": _Every(WORKER_HZ),
            "scene": _Every(config.scene_hz),
            "scene_static": _Every(0.5),
        }
        self.camera = None
        self._pending_frame: tuple[Header, int, float] | None = None  # header, sim time, wall time (s)
        self.pace_frames = False  # fetch frames by the wall clock too (the service in real time)
        self.readout_wall_s = 0.1  # adapts: see CAMERA_READOUT_S
        self._frame_late = False  # a frame fell due while one was being rendered: it starts next
        self.frames_rendered = 0
        self.frames_dropped = 0  # camera frames due while the previous one was still being rendered
        self._readout_ns = int(CAMERA_READOUT_S * 1e9)
        if self.rendering:
            from twin.camera import CameraTwin

            self.camera = CameraTwin(self.scene, config.camera)
            # The first picture compiles the renderer's shaders: seconds on lavapipe, during which the
            # renderer holds the interpreter. Take it now, while the service is configuring, not in
            # its first step (where it would stall the clock and the heartbeat).
            self.scene.update_render()
            self.camera.capture()
            if config.mode == "realtime":
                # Real time comes first: the rasterizer draws in the CPU time physics and the cell's
                # services leave (frames are dropped, not the simulation slowed, when there is none).
                if n := lower_priority_of_threads_since(threads_before_rendering, config.render_niceness):
                    log.info("the renderer's %d threads run at nice %d, below physics", n, config.render_niceness)
        self.rng = np.random.default_rng(config.seed)
        self.worker: Worker | None = None
        self.worker_body: WorkerBody | None = None
        self.worker_state = None
        self.held: dict[str, int] = {}  # worker hand -> apple id
        self.runs = 1  # the current run (10 apples); the next starts when the worker presses reset after it
        self.worker_waiting = bool(config.worker_waits_for)  # until the start signal (``start_worker``)
        self._start_pending = False
        self._touching: dict[tuple[str, str], int] = {}  # contact pair -> last sim time seen (ns)
        self._parts: dict[object, tuple[str, str] | None] = {}  # a contact's body -> what it is (_part)
        if config.worker:
            self._add_worker()

    # --- the worker
    def start_worker(self) -> None:
        """The start signal: the worker begins at the next step (a ``reset`` event, reason ``start``)."""
        if self.worker_waiting:
            self.worker_waiting = False
            self._start_pending = True

    def participant(self) -> Participant:
        return population(self.config.participant_seed + 1, seed=0)[self.config.participant_seed]

    def _robot_over_bench(self) -> np.ndarray:
        """(M, 3) points along the robot's links (each joint's parent origin to its child's, at most
        ``ROBOT_POINT_SPACING_M`` apart) above the bench top and over its footprint, m."""
        layout = self.cell.layout
        p = self._robot_segments.points(ROBOT_POINT_SPACING_M)
        (cx, cy), (sx, sy) = layout.bench_centre_xy_m, layout.bench_size_m[:2]
        over = (np.abs(p[:, 0] - cx) <= sx / 2) & (np.abs(p[:, 1] - cy) <= sy / 2) & (p[:, 2] > layout.table_height_m)
        return p[over]

    def _objects(self) -> tuple[list[int], np.ndarray, np.ndarray]:
        """The objects' ids, their positions (n, 3), m, and whether each rests on the bench (n,): its
        centre no higher than three radii above the top."""
        objects = self.cell.objects
        p = np.array([obj.entity.pose.p for obj in objects.values()], dtype=float).reshape(-1, 3)
        radius = np.array([obj.radius_m for obj in objects.values()], dtype=float)
        return list(objects), p, p[:, 2] <= self.cell.layout.table_height_m + 3 * radius

    def _in_robot_buffers(self, p: np.ndarray) -> np.ndarray:
        """(n,) bool: whether each position (n, 3) rests on a place of the robot's buffers."""
        places = np.array([q[:2] for qs in self.cell.layout.robot_buffers.values() for q in qs], dtype=float).reshape(-1, 2)
        return np.any(np.linalg.norm(p[:, None, :2] - places[None], axis=-1) < ROBOT_PLACE_RADIUS_M, axis=1)

    def _in_buffers(self, p: np.ndarray) -> np.ndarray:
        """(n,) bool: in the robot's buffers or the worker's tray."""
        mine = np.asarray(self.cell.layout.worker_buffer, float)[:2]
        return self._in_robot_buffers(p) | (np.linalg.norm(p[:, :2] - mine, axis=1) < WORKER_BUFFER_RADIUS_M)

    def _available_apples(self) -> dict[str, np.ndarray]:
        layout = self.cell.layout
        held = set(self.held.values())
        ids, p, resting = self._objects()
        free = resting & ~self._in_buffers(p)
        # The collaborative areas, and the worker's own (where an apple can end up knocked or dropped).
        return {str(oid): p[k] for k, oid in enumerate(ids)
                if free[k] and oid not in held and any(a.contains_xy(p[k, 0], p[k, 1]) for a in layout.areas)}  # fmt: skip

    def robot_buffer_count(self) -> int:
        return int(np.count_nonzero(self._in_robot_buffers(self._objects()[1])))

    def robot_buffers_full(self) -> bool:
        capacity = sum(len(ps) for ps in self.cell.layout.robot_buffers.values())
        return self.robot_buffer_count() >= capacity

    def run_finished(self) -> bool:
        """Every apple is in a buffer (the worker's or the robot's) or lost (off the bench, or out of
        every area): none left to pick, in a hand or in a gripper. The worker then presses reset and the next run starts
        (``_restart``)."""
        layout = self.cell.layout
        if not self.cell.objects or self.held:
            return False
        _, p, resting = self._objects()
        in_buffers = self._in_buffers(p)
        for k in range(len(p)):
            # Lost for the run: off the bench, or pushed out of every area (to the robot's side of the
            # bench, say), where nobody picks it.
            lost = p[k, 2] < layout.table_height_m - LOST_BELOW_M or (
                resting[k] and not any(a.contains_xy(p[k, 0], p[k, 1]) for a in layout.areas))
            if not (lost or (resting[k] and in_buffers[k])):
                return False
        return True

    def _put_down(self, oid: int, position: np.ndarray) -> np.ndarray:
        """Where an apple the worker lets go of comes to rest: over the tray, in its first free place (a
        person puts apples in a box side by side, not on top of each other); elsewhere, where it was let
        go."""
        layout = self.cell.layout
        mine = np.asarray(layout.worker_buffer, float)
        if np.hypot(*(position[:2] - mine[:2])) >= WORKER_BUFFER_RADIUS_M:
            return position
        others = [np.asarray(o.entity.pose.p, float) for k, o in self.cell.objects.items() if k != oid]
        for slot in worker_tray_slots(layout, self.cell.objects[oid].radius_m):
            if all(np.linalg.norm(slot - q) > 0.5 * self.cell.objects[oid].radius_m for q in others):
                return slot
        return position

    def reset_wanted(self) -> bool:
        """The worker should press reset: the robot's buffers are full, or the run is over."""
        return self.robot_buffers_full() or self.run_finished()

    def _add_worker(self) -> None:
        layout = self.cell.layout
        stand = (layout.worker_stand_xy_m[0], layout.worker_stand_xy_m[1], 0.0)
        view = LayoutView(
            stand_position=stand,
            buffer_position=layout.worker_buffer,
            reset_button_position=(layout.reset_button[0], layout.reset_button[1], layout.table_height_m + 0.03),
            apples=self._available_apples,
            robot_buffers_full=self.reset_wanted,
            table_height_m=layout.table_height_m,
            object_radius_m=next(iter(self.cell.objects.values())).radius_m if self.cell.objects else 0.035,
            robot_points=self._robot_over_bench,
        )
        self.worker = Worker(self.participant(), view, seed=self.config.seed)
        self.worker_state = self.worker.state
        self.worker_body = WorkerBody(self.scene, self.worker_state.capsules, render=self.rendering)
        cam = np.asarray(self.config.camera.eye_m)
        forward = np.asarray(self.config.camera.target_m) - cam
        self.tracker = TrackingNoise(cam, forward, seed=self.config.seed)

    def _body(self, oid: int) -> sapien.physx.PhysxRigidDynamicComponent:
        return self.cell.objects[oid].entity.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)

    def _worker_step(self, dt: float) -> Iterator[Out]:
        state = self.worker.step(dt)
        self.worker_state = state
        self.worker_body.move(state.capsules)
        for event in state.events:
            log.debug("worker at %.2f s: %s, %s hand, apple %s%s", event.t_s, event.kind, event.hand, event.object_id,
                      f" ({event.detail})" if event.detail else "")  # fmt: skip
            if event.kind == "grasped" and event.object_id is not None:
                oid = int(event.object_id)
                self.held[event.hand] = oid
                self._body(oid).set_kinematic(True)
            elif event.kind == "released" and event.hand in self.held:
                oid = self.held.pop(event.hand)
                body = self._body(oid)
                body.set_kinematic(False)
                self.cell.objects[oid].entity.set_pose(sapien.Pose(self._put_down(oid, np.asarray(event.position, float))))
                body.set_linear_velocity([0.0, 0.0, 0.0])
                body.set_angular_velocity([0.0, 0.0, 0.0])
            elif event.kind == "pressed_reset":
                finished, robot_apples = self.run_finished(), self.robot_buffer_count()
                self._restart() if finished else self._empty_robot_buffers()
                yield Out(topics.RESET, proto.ResetEvent(header=self._header(), reason="button", run=self.runs,
                                                         finished=finished, robot_apples=robot_apples))  # fmt: skip
        for hand, oid in self.held.items():
            if hand in state.held:  # the apple travels in the hand until released
                self._body(oid).set_kinematic_target(sapien.Pose(state.held[hand][1]))

    def _restart(self) -> None:
        """The next run: every apple back on the bench, at new random places in the collaborative areas
        (HIP §IV.A: a run is 10 apples; the twin runs one after the other)."""
        layout = self.cell.layout
        areas = tuple(a.name for a in layout.collaborative_areas())
        oids = sorted(self.cell.objects)
        for oid, p in zip(oids, layout.random_points(areas, len(oids), self.rng), strict=True):
            self.cell.objects[oid].entity.set_pose(sapien.Pose(p))
            body = self._body(oid)
            body.set_linear_velocity([0.0, 0.0, 0.0])
            body.set_angular_velocity([0.0, 0.0, 0.0])
        self.runs += 1
        log.info("run %d: %d apples back on the bench", self.runs, len(oids))

    def _empty_robot_buffers(self) -> None:
        """What the worker does before pressing reset in the paper: puts the robot's apples back."""
        layout = self.cell.layout
        ids, p, _ = self._objects()
        in_buffers = [oid for oid, inside in zip(ids, self._in_robot_buffers(p), strict=True) if inside]
        if not in_buffers:
            return
        areas = tuple(a.name for a in layout.collaborative_areas())
        spots = layout.random_points(areas, len(in_buffers), self.rng)
        for oid, p in zip(in_buffers, spots, strict=True):
            self.cell.objects[oid].entity.set_pose(sapien.Pose(p))

    # --- commands
    def command(self, msg: proto.JointCommand | proto.GripperCommand) -> None:
        arm = self.arms.get(msg.arm)
        if arm is None:
            raise ValueError(f"no arm {msg.arm!r} (arms: {', '.join(self.arms)})")
        if isinstance(msg, proto.JointCommand):
            arm.command(msg)
        else:
            arm.gripper(msg)

    # --- stepping
    def _header(self, frame_id: str = "world") -> Header:
        epoch = self.wall_epoch_ns
        # Never in the future: the pacing loop runs up to a few ms ahead of the wall clock.
        stamp = 0 if epoch is None else min(epoch + self.sim_time_ns, time.time_ns())
        return Header(frame_id=frame_id, sim_step=self.step_count, capture_time_ns=stamp)

    def _part(self, body) -> tuple[str, str] | None:
        """A contact's body as ("human", worker link) or ("robot", robot link); None for anything else.
        Kept per body (the physics hands back the same objects every step)."""
        part = self._parts.get(body, False)
        if part is False:
            name = body.entity.name
            human = WorkerBody.link_of(name)
            part = self._parts[body] = ("human", human) if human is not None else ("robot", name) if name in self.robot_links else None
        return part

    def _collisions(self) -> Iterator[Out]:
        for contact in self.scene.get_contacts():
            x, y = contact.bodies
            first, second = self._part(x), self._part(y)
            if first is None or second is None or first[0] == second[0]:
                continue
            human, robot = (first[1], second[1]) if first[0] == "human" else (second[1], first[1])
            impulse = sum(float(np.linalg.norm(p.impulse)) for p in contact.points)
            if not contact.points:
                continue
            pair = (human, robot)
            last = self._touching.get(pair)
            self._touching[pair] = self.sim_time_ns
            if last is not None and self.sim_time_ns - last < CONTACT_GAP_S * 1e9:
                continue
            arm = self._link_sides.get(robot, "")
            if self.config.worker_withdraws and self.worker is not None:
                self.worker.touched(human)
            yield Out(
                topics.COLLISION,
                proto.CollisionEvent(
                    header=self._header(),
                    human_link=human,
                    robot_link=robot,
                    arm=arm,
                    position_m=tuple(float(v) for v in contact.points[0].position),
                    impulse_n_s=impulse,
                ),
            )

    def _skeleton(self) -> Iterator[Out]:
        state = self.worker_state
        hidden = occluded_joints(self.scene.physx_system, self.config.camera.eye_m, state.joints, state.capsules)
        seen = self.tracker.observe(state.joints, 1.0 / self.config.skeleton_hz, occluded=hidden)
        joints = [
            proto.SkeletonJoint(name=n, xyz_m=tuple(float(v) for v in p), confidence=float(c), tracked=bool(t))
            for n, p, t, c in zip(BODY_JOINTS, seen.positions, seen.tracked, seen.confidence, strict=True)
        ]
        yield Out(topics.SKELETON, proto.Skeleton(header=self._header(), body_id=1, joints=joints))
        for hand, points in state.hand_keypoints.items():
            kps = [proto.Keypoint(name=n, xyz_m=tuple(float(v) for v in p)) for n, p in zip(HAND_KEYPOINTS, points, strict=True)]
            yield Out(topics.HAND_KEYPOINTS, proto.HandKeypoints(header=self._header(), hand=hand, keypoints=kps), hand)

    def _start_frame(self) -> None:
        self.scene.update_render()
        self.camera.start()
        header = self._header(f"{self.config.camera.camera_id}_optical")
        if not header.capture_time_ns:  # lockstep: when the rendered state was current, not when published
            header.capture_time_ns = time.time_ns()
        self.frames_rendered += 1
        self._pending_frame = (header, self.sim_time_ns, time.monotonic())

    def _frame_ready(self, now_ns: int) -> bool:
        _, rendered_at_ns, started_s = self._pending_frame
        if now_ns - rendered_at_ns < self._readout_ns:
            return False
        return not self.pace_frames or time.monotonic() - started_s >= self.readout_wall_s

    def close(self) -> None:
        """Wait for a frame still being rendered: the renderer must not be torn down under a picture in
        flight (that crashes the process at exit)."""
        if self._pending_frame is not None and self.camera is not None:
            self.camera.finish()
            self._pending_frame = None

    def _finish_frame(self) -> Iterator[Out]:
        header, _, _ = self._pending_frame
        self._pending_frame = None
        frame = self.camera.finish()
        lo, hi = READOUT_WALL_S
        if frame.waited_s > FETCH_WAITED_S:
            self.readout_wall_s = min(hi, self.readout_wall_s + frame.waited_s)
        else:
            self.readout_wall_s = max(lo, self.readout_wall_s * 0.97)
        cid = self.config.camera.camera_id
        copy = msgspec.structs.replace  # each message stamps its own header when published
        yield Out(topics.RGB, proto.Image.from_array(frame.rgb, header=copy(header), camera_id=cid), cid)
        yield Out(topics.DEPTH, proto.DepthImage.from_array(frame.depth_mm, header=copy(header), camera_id=cid), cid)
        seg = proto.SegmentationImage.from_array(frame.ids, header=copy(header), camera_id=cid, labels=frame.labels)
        yield Out(topics.SEGMENTATION, seg, cid)

    def step(self) -> list[Out]:
        """Advance one physics step; return the messages due at the new time."""
        out: list[Out] = []
        now = self.sim_time_ns
        if self._start_pending:
            self._start_pending = False
            out.append(Out(topics.RESET, proto.ResetEvent(header=self._header(), reason="start", run=self.runs,
                                                          robot_apples=self.robot_buffer_count())))  # fmt: skip
        if self.worker is not None and not self.worker_waiting and self._rates["worker"].due(now):
            out.extend(self._worker_step(self._rates["worker"].period_ns / 1e9))
        for arm in self.arms.values():
            arm.before_step(self.dt_s)
        self.scene.step()
        self.step_count += 1
        self.sim_time_ns = int(round(self.step_count * self.dt_s * 1e9))
        now = self.sim_time_ns
        if self.worker_body is not None:
            out.extend(self._collisions())
        if self._rates["joint_state"].due(now):
            for side, arm in self.arms.items():
                out.append(Out(topics.JOINT_STATE, arm.joint_state(self._header()), side))
        if self._rates["gripper_state"].due(now):
            for side, arm in self.arms.items():
                out.append(Out(topics.GRIPPER_STATE, arm.gripper_state(self._header()), side))
        if self.worker is not None and self._rates["skeleton"].due(now):
            out.extend(self._skeleton())
        if self.camera is not None:
            if self._rates["camera_info"].due(now):
                cid = self.config.camera.camera_id
                out.append(Out(topics.CAMERA_INFO, self.camera.info(self._header(f"{cid}_optical")), cid))
            if self._pending_frame is not None and self._frame_ready(now):
                out.extend(self._finish_frame())
                if self._frame_late:  # a frame fell due meanwhile: take it now, late
                    self._frame_late = False
                    self._start_frame()
            if self._rates["camera"].due(now):
                if self._pending_frame is None:
                    self._start_frame()
                elif self._frame_late:
                    self.frames_dropped += 1
                else:
                    self._frame_late = True
        if self._rates["scene_static"].due(now):
            out.append(Out(topics.SCENE, scene_view.static_shapes(self.cell, self._header()), "static"))
        if self._rates["scene"].due(now):
            capsules = self.worker_state.capsules if self.worker_state is not None else None
            out.append(Out(topics.SCENE, scene_view.moving_shapes(self.cell, capsules, self._header(), self._robot_segments), "moving"))
        if self._rates["clock"].due(now):
            out.append(Out(topics.CLOCK, proto.Clock(header=self._header(), sim_time_ns=now, step=self.step_count, mode=self.config.mode)))
        return out
