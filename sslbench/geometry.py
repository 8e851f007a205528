"""Shared geometric conventions of sslbench (world frame, heightmap pixels, Euler angles).

World frame: z up, the bin floor at z = bounds[2][0].
Heightmap pixels: ``col = floor((x - x_min) / pixel_size)``, ``row = floor((y - y_min) / pixel_size)``;
so the column axis is world +x and the row axis is world +y. A rotation of the image by ``theta``
in the (col, row) plane is a rotation by ``theta`` about world z.

Euler angles ``(roll, pitch, yaw)`` in radians, extrinsic x-y-z (``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``).
At zero angles the suction cup points straight down: the approach direction (the way the cup
travels) is ``R @ (0, 0, -1)``. Rotating the scene about z by ``theta`` adds ``theta`` to yaw.
A cup that approaches a surface with unit normal ``n`` head-on has ``R @ (0, 0, 1) = n``:
``roll = -asin(n_y)``, ``pitch = atan2(n_x, n_z)``, ``yaw = 0`` (:func:`normal_to_euler`).
"""

from __future__ import annotations

import numpy as np


def quaternion_to_matrix(q) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion ``(x, y, z, w)`` (ROS order; normalized here)."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def euler_to_matrix(euler: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` from Euler angles ``(..., 3)`` (extrinsic x-y-z)."""
    euler = np.asarray(euler, dtype=np.float64)
    r, p, y = euler[..., 0], euler[..., 1], euler[..., 2]
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    m = np.empty(euler.shape[:-1] + (3, 3))
    m[..., 0, 0] = cy * cp
    m[..., 0, 1] = cy * sp * sr - sy * cr
    m[..., 0, 2] = cy * sp * cr + sy * sr
    m[..., 1, 0] = sy * cp
    m[..., 1, 1] = sy * sp * sr + cy * cr
    m[..., 1, 2] = sy * sp * cr - cy * sr
    m[..., 2, 0] = -sp
    m[..., 2, 1] = cp * sr
    m[..., 2, 2] = cp * cr
    return m


def matrix_to_euler(m: np.ndarray) -> np.ndarray:
    """Inverse of :func:`euler_to_matrix` (pitch in [-pi/2, pi/2])."""
    m = np.asarray(m, dtype=np.float64)
    pitch = np.arcsin(np.clip(-m[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(m[..., 2, 1], m[..., 2, 2])
    yaw = np.arctan2(m[..., 1, 0], m[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def approach_direction(euler: np.ndarray) -> np.ndarray:
    """Unit vector ``(..., 3)`` along which the cup travels: ``R @ (0, 0, -1)``."""
    return -euler_to_matrix(euler)[..., :, 2]


def normal_to_euler(normals: np.ndarray) -> np.ndarray:
    """Euler angles ``(..., 3)`` that approach a surface of unit normal ``n`` along ``-n`` (yaw 0)."""
    n = np.asarray(normals, dtype=np.float64)
    n = n / np.clip(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12, None)
    roll = -np.arcsin(np.clip(n[..., 1], -1.0, 1.0))
    pitch = np.arctan2(n[..., 0], n[..., 2])
    return np.stack([roll, pitch, np.zeros_like(roll)], axis=-1)


def world_to_pixel(xy: np.ndarray, bounds: np.ndarray, pixel_size: float) -> np.ndarray:
    """Integer ``(row, col)`` of world points ``(..., 2)`` (x, y)."""
    xy = np.asarray(xy, dtype=np.float64)
    bounds = np.asarray(bounds, dtype=np.float64)
    col = np.floor((xy[..., 0] - bounds[0, 0]) / pixel_size).astype(np.int64)
    row = np.floor((xy[..., 1] - bounds[1, 0]) / pixel_size).astype(np.int64)
    return np.stack([row, col], axis=-1)


def pixel_to_world(rc: np.ndarray, bounds: np.ndarray, pixel_size: float) -> np.ndarray:
    """World ``(x, y)`` of pixel centres ``(..., 2)`` (row, col)."""
    rc = np.asarray(rc, dtype=np.float64)
    bounds = np.asarray(bounds, dtype=np.float64)
    x = bounds[0, 0] + (rc[..., 1] + 0.5) * pixel_size
    y = bounds[1, 0] + (rc[..., 0] + 0.5) * pixel_size
    return np.stack([x, y], axis=-1)
