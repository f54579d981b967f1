"""Planner speed and success: the paper's IK against a plain pseudo-inverse baseline per arm, and table-top
pick planning with obstacles.

Run ``python -m bench.planner [--quick] [--robot baxter] [--json PATH]`` (or ``hrcell bench planner``).
All figures come from the same run on this machine:

- ``ik.<arm>``: 1,000 reachable poses (the forward kinematics of random configurations within the joint
  limits, position and orientation), each solved from a random configuration within the limits by the
  planner's IK (damped least squares, joint limits, restarts; HRC-IMC eq. 1-5; its iterations compiled,
  ``services.planner.ik_compiled``), by the same IK run in Python (``python``: the same restarts, hence
  the same steps) and, from the same seed, by the baseline (undamped pseudo-inverse steps, no restarts,
  in Python): ``success_rate`` (within 1 mm and 0.01 rad) and ``median_ms`` of each, with ``p90_ms``
  and the median iterations, and the ratios of the medians (``speedup_vs_python``,
  ``speedup_vs_baseline``);
- ``planning``: pick queries (``PlanKind.PICK``: collision-free to 10 cm above an apple, straight down,
  straight up) for apples at random in each arm's two areas, from the arm's home, with one or two boxes
  (4-10 cm wide, 10-24 cm tall, at least 15 cm from the apple, clear of the arm at home) standing on the
  bench in that arm's areas and three other apples as obstacles: ``success_rate``,
  ``median_ms`` and ``p90_ms`` of the whole query, ``path_length_rad`` (median joint-space length of all
  three segments), the median executed ``duration_s``, and ``searched_fraction``, the share of the
  plans whose move needed an OMPL search (the straight joint motion was blocked), with their median
  ``median_ms_searched``;
- ``path_check``: the task's watch of a running motion (the ``check`` query, ``Planner.check``): the
  first second of each planned pick's move against a worker standing at the bench's near edge whose
  hands reach for a point 0-25 cm from the apple at 0.5 m/s (its limbs now and 0.4 s ahead, as the
  task sends them: ``services.task.worker.body_obstacles``), 3 cm clearance: ``median_ms`` and
  ``p99_ms`` of a check (what a decision of a moving arm pays), the share found ``blocked``, the
  median obstacles and collision checks of a query; each query also without the bounding capsules
  (``exact``: the exact test at every configuration), its ``median_ms`` and ``p99_ms``, the ratio of
  the medians (``speedup_vs_exact``) and whether the two gave the same answers (``same_answers``).
"""

from __future__ import annotations

import argparse
import importlib.metadata
import time

import numpy as np

import proto
from bench.report import machine_info, print_table, write_json
from proto import Header, PlanKind, PlanRequest
from services.planner import ik
from services.planner.collision import CollisionScene, Obstacle
from services.planner.config import Config
from services.planner.core import Planner
from services.safety.config import HumanConfig
from services.safety.human import HumanTracker
from services.task.worker import body_obstacles

TARGETS = {"ik_success_rate_min": 0.99, "ik_median_ms_max": 0.5, "planning_median_ms_max": 100.0}
APPLE_RADIUS_M = 0.035


