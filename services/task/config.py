"""Config and ports of the task service."""

from __future__ import annotations

from dataclasses import dataclass, field

from common.ports import Input, Ports
from proto import topics
from services.task.core import CycleConfig
from services.task.strategy import STRATEGIES


@dataclass
class Config:
    strategy: str = "intent"
    """detection (ignores the worker), tracking (avoids the areas its hands are in), intent (and the areas
    they are predicted to reach)."""
    robot: str = "baxter"
    layout: str = "picking-v1"
    arms: list[str] = field(default_factory=lambda: ["left", "right"])
    planner: str = "planner"
    """The planner service's name in the deploy file (its queries)."""
    decision_hz: float = 10.0
    """Decisions a second (each looks at the newest inputs)."""
    presence_distance_m: float = 0.10
    """A hand this close to the collaborative region counts as present."""
    presence_speed_m_s: float = 0.25
    """A hand moving toward the collaborative region faster than this counts as present."""
    intent_max_age_s: float = 0.5
    """An intent older than this is unknown."""
    intent_likely_frames: float = 1.0
    """Under intent, the arms also keep out of the collaborative areas a present hand is likely to reach:
    those whose predicted probabilities over the horizon add up to this many frames or more
    (``strategy.likely_areas``), while the prediction lasts (no hold, no fringe); 0: only the squeezed
    label. The squeezed label comes late: on 4 evaluation participants (``hrcell intent dataset --split
    eval --participants 4 --frames-per-participant 2500``, then ``hrcell intent eval --data`` on it: its
    report's table of how early each rule names an area), of the hands that entered an area
    0.15 / 0.30 / 0.45 / 0.60 s later, 49 / 35 / 18 / 9 % had it as their squeezed label; at 1.2 frames
    74 / 62 / 36 / 23 % had it as a likely area, at 0.8 frames 83 / 72 / 50 / 33 % (an area not entered
    within the horizon: 0.3 %, 1.3 %, 3.2 % of the windows). With the 2 s hold of the squeezed label the
    arms had almost no free apple (none picked in 4 runs); without it, on 32 runs a strategy of new scenes
    (seed 4, participants 0-15, 2 runs each), collisions a run tracking 0.22, intent 0.16, robot apples
    1.25 and 1.28, close calls (5 cm) 5.4 and 5.4."""
    skeleton_max_age_s: float = 0.5
    """A skeleton older than this: the hands are unknown (the worker is ignored by the strategy; safety
    stops the arms on a stale skeleton anyway)."""
    object_height_tolerance_m: float = 0.03
    """A detected apple counts as on the bench when its centre is this close to resting height."""
    occupied_margin_m: float = 0.15
    """The fringe of an occupied area (``strategy.occupied_areas``): the areas within this of a present
    wrist in the collaborative region, or of the centre of the area a hand is predicted to reach, are
    occupied too (0: only the area itself)."""
    occupied_hold_s: float = 2.0
    """An area stays occupied this long after the last evidence of a hand in or headed for it (so that a
    flickering label does not make an arm switch back and forth: at 0.8 s the default cell's right arm
    went HOME, GO and SWITCH in turn every 1.5 s while the worker picked beside it)."""
    correction_interval_s: float = 1.5
    """At least this long between two corrective re-plans (SWITCH, AVOID, HOME) of one arm."""
    plan_timeout_s: float = 2.0
    plan_around_worker: bool = True
    """Under tracking and intent, motions to a point and home are planned around the worker's body (and,
    under intent, the areas its hands are predicted to reach), ``worker_clearance_m`` from it, when the
    planner finds such a motion (``services.task.motion``); detection ignores the worker."""
    worker_clearance_m: float = 0.10
    """Kept from the worker's capsules (the safety service's body model) by motions planned around it, m."""
    worker_horizon_s: float = 0.4
    """Under intent, the worker's limbs are also kept clear of where their measured velocity takes them in
    this long, s (tracking: of the limbs where they are; ``strategy.LOOKS_AHEAD``)."""
    predicted_height_m: float = 0.30
    """Under intent, the space over a predicted area up to this height above the bench is kept clear, m."""
    worker_time_budget_s: float = 0.5
    """The path search of a motion around the worker, at most, s (then it is planned without)."""
    watch_horizon_s: float = 0.4
    """Under tracking and intent, each decision checks this much of every running motion (of its timing,
    s) against the worker's limbs, and the arm plans again around them or holds when the two meet
    (``core``'s watch); 0: running motions are not watched. As far as the arm needs to stop and the next
    decisions to come, and as long as the worker is looked ahead (``watch_worker_horizon_s``). On 12
    contact runs a strategy (participants 0-5, 2 runs each), collisions a run, tracking / intent:
    unwatched 0.75 / 0.42; 0.4 s 0.17 / 0.25; 1 s 0.08 / 0 (the robot's apples the same, 0.8 / 0.4
    a run), but the default cell in real time then picked no apple in 90 s, three times out of three
    (0.4 s: 1 and 2; unwatched: 2 and 3); 0.6 s with the worker 0.2 s ahead 0.25 / 0.33."""
    watch_worker_horizon_s: float = 0.4
    """The watch's worker: each limb now and, under intent, where its measured velocity takes it in this
    long, s (tracking: the limbs now)."""
    watch_clearance_m: float = 0.03
    """A running motion meets the worker when it comes this near its limbs (beyond the planner's margin), m."""
    cycle: CycleConfig = field(default_factory=CycleConfig)

    def __post_init__(self) -> None:
        if self.strategy not in STRATEGIES:
            raise ValueError(f"strategy {self.strategy!r} is not one of {', '.join(STRATEGIES)}")
        if self.decision_hz <= 0:
            raise ValueError("decision_hz must be above 0")
        if not self.intent_likely_frames >= 0:
            raise ValueError(f"intent_likely_frames must be >= 0, got {self.intent_likely_frames}")
        if not self.occupied_margin_m >= 0:
            raise ValueError(f"occupied_margin_m must be >= 0, got {self.occupied_margin_m}")
        for name in ("worker_clearance_m", "worker_horizon_s", "predicted_height_m", "watch_horizon_s", "watch_clearance_m",
                     "watch_worker_horizon_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not self.worker_time_budget_s > 0:
            raise ValueError(f"worker_time_budget_s must be > 0, got {self.worker_time_budget_s}")


PORTS = Ports(
    inputs={
        "objects": Input(topics.OBJECTS, doc="the detected apples"),
        "arm_status": Input(topics.ARM_STATUS, doc="the arms' execution of the trajectories sent"),
        "gripper_state": Input(topics.GRIPPER_STATE, doc="the grippers, for the grasp check"),
        "skeleton": Input(topics.SKELETON, required=False, doc="the worker's wrists (tracking and intent strategies) "
                          "and body (motions planned around it)"),
        "intent": Input(topics.INTENT, required=False, doc="the squeezed intents per hand (intent strategy)"),
        "reset": Input(topics.RESET, required=False, doc="the reset button: the robot's buffers are empty"),
        "joint_state": Input(topics.JOINT_STATE, required=False, doc="the arms' joints: where the grippers are (AVOID)"),
        "clock": Input(topics.CLOCK, required=False, doc="a lockstep clock: decisions on simulated time, each "
                       "step answered with step_done once its decision (and the plans it needs) is made"),
    },
    outputs=(topics.TRAJECTORY, topics.GRIPPER_COMMAND, topics.TASK_STATUS, topics.STEP_DONE),
)
