"""Discrete events of the cell: collisions, emergency stop, reset. Delivered in order, never dropped."""

from __future__ import annotations

from proto.base import Message
from proto.common import Header, Vec3


class CollisionEvent(Message, tag="hrc/events/v1/CollisionEvent"):
    """A contact between a worker link and a robot link, at ``position_m`` with ``impulse_n_s``."""

    header: Header
    human_link: str
    robot_link: str
    arm: str = ""
    position_m: Vec3 = (0.0, 0.0, 0.0)
    impulse_n_s: float = 0.0


class EStopEvent(Message, tag="hrc/events/v1/EStopEvent"):
    """The emergency stop engaged (``engaged`` True) or released, and by whom."""

    header: Header
    engaged: bool
    reason: str = ""


class ResetEvent(Message, tag="hrc/events/v1/ResetEvent"):
    """The worker pressed the reset button (or a supervisor reset the run).

    ``run``: the run in progress after the press, counting from 1: the same run when the worker only
    emptied the robot's full buffers, the next one when every apple was in a buffer (the run is over and
    its apples are back on the bench); 0 where the sender does not count runs. ``finished``: whether the
    press ended a run. ``robot_apples``: the apples in the robot's buffers at the press (the worker empties
    them, or a new run begins), -1 where the sender does not know."""

    header: Header
    reason: str = "button"
    run: int = 0
    finished: bool = False
    robot_apples: int = -1
