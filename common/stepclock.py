"""A service's view of a lockstep twin's clock: the step to handle next, and simulated time.

Consumes the twin's ``Clock`` ticks (from a subscriber callback); produces, for the service's own loop,
each new step once (``next``), the simulated time it stands for, and the time base of the messages
stamped during it (``time_of``). Realtime ticks are ignored: until the first lockstep tick the service
runs on the wall clock.

A lockstep twin repeats a step it still waits for (for services that join late); a repeat of a step the
service has handled comes out of ``next`` marked as one, so that the loop answers it again (its first
answer may have been published before the twin listened) without handling it twice. A twin that restarts from
step 0 is followed: a step lower than the last one, at an earlier simulated time, begins a new run.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

from proto import Clock, Header


@dataclass(frozen=True)
class Step:
    step: int
    now_s: float
    """The simulated time at the tick, s."""
    dt_s: float
    """Simulated time since the step handled before it (0 for the first, and for a repeat), s."""
    repeat: bool = False
    """The twin asks again for a step already handed out: answer it again, do not handle it twice."""
    sim_step: int | None = None
    """The twin's physics step at the tick (its header's ``sim_step``): what messages judged at it carry."""


class StepClock:
    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._newest: Clock | None = None
        self._handled: Clock | None = None
        self._physics_step_s: float | None = None
        self._repeat = False

    @property
    def active(self) -> bool:
        """Whether a lockstep tick has come: time is simulated from then on."""
        return self._newest is not None

    @property
    def now_s(self) -> float:
        """The newest tick's simulated time, s (0 before one came)."""
        tick = self._newest
        return 0.0 if tick is None else tick.sim_time_ns / 1e9

    def on_clock(self, key: str, tick: Clock) -> None:
        if tick.mode != "lockstep":
            return
        with self._cond:
            newest = self._newest
            if tick.header.sim_step:
                self._physics_step_s = tick.sim_time_ns / tick.header.sim_step / 1e9
            restarted = newest is not None and tick.step < newest.step and tick.sim_time_ns < newest.sim_time_ns
            if restarted:
                self._handled = None
            if newest is None or restarted or tick.step > newest.step:
                self._newest = tick
                self._cond.notify_all()
            elif self._handled is not None and tick.step == self._handled.step:
                self._repeat = True
                self._cond.notify_all()

    def next(self, timeout_s: float) -> Step | None:
        """The next step to handle (or to answer again), waiting up to ``timeout_s``; None if none came."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._is_new() or self._repeat, timeout_s):
                return None
            self._repeat = False
            tick, before = self._newest, self._handled
            if not self._is_new():
                return Step(before.step, before.sim_time_ns / 1e9, 0.0, repeat=True, sim_step=before.header.sim_step)
            self._handled = tick
        dt = 0.0 if before is None else max(0.0, (tick.sim_time_ns - before.sim_time_ns) / 1e9)
        return Step(tick.step, tick.sim_time_ns / 1e9, dt, sim_step=tick.header.sim_step)

    def _is_new(self) -> bool:
        return self._newest is not None and self._newest is not self._handled

    def time_of(self, header: Header) -> float:
        """A message's simulated time, s: its ``sim_step`` times the physics step, or the newest tick's
        time when it carries none."""
        if header.sim_step is not None and self._physics_step_s is not None:
            return header.sim_step * self._physics_step_s
        return self.now_s
