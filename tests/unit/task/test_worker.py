"""The worker as the planner's obstacles: capsules on the limbs where they are and where their velocity
takes them, boxes over the predicted areas whose clearance ends at the areas' edges."""

from __future__ import annotations

import numpy as np
import pytest

from common.layout import PICKING_V1 as L
from proto import Header, Skeleton, SkeletonJoint
from proto.sensors import BODY_JOINTS
from services.planner.collision import Obstacle
from services.safety.config import HumanConfig
from services.safety.human import HumanTracker
from services.task.strategy import limbs_horizon_s
from services.task.worker import GROUP, BadSkeleton, Bodies, area_obstacles, body_obstacles, capsule


def _ends(shape) -> tuple[np.ndarray, np.ndarray]:
    """A capsule's segment end points, from its pose (x axis) and half length."""
    ob = Obstacle.from_shape(shape)
    x = ob.pose.rotation[:, 0]
    return ob.pose.position_m - shape.size_m[1] * x, ob.pose.position_m + shape.size_m[1] * x


@pytest.mark.parametrize("b", [(0.3, 0.0, 1.0), (0.0, 0.0, 0.4), (-0.3, 0.2, 0.8), (0.1, 0.0, 1.0), (-0.1, 0.0, 1.0)])
def test_a_capsule_lies_between_its_two_points(b):
    a = np.array([0.0, 0.0, 1.0])
    shape = capsule("forearm", a, np.array(b), 0.05)
    lo, hi = _ends(shape)
    assert np.allclose(lo, a, atol=1e-9) and np.allclose(hi, b, atol=1e-9)
    assert shape.group == GROUP and shape.size_m[0] == 0.05
    assert capsule("hand", a, a, 0.05).kind == "sphere"


def _skeleton(t_s: float, offset=(0.0, 0.0, 0.0)) -> Skeleton:
    """A standing worker at x = -0.6 m; its right wrist moved by ``offset``."""
    base = {n: np.array([-0.6, 0.0, 1.0 + 0.01 * i]) for i, n in enumerate(BODY_JOINTS)}
    for n in ("wrist_right", "hand_right", "hand_tip_right", "thumb_right"):
        base[n] = base[n] + np.asarray(offset)
    joints = [SkeletonJoint(name=n, xyz_m=tuple(float(v) for v in p)) for n, p in base.items()]
    return Skeleton(header=Header(frame_id="world", capture_time_ns=int(t_s * 1e9)), body_id=1, joints=joints)


def test_a_moving_hand_is_also_kept_clear_of_where_it_is_going_and_a_still_one_is_not():
    tracker = HumanTracker(HumanConfig())
    tracker.update(_skeleton(0.0), 0.0)
    still = body_obstacles(tracker.shapes(), horizon_s=0.4)
    assert {s.name for s in still} == {limb.name for limb in HumanConfig().limbs}, "nothing moves: the limbs only"
    # The right hand moves 3 cm in 1/30 s toward the robot (+x): 0.9 m/s.
    for k in range(1, 6):
        tracker.update(_skeleton(k / 30, (0.03 * k, 0.0, 0.0)), k / 30)
    body = tracker.shapes()
    moving = {s.name: s for s in body_obstacles(body, horizon_s=0.4)}
    assert "hand_right:ahead" in moving and "hand_left:ahead" not in moving and "torso:ahead" not in moving
    i = body.limbs.index("hand_right")
    lo, hi = _ends(moving["hand_right:ahead"])
    assert np.allclose(lo, body.a_m[i] + 0.4 * body.va_m_s[i], atol=1e-9)
    assert 0.2 < lo[0] - body.a_m[i][0] < 0.4, "the wrist 0.4 s ahead at ~0.9 m/s (filtered)"
    lo, hi = _ends(moving["hand_right:path_a"])
    assert np.allclose(lo, body.a_m[i]) and np.allclose(hi, body.a_m[i] + 0.4 * body.va_m_s[i])


def test_tracking_keeps_clear_of_the_limbs_where_they_are_and_intent_also_of_where_they_are_going():
    tracker = HumanTracker(HumanConfig())
    for k in range(6):  # the right hand at 0.9 m/s toward the robot
        tracker.update(_skeleton(k / 30, (0.03 * k, 0.0, 0.0)), k / 30)
    body = tracker.shapes()
    seen = {s: {o.name for o in body_obstacles(body, limbs_horizon_s(s, 0.4))} for s in ("tracking", "intent")}
    assert seen["tracking"] == {limb.name for limb in HumanConfig().limbs}
    assert {"hand_right:ahead", "hand_right:path_a"} <= seen["intent"] and seen["tracking"] < seen["intent"]
    assert limbs_horizon_s("detection", 0.4) == 0.0


def test_a_predicted_area_is_kept_clear_up_to_its_edges_and_b_is_one_box():
    clearance = 0.10
    boxes = {s.name: s for s in area_obstacles(L, {"A", "BL", "BR"}, height_m=0.30, clearance_m=clearance)}
    assert set(boxes) == {"predicted:A", "predicted:BL+BR"}
    for name, parts in (("predicted:A", ["A"]), ("predicted:BL+BR", ["BL", "BR"])):
        box = boxes[name]
        cx, cy, cz = box.pose.position_m
        hx, hy, hz = box.size_m
        areas = [L.area(n) for n in parts]
        # The box and its clearance together cover the area's rectangle, and reach 0.30 m above the bench.
        assert cx - hx - clearance == pytest.approx(min(a.x_m[0] for a in areas))
        assert cx + hx + clearance == pytest.approx(max(a.x_m[1] for a in areas))
        assert cy - hy - clearance == pytest.approx(min(a.y_m[0] for a in areas))
        assert cy + hy + clearance == pytest.approx(max(a.y_m[1] for a in areas))
        assert cz - hz == pytest.approx(L.table_height_m) and cz + hz + clearance == pytest.approx(L.table_height_m + 0.30)
    assert area_obstacles(L, set(), height_m=0.3, clearance_m=clearance) == []
    assert area_obstacles(L, {"A"}, height_m=0.3, clearance_m=0.2) == [], "a clearance wider than the area: no box"


def test_bodies_ignore_a_frame_seen_again_restart_when_time_goes_back_and_refuse_a_bad_frame():
    bodies = Bodies()
    bodies.update(_skeleton(0.0), 100.0)  # on the wall clock, before the lockstep clock came
    bodies.update(_skeleton(0.0, (0.1, 0.0, 0.0)), 100.0)  # the same time again: nothing new
    hand = [limb.name for limb in HumanConfig().limbs].index("hand_right")
    assert bodies.shapes()[0].a_m[hand][0] == pytest.approx(-0.6), "the repeated frame changed nothing"
    bodies.update(_skeleton(0.0, (0.1, 0.0, 0.0)), 0.5)  # simulated time from now on: a new track
    assert bodies.shapes()[0].time_s == 0.5 and bodies.shapes()[0].a_m[hand][0] == pytest.approx(-0.5)
    bad = _skeleton(0.0)
    bad.joints = bad.joints[1:]
    with pytest.raises(BadSkeleton, match="missing joints"):
        bodies.update(bad, 0.6)
    assert bodies.shapes()[0].time_s == 0.5
