"""The whole cell in real time, as ``hrcell up`` runs it: each stage's rate and latency, and frame to flag.

Run ``python -m bench.pipeline [--quick] [--json PATH] [--seconds S] [--detectors oracle,classical,learned]
[--set SERVICE.FIELD=VALUE ...]`` (or ``hrcell bench pipeline``; ``--set`` as in ``hrcell up``, to compare
a setting's effect). For each detector, the default deploy file's services (the recorder too, as
in ``hrcell up``) come up in real time on a loopback port of their own, and this process joins the bus
as a probe for ``S`` seconds once every service is alive and the worker has started. All processes
share this machine's clock, and every message carries the capture time of the data it came from, so a
stage's latency is its messages' arrival here minus that capture time:

- ``camera``: the twin's RGB frames (rendered, read out, published);
- ``perception``: the detected objects, from the capture of the frame (classical, learned) or scene (oracle);
- ``skeleton``: the twin's body tracking;
- ``intent``: each hand's prediction, from the capture of its skeleton frame;
- ``safety``: for each skeleton frame, the first safety verdict that arrives here after it, from the
  frame's capture: ``frame_to_flag`` (the worker seen, to the permit or STOP on the bus).

Rates are messages a second over the window; ``real_time_factor`` is the twin's clock (simulated
seconds) over the window's wall-clock seconds: below 1, the simulation fell behind. ``camera_hz`` is the
camera's delivered rate (the target: 15 Hz or more). A stage whose latency grows through the window does
not keep up: ``*_backlog_ms`` is the rise of its median latency from the window's first to its last third.
"""

from __future__ import annotations

import argparse
import dataclasses
import threading
import time

import numpy as np

from bench.report import machine_info, percentiles, print_table, write_json
from common.bus import Bus, BusOptions, free_loopback_endpoint
from common.deploy import DeployError, load_deployment
from common.supervisor import Supervisor
from proto import topics
from services.perception.config import DETECTORS

DEPLOY = "deploy/cell.sim.yaml"
TARGETS = {"camera_hz_min": 15.0, "frame_to_flag_p99_ms_max": 100.0}
STAGES = ("camera", "perception", "skeleton", "intent", "safety")


class Probe:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.measuring = False
        self.samples: dict[str, list[tuple[float, float]]] = {s: [] for s in STAGES}  # (arrival s, latency ms)
        self.pending: list[int] = []  # capture times of skeletons not yet followed by a verdict
        self.alive: set[str] = set()
        self.started = threading.Event()
        self.seen: set[str] = set()
        self.clock: list[tuple[float, int]] = []  # the first and last (arrival s, simulated ns) while measuring

    def _add(self, stage: str, capture_ns: int) -> None:
        now = time.time_ns()
        self.seen.add(stage)
        if self.measuring and capture_ns:
            self.samples[stage].append((now / 1e9, (now - capture_ns) / 1e6))

    def on(self, stage: str):
        def cb(key: str, msg) -> None:
            with self.lock:
                self._add(stage, msg.header.capture_time_ns)
                if stage == "skeleton" and self.measuring:
                    self.pending.append(msg.header.capture_time_ns)

        return cb

    def on_safety(self, key: str, msg) -> None:
        now = time.time_ns()
        with self.lock:
            self.seen.add("safety")
            for capture in self.pending:
                self.samples["safety"].append((now / 1e9, (now - capture) / 1e6))
            self.pending = []

    def on_clock(self, key: str, msg) -> None:
        with self.lock:
            if self.measuring:
                self.clock[1:] = [(time.monotonic(), msg.sim_time_ns)]

    def real_time_factor(self) -> float | None:
        if len(self.clock) < 2:
            return None
        (w0, s0), (w1, s1) = self.clock
        return (s1 - s0) / 1e9 / (w1 - w0) if w1 > w0 else None

    def on_reset(self, key: str, msg) -> None:
        if msg.reason == "start":
            self.started.set()

    def on_alive(self, key: str, up: bool) -> None:
        parsed = topics.parse_alive_key(key)
        if parsed is not None:
            with self.lock:
                (self.alive.add if up else self.alive.discard)(parsed[1])


def _stage_figures(samples: list[tuple[float, float]], seconds: float) -> dict:
    lat = [s[1] for s in samples]
    out = {"rate_hz": len(samples) / seconds, **percentiles(lat)}
    if len(samples) >= 9:
        third = len(samples) // 3
        out["backlog_ms"] = float(np.median(lat[-third:]) - np.median(lat[:third]))
    return out


