"""Which of the worker's joints the camera cannot see: physics rays from the camera to each joint and
around it.

Consumes the scene's physics system, the camera position, the joints' true positions ((N, 3), m, world)
and the worker's collision capsules; produces an (N,) bool mask, True where something other than the
worker's own flesh around that joint covers most of the body part there: a robot link, the bench, an
apple, or another part of the worker (one hand behind the other). A body tracker estimates joint centres inside the
body from its surface, so the capsule that holds a joint does not hide it. The mask feeds
``twin.worker.TrackingNoise``, which then reports the joint as inferred, as the Kinect SDK does.

Rays use the collision geometry (the same with and without a renderer), so the mask is the same in a
physics-only twin and in a rendered one, and deterministic.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from twin.worker import Capsule

if TYPE_CHECKING:
    import sapien

MARGIN_M = 0.02
"""A hit this close in front of the joint does not count (the joint's own surface, numerical slack)."""


def holders(joints: np.ndarray, capsules: Sequence[Capsule], margin_m: float = MARGIN_M) -> list[set[str]]:
    """Per joint, the worker links whose capsule contains it (within ``margin_m``)."""
    p = np.asarray(joints, float).reshape(-1, 1, 3)
    a = np.array([c.a for c in capsules], float).reshape(1, -1, 3)
    ab = np.array([c.b for c in capsules], float).reshape(1, -1, 3) - a
    denom = np.maximum(np.einsum("ijk,ijk->ij", ab, ab), 1e-12)
    s = np.clip(np.einsum("ijk,ijk->ij", p - a, ab) / denom, 0.0, 1.0)
    dist = np.linalg.norm(p - (a + s[..., None] * ab), axis=2)  # (joints, capsules)
    inside = dist <= np.array([c.radius_m for c in capsules])[None, :] + margin_m
    links = [c.link for c in capsules]
    return [{links[k] for k in np.flatnonzero(row)} for row in inside]


OFFSET_FRACTION = 0.6
"""The rays around a joint aim this far out from it, as a share of the radius of the flesh around it."""
DEFAULT_RADIUS_M = 0.03
"""The flesh radius assumed around a joint that no capsule holds."""


def _rays_blocked(physx, eye: np.ndarray, targets: np.ndarray, owns: Sequence[set[str]], worker_prefix: str,
                  margin_m: float, *, stop_at_seen: bool = False) -> list[bool]:
    """Per target ((K, 3), m, world), whether the ray from the eye to it first hits something other than
    that target's flesh (``owns``, its worker links) more than ``margin_m`` short of it; with
    ``stop_at_seen`` the list ends at the first target seen."""
    d = np.asarray(targets, np.float64).reshape(-1, 3) - eye
    dist = np.sqrt(np.einsum("ij,ij->i", d, d))
    dirs = (d / np.maximum(dist, 1e-12)[:, None]).astype(np.float32)
    eye32 = eye.astype(np.float32)
    out = []
    for k in range(len(d)):
        blocked = False
        if dist[k] > margin_m:
            hit = physx.raycast(eye32, dirs[k], float(dist[k]) - margin_m)
            if hit is not None:
                name = hit.component.entity.name if hit.component is not None else ""
                # The ray entering the flesh around the joint means the tracker sees that part of the body.
                blocked = not (name.startswith(worker_prefix) and name[len(worker_prefix):] in owns[k])
        out.append(blocked)
        if stop_at_seen and not blocked:
            break
    return out


def occluded_joints(
    physx: sapien.physx.PhysxCpuSystem,
    camera_position: Sequence[float],
    joints: np.ndarray,
    capsules: Sequence[Capsule],
    *,
    worker_prefix: str = "worker/",
    margin_m: float = MARGIN_M,
) -> np.ndarray:
    """(N,) bool: True where the camera cannot see the body part around a joint: the ray to the joint
    and all four rays to points around it (``OFFSET_FRACTION`` of the flesh radius out,
    across the line of sight) first hit something that is not that flesh. A body tracker fits joints to
    the visible surface of each body part, so a thin thing across the line of sight (a gripper finger
    before a hand, a forearm before the chest) does not hide the joint, while a part covered for the most
    of its width does. Joints within ``margin_m`` of the camera are seen."""
    eye = np.asarray(camera_position, np.float64).reshape(3)
    pts = np.asarray(joints, float).reshape(-1, 3)
    own = holders(pts, capsules, margin_m)
    radius = {c.link: c.radius_m for c in capsules}
    mask = np.zeros(len(pts), bool)
    for j, blocked in enumerate(_rays_blocked(physx, eye, pts, own, worker_prefix, margin_m)):
        if not blocked:
            continue
        p = pts[j]
        view = p - eye
        n = math.sqrt(view[0] * view[0] + view[1] * view[1] + view[2] * view[2])
        if n <= margin_m:
            continue
        across, up = _across(view / n)
        r = OFFSET_FRACTION * max((radius[link] for link in own[j]), default=DEFAULT_RADIUS_M)
        around = p + r * np.array((across, -across, up, -up))
        # The rays stop at the first that reaches the flesh: the joint is seen.
        mask[j] = all(_rays_blocked(physx, eye, around, [own[j]] * 4, worker_prefix, margin_m, stop_at_seen=True))
    return mask


def _across(view: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors across the unit line of sight ``view``: horizontal, then the one above it."""
    x, y, z = float(view[0]), float(view[1]), float(view[2])
    ax, ay, az = y, -x, 0.0  # view x (0, 0, 1)
    if ax * ax + ay * ay < 1e-12:
        ax, ay, az = 0.0, z, -y  # view x (1, 0, 0): looking straight up or down
    k = 1.0 / math.sqrt(ax * ax + ay * ay + az * az)
    ax, ay, az = ax * k, ay * k, az * k
    up = (ay * z - az * y, az * x - ax * z, ax * y - ay * x)  # across x view
    return np.array((ax, ay, az)), np.array(up)
