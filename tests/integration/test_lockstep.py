"""Lockstep: the twin advances only when the services it waits for have answered its clock."""

from __future__ import annotations

import time

from proto import topics


def _cell(cell_file, *, with_answerer: bool):
    services = [{
        "name": "twin", "module": "services.twin", "restart": {"policy": "never"},
        "inputs": {"step_done": "*/step_done"},
        "config": {"mode": "lockstep", "lockstep_services": ["ticker"], "render": False, "robot": "yumi",
                   "lockstep_period_s": 0.05},
    }]  # fmt: skip
    if with_answerer:
        services.append({
            "name": "ticker", "module": "tests.fixtures.ticker", "restart": {"policy": "never"},
            "inputs": {"clock": "twin/clock"}, "config": {"rate_hz": 1.0},
        })  # fmt: skip
    return cell_file(services)


def test_the_twin_advances_one_period_a_tick_while_answered(cell_file, supervise, cell_bus):
    cf = _cell(cell_file, with_answerer=True)
    supervise(cf)
    bus = cell_bus(cf.cell, cf.endpoint)
    ticks = bus.subscribe(bus.key(topics.CLOCK, service="twin"), topics.CLOCK.type, qos=topics.Qos.COMMAND)
    first = ticks.recv(timeout_s=60.0)
    assert first is not None and first.mode == "lockstep"
    seen = [first]
    while seen[-1].sim_time_ns < first.sim_time_ns + 2_000_000_000:
        tick = ticks.recv(timeout_s=10.0)
        assert tick is not None, f"lockstep stalled at step {seen[-1].step} with an answering service"
        seen.append(tick)
    # Every tick is the next step, one lockstep period (50 ms) of simulated time later; or the same step
    # again, at the same time, while its answer is late: the twin says a step again until its services
    # answer it, for late joiners (test_the_twin_does_not_advance_without_answers), and the ticker may
    # come up after the twin's first step.
    for a, b in zip(seen, seen[1:]):
        assert (b.step, b.sim_time_ns) in ((a.step + 1, a.sim_time_ns + 50_000_000), (a.step, a.sim_time_ns)), (a, b)


def test_the_twin_does_not_advance_without_answers(cell_file, supervise, cell_bus):
    cf = _cell(cell_file, with_answerer=False)
    supervise(cf)
    bus = cell_bus(cf.cell, cf.endpoint)
    ticks = bus.subscribe(bus.key(topics.CLOCK, service="twin"), topics.CLOCK.type, qos=topics.Qos.COMMAND)
    first = ticks.recv(timeout_s=60.0)
    assert first is not None and first.step == 0
    # Nobody answers step 0: the twin says step 0 again (for late joiners) but never step 1.
    deadline = first.header.publish_time_ns + 3_000_000_000
    repeats = []
    while time.time_ns() < deadline:
        tick = ticks.recv(timeout_s=1.0)
        if tick is not None:
            repeats.append(tick)
    assert repeats and all(t.step == 0 and t.sim_time_ns == first.sim_time_ns for t in repeats)


def _skeletons_in_lockstep(cell_file, supervise, cell_bus, sim_s: float) -> dict[int, list]:
    """The twin's skeletons over the bus, by sim step, for the first ``sim_s`` of a lockstep run."""
    cf = _cell(cell_file, with_answerer=True)
    bus = cell_bus(cf.cell, cf.endpoint)
    skeletons = bus.subscribe(bus.key(topics.SKELETON, service="twin"), topics.SKELETON.type, qos=topics.Qos.COMMAND)
    run = supervise(cf)
    by_step: dict[int, list] = {}
    last_step = int(sim_s * 240)
    while not by_step or max(by_step) < last_step:
        msg = skeletons.recv(timeout_s=60.0)
        assert msg is not None, f"no skeleton after step {max(by_step, default=0)}"
        by_step[msg.header.sim_step] = [(j.name, j.xyz_m, j.tracked) for j in msg.joints]
    run.stop.set()
    run.thread.join(30)
    skeletons.close()
    return by_step


def test_lockstep_over_the_bus_with_one_seed_gives_the_same_skeletons_twice(cell_file, supervise, cell_bus):
    first = _skeletons_in_lockstep(cell_file, supervise, cell_bus, 3.0)
    second = _skeletons_in_lockstep(cell_file, supervise, cell_bus, 3.0)
    common = sorted(set(first) & set(second))
    assert len(common) >= 0.9 * 3.0 * 30, f"only {len(common)} skeletons in both runs"
    assert [first[s] for s in common] == [second[s] for s in common]
    # and the worker moved meanwhile: the same result is not a frozen one
    wrist = [dict((n, p) for n, p, _ in first[s])["wrist_right"] for s in common]
    assert max(abs(a - b) for p, q in zip(wrist, wrist[1:]) for a, b in zip(p, q)) > 0.0