def run_cell(detector: str, seconds: float, overrides: list[str] = ()) -> dict:
    d = load_deployment(DEPLOY, [f"perception.detector={detector}", *overrides])
    names = {s.name for s in d.services}
    endpoint = free_loopback_endpoint()
    section = d.bus_for("local")
    sup = Supervisor(d, run_dir="runs/bench-pipeline", bus_options=dataclasses.replace(section.supervisor_options(), listen=[endpoint]))
    halt = threading.Event()
    thread = threading.Thread(target=lambda: sup.run(stop=halt), daemon=True)
    thread.start()
    probe = Probe()
    try:
        with Bus(BusOptions(connect=[endpoint], listen=["tcp/127.0.0.1:0"]), cell=d.cell, service="bench") as bus:
            bus.watch_alive(topics.alive_pattern(d.cell), probe.on_alive)
            subs = [
                bus.subscribe_stream(topics.RGB, "twin", callback=probe.on("camera")),
                bus.subscribe_stream(topics.OBJECTS, "perception", callback=probe.on("perception")),
                bus.subscribe_stream(topics.SKELETON, "twin", callback=probe.on("skeleton")),
                bus.subscribe_stream(topics.INTENT, "intent", callback=probe.on("intent")),
                bus.subscribe_stream(topics.SAFETY, "safety", callback=probe.on_safety),
                bus.subscribe_stream(topics.RESET, "twin", callback=probe.on_reset),
                bus.subscribe_stream(topics.CLOCK, "twin", callback=probe.on_clock),
            ]
            deadline = time.monotonic() + 180.0
            while not (probe.started.is_set() and names - {"recorder"} <= probe.alive):
                if time.monotonic() > deadline or not thread.is_alive():
                    raise RuntimeError(f"the cell did not come up (alive: {sorted(probe.alive)}; logs in {sup.run_dir})")
                time.sleep(0.2)
            time.sleep(2.0)  # the first plans and renders are behind us
            with probe.lock:
                probe.measuring = True
            t0 = time.monotonic()
            time.sleep(seconds)
            with probe.lock:
                probe.measuring = False
            window = time.monotonic() - t0
            for sub in subs:
                sub.close()
    finally:
        halt.set()
        thread.join(60)
    stages = {s: _stage_figures(probe.samples[s], window) for s in STAGES}
    return {
        "detector": detector,
        "stages": stages,
        "camera_hz": stages["camera"]["rate_hz"],
        "frame_to_flag_p50_ms": stages["safety"]["p50"],
        "frame_to_flag_p99_ms": stages["safety"]["p99"],
        "real_time_factor": probe.real_time_factor(),
        "run_dir": str(sup.run_dir),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="hrcell bench pipeline", description=__doc__.split("\n\n")[0])
    p.add_argument("--json", default=None, metavar="PATH")
    p.add_argument("--quick", action="store_true", help="10 s a detector, oracle only (for tests)")
    p.add_argument("--seconds", type=float, default=None, help="measuring window per detector (default 30)")
    p.add_argument("--detectors", default=None, help=f"comma-separated, of {', '.join(DETECTORS)} (default all)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SERVICE.FIELD=VALUE",
                   help="a config override for the cell, as in hrcell up (repeatable)")
    args = p.parse_args(argv)
    try:
        load_deployment(DEPLOY, args.overrides)
    except DeployError as e:
        p.error(f"--set: {e}")
    seconds = args.seconds or (10.0 if args.quick else 30.0)
    detectors = [x.strip() for x in (args.detectors or ("oracle" if args.quick else ",".join(DETECTORS))).split(",")]
    bad = [x for x in detectors if x not in DETECTORS]
    if bad:
        p.error(f"--detectors: {', '.join(bad)} is not {', '.join(DETECTORS[:-1])} or {DETECTORS[-1]}")
    cells = [run_cell(det, seconds, args.overrides) for det in detectors]
    report = {"benchmark": "pipeline", "machine": machine_info(), "seconds": seconds, "deploy": DEPLOY,
              "overrides": args.overrides,
              "detectors": {c["detector"]: c for c in cells}, "targets": TARGETS}  # fmt: skip
    for key in ("camera_hz", "frame_to_flag_p50_ms", "frame_to_flag_p99_ms", "real_time_factor"):
        report[key] = cells[0][key]  # the default deploy file's detector (the first)
    rows = []
    for c in cells:
        for name, st in c["stages"].items():
            rows.append({"detector": c["detector"], "stage": name, "rate_hz": st["rate_hz"], "p50_ms": st["p50"],
                         "p99_ms": st["p99"], "backlog_ms": st.get("backlog_ms"), "n": st["n"]})  # fmt: skip
    print_table(rows, ["detector", "stage", "rate_hz", "p50_ms", "p99_ms", "backlog_ms", "n"])
    for c in cells:
        rtf = c["real_time_factor"]
        print(f"{c['detector']}: real-time factor {rtf:.3f}" if rtf is not None else f"{c['detector']}: no clock seen")
    if args.json:
        write_json(args.json, report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
