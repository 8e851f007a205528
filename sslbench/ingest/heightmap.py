"""Orthographic heightmaps from a pinhole camera frame (Ravens-style), shared by ingest and the simulator.

Conventions (see :mod:`sslbench.geometry`):

* Camera frame: OpenCV pinhole axes, x right, y down, z forward (along the optical axis). Pixel
  ``(u, v) = (col, row)`` of the camera image sees the point ``((u - cx) z / fx, (v - cy) z / fy, z)``,
  with integer ``u, v`` at pixel centres (as OpenCV calibrates them).
* ``extrinsics`` is the 4x4 camera-to-world transform: ``p_world = R @ p_cam + t``.
* ``bounds`` is ``[[x0, x1], [y0, y1], [z0, z1]]`` in metres; heightmap ``col`` is world +x, ``row`` is
  world +y, cell ``(row, col)`` covers ``[x0 + col * s, x0 + (col + 1) * s) x [y0 + row * s, ...)``.
* Height is metres above ``z0``; in each cell the highest point wins and gives the cell its colour.

Cells that no point falls into (occlusion, depth holes, a camera coarser than the heightmap) take the
height and colour of the nearest observed cell (Euclidean distance in cells, exact, via
``scipy.ndimage.distance_transform_edt``). A frame with no point inside the bounds gives a flat zero map.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np
from scipy import ndimage

from sslbench.errors import UserError

INTRINSICS_KEYS = ("width", "height", "fx", "fy", "cx", "cy")


def heightmap_shape(bounds, pixel_size: float) -> tuple[int, int]:
    """``(H, W)`` of the heightmap of ``bounds`` at ``pixel_size`` (rows span y, columns span x)."""
    b = np.asarray(bounds, dtype=np.float64)
    if b.shape != (3, 2) or not np.all(b[:, 1] > b[:, 0]):
        raise UserError(f"bounds must be [[x0,x1],[y0,y1],[z0,z1]] with x0<x1, y0<y1, z0<z1, got {b.tolist()}")
    if not pixel_size > 0:
        raise UserError(f"pixel_size must be positive, got {pixel_size}")
    h = int(round((b[1, 1] - b[1, 0]) / pixel_size))
    w = int(round((b[0, 1] - b[0, 0]) / pixel_size))
    if h < 1 or w < 1:
        raise UserError(f"bounds {b.tolist()} at pixel_size {pixel_size} give an empty heightmap")
    return h, w


def camera_points(depth: np.ndarray, intrinsics: Mapping[str, float]) -> np.ndarray:
    """Camera-frame points ``(h, w, 3)`` of a depth image in metres (OpenCV axes)."""
    h, w = depth.shape
    u = np.arange(w, dtype=np.float32)
    v = np.arange(h, dtype=np.float32)
    z = depth.astype(np.float32, copy=False)
    x = (u[None, :] - np.float32(intrinsics["cx"])) * (z / np.float32(intrinsics["fx"]))
    y = (v[:, None] - np.float32(intrinsics["cy"])) * (z / np.float32(intrinsics["fy"]))
    return np.stack([x, y, z], axis=-1)


def world_points(depth: np.ndarray, intrinsics: Mapping[str, float], extrinsics) -> np.ndarray:
    """World-frame points ``(h*w, 3)`` float32 of a depth image (camera-to-world ``extrinsics``)."""
    t = np.asarray(extrinsics, dtype=np.float32)
    pts = camera_points(depth, intrinsics).reshape(-1, 3)
    return pts @ t[:3, :3].T + t[:3, 3]


def nearest_fill(values: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """Fill the cells where ``observed`` is False with the value of the nearest observed cell."""
    if observed.all() or not observed.any():
        return values
    _, (rows, cols) = ndimage.distance_transform_edt(~observed, return_distances=True, return_indices=True)
    return values[rows, cols]


def project(color: np.ndarray, depth: np.ndarray, intrinsics: Mapping[str, float], extrinsics,
            bounds, pixel_size: float) -> tuple[np.ndarray, np.ndarray]:
    """Project one camera frame into an orthographic heightmap.

    ``color`` uint8 ``(h, w, 3)``, ``depth`` float metres ``(h, w)`` (0, negative or non-finite = no
    reading), ``intrinsics`` ``{width, height, fx, fy, cx, cy}``, ``extrinsics`` 4x4 camera-to-world.
    Returns ``(color_hm uint8 (H, W, 3), height_hm float32 (H, W))`` with ``(H, W) =
    heightmap_shape(bounds, pixel_size)``; empty cells are filled from the nearest observed cell.
    """
    depth = np.asarray(depth)
    color = np.asarray(color)
    if depth.ndim != 2 or color.shape != depth.shape + (3,):
        raise UserError(f"color {color.shape} and depth {depth.shape} must be (h,w,3) and (h,w)")
    b = np.asarray(bounds, dtype=np.float64)
    hh, ww = heightmap_shape(b, pixel_size)
    pts = world_points(depth, intrinsics, extrinsics)
    rgb = color.reshape(-1, 3)
    col = np.floor((pts[:, 0] - b[0, 0]) / pixel_size).astype(np.int64)
    row = np.floor((pts[:, 1] - b[1, 0]) / pixel_size).astype(np.int64)
    z = pts[:, 2]
    d = depth.reshape(-1)
    keep = ((d > 0) & np.isfinite(d) & (col >= 0) & (col < ww) & (row >= 0) & (row < hh)
            & (z >= b[2, 0]) & (z <= b[2, 1]))
    cell = row[keep] * ww + col[keep]
    zk = (z[keep] - np.float32(b[2, 0])).astype(np.float32)
    height = np.full(hh * ww, -np.inf, dtype=np.float32)
    np.maximum.at(height, cell, zk)
    winner = zk >= height[cell]  # the highest point(s) of each cell; ties share the cell, one colour wins
    colour = np.zeros((hh * ww, 3), dtype=np.uint8)
    colour[cell[winner]] = rgb[keep][winner]
    observed = np.isfinite(height).reshape(hh, ww)
    height = np.where(np.isfinite(height), height, 0.0).astype(np.float32).reshape(hh, ww)
    colour = colour.reshape(hh, ww, 3)
    return nearest_fill(colour, observed), nearest_fill(height, observed)


def normals_from_height(height: np.ndarray, pixel_size: float) -> np.ndarray:
    """Unit surface normals ``(H, W, 3)`` float32, z up, from a heightmap (central differences).

    Columns are world +x and rows world +y, so ``n ~ (-dh/dx, -dh/dy, 1)`` with
    ``dh/dx = d height / d col / pixel_size``.
    """
    h = np.asarray(height, dtype=np.float32)
    if min(h.shape) < 2:
        return np.broadcast_to(np.array([0, 0, 1], np.float32), h.shape + (3,)).copy()
    dy, dx = np.gradient(h, pixel_size)
    n = np.stack([-dx, -dy, np.ones_like(h)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return n.astype(np.float32, copy=False)
