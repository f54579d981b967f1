"""The picking experiment's report: per strategy the runs' KPIs, the reductions, the tests, the box plots.

Consumes the runs' ``RunResult``s and the settings; produces the summary dict (the JSON report), the
box plots of collisions and cycle time per strategy (as HIP's Fig. 5 and 6) and the markdown report.

- ``reduction_vs_X``: 1 - (collisions a run with intent) / (collisions a run with X), means over their
  runs (None when X had none);
- ``reduction_interval_vs_X``: its 95 % percentile bootstrap interval (``_reduction_interval``), the
  spread a reader should weigh the reduction by;
- ``p_value_vs_X``: the two-sided Wilcoxon rank-sum test of intent's collisions per run against X's (as
  HIP §IV.D; normal approximation, tie-corrected), with ``cycle_time_p_value_vs_X`` the same for cycle
  times;
- ``safety_stops``: the same reduction and test for the safety stops (HIP counts its collisions as
  safety stops; with the safety service on, the cell stops before most contacts);
- unfinished runs (cut off at ``max_run_s``) are counted and kept, their cycle time the time they ran;
- ``collision_parts`` and ``collisions_after_correction`` per strategy: where its collisions come from
  (``kpi``: the worker's body part, and whether the arm had just made a corrective motion);
- ``power_vs_X``: how often an experiment of this many runs would show the target's cut against X with
  p < 0.05 if the cut were real (``_power``: X's runs drawn again, each collision avoided at that rate),
  so that a p-value above 0.05 can be read as "no cut" or as "too few collisions to tell";
- ``cycle_time_vs_alone``, when the experiment ran the worker alone (``kpi.ALONE``): per strategy, the
  median cycle time its robot saves against the worker's alone, s, and the rank-sum p-value of the two;
- ``provenance``: how many runs ran at each commit of the code and with each intent model
  (``RunResult.commit``, ``intent_model``; runs from before they were recorded count as ``unrecorded``).

``pool`` reports several experiments of one cell as one (``hrcell experiment pool``): the same summary over
all their runs, with each experiment's own reductions and p-values beside it in ``pooled_from``, and the same
reductions and tests scene by scene in ``by_scene`` (``scene_means``): experiments with one seed run the same
scenes again, and a scene run three times is one scene's evidence, not three.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from services.experiment.kpi import ALONE, CLOSE_CALL_M, RunResult

TARGETS = {"reduction_vs_tracking_min": 0.38, "reduction_vs_detection_min": 0.70, "p_value_max": 0.05}
UNRECORDED = "unrecorded"
"""``provenance``'s name for runs that did not record their commit or intent model (older runs)."""


def _ranksum(a: list[float], b: list[float]) -> float | None:
    """The two-sided Wilcoxon rank-sum (Mann-Whitney) p-value of ``a`` against ``b``: the normal
    approximation with the variance corrected for ties, which collision counts are full of (most runs
    have none or one); without the correction (scipy's ``ranksums``) the test is needlessly weak."""
    if not a or not b:
        return None
    from scipy.stats import mannwhitneyu

    if len(set(a) | set(b)) == 1:
        return 1.0  # every value the same: no evidence of a difference
    return float(mannwhitneyu(a, b, alternative="two-sided", method="asymptotic", use_continuity=False).pvalue)


def _reduction(ours: list[float], theirs: list[float]) -> float | None:
    """1 - our mean per run / their mean per run (means: a partial experiment has unequal runs)."""
    if not ours or not theirs or sum(theirs) == 0:
        return None
    return 1.0 - (sum(ours) / len(ours)) / (sum(theirs) / len(theirs))


INTERVAL_LEVEL = 0.95
INTERVAL_RESAMPLES = 4000


def _reduction_interval(ours: list[float], theirs: list[float], *, level: float = INTERVAL_LEVEL,
                        resamples: int = INTERVAL_RESAMPLES, seed: int = 0) -> list[float] | None:
    """The ``level`` percentile bootstrap interval of ``_reduction``: each strategy's runs drawn again with
    replacement, ``resamples`` times (a fixed seed, so a report written again says the same). None when
    either side has no runs, or when more than 1 % of the draws of ``theirs`` have no collision at all (the
    reduction is undefined there, and leaving them out would bias the interval)."""
    if not ours or not theirs:
        return None
    rng = np.random.default_rng(seed)
    a = np.asarray(ours, float)[rng.integers(len(ours), size=(resamples, len(ours)))].mean(axis=1)
    b = np.asarray(theirs, float)[rng.integers(len(theirs), size=(resamples, len(theirs)))].mean(axis=1)
    defined = b > 0
    if defined.mean() < 0.99:
        return None
    lo, hi = np.quantile(1.0 - a[defined] / b[defined], [(1 - level) / 2, (1 + level) / 2])
    return [float(lo), float(hi)]


