"""``hrcell experiment collisions DIR``: what led to each collision of an experiment, read from its
sessions' timelines (``cells/*/events.jsonl``, ``runner.EVENTS``).

Consumes an experiment folder (or a pool's sources, one folder each); produces one row a collision
episode (contacts less than ``kpi.EPISODE_GAP_S`` apart are one, as in the KPIs) and counts per strategy:

* where: the task area of the first contact (``Layout.task_area_of``), the worker's link and the robot's;
* the hand that touched (for a ``hand_*``, ``forearm_*`` or ``upper_arm_*`` link): its wrist's task area
  then and the wrist's distance from the contact, m; and whether the wrist was outside the collaborative
  region (in D or E), where an area rule on the wrist does not see the hand;
* the arm touched: its phase (``proto.task.PHASES``), flag and target area at the contact, and how long
  it had been going for that target area, s;
* the intent of the hand that touched in the ``window_s`` before: its squeezed labels, and whether a
  label or a likely area (``likely``, in timelines that have it) named the contact area: ``named_ahead``
  with its lead, s (the contact's time less the first naming within the window).

Events are in simulated seconds. A session without a timeline (made before timelines, or cut off before
its first event) is skipped and counted.
"""

from __future__ import annotations

import bisect
import collections
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from common.layout import COLLABORATIVE, Layout
from proto.task import PHASES
from services.experiment.kpi import EPISODE_GAP_S, body_part, episode_starts
from services.experiment.runner import EVENTS
from services.task.strategy import task_areas_of_intent

SIDES = ("left", "right")


@dataclass(frozen=True)
class Collision:
    """One collision episode, by its first contact."""

    session: str
    strategy: str
    participant: int | None
    t_s: float
    arm: str
    human_link: str
    robot_link: str
    area: str
    """The task area under the contact."""
    hand: str | None
    """The worker's side whose arm touched (None: the head or the trunk)."""
    wrist_area: str | None
    wrist_distance_m: float | None
    phase: str
    flag: str
    target_area: str
    target_for_s: float | None
    """How long the arm had been going for ``target_area`` at the contact, s (None: no task event yet)."""
    labels: tuple[str, ...] = ()
    """The touching hand's squeezed labels in the window, in order."""
    named_ahead_s: float | None = None
    """How long before the contact the hand's intent (label or likely area) first named the contact's
    area within the window, s; None: it did not."""

    @property
    def wrist_outside(self) -> bool:
        """The touching hand's wrist was outside the collaborative region (D or E)."""
        return self.wrist_area is not None and Layout.intent_name(self.wrist_area) not in COLLABORATIVE


@dataclass
class Timelines:
    collisions: list[Collision] = field(default_factory=list)
    sessions: int = 0
    without_timeline: int = 0

    def summary(self) -> dict[str, dict]:
        """Per strategy: the episodes, and their counts by worker body part, phase, contact area, wrist
        outside the region, and intent naming the area ahead."""
        out: dict[str, dict] = {}
        for strategy in sorted({c.strategy for c in self.collisions}):
            rows = [c for c in self.collisions if c.strategy == strategy]
            out[strategy] = {
                "collisions": len(rows),
                "by_body_part": dict(collections.Counter(body_part(c.human_link) for c in rows)),
                "by_phase": dict(collections.Counter(c.phase for c in rows)),
                "by_area": dict(collections.Counter(c.area for c in rows)),
                "wrist_outside": sum(c.wrist_outside for c in rows),
                "named_ahead": sum(c.named_ahead_s is not None for c in rows),
            }
        return out

    def to_json(self) -> dict:
        return {"sessions": self.sessions, "without_timeline": self.without_timeline, "summary": self.summary(),
                "collisions": [asdict(c) | {"wrist_outside": c.wrist_outside} for c in self.collisions]}  # fmt: skip


def _side(link: str) -> str | None:
    for side in SIDES:
        if link.endswith(f"_{side}"):
            return side
    return None


def _session_facts(folder: Path) -> tuple[str, int | None]:
    """A session's strategy and participant, from its run folder's ``run.json`` (the overrides it ran with)."""
    facts = json.loads((folder / "run.json").read_text())
    overrides = facts.get("overrides", {})

    def value(service: str, name: str) -> str | None:
        for item in overrides.get(service, []):
            key, _, v = item.partition("=")
            if key == name:
                return v
        return None

    participant = value("twin", "participant_seed")
    return value("task", "strategy") or "?", None if participant is None else int(participant)


