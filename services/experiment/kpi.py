"""The picking experiment's KPIs, from what the cell publishes during a participant's runs.

Consumes, on the simulated time base (s): the twin's ``reset`` events (``run``, ``finished``), its
worker-robot ``collision`` events, and the safety service's flags per arm; produces one ``RunResult`` a
run (HIP §IV.D): ``collisions``, the worker-robot contact episodes (contacts less than
``episode_gap_s`` apart, whichever links touch, are one collision: the robot's protective stop and its
restart are one each), ``safety_stops`` (an arm's flag turning to STOP, the STOPs of an arm less than
``episode_gap_s`` apart one), and ``cycle_time_s``, from the
run's start (the worker's start signal, or else the session's first tick; or the reset that ended the run
before) to the reset that ended it. A run cut off at ``max_run_s`` is kept, marked unfinished, its cycle time the time it ran.
"""

from __future__ import annotations

import re
from collections import Counter
from dataclasses import asdict, dataclass, field

from proto.task import PHASES

ALONE = "alone"
"""A reference beside the strategies, run only when named (``hrcell experiment picking --strategies
...,alone``): the worker picks the 10 apples alone, the arms at home (the task service runs with no arm,
``task.arms=[]``). The cycle time a strategy saves against it is what its robot adds to the work (the
report's ``cycle_time_vs_alone``)."""

EPISODE_GAP_S = 1.0
"""Contacts closer together than this (s) are one collision."""
CORRECTION_WINDOW_S = 4.0
"""A collision this soon (s) after a corrective flag of the arm it touched counts as after a correction
(a corrective motion to a new target or home takes 2-4 s)."""
CORRECTIVE = ("SWITCH", "AVOID", "HOME")
CLOSE_CALL_M = 0.05
"""An arm this near the worker (the safety service's minimum distance, m) is a close call: collisions
are rare (a few a run at most), close calls several times as common, so they tell settings apart on
fewer runs."""


@dataclass
class RunResult:
    strategy: str
    participant: int
    run: int
    """The run's number in its participant's session, from 1."""
    collisions: int
    contacts: int
    """Collision events (one a touching pair of links): several can make one collision."""
    safety_stops: int
    cycle_time_s: float
    finished: bool
    robot_apples: int = 0
    """Apples the robot put in its buffers during the run (the twin's count at each reset press)."""
    start_s: float = 0.0
    wall_s: float = 0.0
    """Wall-clock seconds the run took."""
    perception: str = "oracle"
    seed: int = 0
    collision_parts: dict[str, int] = field(default_factory=dict)
    """Collisions by the worker's body part of their first contact (head, torso, upper_arm, forearm, hand)."""
    collisions_after_correction: int = 0
    """Collisions within ``CORRECTION_WINDOW_S`` after a corrective flag of the arm touched."""
    close_calls: int = 0
    """Episodes (``episode_gap_s``) of an arm within ``CLOSE_CALL_M`` of the worker, by the safety service's
    minimum distance (its body model of the tracked skeleton); a collision is one too, when seen."""
    min_distance_m: float | None = None
    """The least human-robot distance the safety service published during the run, m."""
    collision_phases: dict[str, int] = field(default_factory=dict)
    """Collisions by the phase (``proto.task.PHASES``) the arm touched was in at their first contact, by the
    task's status then ("unknown" before the task's first status)."""
    commit: str = ""
    """The code's git commit the run ran at, ``+dirty`` after it when tracked files differed from it (empty:
    not recorded, as in runs before it was, or outside a git checkout)."""
    intent_model: str = ""
    """The intent model the cell ran: the first 12 hex digits of the sha256 of its networks and normaliser
    (empty: not recorded, or no intent service)."""

    def to_json(self) -> dict:
        return asdict(self)


def episodes(times_s: list[float], gap_s: float = EPISODE_GAP_S) -> int:
    """How many episodes the sorted-or-not event times make, when events less than ``gap_s`` apart belong
    to one (a gap of exactly ``gap_s`` starts a new one)."""
    return len(episode_starts(times_s, gap_s))


def episode_starts(times_s: list[float], gap_s: float = EPISODE_GAP_S) -> list[int]:
    """The indices of the events that begin an episode (``episodes``), in time order."""
    starts, last = [], None
    for i in sorted(range(len(times_s)), key=lambda i: times_s[i]):
        if last is None or times_s[i] - last >= gap_s:
            starts.append(i)
        last = times_s[i]
    return starts


def body_part(human_link: str) -> str:
    """The worker's body part of a twin link: ``forearm_left`` -> ``forearm`` (no side)."""
    return re.sub(r"_(left|right)$", "", human_link) or "unknown"


