"""How ``hrcell up --for`` counts: the twin's simulated clock when the cell has one, the wall clock
otherwise, and never more than SLOW_CLOCK_LIMIT times the duration on the wall clock."""

from __future__ import annotations

import logging

import proto
from common.supervisor import SLOW_CLOCK_LIMIT, CellTime

LOG = logging.getLogger("hrcell.supervisor")


def tick(sim_s: float) -> proto.Clock:
    return proto.Clock(header=proto.Header(), sim_time_ns=int(sim_s * 1e9), step=0, mode="realtime")


def test_without_a_clock_the_wall_clock_counts():
    t = CellTime()
    t.start(100.0)
    assert not t.simulated
    assert t.elapsed_s(130.0) == 30.0


def test_a_twins_clock_counts_from_its_value_at_the_start_whatever_the_wall_clock_did():
    t = CellTime()
    t.on_clock("k", tick(5.0))
    t.start(100.0)
    t.on_clock("k", tick(15.0))  # a busy machine: 10 s simulated in 20 s
    assert t.simulated and t.elapsed_s(120.0) == 10.0


def test_a_clock_that_comes_after_the_start_counts_from_its_first_tick():
    t = CellTime()
    t.start(100.0)
    assert t.elapsed_s(101.0) == 1.0  # the wall clock meanwhile
    t.on_clock("k", tick(40.0))
    assert t.elapsed_s(102.0) == 0.0
    t.on_clock("k", tick(42.5))
    assert t.elapsed_s(150.0) == 2.5


def test_a_run_ends_on_the_simulated_clock_or_at_the_slow_clock_limit(caplog):
    t = CellTime()
    t.on_clock("k", tick(0.0))
    t.start(0.0)
    t.on_clock("k", tick(59.0))
    with caplog.at_level(logging.INFO, logger="hrcell.supervisor"):
        assert not t.ran_for(60.0, wall_s=90.0, now=90.0, log=LOG)
        t.on_clock("k", tick(60.0))
        assert t.ran_for(60.0, wall_s=95.0, now=95.0, log=LOG)
    assert "60.0 s of simulated time in 95.0 s (real-time factor 0.63)" in caplog.text
    stuck = CellTime()
    stuck.on_clock("k", tick(3.0))
    stuck.start(0.0)
    wall = SLOW_CLOCK_LIMIT * 60.0
    with caplog.at_level(logging.WARNING, logger="hrcell.supervisor"):
        assert not stuck.ran_for(60.0, wall_s=wall - 1, now=wall - 1, log=LOG)
        assert stuck.ran_for(60.0, wall_s=wall, now=wall, log=LOG)
    assert "ran 0.0 s of the 60.0 s asked for" in caplog.text
