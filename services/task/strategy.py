"""The control strategy of HIP §III.C: which areas the worker occupies, which apple each arm takes, and
the corrective flag for an arm's current target.

Consumes, each decision: the worker's wrists (position, velocity; m, m/s, world frame), their squeezed
intents (an area name, ``non-collaborative`` or ``unknown``), the detected apples and each arm's state;
produces the occupied areas, the arms' targets and flags (GO, HOME, SWITCH, AVOID; SLOW and STOP are the
safety service's, which scale and pause the arm's motion).

Strategies:

* ``detection``: the worker is ignored; the arm picks the apple of its areas nearest its buffer.
* ``tracking``: the areas that a present hand is in now are occupied (any point of it from the wrist to
  the tip, when the tracker gives the tip); the arms' motions keep clear of the limbs where they are.
* ``intent``: the areas that a present hand is in now, or is predicted to reach (its squeezed label),
  are occupied; and, while the prediction says so, the areas it is likely to reach (``likely_areas``:
  those whose predicted probabilities over the horizon add up to ``Config.intent_likely_frames`` frames
  or more), without fringe or hold (``likely_task_areas``); the arms' motions keep clear of the limbs
  where they are and where their velocities take them (``LOOKS_AHEAD``).

A hand counts as present (the paper's gating, which keeps the robot non-collaborative while the worker
does something else) when its wrist or tip is within ``presence_distance_m`` of the collaborative region, or
moves toward it faster than ``presence_speed_m_s``. Area B is split into BL and BR (one per arm); a hand
in or headed for B occupies both halves.

An occupied area has a fringe, ``margin_m``: the task areas within that distance of the present wrist
(tracking: when the wrist is in the collaborative region) or of the predicted area's centre (intent) are
occupied too; the hand beyond the wrist occupies the areas it is in, without a fringe (with one, the
arms of 50 seed-4 runs found a free apple half as often and picked a sixth as many). The areas are
25 cm wide and the safety monitor stops an arm whose gripper is within the protective distance of a
reaching hand (about 0.4 m at 1.2 m/s): without the fringe, the arm leaves the area a hand goes to for
the one next to it, a few cm from the hand, and is stopped there all the same.
"""

from __future__ import annotations

import collections
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from common.layout import COLLABORATIVE, Layout
from proto import Flag
from proto.intent import NON_COLLABORATIVE, UNKNOWN

STRATEGIES = ("detection", "tracking", "intent")
LOOKS_AHEAD = frozenset({"intent"})
"""The strategies that see where the worker is going as well as where it is: their motions are planned
and watched against each limb where its measured velocity takes it (``Config.worker_horizon_s``,
``watch_worker_horizon_s``), and, under intent, against the predicted areas. Tracking knows the
present only, as HIP's human tracking does: the limbs where they are."""


def limbs_horizon_s(strategy: str, horizon_s: float) -> float:
    """How far ahead ``strategy`` sees the worker's limbs, s: ``horizon_s`` for those that look ahead, else
    0 (the limbs where they are)."""
    return horizon_s if strategy in LOOKS_AHEAD else 0.0


@dataclass(frozen=True)
class Hand:
    """One of the worker's hands as the strategy sees it (world frame)."""

    wrist_m: np.ndarray
    velocity_m_s: np.ndarray
    intent: str = UNKNOWN
    likely: frozenset[str] = frozenset()
    """The intent areas (A, B, C) the hand is likely to reach within the horizon (``likely_areas``)."""
    tip_m: np.ndarray | None = None
    """The hand's tip (the tracker's ``hand_tip`` joint), None when it is not tracked. A worker picking an
    apple at the near edge of an area has the fingers in it and the wrist still outside: of 26 contacts
    in 64 runs (seeds 4 and 5, tracking and intent), 18 were the hand's, mostly 0.13-0.28 m from the
    wrist, and in 12 of those the wrist was in D or E, outside the collaborative region."""

    def points(self, n: int = 5) -> np.ndarray:
        """``n`` points from the wrist to the tip (the wrist alone when the tip is unknown), (k, 3), m."""
        w = np.asarray(self.wrist_m, float)
        if self.tip_m is None:
            return w[None, :]
        return w + np.linspace(0.0, 1.0, n)[:, None] * (np.asarray(self.tip_m, float) - w)


def likely_areas(probabilities: Sequence[float], areas: Sequence[str], min_frames: float) -> frozenset[str]:
    """The collaborative areas (A, B, C) whose probabilities over the predicted frames (row-major, one row
    a frame, one column an area of ``areas``) add up to ``min_frames`` or more: the frames the hand is
    expected to spend there. Empty when ``min_frames`` is 0 or the rows do not match ``areas``.

    Earlier than the squeezed label, which names an area only once three of the seven most likely labels
    are in it: on 4 evaluation participants (35,000 windows a hand and area), a hand about to enter an
    area 0.15 / 0.30 / 0.45 s later had the area as its squeezed label in 49 / 35 / 18 % of the windows,
    and as a likely area at 1 frame in 78 / 67 / 43 %; an area it did not enter within the horizon was
    named in 0.3 % and 1.9 % (``hrcell intent eval``'s table of how early each rule names an area)."""
    n = len(areas)
    if min_frames <= 0 or not n or not probabilities or len(probabilities) % n:
        return frozenset()
    rows = np.asarray(probabilities, float).reshape(-1, n)
    if not np.all(np.isfinite(rows)):
        return frozenset()
    expected = rows.sum(axis=0)
    return frozenset(a for a, e in zip(areas, expected) if a in COLLABORATIVE and e >= min_frames)


