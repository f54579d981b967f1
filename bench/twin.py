"""Twin speed: physics steps a second with the worker and the robot, render frames a second, and the
real-time factor of the whole simulated cell stepped as fast as it goes.

Run ``python -m bench.twin [--quick] [--json PATH]`` (or ``hrcell bench twin``). All figures come from
the same run on this machine:

- ``physics_steps_per_s``: ``scene.step()`` of ``picking-v1`` with Baxter and the worker's capsules;
- ``render_fps_320x240`` / ``render_fps_640x480``: ``update_render`` + capture of colour, depth and
  segmentation by the camera twin (null, with ``render_error``, when no renderer is found);
- ``render_cpu_ms_project_shader`` / ``render_cpu_ms_sapien_minimal`` and their ratio
  ``render_cpu_ratio_project_to_sapien``: CPU time (this process, the renderer's threads included) a
  320x240 frame of the cell takes with the camera's own shader (``twin/shaders/rgbd``) and with SAPIEN's
  "minimal" shader, whose pictures it reproduces; two cameras in one scene, captured in alternating
  blocks, so that both see the same machine;
- ``robot_render_fps_full_meshes`` / ``robot_render_fps_simplified_meshes`` and their ratio
  ``render_speedup_simplified_meshes``: Baxter alone at 320x240, its visual meshes as the URDF has them
  and simplified by ``twin.visual_lod`` (what the twin renders);
- ``rendered_realtime_factor``: the twin's core as ``hrcell up`` runs it, camera on, stepped flat out;
- ``freerun_realtime_factor``: simulated seconds per wall second of the twin's core (physics, arm
  hardware, worker model, body tracking, collisions; no rendering) stepped with no clock to wait for;
- ``lockstep_realtime_factor``: the twin service in lockstep mode (a process of its own, no rendering),
  with this process as the one service it waits for, answering each clock tick at once over the bus:
  simulated seconds per wall second, the protocol's round trips included.
"""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import threading
import time

from bench.report import machine_info, print_table, write_json
from twin.render import render_error
from twin.visual_lod import DEFAULT_CELL_M

TARGETS = {"lockstep_realtime_factor_min": 5.0, "render_fps_320x240_min": 15.0}


def _physics_steps_per_s(seconds: float) -> float:
    from services.twin.config import Config
    from services.twin.core import TwinCore

    core = TwinCore(Config(render=False))
    scene = core.scene
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(60):
            scene.step()
        n += 60
    return n / (time.perf_counter() - t0)


def _render_fps(width: int, height: int, seconds: float) -> float:
    from twin.camera import CameraTwin
    from twin.camera_config import CameraConfig
    from twin.scenes import build_scene

    cell = build_scene("picking-v1", robot="baxter", render=True, seed=0)
    cam = CameraTwin(cell.scene, CameraConfig(width_px=width, height_px=height))
    cell.scene.update_render()
    cam.capture()  # the first frame compiles shaders: not timed
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        cell.scene.step()
        cell.scene.update_render()
        cam.capture()
        n += 1
    return n / (time.perf_counter() - t0)


def _shader_cpu_ms(seconds: float, block: int = 10) -> tuple[float, float]:
    """CPU ms a 320x240 frame of the cell: (the camera's shader, SAPIEN's "minimal" shader)."""
    import resource

    from twin.camera import SAPIEN_MINIMAL_DIR, SHADER_DIR, CameraTwin
    from twin.camera_config import CameraConfig
    from twin.scenes import build_scene

    def cpu_s() -> float:
        r = resource.getrusage(resource.RUSAGE_SELF)
        return r.ru_utime + r.ru_stime

    cell = build_scene("picking-v1", robot="baxter", render=True, seed=0)
    config = CameraConfig(width_px=320, height_px=240, eye_m=(0.0, 1.0, 2.8))
    cams = [CameraTwin(cell.scene, config, shader_dir=d) for d in (SHADER_DIR, SAPIEN_MINIMAL_DIR)]
    cell.scene.update_render()
    for cam in cams:
        cam.capture()  # compiles its shaders: not timed
    spent, frames = [0.0, 0.0], [0, 0]
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds or min(frames) == 0:
        for i, cam in enumerate(cams):
            c0 = cpu_s()
            for _ in range(block):
                cell.scene.step()
                cell.scene.update_render()
                cam.capture()
            spent[i] += cpu_s() - c0
            frames[i] += block
    return spent[0] / frames[0] * 1e3, spent[1] / frames[1] * 1e3


