"""Top-down RGB-D camera: RealSense-D415-like intrinsics scaled to a small render, PyBullet's CPU renderer.

The D415 depth stream (1280x720, 65 degrees horizontal field of view) has ``fx ~ fy ~ 1005`` px; the
simulated camera keeps that focal length per pixel at ``width`` (320 by default, fx = 251) with a 4:3
image, looking straight down from ``CAMERA_HEIGHT`` above the bin floor. Extrinsics are camera-to-world
with OpenCV axes (x right, y down, z forward): the image's right is world +x and its top is world +y.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from sslbench.config import StrictModel
from sslbench.logger import CameraInfo

D415_FX_PER_WIDTH = 1005.0 / 1280.0
CAMERA_HEIGHT = 0.60  # m above the bin floor
NEAR, FAR = 0.1, 2.0


class NoiseConfig(StrictModel):
    """Depth noise model: Gaussian noise growing with depth squared (stereo-like), plus missing depth
    (random holes and dropped readings at depth discontinuities)."""

    depth_sigma: float = 0.001  # m at 1 m; scaled by depth^2
    missing_fraction: float = 0.01  # fraction of pixels dropped at random
    edge_dropout: float = 0.5  # probability of dropping a pixel at a depth step > edge_step
    edge_step: float = 0.01  # m


def make_camera(width: int = 320, height: int = 240, camera_height: float = CAMERA_HEIGHT) -> CameraInfo:
    """The top-down camera centred over the bin."""
    f = D415_FX_PER_WIDTH * width
    ext = np.eye(4)
    ext[:3, :3] = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    ext[:3, 3] = [0.0, 0.0, camera_height]
    return CameraInfo(width, height, f, f, (width - 1) / 2, (height - 1) / 2, ext)


def render(client: int, cam: CameraInfo, segmentation: bool = False):
    """Render ``(color uint8 (h,w,3), depth float32 metres (h,w))`` (+ segmentation int32 if asked)."""
    eye = cam.extrinsics[:3, 3]
    forward = cam.extrinsics[:3, 2]
    up = -cam.extrinsics[:3, 1]
    view = p.computeViewMatrix(eye.tolist(), (eye + forward).tolist(), up.tolist())
    fov = float(np.degrees(2 * np.arctan(cam.height / 2 / cam.fy)))
    proj = p.computeProjectionMatrixFOV(fov, cam.width / cam.height, NEAR, FAR)
    flags = 0 if segmentation else p.ER_NO_SEGMENTATION_MASK
    _, _, rgba, zbuf, seg = p.getCameraImage(cam.width, cam.height, view, proj, renderer=p.ER_TINY_RENDERER,
                                             flags=flags, shadow=0, physicsClientId=client)
    rgba = np.asarray(rgba, dtype=np.uint8).reshape(cam.height, cam.width, 4)
    zbuf = np.asarray(zbuf, dtype=np.float32).reshape(cam.height, cam.width)
    depth = (FAR * NEAR / (FAR - (FAR - NEAR) * zbuf)).astype(np.float32)
    color = np.ascontiguousarray(rgba[..., :3])
    if segmentation:
        return color, depth, np.asarray(seg, dtype=np.int32).reshape(cam.height, cam.width)
    return color, depth


def add_depth_noise(depth: np.ndarray, cfg: NoiseConfig, rng: np.random.Generator) -> np.ndarray:
    """Noisy depth: Gaussian noise (sigma * depth^2), random holes and dropouts at depth steps (0 = missing)."""
    d = depth + rng.normal(0.0, 1.0, depth.shape).astype(np.float32) * np.float32(cfg.depth_sigma) * depth ** 2
    step = np.zeros(depth.shape, dtype=bool)
    step[:, 1:] |= np.abs(np.diff(depth, axis=1)) > cfg.edge_step
    step[1:, :] |= np.abs(np.diff(depth, axis=0)) > cfg.edge_step
    missing = (rng.random(depth.shape) < cfg.missing_fraction) | (step & (rng.random(depth.shape) < cfg.edge_dropout))
    return np.where(missing, np.float32(0.0), d).astype(np.float32)