@dataclass(frozen=True)
class Apple:
    object_id: int
    centre_m: np.ndarray


def collaborative_distance(layout: Layout, xy: Sequence[float]) -> float:
    """Horizontal distance from a point to the nearest collaborative area (0 inside one), m."""
    return min(a.distance_xy(float(xy[0]), float(xy[1])) for a in layout.collaborative_areas())


def present(layout: Layout, hand: Hand, *, distance_m: float, speed_m_s: float) -> bool:
    """The paper's gating: near the collaborative region (the wrist or the hand's tip), or moving toward it
    fast enough."""
    d = min(collaborative_distance(layout, p) for p in hand.points())
    if d <= distance_m:
        return True
    # Toward the region: the speed component along the direction to the nearest collaborative point.
    nearest = min(layout.collaborative_areas(), key=lambda a: a.distance_xy(hand.wrist_m[0], hand.wrist_m[1]))
    target = np.array([np.clip(hand.wrist_m[0], *nearest.x_m), np.clip(hand.wrist_m[1], *nearest.y_m)])
    direction = target - np.asarray(hand.wrist_m[:2], float)
    n = float(np.linalg.norm(direction))
    if n < 1e-9:
        return True
    toward = float(np.dot(np.asarray(hand.velocity_m_s[:2], float), direction / n))
    return toward > speed_m_s


def _present(layout: Layout, hands: Mapping[str, Hand | None], *, distance_m: float, speed_m_s: float) -> list[Hand]:
    """The known hands that count as present (``present``)."""
    return [h for h in hands.values() if h is not None and present(layout, h, distance_m=distance_m, speed_m_s=speed_m_s)]


def task_areas_of_intent(label: str) -> set[str]:
    """The task areas (A, BL, BR, C) of an intent label: B is BL and BR; D, E and the rest have none."""
    if label == "B":
        return {"BL", "BR"}
    if label in ("A", "C"):
        return {label}
    return set()


def _within(layout: Layout, xy: Sequence[float], margin_m: float) -> set[str]:
    """The collaborative task areas within ``margin_m`` (horizontally) of a point."""
    return {a.name for a in layout.collaborative_areas() if a.distance_xy(float(xy[0]), float(xy[1])) <= margin_m}


