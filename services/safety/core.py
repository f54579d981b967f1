"""The safety service's logic, without I/O: skeletons, joint states, intents and liveliness in, one
``ArmSafety`` per arm out (distance, virtual force, safety level, protective distance, flag, speed scale).

Consumes ``proto.sensors.Skeleton`` (world frame), ``proto.robot.JointState`` per arm, optionally
``proto.intent.HandIntent`` (only its freshness matters) and which services are alive, each with its time
on the service's time base (s: wall clock, or simulated time in lockstep); produces ``ArmSafety`` per
configured arm at an instant ``now_s``.

Per arm, from the worker's capsules (``services.safety.human``) and the arm's capsules
(``services.safety.robot``):

* the minimum distance, the closest human and robot links and points;
* the force criterion (``services.safety.force``): each of the arm's rigid bodies gets eq. 6's force
  from its distance to the worker, pushing it away; their sum F_co and its duration give the level;
* the separation criterion (``services.safety.separation``): for every human link, S_p from that link's
  speed, the speed of the robot's point closest to it, and the age of the skeleton; the link with the
  least margin d - S_p decides;
* speed scale = min(force scale, separation scale); flag STOP when DANGER or inside S_p, SLOW when
  WARNING or the scale is below 1, else GO. Either criterion can be switched off (``enabled``) for an
  experiment that compares with a robot that had neither; the fail-safe below stays.

Fail-safe: no skeleton, a skeleton older than ``skeleton_deadline_s``, no joint state or one older than
``joint_state_deadline_s`` for the arm, (when wired) no hand intent or one older than
``intent_deadline_s``, or a required service without its liveliness token: STOP, speed 0, level DANGER,
the reasons in ``ArmSafety.reason``. Distances are still reported from the last data when there are any.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from common.geometry import capsule_pairs
from proto.intent import HandIntent
from proto.robot import JointState
from proto.safety import ArmSafety, Flag, SafetyLevel
from proto.sensors import Skeleton
from services.safety.config import Config
from services.safety.force import LevelTracker, distinct_contacts, force_speed_scale, superposed_force, virtual_force
from services.safety.human import BadSkeleton, HumanShapes, HumanTracker, check_limbs
from services.safety.robot import ArmShapes, RobotGeometry
from services.safety.separation import protective_distance, separation_speed_scale

__all__ = ["BadJointState", "BadSkeleton", "SafetyCore"]


class BadJointState(ValueError):
    """A joint state the safety service cannot use; ``reason`` says why."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@dataclass
class _ArmInput:
    time_s: float
    position_rad: np.ndarray
    velocity_rad_s: np.ndarray


def _vec3(x: np.ndarray) -> tuple[float, float, float]:
    return (float(x[0]), float(x[1]), float(x[2]))