POWER_DRAWS = 1000


def _power(theirs: list[float], cut: float, runs: int, *, p_max: float = TARGETS["p_value_max"],
           draws: int = POWER_DRAWS, seed: int = 0) -> float | None:
    """How often an experiment of ``runs`` runs a strategy would show a true ``cut`` in collisions against
    ``theirs`` with p < ``p_max`` (``_ranksum``), when their runs are as these were: both sides drawn
    with replacement from ``theirs`` (so that runs keep their spread: collisions come in strings), ours
    with each collision avoided at random with probability ``cut``. None when ``theirs`` had no collision."""
    if not theirs or sum(theirs) == 0 or runs < 1:
        return None
    from scipy.stats import mannwhitneyu

    rng = np.random.default_rng(seed)
    base = np.asarray(theirs, int)
    a = rng.binomial(base[rng.integers(len(base), size=(draws, runs))], 1.0 - cut)
    b = base[rng.integers(len(base), size=(draws, runs))]
    with np.errstate(invalid="ignore", divide="ignore"):
        p = mannwhitneyu(a, b, axis=1, alternative="two-sided", method="asymptotic", use_continuity=False).pvalue
    shown = (np.nan_to_num(p, nan=1.0) < p_max) & (a.mean(axis=1) < b.mean(axis=1))
    return float(shown.mean())


def with_defaults(settings: dict) -> dict:
    """Stored settings with what experiments from before a choice did not record: they ran the monitor."""
    return {"safety": "monitor", **settings}


def summarise(results: list[RunResult], settings: dict, *, wall_s: float | None = None) -> dict:
    by: dict[str, list[RunResult]] = {s: [] for s in settings["strategies"]}
    for r in sorted(results, key=lambda r: (r.participant, r.run)):
        by.setdefault(r.strategy, []).append(r)
    strategies = {}
    for name, runs in by.items():
        cycle = [r.cycle_time_s for r in runs]
        strategies[name] = {
            "runs": len(runs),
            "finished": sum(r.finished for r in runs),
            "participants": sorted({r.participant for r in runs}),
            "collisions": [r.collisions for r in runs],
            "cycle_time_s": [round(c, 3) for c in cycle],
            "safety_stops": [r.safety_stops for r in runs],
            "robot_apples": [r.robot_apples for r in runs],
            "collisions_total": int(sum(r.collisions for r in runs)),
            "collisions_mean": float(np.mean([r.collisions for r in runs])) if runs else None,
            "cycle_time_median_s": float(np.median(cycle)) if runs else None,
            "collision_parts": dict(sorted(sum((Counter(r.collision_parts) for r in runs), Counter()).items())),
            "collisions_after_correction": int(sum(r.collisions_after_correction for r in runs)),
            "close_calls": [r.close_calls for r in runs],
            "close_calls_mean": float(np.mean([r.close_calls for r in runs])) if runs else None,
            "distance_measured": sum(r.min_distance_m is not None for r in runs),
        }
    out = {"strategies": strategies, "perception": settings["perception"], "safety": with_defaults(settings)["safety"],
           "settings": settings}
    intent = by.get("intent", [])
    for other in ("tracking", "detection"):
        theirs = by.get(other, [])
        ok = bool(intent) and bool(theirs)
        out[f"reduction_vs_{other}"] = _reduction([r.collisions for r in intent], [r.collisions for r in theirs]) if ok else None
        out[f"p_value_vs_{other}"] = _ranksum([r.collisions for r in intent], [r.collisions for r in theirs]) if ok else None
        out[f"reduction_interval_vs_{other}"] = (
            _reduction_interval([r.collisions for r in intent], [r.collisions for r in theirs]) if ok else None)
        out[f"cycle_time_p_value_vs_{other}"] = (
            _ranksum([r.cycle_time_s for r in intent], [r.cycle_time_s for r in theirs]) if ok else None)
        out.setdefault("safety_stops", {})[f"reduction_vs_{other}"] = (
            _reduction([r.safety_stops for r in intent], [r.safety_stops for r in theirs]) if ok else None)
        out["safety_stops"][f"p_value_vs_{other}"] = (
            _ranksum([r.safety_stops for r in intent], [r.safety_stops for r in theirs]) if ok else None)
        near_ok = ok and all(r.min_distance_m is not None for r in intent + theirs)  # (older runs did not record them)
        out.setdefault("close_calls", {})[f"reduction_vs_{other}"] = (
            _reduction([r.close_calls for r in intent], [r.close_calls for r in theirs]) if near_ok else None)
        out["close_calls"][f"p_value_vs_{other}"] = (
            _ranksum([r.close_calls for r in intent], [r.close_calls for r in theirs]) if near_ok else None)
        target = TARGETS[f"reduction_vs_{other}_min"]
        power = _power([r.collisions for r in theirs], target, len(intent)) if ok else None
        out[f"power_vs_{other}"] = {"reduction": target, "runs": len(intent), "power": power}
    alone = [r.cycle_time_s for r in by.get(ALONE, [])]
    if alone:
        out["cycle_time_vs_alone"] = {
            name: {"median_saved_s": strategies[ALONE]["cycle_time_median_s"] - strategies[name]["cycle_time_median_s"],
                   "p_value": _ranksum([r.cycle_time_s for r in runs], alone)}
            for name, runs in by.items() if name != ALONE and runs}  # fmt: skip
    if intent and by.get("detection"):
        out["intent_cycle_time_not_longer_than_detection"] = (
            strategies["intent"]["cycle_time_median_s"] <= strategies["detection"]["cycle_time_median_s"])
    out["targets"] = TARGETS
    out["provenance"] = {
        "commits": dict(Counter(r.commit or UNRECORDED for r in results).most_common()),
        "intent_models": dict(Counter(r.intent_model or UNRECORDED for r in results).most_common()),
    }
    if wall_s is not None:
        out["wall_s"] = wall_s
    return out


