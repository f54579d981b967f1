"""A service's view of the lockstep clock: each step handed out once, repeats answered again, a restarted
twin followed, messages timed by their sim_step."""

from __future__ import annotations

from common.stepclock import StepClock
from proto import Clock, Header

PHYSICS_NS = 1_000_000_000 // 240


def tick(step: int, mode: str = "lockstep") -> Clock:
    sim_step = step * 12  # 50 ms of 240 Hz physics a tick
    return Clock(header=Header(sim_step=sim_step), sim_time_ns=sim_step * PHYSICS_NS, step=step, mode=mode)


def test_realtime_ticks_are_ignored_and_nothing_is_handed_out():
    c = StepClock()
    c.on_clock("k", tick(3, mode="realtime"))
    assert not c.active and c.next(timeout_s=0.01) is None


def test_each_step_comes_once_with_the_simulated_time_since_the_last():
    c = StepClock()
    c.on_clock("k", tick(0))
    first = c.next(timeout_s=0.1)
    assert first.step == 0 and first.dt_s == 0.0 and not first.repeat
    assert c.next(timeout_s=0.01) is None
    c.on_clock("k", tick(1))
    c.on_clock("k", tick(2))  # two ticks before the loop looked: the newest counts, dt spans both
    got = c.next(timeout_s=0.1)
    assert got.step == 2 and abs(got.dt_s - 2 * 12 * PHYSICS_NS / 1e9) < 1e-9
    assert abs(c.now_s - got.now_s) < 1e-12


def test_a_repeated_step_is_handed_out_as_a_repeat_to_answer_again():
    c = StepClock()
    c.on_clock("k", tick(5))
    c.next(timeout_s=0.1)
    c.on_clock("k", tick(5))  # the twin still waits for step 5
    again = c.next(timeout_s=0.1)
    assert again.step == 5 and again.repeat and again.dt_s == 0.0
    assert c.next(timeout_s=0.01) is None


def test_a_twin_that_starts_again_from_step_0_is_followed():
    c = StepClock()
    c.on_clock("k", tick(40))
    c.next(timeout_s=0.1)
    c.on_clock("k", tick(0))
    got = c.next(timeout_s=0.1)
    assert got.step == 0 and not got.repeat and got.dt_s == 0.0


def test_a_message_is_timed_by_its_sim_step_or_else_the_newest_tick():
    c = StepClock()
    c.on_clock("k", tick(10))
    assert abs(c.time_of(Header(sim_step=240)) - 1.0) < 1e-6
    assert c.time_of(Header()) == c.now_s == 10 * 12 * PHYSICS_NS / 1e9