@dataclass
class Session:
    """One participant's session of consecutive runs, fed with events as they come."""

    strategy: str
    participant: int
    max_run_s: float
    perception: str = "oracle"
    seed: int = 0
    episode_gap_s: float = EPISODE_GAP_S
    first_run: int = 1
    """The number of the session's first run (a session that continues one cut off starts later)."""
    results: list[RunResult] = field(default_factory=list)
    run_start_s: float | None = None
    _contacts: list[float] = field(default_factory=list)
    _contact_of: list[tuple[str, str]] = field(default_factory=list)  # (body part, arm) of each contact
    _contact_phase: list[str] = field(default_factory=list)  # the touched arm's phase at each contact
    _phase: dict[str, str] = field(default_factory=dict)  # arm -> its phase in the task's latest status
    _corrected: dict[str, float] = field(default_factory=dict)  # arm -> when it last showed a corrective flag (s)
    _stops: int = 0
    _close_at: list[float] = field(default_factory=list)  # when an arm came within CLOSE_CALL_M
    _min_distance_m: float | None = None
    _flags: dict[str, str] = field(default_factory=dict)
    _stop_ended: dict[str, float] = field(default_factory=dict)  # arm -> when its last STOP ended (s)
    _wall_start: float = 0.0
    _robot_apples: int = 0

    @property
    def run(self) -> int:
        return self.first_run + len(self.results)

    def start(self, now_s: float, wall_s: float) -> None:
        """The session's first tick: run 1 starts."""
        if self.run_start_s is None:
            self.run_start_s = now_s
            self._wall_start = wall_s

    def on_start_signal(self, t_s: float, wall_s: float) -> None:
        """The worker's start signal (a twin waiting for the robot side): run 1 starts now; what came
        before it is not part of a run."""
        if self.results:
            return
        self.run_start_s, self._wall_start = t_s, wall_s
        self._contacts, self._contact_of, self._contact_phase, self._stops, self._robot_apples = [], [], [], 0, 0
        self._close_at, self._min_distance_m = [], None

    def on_collision(self, t_s: float, human_link: str = "", arm: str = "") -> None:
        if self.run_start_s is not None:
            self._contacts.append(t_s)
            self._contact_of.append((body_part(human_link), arm))
            self._contact_phase.append(self._phase.get(arm, "unknown"))

    def on_task_flag(self, arm: str, flag: str, t_s: float, phase: int | None = None) -> None:
        """The task's flag (and phase, ``proto.task.PHASES``) for an arm at ``t_s`` (its status)."""
        if phase is not None:
            self._phase[arm] = PHASES.get(phase, str(phase))
        if flag in CORRECTIVE:
            self._corrected[arm] = t_s

    def on_distance(self, arm: str, distance_m: float, t_s: float) -> None:
        """The safety service's minimum distance between the worker and an arm at ``t_s``."""
        if self.run_start_s is None or not distance_m == distance_m:  # (NaN: no worker seen)
            return
        if self._min_distance_m is None or distance_m < self._min_distance_m:
            self._min_distance_m = distance_m
        if distance_m < CLOSE_CALL_M:
            self._close_at.append(t_s)

    def on_flag(self, arm: str, flag: str, t_s: float) -> None:
        """An arm's flag at ``t_s``."""
        if self.run_start_s is None:
            return
        was = self._flags.get(arm)
        if flag == "STOP" and was != "STOP" and t_s - self._stop_ended.get(arm, -1e9) >= self.episode_gap_s:
            self._stops += 1
        if flag != "STOP" and was == "STOP":
            self._stop_ended[arm] = t_s
        self._flags[arm] = flag

    def on_reset(self, t_s: float, wall_s: float, *, finished: bool, robot_apples: int = 0) -> RunResult | None:
        """A reset press, with the apples in the robot's buffers then; the run's result when it ended the run."""
        if self.run_start_s is None:
            return None
        self._robot_apples += max(0, robot_apples)
        if not finished:
            return None
        return self._close(t_s, wall_s, finished=True)

    def cut_off(self, now_s: float, wall_s: float) -> RunResult | None:
        """The current run's result, unfinished, when it has run ``max_run_s``; else None."""
        if self.run_start_s is None or now_s - self.run_start_s < self.max_run_s:
            return None
        return self._close(now_s, wall_s, finished=False)

    def _close(self, t_s: float, wall_s: float, *, finished: bool) -> RunResult:
        starts = episode_starts(self._contacts, self.episode_gap_s)
        parts = Counter(self._contact_of[i][0] for i in starts)
        phases = Counter(self._contact_phase[i] for i in starts)
        after = sum(0 <= self._contacts[i] - self._corrected.get(self._contact_of[i][1], -1e9) <= CORRECTION_WINDOW_S
                    for i in starts)  # fmt: skip
        r = RunResult(
            strategy=self.strategy, participant=self.participant, run=self.run,
            collisions=len(starts), contacts=len(self._contacts),
            safety_stops=self._stops, cycle_time_s=t_s - self.run_start_s, finished=finished,
            robot_apples=self._robot_apples, start_s=self.run_start_s, wall_s=wall_s - self._wall_start,
            perception=self.perception, seed=self.seed, collision_parts=dict(sorted(parts.items())),
            collisions_after_correction=after, collision_phases=dict(sorted(phases.items())),
            close_calls=episodes(self._close_at, self.episode_gap_s), min_distance_m=self._min_distance_m,
        )  # fmt: skip
        self.results.append(r)
        self.run_start_s, self._wall_start = t_s, wall_s
        self._contacts, self._contact_of, self._contact_phase, self._stops, self._robot_apples = [], [], [], 0, 0
        self._close_at, self._min_distance_m = [], None
        return r
