"""Hand-made RGB-D frames for the perception tests: a camera 1 m above the bench top looking straight
down, and the depth it sees of cuboids standing on the bench (no renderer needed)."""

from __future__ import annotations

import numpy as np

from common.layout import PICKING_V1
from proto import CameraInfo, Header, Pose

TABLE = PICKING_V1.table_height_m
DOWN = CameraInfo(header=Header(), camera_id="top", width_px=160, height_px=120, fx_px=200.0, fy_px=200.0,
                  cx_px=80.0, cy_px=60.0,
                  camera_to_parent=Pose(position_m=(0.0, 0.0, TABLE + 1.0), orientation_xyzw=(1.0, 0.0, 0.0, 0.0)))  # fmt: skip
"""Optical z = world -z, optical x = world x, optical y = world -y; 200 px a metre at the bench top."""


def depth_of_slabs(slabs: list[tuple[tuple[float, float], tuple[float, float, float], float]]) -> np.ndarray:
    """The depth image (mm) DOWN sees of cuboids ((x, y) centre, (length, width, height), yaw) standing on
    the bench: each one's top inside its footprint (the highest where they overlap), the bench elsewhere
    (looking straight down, no side shows)."""
    u, v = np.meshgrid(np.arange(DOWN.width_px, dtype=float), np.arange(DOWN.height_px, dtype=float))
    depth = np.ones_like(u)
    for (cx, cy), (length, width, height), yaw in slabs:
        top = 1.0 - height
        x, y = (u - DOWN.cx_px) / DOWN.fx_px * top, -(v - DOWN.cy_px) / DOWN.fy_px * top
        dx, dy = x - cx, y - cy
        along, across = dx * np.cos(yaw) + dy * np.sin(yaw), -dx * np.sin(yaw) + dy * np.cos(yaw)
        inside = (np.abs(along) <= length / 2) & (np.abs(across) <= width / 2)
        depth = np.where(inside, np.minimum(depth, top), depth)
    return np.rint(depth * 1000).astype(np.uint16)


def project(xyz: tuple[float, float, float]) -> tuple[float, float]:
    """The pixel (u, v) of a world point in DOWN's image."""
    z = TABLE + 1.0 - xyz[2]
    return DOWN.cx_px + DOWN.fx_px * xyz[0] / z, DOWN.cy_px - DOWN.fy_px * xyz[1] / z