class SafetyCore:
    """The verdict for each arm from the newest inputs. Not thread-safe: the service serialises calls."""

    def __init__(self, config: Config, robot: RobotGeometry, *, required_services: Iterable[str] = (),
                 intent_wired: bool = False):  # fmt: skip
        check_limbs(config.human)
        unknown = [a for a in config.arms if a not in robot.arms]
        if unknown:
            raise ValueError(f"arms {unknown} are not arms of the robot ({', '.join(robot.arms)})")
        self.config = config
        self.robot = robot
        self.required_services = tuple(required_services)
        self.intent_wired = intent_wired
        self.alive: set[str] = set()
        self.bodies: dict[int, HumanTracker] = {}
        self.joints: dict[str, _ArmInput] = {}
        self.intent_time_s: float | None = None
        self.levels = {arm: LevelTracker(config.force) for arm in config.arms}
        self._joint_order = {
            arm: {n: i for i, n in enumerate(robot.arms[arm].joint_names)} for arm in config.arms
        }
        self.skeletons = 0
        self.joint_states = 0
        self.rejected = 0

    # --- inputs
    def on_skeleton(self, msg: Skeleton, time_s: float) -> None:
        """Take a skeleton frame captured at ``time_s``; BadSkeleton (counted) if it cannot be used."""
        tracker = self.bodies.get(msg.body_id)
        fresh = tracker is None
        if fresh:
            tracker = HumanTracker(self.config.human)
        try:
            tracker.update(msg, time_s)
        except BadSkeleton:
            self.rejected += 1
            raise
        if fresh:
            self.bodies[msg.body_id] = tracker
        self.skeletons += 1

    def on_joint_state(self, msg: JointState, time_s: float) -> None:
        """Take an arm's joint state measured at ``time_s``; BadJointState (counted) if unusable. States of
        arms this service does not judge are ignored."""
        try:
            self._joint_state(msg, time_s)
        except BadJointState:
            self.rejected += 1
            raise

    def _joint_state(self, msg: JointState, time_s: float) -> None:
        if msg.arm not in self.levels:
            return
        order = self._joint_order[msg.arm]
        names = msg.names
        if len(set(names)) != len(names):
            raise BadJointState(f"{msg.arm} arm: a joint name appears twice in {names}")
        missing = [n for n in order if n not in names]
        if missing:
            raise BadJointState(
                f"{msg.arm} arm: joints {missing} missing (the {self.config.robot} arm has {list(order)})"
            )
        if len(msg.position_rad) != len(names):
            raise BadJointState(f"{msg.arm} arm: {len(msg.position_rad)} positions for {len(names)} names")
        pick = [names.index(n) for n in order]
        q = np.asarray(msg.position_rad, dtype=float)[pick]
        if not np.all(np.isfinite(q)):
            raise BadJointState(f"{msg.arm} arm: positions {msg.position_rad} are not all numbers")
        if not math.isfinite(time_s):
            raise BadJointState(f"{msg.arm} arm: the joint state has no usable time")
        last = self.joints.get(msg.arm)
        if last is not None and time_s < last.time_s:
            raise BadJointState(f"{msg.arm} arm: joint state older than the last one")
        if len(msg.velocity_rad_s) == len(names):
            v = np.asarray(msg.velocity_rad_s, dtype=float)[pick]
            if not np.all(np.isfinite(v)):
                raise BadJointState(f"{msg.arm} arm: velocities {msg.velocity_rad_s} are not all numbers")
        elif not msg.velocity_rad_s:
            # No measured velocity: the difference of the last two states, when they are close in time.
            dt = None if last is None else time_s - last.time_s
            ok = dt is not None and 0 < dt <= self.config.joint_state_deadline_s
            v = (q - last.position_rad) / dt if ok else np.zeros_like(q)
        else:
            raise BadJointState(f"{msg.arm} arm: {len(msg.velocity_rad_s)} velocities for {len(names)} names")
        self.joints[msg.arm] = _ArmInput(time_s, q, v)
        self.joint_states += 1

    def on_intent(self, msg: HandIntent, time_s: float) -> None:
        """Take a hand intent published at ``time_s`` (only its freshness is used)."""
        self.intent_time_s = time_s if self.intent_time_s is None else max(self.intent_time_s, time_s)

    def set_alive(self, service: str, alive: bool) -> None:
        (self.alive.add if alive else self.alive.discard)(service)

    # --- the verdict
    def _stream_problems(self, now_s: float) -> list[str]:
        """Reasons to stop every arm: missing or stale skeletons and intents, services not alive."""
        cfg = self.config
        out = []
        if not self.bodies:
            out.append("no skeleton yet")
        else:
            age = now_s - max(b.time_s for b in self.bodies.values())
            if age > cfg.skeleton_deadline_s:
                out.append(f"skeleton stale ({age:.3f} s old > {cfg.skeleton_deadline_s} s)")
        if self.intent_wired:
            if self.intent_time_s is None:
                out.append("no hand intent yet")
            elif now_s - self.intent_time_s > cfg.intent_deadline_s:
                out.append(f"intent stale ({now_s - self.intent_time_s:.3f} s old > {cfg.intent_deadline_s} s)")
        down = [s for s in self.required_services if s not in self.alive]
        if down:
            out.append(f"{', '.join(down)} not alive")
        return out

    def _humans(self, now_s: float) -> tuple[HumanShapes, np.ndarray] | None:
        """Every body's capsules, stacked, and the age of each (s); bodies older than the skeleton deadline
        are left out while a fresher one exists (the tracker has lost them: they left its view)."""
        if not self.bodies:
            return None
        newest = max(b.time_s for b in self.bodies.values())
        keep = [b for b in self.bodies.values() if newest - b.time_s <= self.config.skeleton_deadline_s]
        for body_id in [k for k, b in self.bodies.items() if b not in keep]:
            del self.bodies[body_id]
        shapes = [b.shapes() for b in keep]
        if len(shapes) == 1:
            s = shapes[0]
            return s, np.full(len(s.limbs), now_s - s.time_s)
        cat = np.concatenate
        s = HumanShapes(
            limbs=tuple(n for x in shapes for n in x.limbs),
            a_m=cat([x.a_m for x in shapes]), b_m=cat([x.b_m for x in shapes]),
            radius_m=cat([x.radius_m for x in shapes]),
            va_m_s=cat([x.va_m_s for x in shapes]), vb_m_s=cat([x.vb_m_s for x in shapes]),
            speed_known_a=cat([x.speed_known_a for x in shapes]), speed_known_b=cat([x.speed_known_b for x in shapes]),
            speed_bound_a_m_s=cat([x.speed_bound_a_m_s for x in shapes]),
            speed_bound_b_m_s=cat([x.speed_bound_b_m_s for x in shapes]),
            tracked=cat([x.tracked for x in shapes]), time_s=newest,
        )  # fmt: skip
        return s, cat([np.full(len(x.limbs), now_s - x.time_s) for x in shapes])

    def evaluate(self, now_s: float) -> list[ArmSafety]:
        """The verdict for every configured arm at ``now_s``."""
        problems = self._stream_problems(now_s)
        humans = self._humans(now_s)
        for arm, state in self.joints.items():
            self.robot.set_arm(arm, state.position_rad, state.velocity_rad_s)
        self.robot.update()
        out = []
        for arm in self.config.arms:
            arm_problems = list(problems)
            state = self.joints.get(arm)
            if state is None:
                arm_problems.append(f"no joint state for the {arm} arm yet")
            elif (age := now_s - state.time_s) > (deadline := self.config.joint_state_deadline_s):
                arm_problems.append(f"{arm} joint state stale ({age:.3f} s old > {deadline} s)")
            if humans is None or state is None:
                verdict = ArmSafety(arm=arm, min_distance_m=0.0)
            else:
                shapes, ages = humans
                verdict = self._judge(arm, self.robot.shapes(arm), shapes, ages, now_s, update_level=not arm_problems)
            if arm_problems:
                self.levels[arm].reset()
                verdict.level = SafetyLevel.DANGER
                verdict.flag = Flag.STOP
                verdict.speed_scale = 0.0
                verdict.reason = "; ".join(arm_problems)
            out.append(verdict)
        return out

    def _judge(self, arm: str, robot: ArmShapes, human: HumanShapes, age_s: np.ndarray, now_s: float,
               *, update_level: bool) -> ArmSafety:  # fmt: skip
        cfg = self.config
        sep = cfg.separation
        pairs = capsule_pairs(human.a_m, human.b_m, human.radius_m, robot.a_m, robot.b_m, robot.radius_m)
        dist = pairs.distance_m  # (limbs, robot capsules)
        h_point, r_point, direction = pairs.first_point_m, pairs.second_point_m, pairs.direction
        s, t = pairs.s, pairs.t
        r_vel = robot.va_m_s[None] + t[..., None] * (robot.vb_m_s - robot.va_m_s)[None]
        links = list(robot.links)
        if robot.hulls:
            dist, h_point, r_point, direction, s, r_vel = self._with_hulls(
                robot, human, dist, h_point, r_point, direction, s, r_vel)  # fmt: skip
            links += [h.link for h in robot.hulls]
        rows = np.arange(dist.shape[0])

        # Separation: per human link, its nearest robot point.
        col = np.argmin(dist, axis=1)
        d_link = dist[rows, col]
        n_link = direction[rows, col]  # human -> robot
        s_link = s[rows, col]
        v_h = human.va_m_s + s_link[:, None] * (human.vb_m_s - human.va_m_s)
        v_r = r_vel[rows, col]
        if sep.directional_speeds:
            human_speed = np.einsum("ij,ij->i", v_h, n_link)
            robot_speed = -np.einsum("ij,ij->i", v_r, n_link)
        else:
            human_speed = np.linalg.norm(v_h, axis=1)
            robot_speed = np.linalg.norm(v_r, axis=1)
        if sep.human_speed_m_s is not None:
            human_speed = np.full(len(rows), sep.human_speed_m_s)
        else:
            # A limb with an end whose speed is not measured moves as fast as its faster end may: the
            # measured one's speed, the unmeasured one's rigid-group bound, or the standard's default.
            default = sep.default_human_speed_m_s
            end_a = np.where(human.speed_known_a, np.linalg.norm(human.va_m_s, axis=1),
                             np.where(np.isnan(human.speed_bound_a_m_s), default, human.speed_bound_a_m_s))
            end_b = np.where(human.speed_known_b, np.linalg.norm(human.vb_m_s, axis=1),
                             np.where(np.isnan(human.speed_bound_b_m_s), default, human.speed_bound_b_m_s))
            known = human.speed_known_a & human.speed_known_b
            human_speed = np.where(known, human_speed, np.maximum(end_a, end_b))
        s_p = protective_distance(human_speed, robot_speed, sep, age_s).total_m
        margin = d_link - s_p
        critical = int(np.argmin(margin))
        separation_scale = float(separation_speed_scale(margin[critical], sep)) if sep.enabled else 1.0
        inside = sep.enabled and bool(margin[critical] <= 0)

        # Force: per rigid body of the arm, its distance to the worker and the direction pushing it away.
        col_min = dist.min(axis=0)
        col_row = dist.argmin(axis=0)
        padded = np.append(col_min, np.inf)[robot.body_columns]  # the padding (-1) reads +inf
        pick = robot.body_columns[np.arange(len(padded)), np.argmin(padded, axis=1)]
        counted = distinct_contacts(col_min[pick], r_point[col_row[pick], pick], cfg.force.contact_spacing_m)
        body_force = virtual_force(col_min[pick][counted], cfg.force)
        f_co = float(np.linalg.norm(superposed_force(body_force, direction[col_row[pick], pick][counted])))
        tracker = self.levels[arm]
        ends = np.concatenate([robot.va_m_s, robot.vb_m_s]).reshape(-1, 3)
        moving = bool(len(ends)) and float(np.linalg.norm(ends, axis=1).max()) > cfg.force.still_speed_m_s
        if not update_level:
            level = SafetyLevel.DANGER
        else:
            level = tracker.update(f_co, now_s, moving) if cfg.force.enabled else SafetyLevel.SAFE
        force_scale = force_speed_scale(level, f_co, cfg.force)

        j0, c0 = np.unravel_index(int(np.argmin(dist)), dist.shape)
        d_min = float(dist[j0, c0])
        scale = min(separation_scale, force_scale)
        reasons = []
        if inside:
            reasons.append(f"{human.limbs[critical]} {d_link[critical]:.3f} m from {links[col[critical]]}, "
                           f"inside the protective distance {s_p[critical]:.3f} m")  # fmt: skip
        elif separation_scale < 1:
            reasons.append(f"{human.limbs[critical]} {margin[critical]:.3f} m beyond the protective distance "
                           f"{s_p[critical]:.3f} m (slow-down band {sep.slowdown_distance_m} m)")  # fmt: skip
        if level is not SafetyLevel.SAFE:
            held = f" for {tracker.duration_s:.2f} s" if tracker.duration_s > 0 else ""
            reasons.append(f"{level.value}: superposed force {f_co:.1f} N{held}")
        if level is SafetyLevel.DANGER or inside:
            flag, scale = Flag.STOP, 0.0
        elif level is SafetyLevel.WARNING or scale < 1:
            flag = Flag.SLOW
        else:
            flag = Flag.GO
        return ArmSafety(
            arm=arm,
            min_distance_m=d_min,
            closest_human_link=human.limbs[j0],
            closest_robot_link=links[c0],
            closest_points_m=(_vec3(h_point[j0, c0]), _vec3(r_point[j0, c0])),
            virtual_force_n=float(virtual_force(d_min, cfg.force)),
            superposed_force_n=f_co,
            force_duration_s=tracker.duration_s,
            protective_distance_m=float(s_p[critical]),
            human_speed_m_s=float(max(human_speed[critical], 0.0)),
            robot_speed_m_s=float(max(robot_speed[critical], 0.0)),
            level=level,
            flag=flag,
            speed_scale=float(scale),
            reason="; ".join(reasons),
        )

    @staticmethod
    def _with_hulls(robot: ArmShapes, human: HumanShapes, dist, h_point, r_point, direction, s, r_vel):
        """The capsule arrays with one more column per convex hull (coal distances)."""
        n = len(human.limbs)
        m = len(robot.hulls)
        hd, hs = np.empty((n, m)), np.empty((n, m))
        hp, rp, hdir, hv = (np.empty((n, m, 3)) for _ in range(4))
        for j in range(n):
            a, b = human.a_m[j], human.b_m[j]
            axis = b - a
            length2 = float(axis @ axis)
            for k, hull in enumerate(robot.hulls):
                d, p_h, p_r = hull.hull.capsule_distance(hull.rotation, hull.translation, a, b, human.radius_m[j])
                sj = float(np.clip((p_h - a) @ axis / length2, 0.0, 1.0)) if length2 > 0 else 0.0
                gap = p_r - (a + sj * axis)
                norm = float(np.linalg.norm(gap))
                hd[j, k], hp[j, k], rp[j, k], hs[j, k] = d, p_h, p_r, sj
                hdir[j, k] = gap / norm if norm > 1e-12 else (0.0, 0.0, 1.0)
                hv[j, k] = hull.velocity_at(p_r)
        cat = np.concatenate
        return (cat([dist, hd], 1), cat([h_point, hp], 1), cat([r_point, rp], 1), cat([direction, hdir], 1),
                cat([s, hs], 1), cat([r_vel, hv], 1))  # fmt: skip

    def summary(self, verdicts: list[ArmSafety]) -> str:
        """One line for the health message: each arm's flag and distance, and the input counters."""
        arms = ", ".join(f"{v.arm} {v.flag.value} {v.min_distance_m:.2f} m" for v in verdicts)
        return f"{arms}; {self.skeletons} skeletons, {self.joint_states} joint states, {self.rejected} rejected"
