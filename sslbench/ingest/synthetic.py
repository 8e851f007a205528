"""Synthetic camera frames of boxes on a floor (exact ray casting), for the ingest tests and benchmark.

No simulator needed: a pinhole camera (OpenCV axes) looks at axis-aligned boxes standing on the plane
``z = floor_z``; every pixel's ray is intersected with the floor and each box (slab method), vectorized
over pixels.
"""

from __future__ import annotations

import numpy as np


def look_down_camera(width: int, height: int, fov_deg: float, position) -> tuple[dict, np.ndarray]:
    """Intrinsics and 4x4 camera-to-world extrinsics of a camera at ``position`` looking straight down.

    Camera x is world +x and camera y (image down) is world -y, so the optical axis is world -z.
    """
    f = 0.5 * width / np.tan(np.deg2rad(fov_deg) / 2)
    intrinsics = {"width": int(width), "height": int(height), "fx": float(f), "fy": float(f),
                  "cx": (width - 1) / 2.0, "cy": (height - 1) / 2.0}
    ext = np.eye(4)
    ext[:3, :3] = np.diag([1.0, -1.0, -1.0])
    ext[:3, 3] = np.asarray(position, dtype=np.float64)
    return intrinsics, ext


def look_at_camera(width: int, height: int, fov_deg: float, position, target) -> tuple[dict, np.ndarray]:
    """Intrinsics and camera-to-world extrinsics of a camera at ``position`` looking at ``target``.

    Image right is horizontal (perpendicular to world z); the view must not be vertical.
    """
    intrinsics, _ = look_down_camera(width, height, fov_deg, position)
    pos = np.asarray(position, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - pos
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    ext = np.eye(4)
    ext[:3, :3] = np.stack([x, y, z], axis=1)
    ext[:3, 3] = pos
    return intrinsics, ext


def random_boxes(rng: np.random.Generator, n: int, bounds, size=(0.03, 0.08), tall=(0.02, 0.08)) -> list[dict]:
    """``n`` random axis-aligned boxes ``{lo, hi, color}`` standing on the floor inside ``bounds``."""
    b = np.asarray(bounds, dtype=np.float64)
    boxes = []
    for _ in range(n):
        half = rng.uniform(*size, size=2) / 2
        centre = rng.uniform(b[:2, 0] + half, b[:2, 1] - half)
        top = b[2, 0] + rng.uniform(*tall)
        boxes.append({"lo": np.array([*(centre - half), b[2, 0]]), "hi": np.array([*(centre + half), top]),
                      "color": rng.integers(30, 255, size=3).astype(np.uint8)})
    return boxes


def render(intrinsics: dict, extrinsics, boxes: list[dict], floor_z: float = 0.0,
           floor_color=(90, 90, 90), pixel_rays: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(color uint8 (h,w,3), depth float32 metres (h,w))`` of the boxes on the floor.

    ``pixel_rays`` ``(h, w, 2)``: each pixel's normalized image coordinates ``(x/z, y/z)`` instead of
    the pinhole's (a lens with distortion: ``cv2.undistortPoints`` of the pixel grid)."""
    w, h = intrinsics["width"], intrinsics["height"]
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    if pixel_rays is None:
        xy = np.stack([(u - intrinsics["cx"]) / intrinsics["fx"], (v - intrinsics["cy"]) / intrinsics["fy"]], -1)
    else:
        xy = np.asarray(pixel_rays, dtype=np.float64)
    ray_cam = np.concatenate([xy, np.ones_like(u)[..., None]], axis=-1)  # z_cam = 1: the ray parameter is the depth
    t = np.asarray(extrinsics, dtype=np.float64)
    d = ray_cam @ t[:3, :3].T
    o = t[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(d[..., 2] < 0, (floor_z - o[2]) / d[..., 2], np.inf)
        color = np.empty((h, w, 3), dtype=np.uint8)
        color[:] = np.asarray(floor_color, dtype=np.uint8)
        for box in boxes:
            t0 = (box["lo"] - o) / d
            t1 = (box["hi"] - o) / d
            near = np.nanmax(np.minimum(t0, t1), axis=-1)
            far = np.nanmin(np.maximum(t0, t1), axis=-1)
            hit = (near <= far) & (near > 0) & (near < depth)
            depth = np.where(hit, near, depth)
            color[hit] = box["color"]
    depth = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
    return color, depth
