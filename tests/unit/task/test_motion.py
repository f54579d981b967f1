"""The task's view of a plan: its segments joined into the one trajectory an arm executes."""

from __future__ import annotations

from proto import Header, Trajectory, TrajectoryPoint
from proto.planning import PlanKind, PlanReply, PlanSegment
from services.task.motion import join_segments


def _segment(name: str, times: list[float], q0: float, tool: bool = True) -> PlanSegment:
    points = [TrajectoryPoint(time_from_start_s=t, position_rad=[q0 + t], velocity_rad_s=[0.0], acceleration_rad_s2=[0.0])
              for t in times]  # fmt: skip
    path = [(q0 + t, 0.0, 1.0) for t in times] if tool else []
    return PlanSegment(name=name, trajectory=Trajectory(header=Header(), arm="left", joint_names=["j"], points=points,
                                                        tool_path_m=path))  # fmt: skip


def _reply(*segments: PlanSegment) -> PlanReply:
    return PlanReply(header=Header(), arm="left", kind=PlanKind.PICK, success=True, joint_names=["j"], segments=list(segments))


def test_segments_follow_one_another_in_time_and_share_their_joining_point_once():
    joined = join_segments(_reply(_segment("move", [0.0, 0.5, 1.0], 0.0), _segment("descend", [0.0, 0.25], 1.0)))
    assert [p.time_from_start_s for p in joined.points] == [0.0, 0.5, 1.0, 1.25]
    assert [p.position_rad[0] for p in joined.points] == [0.0, 0.5, 1.0, 1.25]
    assert [xyz[0] for xyz in joined.tool_path_m] == [0.0, 0.5, 1.0, 1.25], "the tool path stays with its points"


def test_a_segment_without_a_tool_path_leaves_the_joined_trajectory_without_one():
    joined = join_segments(_reply(_segment("move", [0.0, 1.0], 0.0), _segment("descend", [0.0, 0.5], 1.0, tool=False)))
    assert len(joined.points) == 3 and joined.tool_path_m == []


def test_a_plan_of_one_point_stays_there_for_a_moment():
    """A motion to where the arm already is (the planner's path has one point): the arm refuses a
    trajectory of fewer than two points, so it gets the point twice, at rest."""
    joined = join_segments(_reply(_segment("move", [0.0], 0.3)))
    assert [p.position_rad for p in joined.points] == [[0.3], [0.3]]
    assert joined.points[1].time_from_start_s > 0 and joined.points[1].velocity_rad_s == [0.0]
    assert len(joined.tool_path_m) == 2