def _robot_render_fps(cell_m: float | None, seconds: float) -> float:
    """320x240 frames a second of Baxter alone in the camera's view, its visual meshes simplified to
    ``cell_m`` (``twin.visual_lod``) or, with None, as its URDF has them."""
    import dataclasses

    from twin.camera import CameraTwin
    from twin.camera_config import CameraConfig
    from twin.robots import robot_spec
    from twin.scenes.build import new_scene

    scene = new_scene(render=True)
    spec = dataclasses.replace(robot_spec("baxter"), visual_cell_m=cell_m)
    spec.load(scene, render=True, pose=sapien_pose((0.0, 0.70, spec.base_position_m[2]), yaw=-1.5707963))
    cam = CameraTwin(scene, CameraConfig(width_px=320, height_px=240))
    scene.update_render()
    cam.capture()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        scene.step()
        scene.update_render()
        cam.capture()
        n += 1
    return n / (time.perf_counter() - t0)


def sapien_pose(position, yaw: float):
    import math

    import sapien

    return sapien.Pose(list(position), [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def _rendered_realtime_factor(sim_seconds: float) -> float:
    """The twin's core with its camera on (320x240 at its configured rate), stepped flat out."""
    from services.twin.config import Config
    from services.twin.core import TwinCore

    core = TwinCore(Config(render=True))
    for _ in range(24):
        core.step()  # the first frame compiles shaders: not timed
    steps = int(sim_seconds * core.config.physics_hz)
    t0 = time.perf_counter()
    for _ in range(steps):
        core.step()
    return sim_seconds / (time.perf_counter() - t0)


def _freerun_realtime_factor(sim_seconds: float) -> float:
    from services.twin.config import Config
    from services.twin.core import TwinCore

    core = TwinCore(Config(render=False))
    steps = int(sim_seconds * core.config.physics_hz)
    t0 = time.perf_counter()
    for _ in range(steps):
        core.step()
    return sim_seconds / (time.perf_counter() - t0)


def _lockstep_realtime_factor(sim_seconds: float) -> float:
    import proto
    from common.bus import Bus, BusOptions
    from proto import topics

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    endpoint = f"tcp/127.0.0.1:{port}"
    twin = subprocess.Popen(
        [sys.executable, "-m", "services.twin.main", "--cell", "bench", "--name", "twin", "--listen", endpoint,
         # --set: the twin's "mode" field would otherwise meet Zenoh's --mode flag
         "--input", "step_done=*/step_done", "--set", "mode=lockstep", "--set", "lockstep_services=[bench]",
         "--set", "render=false",
         "--log-level", "WARNING"],
        stdin=subprocess.DEVNULL,
    )  # fmt: skip
    ticks: list[tuple[float, int]] = []
    enough = threading.Event()
    started = time.perf_counter()
    try:
        with Bus(BusOptions(connect=[endpoint], listen=["tcp/127.0.0.1:0"]), cell="bench", service="bench") as bus:
            done = bus.publisher(topics.STEP_DONE)

            def on_tick(key: str, tick: proto.Clock) -> None:
                ticks.append((time.perf_counter(), tick.sim_time_ns))
                done.publish(proto.StepDone(header=proto.Header(), step=tick.step))
                if tick.sim_time_ns - ticks[0][1] >= sim_seconds * 1e9:
                    enough.set()

            bus.subscribe(bus.key(topics.CLOCK, service="twin"), proto.Clock, callback=on_tick)
            while not enough.wait(1.0):
                if twin.poll() is not None:
                    raise RuntimeError(f"the lockstep twin exited with code {twin.returncode}")
                if time.perf_counter() - started > 120.0:
                    raise RuntimeError(f"the lockstep twin did not run {sim_seconds} s (ticks: {len(ticks)})")
    finally:
        twin.terminate()
        twin.wait(10)
    (w0, s0), (w1, s1) = ticks[0], ticks[-1]
    return (s1 - s0) / 1e9 / (w1 - w0)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="hrcell bench twin", description=__doc__.split("\n\n")[0])
    p.add_argument("--json", default=None, metavar="PATH")
    p.add_argument("--quick", action="store_true", help="a few seconds, for tests")
    args = p.parse_args(argv)
    seconds = 1.0 if args.quick else 5.0
    problem = render_error()
    report: dict = {
        "benchmark": "twin",
        "machine": machine_info(),
        "physics_steps_per_s": _physics_steps_per_s(seconds),
        "render_fps_320x240": None,
        "render_fps_640x480": None,
        "freerun_realtime_factor": _freerun_realtime_factor(2.0 if args.quick else 20.0),
        "lockstep_realtime_factor": _lockstep_realtime_factor(2.0 if args.quick else 20.0),
        "targets": TARGETS,
    }
    if problem is None:
        report["render_fps_320x240"] = _render_fps(320, 240, seconds)
        report["render_fps_640x480"] = _render_fps(640, 480, seconds)
        ours, sapiens = _shader_cpu_ms(2 * seconds)
        report["render_cpu_ms_project_shader"] = ours
        report["render_cpu_ms_sapien_minimal"] = sapiens
        report["render_cpu_ratio_project_to_sapien"] = ours / sapiens
        full = _robot_render_fps(None, seconds)
        simplified = _robot_render_fps(DEFAULT_CELL_M, seconds)
        report["robot_render_fps_full_meshes"] = full
        report["robot_render_fps_simplified_meshes"] = simplified
        report["render_speedup_simplified_meshes"] = simplified / full
        report["rendered_realtime_factor"] = _rendered_realtime_factor(2.0 if args.quick else 10.0)
    else:
        report["render_error"] = problem
    rows = [
        {"figure": "physics steps/s (picking-v1, Baxter, worker)", "value": report["physics_steps_per_s"]},
        {"figure": "render fps 320x240 (rgb + depth + segmentation)", "value": report["render_fps_320x240"]},
        {"figure": "render fps 640x480", "value": report["render_fps_640x480"]},
        {"figure": "render CPU ms a frame, 320x240: the camera's shader", "value": report.get("render_cpu_ms_project_shader")},
        {"figure": "render CPU ms a frame, 320x240: SAPIEN's minimal shader", "value": report.get("render_cpu_ms_sapien_minimal")},
        {"figure": "CPU ratio, the camera's shader to SAPIEN's", "value": report.get("render_cpu_ratio_project_to_sapien")},
        {"figure": "Baxter alone, fps 320x240: meshes as in the URDF", "value": report.get("robot_render_fps_full_meshes")},
        {"figure": "Baxter alone, fps 320x240: simplified meshes", "value": report.get("robot_render_fps_simplified_meshes")},
        {"figure": "speed-up of the simplified meshes (ratio)", "value": report.get("render_speedup_simplified_meshes")},
        {"figure": "real-time factor with the camera on (15 Hz)", "value": report.get("rendered_realtime_factor")},
        {"figure": "free-run real-time factor (no rendering)", "value": report["freerun_realtime_factor"]},
        {"figure": "lockstep real-time factor", "value": report["lockstep_realtime_factor"]},
    ]
    print_table(rows, ["figure", "value"])
    if problem is not None:
        print(f"no renderer: {problem}")
    if args.json:
        write_json(args.json, report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