def _intent_centre(layout: Layout, label: str) -> tuple[float, float]:
    """The centre of an intent area (A, B or C; B is BL and BR together)."""
    parts = [layout.area(n) for n in task_areas_of_intent(label)]
    xs = [x for a in parts for x in a.x_m]
    ys = [y for a in parts for y in a.y_m]
    return ((min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2)


def occupied_areas(layout: Layout, hands: Mapping[str, Hand | None], strategy: str, *, distance_m: float,
                   speed_m_s: float, margin_m: float = 0.0) -> set[str]:  # fmt: skip
    """The task areas (A, BL, BR, C) the arms must keep away from under ``strategy``: those a present
    hand is in (and, for ``intent``, is predicted to reach), with their fringe of ``margin_m``."""
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy {strategy!r} is not one of {STRATEGIES}")
    if not margin_m >= 0:
        raise ValueError(f"margin_m must be >= 0, got {margin_m}")
    if strategy == "detection":
        return set()
    out: set[str] = set()
    for hand in _present(layout, hands, distance_m=distance_m, speed_m_s=speed_m_s):
        for k, p in enumerate(hand.points()):  # the wrist, and on to the tip
            now = layout.task_area_of(p)
            if layout.intent_name(now) in COLLABORATIVE:
                out |= {"BL", "BR"} if now in ("BL", "BR") else {now}
                if k == 0:  # the fringe around the wrist only
                    out |= _within(layout, p, margin_m)
        if strategy == "intent" and hand.intent not in (NON_COLLABORATIVE, UNKNOWN):
            out |= task_areas_of_intent(hand.intent)
            out |= _within(layout, _intent_centre(layout, hand.intent), margin_m)
    return out


def likely_task_areas(layout: Layout, hands: Mapping[str, Hand | None], *, distance_m: float, speed_m_s: float) -> set[str]:
    """The task areas (A, BL, BR, C) of the areas the present hands are likely to reach (``Hand.likely``),
    without fringes: the intent strategy keeps its arms out of them while the prediction lasts."""
    present_hands = _present(layout, hands, distance_m=distance_m, speed_m_s=speed_m_s)
    return set().union(*(task_areas_of_intent(label) for h in present_hands for label in h.likely))


def _predicted(hand: Hand) -> set[str]:
    """The intent areas a hand is predicted to reach: its squeezed label and its likely areas."""
    return ({hand.intent} - {NON_COLLABORATIVE, UNKNOWN}) | set(hand.likely)


def predicted_areas(layout: Layout, hands: Mapping[str, Hand | None], *, distance_m: float,
                    speed_m_s: float) -> set[str]:  # fmt: skip
    """The task areas (A, BL, BR, C) that the present hands are predicted to reach (their squeezed
    intents and likely areas), without fringes: where the intent strategy's motions keep clear of
    (``services.task.worker``)."""
    present_hands = _present(layout, hands, distance_m=distance_m, speed_m_s=speed_m_s)
    return set().union(*(task_areas_of_intent(label) for h in present_hands for label in _predicted(h)))


def area_of(layout: Layout, apple: Apple) -> str:
    return layout.task_area_of(apple.centre_m)


def choose_target(layout: Layout, arm: str, apples: Sequence[Apple], *, occupied: set[str],
                  taken: set[int], avoid_m: Sequence[np.ndarray] = (), keep_away_m: float = 0.0) -> Apple | None:  # fmt: skip
    """The apple of the arm's areas, outside the occupied ones and not taken by the other arm; of those,
    the ones at least ``keep_away_m`` (horizontally) from every point of ``avoid_m`` (the worker's
    wrists) first, then the nearest the arm's buffer (the shortest cycle); None when there is none.
    Nearer the worker than ``keep_away_m``, the farther from the worker the better: the separation
    monitor stops an arm that works next to a hand."""
    mine = set(layout.arm_areas[arm])
    free = [a for a in apples if area_of(layout, a) in mine - occupied and a.object_id not in taken]
    if not free:
        return None
    buffer = np.mean(np.asarray(layout.robot_buffers[arm], float), axis=0)
    hands = np.asarray([np.asarray(p, float)[:2] for p in avoid_m]).reshape(-1, 2)

    def clearance(a: Apple) -> float:
        if not len(hands) or keep_away_m <= 0:
            return 0.0
        return min(float(np.min(np.linalg.norm(hands - a.centre_m[:2], axis=1))), keep_away_m)

    return min(free, key=lambda a: (-clearance(a), float(np.linalg.norm(a.centre_m[:2] - buffer[:2])), a.object_id))


def corrective_flag(layout: Layout, arm: str, *, target: Apple | None, target_phase_open: bool,
                    arm_in_area: str | None, occupied: set[str], alternative: Apple | None) -> Flag:  # fmt: skip
    """The flag for an arm whose target is ``target`` (None: no target), when ``target_phase_open`` (it has
    not grasped yet: phases 0-1, where a target can still change).

    GO: nothing to correct. SWITCH: the target's area is occupied and another apple is free: go there.
    AVOID: the target's area is occupied and the arm is already over an occupied area: evade (up and out)
    first, then take another apple or go home. HOME: the target's area is occupied and no apple is free:
    interrupt and go home until one is. (An arm over the area a hand comes to is out of its way sooner
    straight up than on its way home: on 8 runs of the tuning scenes with HOME first, all 3 of intent's
    collisions came while an arm went home from there.)
    """
    if target is None or not target_phase_open:
        return Flag.GO
    if area_of(layout, target) not in occupied:
        return Flag.GO
    if arm_in_area is not None and arm_in_area in occupied:
        return Flag.AVOID
    return Flag.HOME if alternative is None else Flag.SWITCH


class OccupancyStats:
    """Over the decisions: how often each collaborative task area was occupied (by the hands of that
    decision, and with the hold after them, ``occupied_hold_s``), and how often each arm's areas held an
    apple, and one outside the occupied ones: what the worker and the strategy left the robot, for the
    summary at the stop."""

    def __init__(self) -> None:
        self.decisions = 0
        self.areas: tuple[str, ...] = ()
        self.seen: collections.Counter[str] = collections.Counter()
        self.held: collections.Counter[str] = collections.Counter()
        self.some: collections.Counter[str] = collections.Counter()
        self.free: collections.Counter[str] = collections.Counter()

    def count(self, layout: Layout, seen: set[str], occupied: set[str], apples: Sequence[Apple],
              arms: Iterable[str]) -> None:  # fmt: skip
        """One decision's occupied areas (``seen``: by its hands; ``occupied``: with the hold) and apples."""
        self.decisions += 1
        self.areas = self.areas or tuple(a.name for a in layout.collaborative_areas())
        self.seen.update(seen)
        self.held.update(occupied)
        some = {area_of(layout, a) for a in apples}
        for arm in arms:
            mine = set(layout.arm_areas[arm])
            self.some[arm] += bool(some & mine)
            self.free[arm] += bool((some - occupied) & mine)

    def summary(self, hold_s: float) -> str:
        n = max(self.decisions, 1)
        areas = ", ".join(f"{a} {self.seen[a] / n:.2f} / {self.held[a] / n:.2f}" for a in self.areas)
        free = ", ".join(f"{arm} {self.some[arm] / n:.2f} / {k / n:.2f}" for arm, k in self.free.items())
        return (f"areas occupied, share of {self.decisions} decisions (by the hands then / with the {hold_s:g} s "
                f"hold after them): {areas}; an apple in the arm's areas / one in an area not occupied: {free or '-'}")