def session_collisions(events: list[dict], layout: Layout, *, session: str = "", strategy: str = "?",
                       participant: int | None = None, window_s: float = 3.0) -> list[Collision]:  # fmt: skip
    """The collision episodes of one session's timeline (its events in time order)."""
    hits = [e for e in events if e["kind"] == "collision"]
    tasks: dict[str, list[dict]] = collections.defaultdict(list)  # per arm, in time order
    intents: dict[str, list[dict]] = collections.defaultdict(list)  # per hand
    for x in events:
        if x["kind"] == "task":
            tasks[x["arm"]].append(x)
        elif x["kind"] == "intent":
            intents[x["hand"]].append(x)
    task_times = {arm: [x["t_s"] for x in xs] for arm, xs in tasks.items()}
    intent_times = {hand: [x["t_s"] for x in xs] for hand, xs in intents.items()}
    out = []
    for i in episode_starts([e["t_s"] for e in hits], EPISODE_GAP_S):
        e = hits[i]
        t = e["t_s"]
        area = layout.task_area_of(e["position_m"])
        hand = _side(e["human_link"])
        wrist = e.get("wrists_m", {}).get(f"wrist_{hand}") if hand else None
        arm_tasks = tasks.get(e["arm"], [])
        k = bisect.bisect_right(task_times.get(e["arm"], []), t)  # the arm's task events up to the contact
        last = arm_tasks[k - 1] if k else None
        target_for = None
        if last is not None:
            j = k - 1  # back to the first of the arm's events with this target area
            while j > 0 and arm_tasks[j - 1]["target_area"] == last["target_area"]:
                j -= 1
            target_for = round(t - arm_tasks[j]["t_s"], 3)
        times = intent_times.get(hand, [])
        recent = intents.get(hand, [])[bisect.bisect_left(times, t - window_s):bisect.bisect_right(times, t)]
        named = [x["t_s"] for x in recent
                 if area in task_areas_of_intent(x["squeezed"]) or any(area in task_areas_of_intent(a) for a in x.get("likely", ()))]  # fmt: skip
        out.append(Collision(
            session=session, strategy=strategy, participant=participant, t_s=t, arm=e["arm"],
            human_link=e["human_link"], robot_link=e["robot_link"], area=area, hand=hand,
            wrist_area=None if wrist is None else layout.task_area_of(wrist),
            wrist_distance_m=None if wrist is None else round(float(np.linalg.norm(np.subtract(e["position_m"], wrist))), 3),
            phase=PHASES.get(last["phase"], str(last["phase"])) if last else "unknown",
            flag=last["flag"] if last else "unknown", target_area=last["target_area"] if last else "",
            target_for_s=target_for, labels=tuple(x["squeezed"] for x in recent),
            named_ahead_s=round(t - min(named), 3) if named else None,
        ))  # fmt: skip
    return out


def read(folders: list[Path], layout: Layout, *, window_s: float = 3.0) -> Timelines:
    """The collisions of every session under the folders' ``cells/``."""
    out = Timelines()
    for folder in folders:
        for cell in sorted(p for p in (folder / "cells").glob("*") if p.is_dir()):
            out.sessions += 1
            path = cell / EVENTS
            if not path.is_file() or not (cell / "run.json").is_file() or path.stat().st_size == 0:
                out.without_timeline += 1
                continue
            strategy, participant = _session_facts(cell)
            events = []
            for line in path.read_text().splitlines():
                try:
                    events.append(json.loads(line))
                except ValueError:  # a session stopped in the middle of a line
                    break
            events.sort(key=lambda x: x["t_s"])
            out.collisions += session_collisions(events, layout, session=cell.name, strategy=strategy,
                                                 participant=participant, window_s=window_s)  # fmt: skip
    return out


def table(timelines: Timelines) -> str:
    """The collisions as a text table, then the counts per strategy."""
    head = ("strategy", "part.", "t s", "arm", "worker link", "robot link", "area", "wrist", "wrist m", "phase",
            "flag", "target", "for s", "named s")  # fmt: skip
    rows = [(c.strategy, "-" if c.participant is None else str(c.participant), f"{c.t_s:.1f}", c.arm, c.human_link,
             c.robot_link, c.area, c.wrist_area or "-", "-" if c.wrist_distance_m is None else f"{c.wrist_distance_m:.2f}",
             c.phase, c.flag, c.target_area or "-", "-" if c.target_for_s is None else f"{c.target_for_s:.1f}",
             "-" if c.named_ahead_s is None else f"{c.named_ahead_s:.2f}") for c in timelines.collisions]  # fmt: skip
    widths = [max(len(r[k]) for r in [head, *rows]) for k in range(len(head))]
    lines = ["  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)).rstrip() for r in [head, *rows]]
    lines.append("")
    for strategy, s in timelines.summary().items():
        parts = ", ".join(f"{k} {v}" for k, v in sorted(s["by_body_part"].items(), key=lambda kv: -kv[1]))
        phases = ", ".join(f"{k} {v}" for k, v in sorted(s["by_phase"].items(), key=lambda kv: -kv[1]))
        lines.append(f"{strategy}: {s['collisions']} collisions; by part: {parts}; by phase: {phases}; "
                     f"wrist outside the collaborative region: {s['wrist_outside']}; "
                     f"the area named ahead by the hand's intent: {s['named_ahead']}")  # fmt: skip
    lines.append(f"{timelines.sessions} sessions, {timelines.without_timeline} without a timeline")
    return "\n".join(lines)