def _provenance_line(summary: dict) -> list[str]:
    """What the runs ran with: the code's commits and the intent models, with how many runs each."""
    prov = summary.get("provenance")
    if not prov or not prov.get("commits"):
        return []

    def each(counts: dict[str, int]) -> str:
        return ", ".join(f"`{k}` ({n} runs)" if k != UNRECORDED else f"not recorded ({n} runs)"
                         for k, n in counts.items())  # fmt: skip

    return ["", f"Code (the commit each run ran at): {each(prov['commits'])}. Intent model (the sha256 of its networks "
            f"and normaliser, `services.experiment.runner.model_digest`): {each(prov['intent_models'])}."]


POOL_KEYS = ("deploy", "strategies", "perception", "safety", "max_run_s", "lockstep_period_s")
"""What experiments must share to be pooled: the cell, the strategies, the perception, the safety and the
cut-off. Participants, runs a participant and seed may differ."""


def _same_run(a: RunResult, b: RunResult) -> bool:
    return (a.collisions, a.contacts, a.safety_stops, a.robot_apples) == (b.collisions, b.contacts, b.safety_stops,
            b.robot_apples) and abs(a.cycle_time_s - b.cycle_time_s) < 1e-6  # fmt: skip


def pool(sources: list[tuple[str, dict, list[RunResult]]], *, wall_s: float | None = None) -> dict:
    """The summary of several experiments' runs together; ``sources`` are (name, settings, runs) each.

    Raises ``ValueError`` naming the experiment and the settings when they differ in ``POOL_KEYS``
    (``_pooled_strategies``: experiments of the worker alone may join those of the strategies). The
    summary's ``settings`` has the shared ones and the participants of all; ``pooled_from`` lists each
    experiment with its own summary's figures; ``repeated_runs`` counts the runs that repeat a run of an
    earlier experiment exactly (same participant, strategy and run number, the same KPIs to the microsecond):
    lockstep runs with one seed differ only by the planners' wall-time budgets, so some come out alike, and
    a reader weighing the pooled p-values should know how many."""
    if len(sources) < 2:
        raise ValueError("pooling needs two experiments or more")
    name0, first, _ = sources[0]
    first = with_defaults(first)
    for name, settings, _ in sources[1:]:
        diff = [k for k in POOL_KEYS if k != "strategies" and with_defaults(settings).get(k) != first.get(k)]
        if diff:
            raise ValueError(f"{name} and {name0} differ in {', '.join(diff)}: only experiments of one cell, "
                             "strategies, perception, safety and cut-off are pooled")  # fmt: skip
    shared = {k: first.get(k) for k in POOL_KEYS}
    shared["strategies"] = _pooled_strategies(sources)
    everyone = sorted({p for _, s, _ in sources for p in s["participants"]})
    runs = [r for _, _, rs in sources for r in rs]
    out = summarise(runs, {**shared, "participants": everyone}, wall_s=wall_s)
    out["pooled_from"] = []
    seen: dict[tuple, list[RunResult]] = {}
    repeated = 0
    for name, settings, rs in sources:
        own = summarise(rs, settings)
        out["pooled_from"].append({
            "experiment": name, "participants": list(settings["participants"]), "runs": settings["runs"],
            "seed": settings["seed"], "runs_done": len(rs),
            "collisions_mean": {n: st["collisions_mean"] for n, st in own["strategies"].items()},
            **{k: own[k] for k in ("reduction_vs_tracking", "p_value_vs_tracking", "reduction_vs_detection",
                                   "p_value_vs_detection")},
        })  # fmt: skip
        for r in rs:
            earlier = seen.setdefault((r.strategy, r.participant, r.run), [])
            repeated += any(_same_run(r, e) for e in earlier)
        for r in rs:
            seen[(r.strategy, r.participant, r.run)].append(r)
    out["repeated_runs"] = repeated
    out["by_scene"] = _by_scene(runs, shared["strategies"])
    return out


