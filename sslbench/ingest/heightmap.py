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
height and colour of the nearest observed cell (Euclidean distance in cells, OpenCV's distance
transform). A frame with no point inside the bounds gives a flat zero map.
"""

from __future__ import annotations

from typing import Mapping

import cv2
import numpy as np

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


def camera_rays(intrinsics: Mapping[str, float], rotation: np.ndarray) -> tuple[np.ndarray, ...]:
    """World-frame ray directions ``(dx, dy, dz)``, each ``(h, w)`` float32, scaled so that the point
    at depth ``z`` of pixel ``(v, u)`` is ``t + z * (dx, dy, dz)[v, u]``."""
    w, h = int(intrinsics["width"]), int(intrinsics["height"])
    a = ((np.arange(w, dtype=np.float32) - np.float32(intrinsics["cx"])) / np.float32(intrinsics["fx"]))[None, :]
    b = ((np.arange(h, dtype=np.float32) - np.float32(intrinsics["cy"])) / np.float32(intrinsics["fy"]))[:, None]
    r = rotation.astype(np.float32)
    return tuple(r[i, 0] * a + r[i, 1] * b + r[i, 2] for i in range(3))


def world_points(depth: np.ndarray, intrinsics: Mapping[str, float], extrinsics) -> np.ndarray:
    """World-frame points ``(h, w, 3)`` float32 of a depth image (camera-to-world ``extrinsics``)."""
    t = np.asarray(extrinsics, dtype=np.float64)
    z = np.asarray(depth, dtype=np.float32)
    rays = camera_rays(intrinsics, t[:3, :3])
    return np.stack([np.float32(t[i, 3]) + z * rays[i] for i in range(3)], axis=-1)


def nearest_fill(maps: list[np.ndarray], observed: np.ndarray) -> list[np.ndarray]:
    """Fill the cells where ``observed`` is False with the values of the nearest observed cell.

    OpenCV's distance transform with per-pixel labels (L2, 5x5 mask) labels every cell with its
    nearest observed cell, numbered in row-major order from 1.
    """
    if observed.all() or not observed.any():
        return maps
    _, labels = cv2.distanceTransformWithLabels((~observed).astype(np.uint8), cv2.DIST_L2, 5,
                                                labelType=cv2.DIST_LABEL_PIXEL)
    nearest = np.flatnonzero(observed)[labels.ravel() - 1]
    return [_rows(m, observed.size)[nearest].view(m.dtype).reshape(m.shape) for m in maps]


def _rows(m: np.ndarray, n: int) -> np.ndarray:
    """``m`` as ``n`` items, one per cell (or pixel): a cell's channels are one opaque item, since
    numpy gathers and scatters 1-D arrays of items much faster than rows of a 2-D array."""
    m = np.ascontiguousarray(m)
    size = m.size // n * m.itemsize
    return m.reshape(n) if m.size == n else m.reshape(-1).view(np.dtype((np.void, size)))


class Projector:
    """What :func:`project` precomputes for one camera, bounds and pixel size.

    The world-frame rays of every camera pixel, and the pixels whose ray (at any positive depth)
    passes through the bounds, grown by ``MARGIN_M`` so that no float32 rounding can leave a point
    out; the pixels that can never land in the heightmap (few for a top-down camera over tall
    bounds, most for one that sees far past the bin) are not looked at again. The points of the pixels kept get exactly the arithmetic and the
    bounds test that they would get over the whole image, in the same (row-major) order, so the
    heightmap is the same as without the preselection.
    """

    MARGIN_M = 1e-4

    def __init__(self, intrinsics: Mapping[str, float], extrinsics, bounds, pixel_size: float):
        b = np.asarray(bounds, dtype=np.float64)
        self.shape = heightmap_shape(b, pixel_size)
        self.size = (int(intrinsics["height"]), int(intrinsics["width"]))
        t = np.asarray(extrinsics, dtype=np.float64)
        rays = camera_rays(intrinsics, t[:3, :3])
        origin = t[:3, 3] - b[:, 0]  # relative to the bounds' lower corner
        extent = b[:, 1] - b[:, 0]
        near = np.zeros(rays[0].size)
        far = np.full(rays[0].size, np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            for i in range(3):
                r = rays[i].ravel().astype(np.float64)
                lo = (-self.MARGIN_M - origin[i]) / r
                hi = (extent[i] + self.MARGIN_M - origin[i]) / r
                inside = (origin[i] >= -self.MARGIN_M) & (origin[i] <= extent[i] + self.MARGIN_M)
                t0 = np.where(r == 0, np.where(inside, -np.inf, np.inf), np.minimum(lo, hi))
                t1 = np.where(r == 0, np.where(inside, np.inf, -np.inf), np.maximum(lo, hi))
                near = np.maximum(near, t0)
                far = np.minimum(far, t1)
        self.pixels = np.flatnonzero(near <= far)
        self.rays = tuple(np.ascontiguousarray(r.ravel()[self.pixels]) for r in rays)
        self.origin = tuple(np.float32(t[i, 3] - b[i, 0]) for i in range(3))
        self.extent = tuple(np.float32(e) for e in extent)
        self.inv = np.float32(1.0 / pixel_size)

    def __call__(self, color: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        hh, ww = self.shape
        dx, dy, dz = self.rays
        d = depth.ravel()[self.pixels]
        with np.errstate(invalid="ignore"):
            x = self.origin[0] + d * dx
            y = self.origin[1] + d * dy
            z = self.origin[2] + d * dz
            keep = ((d > 0) & (x >= 0) & (x < self.extent[0]) & (y >= 0) & (y < self.extent[1])
                    & (z >= 0) & (z <= self.extent[2]))
        sub = np.flatnonzero(keep)
        idx = self.pixels[sub]
        col = np.minimum((x[sub] * self.inv).astype(np.intp), ww - 1)  # non-negative: truncation is floor
        row = np.minimum((y[sub] * self.inv).astype(np.intp), hh - 1)
        cell = row * ww + col
        zk = z[sub]
        height = np.full(hh * ww, -np.inf, dtype=np.float32)
        np.maximum.at(height, cell, zk)
        winner = np.flatnonzero(zk >= height[cell])  # the highest point(s) of each cell; on a tie one colour wins
        colour = np.zeros((hh * ww, 3), dtype=np.uint8)
        _rows(colour, hh * ww)[cell[winner]] = _rows(color, color.shape[0] * color.shape[1])[idx[winner]]
        observed = np.isfinite(height)
        height[~observed] = 0.0
        colour, height = nearest_fill([colour.reshape(hh, ww, 3), height.reshape(hh, ww)],
                                      observed.reshape(hh, ww))
        return colour, height


_PROJECTORS: dict = {}


def projector(intrinsics: Mapping[str, float], extrinsics, bounds, pixel_size: float) -> Projector:
    """The :class:`Projector` of this camera and geometry (the last few are kept)."""
    key = (tuple(float(intrinsics[k]) for k in INTRINSICS_KEYS), np.asarray(extrinsics, np.float64).tobytes(),
           np.asarray(bounds, np.float64).tobytes(), float(pixel_size))
    p = _PROJECTORS.get(key)
    if p is None:
        if len(_PROJECTORS) >= 8:
            _PROJECTORS.pop(next(iter(_PROJECTORS)))
        p = _PROJECTORS[key] = Projector(intrinsics, extrinsics, bounds, pixel_size)
    return p


def project(color: np.ndarray, depth: np.ndarray, intrinsics: Mapping[str, float], extrinsics,
            bounds, pixel_size: float, rays: tuple[np.ndarray, ...] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Project one camera frame into an orthographic heightmap.

    ``color`` uint8 ``(h, w, 3)``, ``depth`` float metres ``(h, w)`` (0, negative or non-finite = no
    reading), ``intrinsics`` ``{width, height, fx, fy, cx, cy}``, ``extrinsics`` 4x4 camera-to-world.
    Returns ``(color_hm uint8 (H, W, 3), height_hm float32 (H, W))`` with ``(H, W) =
    heightmap_shape(bounds, pixel_size)``; empty cells are filled from the nearest observed cell.
    ``rays`` is accepted for compatibility and not needed: the rays and the pixels that can land in
    the bounds are computed once per camera and geometry (:func:`projector`).
    """
    depth = np.asarray(depth, dtype=np.float32)
    color = np.asarray(color)
    if depth.ndim != 2 or color.shape != depth.shape + (3,):
        raise UserError(f"color {color.shape} and depth {depth.shape} must be (h,w,3) and (h,w)")
    if depth.shape != (int(intrinsics["height"]), int(intrinsics["width"])):
        raise UserError(f"depth {depth.shape[1]}x{depth.shape[0]} disagrees with the intrinsics "
                        f"{intrinsics['width']}x{intrinsics['height']}")
    return projector(intrinsics, extrinsics, bounds, pixel_size)(color, depth)


