"""The experiment's KPIs from a session's events: contact episodes, safety stops, cycle times, cut-offs."""

from __future__ import annotations

from services.experiment.kpi import RunResult, Session, body_part, episodes


def test_contacts_less_than_the_gap_apart_are_one_collision():
    assert episodes([]) == 0
    assert episodes([5.0]) == 1
    assert episodes([5.0, 5.2, 5.9, 6.8]) == 1  # each within 1 s of the one before
    assert episodes([5.0, 6.0]) == 2  # exactly the gap: a new one
    assert episodes([9.0, 1.0, 1.5]) == 2  # order does not matter


def test_a_session_splits_its_events_into_runs_at_the_resets_that_end_them():
    s = Session("intent", 3, max_run_s=300.0)
    s.on_collision(1.0)  # before the first tick: not counted
    s.start(10.0, wall_s=100.0)
    s.on_collision(12.0)
    s.on_collision(12.4)
    s.on_flag("left", "GO", 13.0)
    s.on_flag("left", "STOP", 13.1)
    s.on_flag("left", "STOP", 13.2)  # still the same stop
    s.on_flag("right", "STOP", 13.2)
    s.on_flag("left", "SLOW", 14.0)
    s.on_flag("left", "STOP", 14.5)  # 0.5 s after the last one ended: the same stop
    s.on_flag("left", "GO", 15.0)
    s.on_flag("left", "STOP", 16.0)  # 1 s after: another
    assert s.on_reset(40.0, 110.0, finished=False, robot_apples=6) is None  # the worker empties the robot's buffers
    s.on_collision(45.0)
    r1 = s.on_reset(70.0, 120.0, finished=True, robot_apples=2)
    assert (r1.run, r1.collisions, r1.contacts, r1.safety_stops, r1.robot_apples) == (1, 2, 3, 3, 8)
    assert r1.cycle_time_s == 60.0 and r1.finished and r1.wall_s == 20.0 and r1.participant == 3
    r2 = s.on_reset(100.0, 130.0, finished=True, robot_apples=1)
    assert (r2.run, r2.collisions, r2.safety_stops, r2.robot_apples, r2.cycle_time_s) == (2, 0, 0, 1, 30.0)


def test_each_collision_is_put_down_to_its_first_contacts_body_part_and_to_a_correction_just_before():
    assert body_part("forearm_left") == "forearm" and body_part("head") == "head" and body_part("") == "unknown"
    s = Session("intent", 0, max_run_s=300.0)
    s.start(0.0, wall_s=0.0)
    s.on_task_flag("left", "SWITCH", 10.0)
    s.on_task_flag("left", "GO", 11.0)  # the flag is back to GO: the motion it started still counts
    s.on_collision(13.0, "forearm_right", "left")  # 3 s after the left arm's switch
    s.on_collision(13.5, "hand_right", "left")  # the same collision: its first contact decides
    s.on_collision(16.0, "hand_left", "right")  # the right arm made no correction
    s.on_task_flag("right", "HOME", 20.0)
    s.on_collision(25.0, "head", "right")  # 5 s after: too long ago
    s.on_collision(30.0, "head", "left")  # 20 s after the left arm's switch
    r = s.on_reset(40.0, 10.0, finished=True)
    assert r.collisions == 4 and r.collision_parts == {"forearm": 1, "hand": 1, "head": 2}
    assert r.collisions_after_correction == 1
    # Results written before these were kept read with none.
    old = {k: v for k, v in r.to_json().items() if k not in ("collision_parts", "collisions_after_correction")}
    assert RunResult(**old).collision_parts == {} and RunResult(**old).collisions_after_correction == 0


def test_each_collision_is_put_down_to_the_phase_the_touched_arm_was_in_at_its_first_contact():
    s = Session("intent", 0, max_run_s=300.0)
    s.start(0.0, wall_s=0.0)
    s.on_collision(1.0, "hand_left", "left")  # no status from the task yet
    s.on_task_flag("left", "GO", 2.0, 0)
    s.on_task_flag("right", "GO", 2.0, 3)
    s.on_collision(3.0, "hand_left", "left")  # approaching
    s.on_task_flag("left", "GO", 3.5, 1)
    s.on_collision(3.6, "hand_left", "left")  # the same collision (0.6 s after): its first contact decides
    s.on_collision(6.0, "forearm_right", "right")  # to the buffer
    s.on_task_flag("left", "HOME", 7.0)  # a status without the phase keeps the last one
    s.on_collision(9.0, "head", "left")
    r = s.on_reset(20.0, 5.0, finished=True)
    assert r.collisions == 4
    assert r.collision_phases == {"approach": 1, "descend_and_grasp": 1, "to_buffer": 1, "unknown": 1}
    s.on_collision(21.0, "head", "left")  # the next run: phases carry over, contacts do not
    assert s.on_reset(30.0, 6.0, finished=True).collision_phases == {"descend_and_grasp": 1}


def test_close_calls_are_episodes_of_an_arm_within_5_cm_of_the_worker():
    s = Session("tracking", 0, max_run_s=300.0)
    s.on_distance("left", 0.01, 0.5)  # before the run: not counted
    s.start(1.0, wall_s=0.0)
    for t, d in ((2.0, 0.30), (3.0, 0.049), (3.5, 0.02), (4.2, 0.04), (4.3, 0.08), (9.0, 0.03), (9.5, float("nan"))):
        s.on_distance("right", d, t)  # 3.0-4.2 s one episode (each within 1 s of the last), 9.0 s another
    s.on_distance("left", 0.05, 12.0)  # exactly 5 cm: not closer than it
    r = s.on_reset(20.0, 5.0, finished=True)
    assert r.close_calls == 2 and r.min_distance_m == 0.02
    r2 = s.on_reset(30.0, 6.0, finished=True)  # the next run starts afresh
    assert r2.close_calls == 0 and r2.min_distance_m is None


def test_a_run_that_does_not_end_is_cut_off_unfinished_at_max_run_s():
    s = Session("tracking", 0, max_run_s=90.0)
    s.start(0.0, wall_s=0.0)
    assert s.cut_off(89.9, 10.0) is None
    r = s.cut_off(90.0, 10.0)
    assert r is not None and not r.finished and r.cycle_time_s == 90.0 and s.results == [r]


def test_the_start_signal_begins_run_1_and_what_came_before_is_left_out():
    s = Session("detection", 1, max_run_s=300.0)
    s.start(0.0, wall_s=0.0)
    s.on_collision(1.0)
    s.on_flag("left", "STOP", 1.0)
    s.on_start_signal(4.0, 2.0)
    r = s.on_reset(34.0, 17.0, finished=True, robot_apples=1)
    assert (r.collisions, r.safety_stops, r.cycle_time_s, r.wall_s, r.robot_apples) == (0, 0, 30.0, 15.0, 1)