def _scene_sets(sources: list[tuple[str, dict, list[RunResult]]]) -> set[tuple]:
    """The scenes the experiments ran: (seed, participants, runs a participant) of each."""
    return {(st["seed"], tuple(st["participants"]), st["runs"]) for _, st, _ in sources}


def _pooled_strategies(sources: list[tuple[str, dict, list[RunResult]]]) -> list[str]:
    """The strategies of pooled experiments: the same in each, except experiments of the worker alone only
    (``ALONE``), which join as the reference of the others when they ran the same scenes (seeds,
    participants and runs); ``ValueError`` otherwise."""
    alone = [src for src in sources if list(src[1]["strategies"]) == [ALONE]]
    robots = [src for src in sources if list(src[1]["strategies"]) != [ALONE]]
    names = {tuple(st["strategies"]) for _, st, _ in robots} or {(ALONE,)}
    if len(names) > 1:
        name0, first = robots[0][0], tuple(robots[0][1]["strategies"])
        other = next(n for n, st, _ in robots if tuple(st["strategies"]) != first)
        raise ValueError(f"{other} and {name0} differ in strategies: only experiments of one cell, strategies, "
                         f"perception, safety and cut-off are pooled (and those of the worker alone, {ALONE}, "
                         "with others)")  # fmt: skip
    (strategies,) = names
    if alone and robots:
        if ALONE in strategies:
            raise ValueError(f"{robots[0][0]} ran the worker alone already: experiments of the worker alone join "
                             "others that did not")  # fmt: skip
        if _scene_sets(alone) != _scene_sets(robots):
            raise ValueError(f"the experiments of the worker alone ({', '.join(n for n, _, _ in alone)}) ran other "
                             "scenes than the strategies' (seeds, participants, runs): the reference must run the same")
        return [*strategies, ALONE]
    return list(strategies)


def scene_means(runs: list[RunResult], strategies) -> dict[str, list[float]]:
    """Per strategy, the mean collisions of each scene's runs, in scene order. A scene is a session seed, a
    participant and a run number (``RunResult.seed``, ``participant``, ``run``): the same for every
    strategy, and the same again in every experiment with that seed."""
    by: dict[str, dict[tuple[int, int, int], list[int]]] = {s: {} for s in strategies}
    for r in runs:
        by.setdefault(r.strategy, {}).setdefault((r.seed, r.participant, r.run), []).append(r.collisions)
    return {s: [float(np.mean(c)) for _, c in sorted(scenes.items())] for s, scenes in by.items()}


