"""The picking experiment's report: per strategy the runs' KPIs, the reductions, the tests, the box plots.

Consumes the runs' ``RunResult``s and the settings; produces the summary dict (the JSON report), the
box plots of collisions and cycle time per strategy (as HIP's Fig. 5 and 6) and the markdown report.

- ``reduction_vs_X``: 1 - (collisions a run with intent) / (collisions a run with X), means over their
  runs (None when X had none);
- ``p_value_vs_X``: the two-sided Wilcoxon rank-sum test of intent's collisions per run against X's (as
  HIP §IV.D; normal approximation, tie-corrected), with ``cycle_time_p_value_vs_X`` the same for cycle
  times;
- ``safety_stops``: the same reduction and test for the safety stops (HIP counts its collisions as
  safety stops; with the safety service on, the cell stops before most contacts);
- unfinished runs (cut off at ``max_run_s``) are counted and kept, their cycle time the time they ran;
- ``collision_parts`` and ``collisions_after_correction`` per strategy: where its collisions come from
  (``kpi``: the worker's body part, and whether the arm had just made a corrective motion).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from services.experiment.kpi import RunResult

TARGETS = {"reduction_vs_tracking_min": 0.38, "reduction_vs_detection_min": 0.70, "p_value_max": 0.05}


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


def _reduction(ours: list[int], theirs: list[int]) -> float | None:
    """1 - our mean per run / their mean per run (means: a partial experiment has unequal runs)."""
    if not ours or not theirs or sum(theirs) == 0:
        return None
    return 1.0 - (sum(ours) / len(ours)) / (sum(theirs) / len(theirs))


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
        }
    out = {"strategies": strategies, "perception": settings["perception"], "safety": settings.get("safety", "monitor"),
           "settings": settings}
    intent = by.get("intent", [])
    for other in ("tracking", "detection"):
        theirs = by.get(other, [])
        ok = bool(intent) and bool(theirs)
        out[f"reduction_vs_{other}"] = _reduction([r.collisions for r in intent], [r.collisions for r in theirs]) if ok else None
        out[f"p_value_vs_{other}"] = _ranksum([r.collisions for r in intent], [r.collisions for r in theirs]) if ok else None
        out[f"cycle_time_p_value_vs_{other}"] = (
            _ranksum([r.cycle_time_s for r in intent], [r.cycle_time_s for r in theirs]) if ok else None)
        out.setdefault("safety_stops", {})[f"reduction_vs_{other}"] = (
            _reduction([r.safety_stops for r in intent], [r.safety_stops for r in theirs]) if ok else None)
        out["safety_stops"][f"p_value_vs_{other}"] = (
            _ranksum([r.safety_stops for r in intent], [r.safety_stops for r in theirs]) if ok else None)
    if intent and by.get("detection"):
        out["intent_cycle_time_not_longer_than_detection"] = (
            strategies["intent"]["cycle_time_median_s"] <= strategies["detection"]["cycle_time_median_s"])
    out["targets"] = TARGETS
    if wall_s is not None:
        out["wall_s"] = wall_s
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


def _pct(v) -> str:
    return "n/a" if v is None else f"{100 * v:.0f}%"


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


def markdown(summary: dict, plots: dict[str, str]) -> str:
    s = summary["settings"]
    lines = [
        "# Collaborative picking experiment", "",
        f"{len(s['participants'])} simulated participants (twin participants {s['participants'][0]}-{s['participants'][-1]}, "
        f"never seen by the intent model) x {s['runs']} runs x {len(s['strategies'])} strategies, 10 apples a run, in "
        f"lockstep through the services of `{s['deploy']}`; perception: **{summary['perception']}**; safety: "
        f"**{summary['safety']}** ({SAFETY_TEXT[summary['safety']]}); runs cut off at "
        f"{s['max_run_s']:.0f} s of simulated time.", "",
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
    lines += ["", "| intent against | collision reduction | p (collisions) | safety-stop reduction | p (safety stops) | "
              "p (cycle time) |", "| --- | ---: | ---: | ---: | ---: | ---: |"]  # fmt: skip
    for other in ("tracking", "detection"):
        red, stops = summary.get(f"reduction_vs_{other}"), summary.get("safety_stops", {})
        sred = stops.get(f"reduction_vs_{other}")
        lines.append(f"| {other} | {_pct(red)} | {_fmt(summary.get(f'p_value_vs_{other}'))} | {_pct(sred)} | "
                     f"{_fmt(stops.get(f'p_value_vs_{other}'))} | {_fmt(summary.get(f'cycle_time_p_value_vs_{other}'))} |")  # fmt: skip
    t = summary["targets"]
    lines += [
        "", f"Targets (HIP §IV.D): intent cuts collisions by {100 * t['reduction_vs_tracking_min']:.0f}% or more against "
        f"tracking and {100 * t['reduction_vs_detection_min']:.0f}% against detection, p < {t['p_value_max']}, with a median "
        "cycle time no longer than detection's. p: two-sided Wilcoxon rank-sum over runs (normal approximation, "
        "variance corrected for ties).", "",
        "A collision is a contact episode between the worker and the robot (contacts less than 1 s apart are one); "
        "each holds the arm in a protective stop before it continues. A safety stop is an arm's flag turning to STOP "
        "(stops of an arm less than 1 s apart are one).", "",
    ]  # fmt: skip
    lines += _origins(summary)
    for key, path in plots.items():
        lines.append(f"![{key}]({Path(path).name})")
    if summary.get("sessions_done", 0) < summary.get("sessions_planned", 0):
        lines += ["", f"**Partial**: {summary['sessions_done']} of {summary['sessions_planned']} sessions (a participant "
                  "with a strategy) are done; `hrcell experiment picking` with the same settings and folder resumes."]
    if summary.get("wall_s") is not None:
        lines += ["", f"Wall time: {summary['wall_s'] / 60:.1f} min."]
    return "\n".join(lines) + "\n"