def _versions() -> dict[str, str | None]:
    out = {}
    for dist in ("pin", "coal", "ompl"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = None
    return out


def bench_ik(planner: Planner, arm: str, n: int, seed: int) -> dict:
    """The planner's IK and the baseline on ``n`` random reachable poses, from the same random seeds."""
    kin = planner.kin.arm(arm)
    rng = np.random.default_rng(seed)
    options = ik.IkOptions(restarts=planner.config.ik_restarts)
    ours, python, base = [], [], []
    for k in range(n):
        target = ik.IkTarget(kin.fk(kin.random_configuration(rng)))
        start = kin.random_configuration(rng)
        # The same restarts for the compiled and the Python run: the same steps, so the ratio of their
        # times is the interpreter's cost alone.
        ours.append(ik.solve(kin, target, start, rng=np.random.default_rng([seed, k]), options=options))
        python.append(ik.solve(kin, target, start, rng=np.random.default_rng([seed, k]), options=options,
                               compiled=False))  # fmt: skip
        base.append(ik.solve_pinv(kin, target, start, options=options))

    def figures(results: list[ik.IkResult]) -> dict:
        ms = np.array([r.solve_time_s for r in results]) * 1e3
        return {
            "success_rate": float(np.mean([r.success for r in results])),
            "median_ms": float(np.median(ms)),
            "p90_ms": float(np.percentile(ms, 90)),
            "median_iterations": float(np.median([r.iterations for r in results])),
        }

    out = figures(ours)
    out["mean_attempts"] = float(np.mean([r.attempts for r in ours]))
    out["compiled"] = kin.chain is not None
    out["python"] = figures(python)
    out["baseline"] = figures(base)
    out["speedup_vs_python"] = out["python"]["median_ms"] / out["median_ms"]
    out["speedup_vs_baseline"] = out["baseline"]["median_ms"] / out["median_ms"]
    out["n"] = n
    return out


def _boxes(layout, areas: tuple[str, ...], apple: tuple[float, float, float], rng: np.random.Generator,
           count: int) -> list[proto.Shape]:  # fmt: skip
    """``count`` boxes standing on the bench in ``areas``, at least 0.15 m (in x, y) from the apple."""
    h = layout.table_height_m
    out: list[proto.Shape] = []
    while len(out) < count:
        x, y, _ = layout.random_points(areas, 1, rng, margin_m=0.03)[0]
        if np.hypot(x - apple[0], y - apple[1]) < 0.15:
            continue
        half = (float(rng.uniform(0.02, 0.05)), float(rng.uniform(0.02, 0.05)), float(rng.uniform(0.05, 0.12)))
        out.append(proto.Shape(name=f"box{len(out)}", group="bench", kind=proto.ShapeKind.BOX, size_m=half,
                               pose=proto.Pose(position_m=(x, y, h + half[2]))))  # fmt: skip
    return out


def pick_queries(planner: Planner, n: int, seed: int) -> list[PlanRequest]:
    """``n`` pick requests, alternating the arms: an apple in the arm's areas, boxes and other apples."""
    layout = planner.kin.layout
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        arm = ("left", "right")[i % 2]
        other = "right" if arm == "left" else "left"
        areas = layout.arm_areas[arm]
        apples = layout.random_points(areas, 4, rng, object_radius_m=APPLE_RADIUS_M)
        target = apples[0]
        home, other_home = planner.kin.arm(arm).home_rad, planner.kin.arm(other).home_rad
        while True:  # boxes where the arms are not at home (both arms stand at home at the start)
            obstacles = _boxes(layout, areas, target, rng, 1 + i % 2)
            scene = CollisionScene(planner.geometry, arm, other_home, [planner.bench] + [Obstacle.from_shape(b) for b in obstacles])
            if scene.valid(home):
                break
        obstacles += [proto.Shape(name=f"apple{k}", group="objects", kind=proto.ShapeKind.SPHERE,
                                  size_m=(APPLE_RADIUS_M, 0.0, 0.0), pose=proto.Pose(position_m=p))
                      for k, p in enumerate(apples[1:])]  # fmt: skip
        out.append(PlanRequest(
            header=Header(), arm=arm, kind=PlanKind.PICK, target=proto.Pose(position_m=target,
            orientation_xyzw=proto.planning.DOWN_XYZW), start_rad=home.tolist(), other_arm_rad=other_home.tolist(),
            obstacles=obstacles,
        ))  # fmt: skip
    return out


def _searched(reply: proto.PlanReply) -> bool:
    """Whether the move to the pre-grasp needed a search: its path turns a corner (every corner is a
    stop, a trajectory point at rest inside the segment)."""
    v = np.array([p.velocity_rad_s for p in reply.segments[0].trajectory.points])
    return bool(np.any(np.all(v[1:-1] == 0.0, axis=1)))


def bench_planning(planner: Planner, n: int, seed: int) -> tuple[dict, list[PlanRequest], list[proto.PlanReply]]:
    requests = pick_queries(planner, n, seed)
    replies = [planner.plan(req) for req in requests]
    ok = [r for r in replies if r.success]
    ms = np.array([r.planning_time_s for r in replies]) * 1e3
    searched = [r for r in ok if _searched(r)]
    failures: dict[str, int] = {}
    for r in replies:
        if not r.success:
            failures[str(r.failure)] = failures.get(str(r.failure), 0) + 1
    return {
        "n": n,
        "success_rate": len(ok) / n,
        "median_ms": float(np.median(ms)),
        "p90_ms": float(np.percentile(ms, 90)),
        "path_length_rad": float(np.median([r.path_length_rad for r in ok])) if ok else None,
        "duration_s": float(np.median([r.duration_s for r in ok])) if ok else None,
        "searched_fraction": len(searched) / len(ok) if ok else None,
        "median_ms_searched": float(np.median([r.planning_time_s for r in searched]) * 1e3) if searched else None,
        "median_collision_checks": float(np.median([r.collision_checks for r in replies])),
        "failures": failures,
    }, requests, replies


def worker_skeleton(layout, reach_m: np.ndarray) -> proto.Skeleton:
    """A worker standing at the bench's near edge, both hands at ``reach_m`` (±0.12 m across)."""
    x0, y0 = layout.worker_stand_xy_m
    j = {"spine_base": (0.0, 0.0, 1.0), "spine_mid": (0.0, 0.03, 1.2), "spine_shoulder": (0.0, 0.05, 1.4),
         "neck": (0.0, 0.05, 1.47), "head": (0.0, 0.08, 1.6)}  # fmt: skip
    for side, sx in (("left", -1.0), ("right", 1.0)):
        shoulder = np.array([x0 + sx * 0.2, y0 + 0.05, 1.4])
        wrist = np.asarray(reach_m, float) + [sx * 0.12, 0.0, 0.0]
        j[f"shoulder_{side}"] = tuple(shoulder - [x0, y0, 0.0])
        j[f"elbow_{side}"] = tuple((shoulder + wrist) / 2 - [x0, y0, 0.15])
        for name, ahead in (("wrist", 0.0), ("hand", 0.06), ("hand_tip", 0.12), ("thumb", 0.05)):
            j[f"{name}_{side}"] = tuple(wrist + [0.0, ahead, 0.0] - [x0, y0, 0.0])
        for name, z in (("hip", 0.95), ("knee", 0.5), ("ankle", 0.1), ("foot", 0.0)):
            j[f"{name}_{side}"] = (sx * 0.1, 0.0, z)
    joints = [proto.SkeletonJoint(name=n, xyz_m=(x0 + p[0], y0 + p[1], p[2])) for n, p in j.items()]
    return proto.Skeleton(header=Header(), body_id=1, joints=joints)


def bench_path_check(planner: Planner, requests: list[PlanRequest], replies: list[proto.PlanReply], seed: int) -> dict:
    rng = np.random.default_rng(seed)
    ms, exact_ms, blocked, shapes, checks, same = [], [], 0, [], [], True
    for req, reply in zip(requests, replies, strict=True):
        if not reply.success:
            continue
        move = reply.segments[0].trajectory
        path = [p.position_rad for p in move.points if p.time_from_start_s <= 1.0]
        aim = np.asarray(req.target.position_m) + [*rng.uniform(-0.25, 0.25, 2), 0.05]
        track = HumanTracker(HumanConfig())
        start = aim - [0.0, 0.05, 0.0]  # 0.1 s ago: 0.5 m/s toward +y
        track.update(worker_skeleton(planner.kin.layout, start), 0.0)
        track.update(worker_skeleton(planner.kin.layout, aim), 0.1)
        worker = body_obstacles(track.shapes(), 0.4)
        check = proto.PathCheckRequest(header=Header(), arm=req.arm, path_rad=path, obstacles=worker,
                                       obstacle_clearance_m=0.03)  # fmt: skip
        answer, exact = planner.check(check), planner.check(check, bounds=False)
        assert answer.success and exact.success, answer.reason or exact.reason
        ms.append(answer.check_time_s * 1e3)
        exact_ms.append(exact.check_time_s * 1e3)
        same &= (answer.clear, answer.blocked_index, answer.contacts) == (exact.clear, exact.blocked_index, exact.contacts)
        blocked += not answer.clear
        shapes.append(len(worker))
        checks.append(answer.collision_checks)
    return {
        "n": len(ms),
        "median_ms": float(np.median(ms)),
        "p99_ms": float(np.percentile(ms, 99)),
        "blocked": blocked / len(ms),
        "median_obstacles": float(np.median(shapes)),
        "median_collision_checks": float(np.median(checks)),
        "exact": {"median_ms": float(np.median(exact_ms)), "p99_ms": float(np.percentile(exact_ms, 99))},
        "speedup_vs_exact": float(np.median(exact_ms) / np.median(ms)),
        "same_answers": bool(same),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="hrcell bench planner", description=__doc__.split("\n\n")[0])
    p.add_argument("--json", default=None, metavar="PATH")
    p.add_argument("--quick", action="store_true", help="100 poses per arm and 10 pick queries, for tests")
    p.add_argument("--robot", default="baxter", help="robot uid (baxter or yumi)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    n_ik, n_plan = (100, 10) if args.quick else (1000, 100)
    t0 = time.perf_counter()
    planner = Planner(Config(robot=args.robot, seed=args.seed))
    setup_s = time.perf_counter() - t0
    report: dict = {
        "benchmark": "planner",
        "robot": args.robot,
        "machine": {**machine_info(), **_versions()},
        "setup_s": setup_s,
        "ik": {arm: bench_ik(planner, arm, n_ik, args.seed + k) for k, arm in enumerate(("left", "right"))},
        "targets": TARGETS,
    }
    report["planning"], requests, replies = bench_planning(planner, n_plan, args.seed)
    report["path_check"] = bench_path_check(planner, requests, replies, args.seed)
    rows = []
    for arm, f in report["ik"].items():
        for name, g in ((f"IK {arm}: damped LS + restarts" + (", compiled" if f["compiled"] else ""), f),
                        (f"IK {arm}: the same in Python", f["python"]),
                        (f"IK {arm}: pseudo-inverse baseline", f["baseline"])):  # fmt: skip
            rows.append({"figure": name, "success_rate": g["success_rate"], "median_ms": g["median_ms"],
                         "p90_ms": g["p90_ms"], "median_iterations": g["median_iterations"]})  # fmt: skip
    pl = report["planning"]
    rows.append({"figure": f"pick planning ({pl['n']} queries, obstacles)", "success_rate": pl["success_rate"],
                 "median_ms": pl["median_ms"], "p90_ms": pl["p90_ms"]})  # fmt: skip
    pc = report["path_check"]
    rows.append({"figure": f"path check, 1 s of a move vs the worker ({pc['n']})", "median_ms": pc["median_ms"],
                 "p99_ms": pc["p99_ms"], "blocked": pc["blocked"]})  # fmt: skip
    rows.append({"figure": "the same, exact test everywhere", "median_ms": pc["exact"]["median_ms"],
                 "p99_ms": pc["exact"]["p99_ms"]})  # fmt: skip
    print_table(rows, ["figure", "success_rate", "median_ms", "p90_ms", "p99_ms", "blocked", "median_iterations"])
    if pl["path_length_rad"] is not None:
        searched = pl["median_ms_searched"]
        print(f"planning: median path length {pl['path_length_rad']:.2f} rad, median duration {pl['duration_s']:.2f} s; "
              f"{pl['searched_fraction']:.0%} needed a search"
              + (f" (median {searched:.1f} ms)" if searched is not None else ""))  # fmt: skip
    print(f"planning failures: {pl['failures'] or 'none'}")
    print(f"path check: {pc['speedup_vs_exact']:.1f}x faster with the bounding capsules than exact everywhere "
          f"(medians, this run); same answers: {'yes' if pc['same_answers'] else 'NO'}")
    for arm, f in report["ik"].items():
        print(f"IK {arm}: {f['speedup_vs_python']:.1f}x faster than the same steps in Python, "
              f"{f['speedup_vs_baseline']:.1f}x faster than the baseline (medians, this run)")
    if args.json:
        write_json(args.json, report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