def _by_scene(runs: list[RunResult], strategies) -> dict:
    """The reductions and rank-sum tests of intent's collisions with a scene as the unit (``scene_means``)."""
    means = scene_means(runs, strategies)
    out: dict = {"scenes": {s: len(m) for s, m in means.items()}}
    intent = means.get("intent", [])
    for other in ("tracking", "detection"):
        theirs = means.get(other, [])
        out[f"reduction_vs_{other}"] = _reduction(intent, theirs)
        out[f"p_value_vs_{other}"] = _ranksum(intent, theirs)
        out[f"reduction_interval_vs_{other}"] = _reduction_interval(intent, theirs)
    return out


def box_plots(summary: dict, out_dir: Path) -> dict[str, str]:
    """Box plots of collisions and cycle time per strategy; their paths (none when no run is done)."""
    names = [n for n in summary["strategies"] if summary["strategies"][n]["runs"]]
    if not names:
        return {}
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = {}
    for key, label, file in (("collisions", "collisions per run", "collisions.png"),
                             ("cycle_time_s", "cycle time per run (s)", "cycle_time.png")):  # fmt: skip
        fig, ax = plt.subplots(figsize=(5, 4))
        ax.boxplot([summary["strategies"][n][key] for n in names], tick_labels=names)
        ax.set_ylabel(label)
        ax.set_title(f"{label}, {summary['perception']} perception, safety {summary['safety']}")
        ax.grid(axis="y", alpha=0.3)
        fig.tight_layout()
        path = out_dir / file
        fig.savefig(path, dpi=100)
        plt.close(fig)
        paths[key] = str(path)
    return paths


def _fmt(v, spec: str = ".3f") -> str:
    return "n/a" if v is None else format(v, spec)


def _p(v) -> str:
    """A p-value: three decimals, or two significant digits below 0.001 (where 0.000 would hide its size)."""
    return "n/a" if v is None else format(v, ".3f" if v >= 0.001 else ".1e")


def _pct(v) -> str:
    return "n/a" if v is None else f"{100 * v:.0f}%"


def _interval(v) -> str:
    return "n/a" if v is None else f"{100 * v[0]:.0f}% to {100 * v[1]:.0f}%"


def _level() -> str:
    return f"{100 * INTERVAL_LEVEL:.0f} %"


SAFETY_TEXT = {
    "monitor": "the separation monitor and virtual force slow and stop the arms near the worker",
    "contact": "no separation monitor or virtual force: an arm stops only at a contact, as HIP's YuMi did",
}


PARTS = ("hand", "forearm", "upper_arm", "head", "torso")


def _origins(summary: dict) -> list[str]:
    """The table of where the collisions come from (none for results recorded before it was kept)."""
    rows = {n: st for n, st in summary["strategies"].items() if st["runs"] and st.get("collision_parts")}
    if not rows:
        return []
    parts = list(PARTS) + sorted({p for st in rows.values() for p in st["collision_parts"]} - set(PARTS))
    lines = ["Where the collisions come from: the worker's body part of each collision's first contact, and how many "
             "came within 4 s of a corrective flag (SWITCH, AVOID, HOME) of the arm touched.", "",
             "| strategy | collisions | after a correction | " + " | ".join(p.replace("_", " ") for p in parts) + " |",
             "| --- | ---: | ---: | " + " | ".join("---:" for _ in parts) + " |"]  # fmt: skip
    for name, st in rows.items():
        cells = " | ".join(str(st["collision_parts"].get(p, 0)) for p in parts)
        lines.append(f"| {name} | {st['collisions_total']} | {st['collisions_after_correction']} | {cells} |")
    return lines + [""]


def _strategies(names) -> str:
    """What the report's first line says ran: "3 strategies", "the worker alone", "2 strategies and the worker
    alone"."""
    robots = [n for n in names if n != ALONE]
    count = f"{len(robots)} {'strategy' if len(robots) == 1 else 'strategies'}" if robots else ""
    return " and ".join(x for x in (count, "the worker alone" if ALONE in names else "") if x)


