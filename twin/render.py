"""Whether this machine can render SAPIEN scenes, and why not when it cannot."""

from __future__ import annotations

import functools
import logging

log = logging.getLogger("hrcell.twin")

HOW_TO_FIX = (
    "SAPIEN renders on the CPU through Mesa >= 23 lavapipe (Debian 12: mesa-vulkan-drivers from "
    "bookworm-backports; ./run.sh installs it)"
)


@functools.cache
def render_error() -> str | None:
    """None when a render device is there; otherwise the reason, with what would fix it."""
    import sapien

    try:
        sapien.render.RenderSystem()
    except RuntimeError as exc:
        return f"{exc}. {HOW_TO_FIX}"
    return None


def can_render() -> bool:
    return render_error() is None


def thread_ids() -> set[int]:
    """The ids of this process's threads now (empty off Linux)."""
    import os

    try:
        return {int(t) for t in os.listdir("/proc/self/task")}
    except OSError:
        return set()


def lower_priority_of_threads_since(before: set[int], niceness: int = 10) -> int:
    """Give the unnamed threads this process started since ``before`` (``thread_ids()`` taken then),
    and Mesa's rasterizer threads (``llvmpipe-N``), a lower scheduling priority; Linux's ``nice`` is
    per thread. Meant for the renderer: lavapipe draws in threads of its own and prepares the work in
    unnamed ones, so that on a busy machine physics and the cell's services run first and the camera
    renders in what CPU time is left. Named threads (Zenoh's ``rx-0``, ``tx-0``, ...) keep theirs.
    A thread already at ``niceness`` or lower in priority is left as it is. Returns how many threads it
    changed (0 off Linux)."""
    import os

    try:
        with open("/proc/self/comm") as f:
            unnamed = f.read().strip()
    except OSError:
        return 0
    changed = 0
    for tid in thread_ids() - before:
        try:
            with open(f"/proc/self/task/{tid}/comm") as f:
                name = f.read().strip()
            if (name == unnamed or name.startswith("llvmpipe-")) and os.getpriority(os.PRIO_PROCESS, tid) < niceness:
                os.setpriority(os.PRIO_PROCESS, tid, niceness)
                changed += 1
        except OSError:  # the thread ended meanwhile, or no permission: leave it
            continue
    return changed
