"""The experiment report: reductions and (tie-corrected) Wilcoxon rank-sum p-values against hand-computed values, the
markdown table and the box plots; several experiments pooled."""

from __future__ import annotations

import math

import pytest

from services.experiment.kpi import RunResult
from services.experiment.report import _reduction_interval, box_plots, markdown, pool, summarise

SETTINGS = {"strategies": ["detection", "tracking", "intent"], "participants": [0, 1], "runs": 2, "max_run_s": 300.0,
            "perception": "oracle", "deploy": "deploy/cell.sim.yaml", "seed": 0, "lockstep_period_s": 0.05}


def runs(strategy, collisions, cycles):
    return [RunResult(strategy, k // 2, k % 2 + 1, c, c, 0, t, True) for k, (c, t) in enumerate(zip(collisions, cycles))]


RESULTS = (runs("intent", [0, 0, 1, 0], [60, 62, 58, 61]) + runs("tracking", [2, 1, 3, 2], [60, 63, 59, 64])
           + runs("detection", [4, 5, 3, 4], [55, 57, 56, 58]))


def test_the_reductions_and_p_values_are_those_computed_by_hand():
    s = summarise(RESULTS, SETTINGS)
    assert s["strategies"]["intent"]["collisions"] == [0, 0, 1, 0]
    assert abs(s["reduction_vs_tracking"] - (1 - 1 / 8)) < 1e-12
    assert abs(s["reduction_vs_detection"] - (1 - 1 / 16)) < 1e-12
    # Rank sum of intent's 4 runs among 8 against tracking: ties 0,0,0 -> 2; 1,1 -> 4.5: R = 10.5;
    # z = (R - 4 * 9 / 2) / sqrt(var), var = 4 * 4 / 12 * (9 - sum(t^3 - t) / (8 * 7)) with the ties
    # 0 x 3, 1 x 2, 2 x 2: sum 24 + 6 + 6.
    z = (10.5 - 18.0) / math.sqrt(16 / 12 * (9 - 36 / 56))
    assert abs(s["p_value_vs_tracking"] - math.erfc(abs(z) / math.sqrt(2))) < 1e-9
    # Against detection every intent run is lower: R = 10; ties 0 x 3, 4 x 2: sum 24 + 6.
    z = -8 / math.sqrt(16 / 12 * (9 - 30 / 56))
    assert abs(s["p_value_vs_detection"] - math.erfc(abs(z) / math.sqrt(2))) < 1e-9
    assert s["strategies"]["intent"]["cycle_time_median_s"] == 60.5
    assert s["intent_cycle_time_not_longer_than_detection"] is False  # 60.5 s against 56.5 s
    assert s["perception"] == "oracle"


def test_no_collisions_anywhere_gives_no_reduction_and_no_evidence():
    same = runs("intent", [0, 0], [50, 50]) + runs("tracking", [0, 0], [50, 50])
    s = summarise(same, {**SETTINGS, "strategies": ["tracking", "intent"]})
    assert s["reduction_vs_tracking"] is None and s["p_value_vs_tracking"] == 1.0
    assert s["reduction_vs_detection"] is None and s["p_value_vs_detection"] is None


def test_the_markdown_report_and_the_box_plots(tmp_path):
    s = summarise(RESULTS, SETTINGS, wall_s=600.0)
    plots = box_plots(s, tmp_path)
    assert set(plots) == {"collisions", "cycle_time_s"}
    for path in plots.values():
        assert open(path, "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    text = markdown(s, plots)
    assert "| intent | 4 | 4 | 1 | 0.25 |" in text
    assert "| tracking | 88% | 0.025 |" in text and "![collisions](collisions.png)" in text and "10.0 min" in text
    assert "safety: **monitor**" in text  # the settings above predate the choice: they ran the monitor
    contact = markdown(summarise(RESULTS, {**SETTINGS, "safety": "contact"}, wall_s=600.0), plots)
    assert "safety: **contact** (no separation monitor" in contact


def test_the_cycle_time_each_strategy_saves_against_the_worker_alone(tmp_path):
    alone = runs("alone", [0, 0, 0, 0], [61, 63, 60, 62])  # median 61.5 s
    s = summarise(RESULTS + alone, {**SETTINGS, "strategies": [*SETTINGS["strategies"], "alone"]})
    saved = s["cycle_time_vs_alone"]
    assert set(saved) == {"detection", "tracking", "intent"}
    assert saved["detection"]["median_saved_s"] == 61.5 - 56.5 and saved["intent"]["median_saved_s"] == 61.5 - 60.5
    assert saved["tracking"]["median_saved_s"] == 61.5 - 61.5
    # Every detection run is shorter than every run alone: R = 10 among 8 without ties.
    z = -8 / math.sqrt(16 / 12 * 9)
    assert abs(saved["detection"]["p_value"] - math.erfc(abs(z) / math.sqrt(2))) < 1e-9
    text = markdown(s, {})
    assert "Cycle time saved against the worker alone (the arms at home), at the median: detection +5.0 s (p " in text
    assert "intent +1.0 s" in text and "| alone | 4 | 4 | 0 | 0.00 |" in text
    assert "x 2 runs x 3 strategies and the worker alone, 10 apples" in text
    only = markdown(summarise(alone, {**SETTINGS, "strategies": ["alone"]}), {})
    assert "x 2 runs x the worker alone, 10 apples" in only and "intent against" not in only
    assert "cycle_time_vs_alone" not in summarise(RESULTS, SETTINGS)
    assert "worker alone" not in markdown(summarise(RESULTS, SETTINGS), {})


def test_reductions_compare_means_per_run_when_strategies_have_unequal_runs():
    partial = runs("intent", [2], [50]) + runs("tracking", [1, 3, 2, 2], [50, 50, 50, 50])
    s = summarise(partial, {**SETTINGS, "strategies": ["tracking", "intent"]})
    assert s["reduction_vs_tracking"] == 0.0  # 2 a run against 2 a run (the totals, 2 against 8, would say 75%)


def test_a_report_of_nothing_done_has_no_plots_and_still_reads(tmp_path):
    s = summarise([], SETTINGS)
    assert box_plots(s, tmp_path) == {} and list(tmp_path.iterdir()) == []
    assert "intent" in markdown(s, {})


def test_the_report_says_where_the_collisions_come_from_when_the_runs_kept_it():
    import dataclasses

    kept = [dataclasses.replace(r, collision_parts={"hand": r.collisions}, collisions_after_correction=r.collisions // 2)
            for r in RESULTS if r.strategy != "intent"]  # fmt: skip
    kept[0] = dataclasses.replace(kept[0], collision_parts={"forearm": 1, "head": kept[0].collisions - 1})
    s = summarise(kept, SETTINGS)
    tracking = s["strategies"]["tracking"]
    assert tracking["collision_parts"] == {"forearm": 1, "hand": 6, "head": 1}
    assert tracking["collisions_after_correction"] == 1 + 0 + 1 + 1
    text = markdown(s, {})
    assert "| tracking | 8 | 3 | 6 | 1 | 0 | 1 | 0 |" in text and "| detection | 16 | 7 | 16 | 0 | 0 | 0 | 0 |" in text
    assert "where the collisions come from" not in markdown(summarise(RESULTS, SETTINGS), {}).lower()


def test_a_pool_is_the_report_of_all_runs_with_each_experiment_beside_it():
    again = runs("intent", [1, 0, 0, 0], [59, 62, 58, 61]) + runs("tracking", [2, 1, 3, 2], [60, 63, 59, 64])
    again += runs("detection", [4, 5, 3, 4], [55, 57, 56, 58])
    second = {**SETTINGS, "seed": 1}
    p = pool([("a", SETTINGS, RESULTS), ("b", second, again)], wall_s=1200.0)
    together = summarise(RESULTS + again, SETTINGS)
    for key in ("reduction_vs_tracking", "reduction_vs_detection", "p_value_vs_tracking", "p_value_vs_detection"):
        assert p[key] == together[key], key
    assert p["strategies"]["intent"]["collisions"] == [0, 1, 0, 0, 1, 0, 0, 0]  # by participant, then run
    assert p["strategies"]["intent"]["runs"] == 8 and p["settings"]["participants"] == [0, 1]
    assert [s["experiment"] for s in p["pooled_from"]] == ["a", "b"]
    assert p["pooled_from"][0]["p_value_vs_tracking"] == summarise(RESULTS, SETTINGS)["p_value_vs_tracking"]
    assert p["pooled_from"][1]["seed"] == 1 and p["pooled_from"][1]["runs_done"] == 12
    # Tracking's and detection's runs of b repeat a's exactly (8), and intent's second runs (2); not intent's
    # first runs, whose collisions differ.
    assert p["repeated_runs"] == 10
    text = markdown(p, {})
    assert text.startswith("# Collaborative picking experiments, pooled")
    assert "| `b` | 0-1 x 2 (seed 1) | 12 | 4.00 | 2.00 | 0.25 | 88% | 0.025 | 94% |" in text
    assert "10 runs repeat an earlier experiment's run" in text and "20.0 min (the experiments' together)" in text


@pytest.mark.parametrize("key, value", [("perception", "classical"), ("safety", "contact"), ("max_run_s", 90.0),
                                        ("deploy", "deploy/cell.yumi.yaml"), ("strategies", ["tracking", "intent"])])
def test_experiments_of_other_conditions_are_not_pooled(key, value):
    with pytest.raises(ValueError, match=f"b and a differ in {key}"):
        pool([("a", SETTINGS, RESULTS), ("b", {**SETTINGS, key: value}, RESULTS)])
    with pytest.raises(ValueError, match="two experiments or more"):
        pool([("a", SETTINGS, RESULTS)])


def test_experiments_of_the_worker_alone_join_a_pool_as_the_reference_of_the_same_scenes():
    alone_only = {**SETTINGS, "strategies": ["alone"]}
    alone = runs("alone", [0, 0, 0, 0], [61, 63, 60, 62])
    p = pool([("a", SETTINGS, RESULTS), ("ref", alone_only, alone)])
    assert p["settings"]["strategies"] == ["detection", "tracking", "intent", "alone"]
    assert p["strategies"]["alone"]["runs"] == 4 and p["strategies"]["intent"]["runs"] == 4
    assert p["cycle_time_vs_alone"]["detection"]["median_saved_s"] == 5.0
    assert p["reduction_vs_tracking"] == summarise(RESULTS, SETTINGS)["reduction_vs_tracking"]
    assert "| `ref` | 0-1 x 2 (seed 0) | 4 | n/a | n/a | n/a | 0.00 |" in markdown(p, {})
    with pytest.raises(ValueError, match=r"the worker alone \(ref\) ran other scenes than the strategies'"):
        pool([("a", SETTINGS, RESULTS), ("ref", {**alone_only, "seed": 1}, alone)])
    with_alone = {**SETTINGS, "strategies": [*SETTINGS["strategies"], "alone"]}
    with pytest.raises(ValueError, match="a ran the worker alone already"):
        pool([("a", with_alone, RESULTS + alone), ("ref", alone_only, alone)])
    # Experiments of the worker alone only pool among themselves too.
    refs = pool([("r1", alone_only, alone), ("r2", {**alone_only, "seed": 1}, alone)])
    assert refs["settings"]["strategies"] == ["alone"] and refs["strategies"]["alone"]["runs"] == 8


def test_a_p_value_too_small_for_three_decimals_is_written_with_its_exponent():
    s = summarise(RESULTS * 20, SETTINGS)
    assert s["p_value_vs_detection"] < 1e-3
    assert f"| detection | 94% | {s['p_value_vs_detection']:.1e} |" in markdown(s, {})


def test_a_pool_tests_scene_by_scene_so_that_a_scene_run_again_counts_once():
    again = runs("intent", [1, 0, 0, 0], [59, 62, 58, 61]) + runs("tracking", [2, 1, 3, 2], [60, 63, 59, 64])
    again += runs("detection", [4, 5, 3, 4], [55, 57, 56, 58])
    # The same scenes (every run's session seed 0) in both: intent's scenes average to 0.5, 0, 0.5, 0 and
    # tracking's to 2, 1, 3, 2. Rank-sum by hand: U = 0, mean 8; ties (0, 0), (0.5, 0.5), (2, 2) give the
    # variance 16/12 * (9 - 18/56) = 11.571, z = 8 / 3.4017 = 2.352, p = 0.0187.
    scenes = pool([("a", SETTINGS, RESULTS), ("b", {**SETTINGS, "seed": 1}, again)])["by_scene"]
    assert scenes["scenes"] == {"detection": 4, "tracking": 4, "intent": 4}
    assert scenes["reduction_vs_tracking"] == pytest.approx(1 - 0.25 / 2)
    assert scenes["p_value_vs_tracking"] == pytest.approx(0.0187, abs=1e-4)
    # Scenes of their own (another session seed): every run is its own scene, and the test is the runs'.
    other = [RunResult(**{**r.to_json(), "seed": 1000}) for r in again]
    p = pool([("a", SETTINGS, RESULTS), ("b", {**SETTINGS, "seed": 1}, other)])
    assert p["by_scene"]["scenes"]["intent"] == 8
    for key in ("reduction_vs_tracking", "p_value_vs_tracking", "reduction_vs_detection", "p_value_vs_detection"):
        assert p["by_scene"][key] == pytest.approx(p[key]), key
    text = markdown(p, {})
    assert "Scene by scene" in text and f"| tracking | 88% | {p['p_value_vs_tracking']:.3f} | " in text
    lo, hi = p["by_scene"]["reduction_interval_vs_tracking"]
    assert lo <= p["by_scene"]["reduction_vs_tracking"] <= hi


def test_the_reduction_interval_is_the_bootstrap_spread_of_the_means():
    # 400 runs a side, intent 0.2 collisions a run, tracking 0.4: a reduction of 0.5, whose standard error by
    # the delta method is 0.5 * sqrt(0.16 / 400 / 0.04 + 0.24 / 400 / 0.16) = 0.0586: about 0.385 to 0.615.
    ours, theirs = [1] * 80 + [0] * 320, [1] * 160 + [0] * 240
    lo, hi = _reduction_interval(ours, theirs)
    assert lo == pytest.approx(0.385, abs=0.03) and hi == pytest.approx(0.615, abs=0.03)
    assert _reduction_interval(ours, theirs) == [lo, hi], "the same every time"
    few = _reduction_interval(ours[::10], theirs[::10])
    assert few[0] < lo and few[1] > hi, "fewer runs, a wider interval"
    assert _reduction_interval(ours, [0] * 400) is None and _reduction_interval([], theirs) is None
    # A side with so few collisions that many draws of it have none: no interval rather than a biased one.
    assert _reduction_interval(ours, [1] + [0] * 99) is None


def test_the_report_gives_each_reduction_its_interval():
    s = summarise(RESULTS, SETTINGS)
    for other in ("tracking", "detection"):
        lo, hi = s[f"reduction_interval_vs_{other}"]
        assert lo <= s[f"reduction_vs_{other}"] <= hi <= 1.0
    lo, hi = s["reduction_interval_vs_tracking"]
    assert f"| tracking | {100 * s['reduction_vs_tracking']:.0f}% | {s['p_value_vs_tracking']:.3f} | {100 * lo:.0f}% to {100 * hi:.0f}% |" in markdown(s, {})


def test_close_calls_are_reduced_and_tested_as_collisions_are_when_every_run_measured_them():
    import dataclasses

    def near(rs, calls):
        return [dataclasses.replace(r, close_calls=c, min_distance_m=0.01 if c else 0.2) for r, c in zip(rs, calls)]

    results = (near(runs("intent", [0, 0, 1, 0], [60] * 4), [1, 0, 2, 1]) + near(runs("tracking", [2, 1, 3, 2], [60] * 4), [4, 2, 4, 6])
               + runs("detection", [4, 5, 3, 4], [55] * 4))  # fmt: skip
    s = summarise(results, SETTINGS)
    assert s["strategies"]["intent"]["close_calls"] == [1, 0, 2, 1] and s["strategies"]["tracking"]["close_calls_mean"] == 4.0
    assert s["close_calls"]["reduction_vs_tracking"] == pytest.approx(1 - 1 / 4)
    # Ranks of 0, 1, 1, 2 (intent) among 2, 4, 4, 6 (tracking): 1, 2.5, 2.5, 4.5 (the 2s tie across): R = 10.5;
    # ties 1 x 2, 2 x 2, 4 x 2: sum 6 + 6 + 6.
    z = (10.5 - 18) / math.sqrt(16 / 12 * (9 - 18 / 56))
    assert s["close_calls"]["p_value_vs_tracking"] == pytest.approx(math.erfc(abs(z) / math.sqrt(2)), rel=1e-9)
    # Detection's runs did not measure the distance (results from before): no figure against it.
    assert s["close_calls"]["reduction_vs_detection"] is None and s["close_calls"]["p_value_vs_detection"] is None
    assert s["strategies"]["detection"]["distance_measured"] == 0
    text = markdown(s, {})
    assert "Close calls (an arm within 5 cm" in text and "intent 1.00" in text and "75% against tracking" in text
    assert "against detection" not in text.split("Close calls")[1].split("\n")[0]


def test_the_report_counts_the_runs_of_each_commit_and_intent_model_older_runs_unrecorded():
    import dataclasses

    new = [dataclasses.replace(r, commit="c" * 40, intent_model="0123456789ab") for r in RESULTS[:8]]
    s = summarise(new + RESULTS[8:], SETTINGS)
    assert s["provenance"] == {"commits": {"c" * 40: 8, "unrecorded": 4},
                               "intent_models": {"0123456789ab": 8, "unrecorded": 4}}  # fmt: skip
    text = markdown(s, {})
    assert f"Code (the commit each run ran at): `{'c' * 40}` (8 runs), not recorded (4 runs). Intent model" in text
    assert "model_digest`): `0123456789ab` (8 runs), not recorded (4 runs)." in text
    # A pool adds its experiments' up.
    p = pool([("a", SETTINGS, new), ("b", SETTINGS, RESULTS)])
    assert p["provenance"]["commits"] == {"unrecorded": 12, "c" * 40: 8}


def test_power_is_how_often_a_real_cut_would_show_at_p_below_0_05():
    from services.experiment.report import _power

    rare, common = [0] * 60 + [1] * 4, [0] * 20 + [1] * 24 + [2] * 20  # 0.06 and 1.0 collisions a run
    assert _power(rare, 0.38, 64) < 0.2  # a few collisions: a real 38% cut rarely shows
    assert _power(common, 0.38, 64) > 0.6 and _power(common, 0.8, 64) > 0.99
    assert _power(rare, 0.38, 64) < _power(rare, 0.38, 1024)  # more runs, more power
    assert _power(rare, 0.0, 256) < 0.1  # no cut: about the test's 5 % false alarms, one-sided
    assert _power([0] * 64, 0.38, 64) is None and _power(common, 0.38, 64, seed=0) == _power(common, 0.38, 64, seed=0)
    s = summarise(RESULTS, SETTINGS)
    assert s["power_vs_tracking"]["reduction"] == 0.38 and s["power_vs_tracking"]["runs"] == 4
    assert 0.0 <= s["power_vs_detection"]["power"] <= 1.0
    assert "Power: an experiment of 4 intent runs shows a 38% cut against tracking" in markdown(s, {})