#: Normal smoothing methods (``DatasetMeta.projection.normal_smoothing``).
SMOOTHING_METHODS = ("none", "bilateral")


def smooth_height(height: np.ndarray, kernel_px: int = 5, sigma_m: float = 0.005) -> np.ndarray:
    """Edge-preserving smoothing of a heightmap: OpenCV's bilateral filter over a ``kernel_px`` disc.

    Each cell becomes the mean of the cells within ``kernel_px // 2`` of it, weighted by
    ``exp(-dh^2 / (2 sigma_m^2))`` of their height difference ``dh`` (and nearly uniformly in
    space), so sensor noise of a few millimetres averages out while a step of a centimetre or more
    (an object's edge) is left sharp.
    """
    h = np.ascontiguousarray(height, dtype=np.float32)
    if min(h.shape) < 2:
        return h.copy()
    return cv2.bilateralFilter(h, int(kernel_px), float(sigma_m), float(kernel_px))


def normals_from_height(height: np.ndarray, pixel_size: float, smoothing=None) -> np.ndarray:
    """Unit surface normals ``(H, W, 3)`` float32, z up, from a heightmap (central differences).

    Columns are world +x and rows world +y, so ``n ~ (-dh/dx, -dh/dy, 1)`` with
    ``dh/dx = d height / d col / pixel_size``. ``smoothing`` (a dataset's ``meta.projection``:
    ``normal_smoothing``, ``smoothing_kernel_px``, ``smoothing_sigma_m``) first smooths the height
    with :func:`smooth_height` when its method is ``"bilateral"``; None or ``"none"``: the normals
    of the height as it is (what the simulator's policies use).
    """
    h = np.asarray(height, dtype=np.float32)
    method = getattr(smoothing, "normal_smoothing", "none") if smoothing is not None else "none"
    if method not in SMOOTHING_METHODS:
        raise UserError(f"normal smoothing {method!r} is not one of {', '.join(SMOOTHING_METHODS)}")
    if method == "bilateral":
        h = smooth_height(h, smoothing.smoothing_kernel_px, smoothing.smoothing_sigma_m)
    if min(h.shape) < 2:
        return np.broadcast_to(np.array([0, 0, 1], np.float32), h.shape + (3,)).copy()
    dy, dx = np.gradient(h, pixel_size)
    inv = 1.0 / np.sqrt(dx * dx + dy * dy + 1.0)
    return np.stack([-dx * inv, -dy * inv, inv], axis=-1).astype(np.float32, copy=False)