def _pooled_intro(summary: dict) -> list[str]:
    s, sources = summary["settings"], summary["pooled_from"]
    lines = [
        "# Collaborative picking experiments, pooled", "",
        f"{len(sources)} experiments of one cell reported as one: {_strategies(s['strategies'])}, 10 apples a run, "
        f"in lockstep through the services of `{s['deploy']}`; perception: **{summary['perception']}**; safety: "
        f"**{summary['safety']}** ({SAFETY_TEXT[summary['safety']]}); runs cut off at {s['max_run_s']:.0f} s of "
        f"simulated time. Each experiment alone:", "",
        "| experiment | participants x runs | runs done | " + " | ".join(f"{n} collisions / run" for n in s["strategies"])
        + " | intent vs tracking | p | intent vs detection | p |",
        "| --- | --- | ---: | " + " | ".join("---:" for _ in s["strategies"]) + " | ---: | ---: | ---: | ---: |",
    ]  # fmt: skip
    for src in sources:
        ps = src["participants"]
        means = " | ".join(_fmt(src["collisions_mean"].get(n), ".2f") for n in s["strategies"])
        lines.append(f"| `{src['experiment']}` | {ps[0]}-{ps[-1]} x {src['runs']} (seed {src['seed']}) | {src['runs_done']} | "
                     f"{means} | {_pct(src['reduction_vs_tracking'])} | {_p(src['p_value_vs_tracking'])} | "
                     f"{_pct(src['reduction_vs_detection'])} | {_p(src['p_value_vs_detection'])} |")  # fmt: skip
    lines += ["", f"All of them together ({summary['repeated_runs']} runs repeat an earlier experiment's run of the same "
              "participant, strategy and number exactly; the others differ, as lockstep runs do through the planners' "
              "wall-time budgets):", ""]  # fmt: skip
    return lines


def _scene_lines(by_scene: dict) -> list[str]:
    n = by_scene["scenes"]
    sizes = ", ".join(f"{s} {k}" for s, k in n.items())
    lines = [f"Scene by scene (the runs of one scene, a session seed, participant and run number, averaged first, so that "
             f"experiments with one seed, which run the same scenes again, count each scene once; scenes: {sizes}):", "",
             f"| intent against | collision reduction | p (collisions) | {_level()} interval |", "| --- | ---: | ---: | ---: |"]  # fmt: skip
    for other in ("tracking", "detection"):
        lines.append(f"| {other} | {_pct(by_scene.get(f'reduction_vs_{other}'))} | {_p(by_scene.get(f'p_value_vs_{other}'))} | "
                     f"{_interval(by_scene.get(f'reduction_interval_vs_{other}'))} |")
    return lines


def markdown(summary: dict, plots: dict[str, str]) -> str:
    s = summary["settings"]
    lines = _pooled_intro(summary) if "pooled_from" in summary else [
        "# Collaborative picking experiment", "",
        f"{len(s['participants'])} simulated participants (twin participants {s['participants'][0]}-{s['participants'][-1]}, "
        f"never seen by the intent model) x {s['runs']} runs x {_strategies(s['strategies'])}, 10 apples a run, in "
        f"lockstep through the services of `{s['deploy']}`; perception: **{summary['perception']}**; safety: "
        f"**{summary['safety']}** ({SAFETY_TEXT[summary['safety']]}); runs cut off at "
        f"{s['max_run_s']:.0f} s of simulated time.", "",
    ]  # fmt: skip
    lines += [
        "| strategy | runs | finished | collisions (total) | collisions / run (mean) | safety stops / run | "
        "robot apples / run | cycle time median (s) |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]  # fmt: skip
    for name, st in summary["strategies"].items():
        if not st["runs"]:
            continue
        lines.append(
            f"| {name} | {st['runs']} | {st['finished']} | {st['collisions_total']} | {_fmt(st['collisions_mean'], '.2f')} | "
            f"{np.mean(st['safety_stops']):.1f} | {np.mean(st['robot_apples']):.1f} | {_fmt(st['cycle_time_median_s'], '.1f')} |"
        )
    compared = [o for o in ("tracking", "detection") if "intent" in s["strategies"] and o in s["strategies"]]
    if compared:  # (not for the worker alone, say)
        lines += ["", f"| intent against | collision reduction | p (collisions) | {_level()} interval | safety-stop "
                  "reduction | p (safety stops) | p (cycle time) |", "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]  # fmt: skip
    for other in compared:
        red, stops = summary.get(f"reduction_vs_{other}"), summary.get("safety_stops", {})
        sred = stops.get(f"reduction_vs_{other}")
        lines.append(f"| {other} | {_pct(red)} | {_p(summary.get(f'p_value_vs_{other}'))} | "
                     f"{_interval(summary.get(f'reduction_interval_vs_{other}'))} | {_pct(sred)} | "
                     f"{_p(stops.get(f'p_value_vs_{other}'))} | {_p(summary.get(f'cycle_time_p_value_vs_{other}'))} |")  # fmt: skip
    near = summary.get("close_calls", {})
    if any(near.get(f"reduction_vs_{o}") is not None for o in ("tracking", "detection")):
        per = ", ".join(f"{n} {_fmt(st.get('close_calls_mean'), '.2f')}" for n, st in summary["strategies"].items() if st["runs"])
        vs = "; ".join(f"{_pct(near.get(f'reduction_vs_{o}'))} against {o} (p {_p(near.get(f'p_value_vs_{o}'))})"
                       for o in ("tracking", "detection") if near.get(f"reduction_vs_{o}") is not None)  # fmt: skip
        lines += ["", f"Close calls (an arm within {100 * CLOSE_CALL_M:.0f} cm of the worker by the safety service's "
                  f"distance; episodes as collisions) a run: {per}; intent's reduction {vs}."]  # fmt: skip
    power = [(o, summary.get(f"power_vs_{o}") or {}) for o in ("tracking", "detection")]
    if any(pw.get("power") is not None for _, pw in power):
        each = "; ".join(f"a {100 * pw['reduction']:.0f}% cut against {o}, {100 * pw['power']:.0f}% of the time"
                         for o, pw in power if pw.get("power") is not None)  # fmt: skip
        lines += ["", f"Power: an experiment of {power[0][1]['runs']} intent runs shows {each}, with p < "
                  f"{summary['targets']['p_value_max']}, where the cut is real: its runs drawn from the other "
                  f"strategy's runs with each collision avoided at that rate ({POWER_DRAWS} draws)."]  # fmt: skip
    if summary.get("cycle_time_vs_alone"):
        each = "; ".join(f"{n} {v['median_saved_s']:+.1f} s (p {_p(v['p_value'])})"
                         for n, v in summary["cycle_time_vs_alone"].items())  # fmt: skip
        lines += ["", f"Cycle time saved against the worker alone (the arms at home), at the median: {each}."]
    if "by_scene" in summary:
        lines += ["", *_scene_lines(summary["by_scene"])]
    t = summary["targets"]
    lines += [
        "", f"Targets (HIP §IV.D): intent cuts collisions by {100 * t['reduction_vs_tracking_min']:.0f}% or more against "
        f"tracking and {100 * t['reduction_vs_detection_min']:.0f}% against detection, p < {t['p_value_max']}, with a median "
        "cycle time no longer than detection's. p: two-sided Wilcoxon rank-sum over runs (normal approximation, "
        f"variance corrected for ties). Interval: the reduction's {_level()} percentile bootstrap interval (each "
        f"strategy's runs drawn again with replacement, {INTERVAL_RESAMPLES} times).", "",
        "A collision is a contact episode between the worker and the robot (contacts less than 1 s apart are one); "
        "each holds the arm in a protective stop before it continues. A safety stop is an arm's flag turning to STOP "
        "(stops of an arm less than 1 s apart are one).", "",
    ]  # fmt: skip
    lines += _origins(summary)
    for key, path in plots.items():
        lines.append(f"![{key}]({Path(path).name})")
    lines += _provenance_line(summary)
    if summary.get("sessions_done", 0) < summary.get("sessions_planned", 0):
        lines += ["", f"**Partial**: {summary['sessions_done']} of {summary['sessions_planned']} sessions (a participant "
                  "with a strategy) are done; `hrcell experiment picking` with the same settings and folder resumes."]
    if summary.get("wall_s") is not None:
        together = " (the experiments' together)" if "pooled_from" in summary else ""
        jobs = summary.get("jobs") or []
        at_once = f", {', then '.join(map(str, jobs))} session{'s' if jobs[-1] > 1 else ''} at once (`--jobs`)" if jobs else ""
        lines += ["", f"Wall time: {summary['wall_s'] / 60:.1f} min{together}{at_once}."]
    return "\n".join(lines) + "\n"
