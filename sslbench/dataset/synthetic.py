"""A fast, numpy-only generator of box scenes in a bin, for tests and benchmarks of every stage.

Each episode is a bin (floor and walls, the empty-bin background) with a few boxes, some with
tilted tops. An attempt picks a pixel (mostly on boxes) and an approach (mostly near the surface
normal). The reward is 1 when the pixel lies inside a box's visible top face, away from its edges,
and the cup approaches within ``SEAL_ANGLE_DEG`` of that face's normal; a successful grasp removes
the box, and an emptied bin is refilled. With ``with_gt`` each attempt also carries ``gt_q`` (1 on
graspable top faces for the head-on action) and ``gt_action`` (the head-on Euler angles).
"""

from __future__ import annotations

import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sslbench.dataset.schema import Attempt, CameraMeta, DatasetMeta, Episode, Intrinsics, SourceMeta
from sslbench.geometry import approach_direction, normal_to_euler

BIN_SIZE_M = 0.5  # the heightmap spans 0.5 m along its wider axis
WALL_HEIGHT_M = 0.1
WALL_WIDTH_M = 0.02
SEAL_ANGLE_DEG = 20.0  # the cup seals when its axis is within this angle of the face normal
FLAT_ANGLE_DEG = 5.0  # a pixel is on a flat face when its normal is within this angle of the face's
EDGE_MARGIN_M = 0.01  # graspable pixels are this far inside a box's footprint
EULER_LOW = np.array([-math.pi / 4, -math.pi / 4, -math.pi])
EULER_HIGH = np.array([math.pi / 4, math.pi / 4, math.pi])


@dataclass
class Scene:
    """The per-box rasters of one bin: heights (K, H, W) (-inf outside), interior masks, face normals."""

    box_height: np.ndarray  # (K, H, W) float64, -inf outside the footprint
    interior: np.ndarray  # (K, H, W) bool, inside the footprint by EDGE_MARGIN_M
    face_normal: np.ndarray  # (K, 3) unit normal of each top face
    color: np.ndarray  # (K, 3) uint8 albedo


def synthetic_meta(resolution: tuple[int, int], seed: int, noise: dict | None, **generator) -> DatasetMeta:
    """Metadata of a synthetic bin: bounds centred on the origin, a top-down camera 1 m above."""
    h, w = resolution
    ps = BIN_SIZE_M / max(h, w)
    bounds = [[-w * ps / 2, w * ps / 2], [-h * ps / 2, h * ps / 2], [0.0, 0.3]]
    extrinsics = [[1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 1.0], [0.0, 0.0, 0.0, 1.0]]
    camera = CameraMeta(intrinsics=Intrinsics(width=640, height=480, fx=600.0, fy=600.0, cx=320.0, cy=240.0),
                        extrinsics=extrinsics)
    source = SourceMeta(kind="simulation", generator={"name": "sslbench.dataset.synthetic", "seed": seed, **generator})
    return DatasetMeta(resolution=[h, w], bounds=bounds, pixel_size=ps, camera=camera, source=source,
                       object_set=["box"], noise=noise)


def pixel_grid(meta: DatasetMeta) -> tuple[np.ndarray, np.ndarray]:
    """World x (H, W) and y (H, W) of the pixel centres (col is +x, row is +y)."""
    h, w = meta.shape
    b, ps = meta.bounds, meta.pixel_size
    x = b[0][0] + (np.arange(w) + 0.5) * ps
    y = b[1][0] + (np.arange(h) + 0.5) * ps
    return np.meshgrid(x, y)


def empty_bin(meta: DatasetMeta, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The empty bin: (color uint8 (H,W,3), height float64 (H,W)) with walls along the border."""
    h, w = meta.shape
    wall = max(1, int(round(WALL_WIDTH_M / meta.pixel_size)))
    rows, cols = np.ogrid[:h, :w]
    on_wall = (rows < wall) | (rows >= h - wall) | (cols < wall) | (cols >= w - wall)
    height = np.where(on_wall, WALL_HEIGHT_M, 0.0)
    floor = np.array([120, 118, 112]) + rng.integers(-10, 11, size=3)
    color = np.where(on_wall[..., None], floor * 0.6, floor).astype(np.uint8)
    return color, height


def random_scene(meta: DatasetMeta, rng: np.random.Generator) -> Scene:
    """3 to 6 boxes of random footprint, yaw, height and (for some) tilted tops."""
    x, y = pixel_grid(meta)
    k = int(rng.integers(3, 7))
    half_x, half_y = (meta.bounds[0][1] - meta.bounds[0][0]) / 2, (meta.bounds[1][1] - meta.bounds[1][0]) / 2
    margin = WALL_WIDTH_M + 0.06
    cx = rng.uniform(-half_x + margin, half_x - margin, k)[:, None, None]
    cy = rng.uniform(-half_y + margin, half_y - margin, k)[:, None, None]
    sx = rng.uniform(0.05, 0.14, k)[:, None, None] / 2
    sy = rng.uniform(0.05, 0.14, k)[:, None, None] / 2
    yaw = rng.uniform(0, math.pi, k)[:, None, None]
    top = rng.uniform(0.03, 0.10, k)[:, None, None]
    tilt = np.where(rng.random(k) < 0.4, np.radians(rng.uniform(10, 30, k)), 0.0)
    phi = rng.uniform(-math.pi, math.pi, k)
    gx, gy = np.tan(tilt) * np.cos(phi), np.tan(tilt) * np.sin(phi)  # dz/dx, dz/dy of each top face
    dx, dy = x[None] - cx, y[None] - cy
    u = np.cos(yaw) * dx + np.sin(yaw) * dy
    v = -np.sin(yaw) * dx + np.cos(yaw) * dy
    inside = (np.abs(u) <= sx) & (np.abs(v) <= sy)
    edge = max(EDGE_MARGIN_M, 1.5 * meta.pixel_size)
    interior = (np.abs(u) <= sx - edge) & (np.abs(v) <= sy - edge)
    plane = np.maximum(top + gx[:, None, None] * dx + gy[:, None, None] * dy, 0.01)
    face_normal = np.stack([-gx, -gy, np.ones(k)], axis=1)
    face_normal /= np.linalg.norm(face_normal, axis=1, keepdims=True)
    color = rng.integers(30, 236, size=(k, 3)).astype(np.uint8)
    return Scene(np.where(inside, plane, -np.inf), interior, face_normal, color)


def normals_from_height(height: np.ndarray, pixel_size: float) -> np.ndarray:
    """Unit normals (H, W, 3) of a height map: ``(-dh/dx, -dh/dy, 1)`` normalized (col +x, row +y)."""
    dh_drow, dh_dcol = np.gradient(height, pixel_size)
    n = np.stack([-dh_dcol, -dh_drow, np.ones_like(height)], axis=-1)
    return (n / np.linalg.norm(n, axis=-1, keepdims=True)).astype(np.float32)


def render(scene: Scene, alive: np.ndarray, bg_color: np.ndarray, bg_height: np.ndarray, pixel_size: float):
    """Height, color, normals, visible box index (-1 for background) and graspable mask of a state."""
    heights = np.where(alive[:, None, None], scene.box_height, -np.inf)
    top = heights.max(axis=0)
    visible = np.where(top > bg_height, heights.argmax(axis=0), -1)
    height = np.maximum(top, bg_height)
    normals = normals_from_height(height, pixel_size)
    on_box = visible >= 0
    idx = np.maximum(visible, 0)
    albedo = np.where(on_box[..., None], scene.color[idx], bg_color).astype(np.float32)
    shade = 0.55 + 0.45 * normals[..., 2:3]
    color = np.clip(albedo * shade, 0, 255).astype(np.uint8)
    face = scene.face_normal[idx]
    flat = np.einsum("hwi,hwi->hw", normals, face) >= math.cos(math.radians(FLAT_ANGLE_DEG))
    interior = np.take_along_axis(scene.interior, idx[None], axis=0)[0]
    graspable = on_box & interior & flat
    return height, color, normals, visible, graspable


def grasp_reward(pixel: tuple[int, int], euler: np.ndarray, graspable: np.ndarray, visible: np.ndarray,
                 face_normal: np.ndarray) -> int:
    """1 when the pixel is graspable and the cup axis is within SEAL_ANGLE_DEG of the face normal."""
    r, c = pixel
    if not graspable[r, c]:
        return 0
    axis = -approach_direction(euler)
    return int(float(axis @ face_normal[visible[r, c]]) >= math.cos(math.radians(SEAL_ANGLE_DEG)))


def sample_action(rng: np.random.Generator, normals: np.ndarray, visible: np.ndarray):
    """A pixel (mostly on a box) and Euler angles (mostly near head-on, clipped to the action range)."""
    h, w = visible.shape
    on_box = np.flatnonzero(visible.ravel() >= 0)
    if on_box.size and rng.random() < 0.7:
        flat = int(rng.choice(on_box))
    else:
        flat = int(rng.integers(h * w))
    r, c = divmod(flat, w)
    if rng.random() < 0.6:
        euler = normal_to_euler(normals[r, c]) + rng.normal(0.0, [0.12, 0.12, 0.3])
    else:
        euler = rng.uniform(EULER_LOW, EULER_HIGH)
    euler = np.clip(euler, EULER_LOW, EULER_HIGH)
    return (r, c), euler.astype(np.float32)


def synthetic_episode(meta: DatasetMeta, episode: int, attempts: int, seed: int, with_gt: bool,
                      noise: dict | None) -> Episode:
    """One bin of ``attempts`` attempts, deterministic in (seed, episode); noise has its own stream."""
    scene_seed = int(np.random.default_rng([seed, episode]).integers(2**31))
    rng = np.random.default_rng(scene_seed)
    noise_rng = np.random.default_rng([scene_seed, 1])
    ps = meta.pixel_size
    bg_color, bg_height = empty_bin(meta, rng)
    scene = random_scene(meta, rng)
    alive = np.ones(len(scene.face_normal), dtype=bool)
    records = []
    for step in range(attempts):
        if not alive.any():
            scene = random_scene(meta, rng)
            alive = np.ones(len(scene.face_normal), dtype=bool)
        height, color, normals, visible, graspable = render(scene, alive, bg_color, bg_height, ps)
        pixel, euler = sample_action(rng, normals, visible)
        reward = grasp_reward(pixel, euler, graspable, visible, scene.face_normal)
        gt_q = graspable.astype(np.float32) if with_gt else None
        gt_action = normal_to_euler(normals).astype(np.float32) if with_gt else None
        height, color, normals = add_noise(height, color, normals, ps, noise, noise_rng)
        records.append(Attempt(color=color, height=height.astype(np.float32), normals=normals, pixel=pixel,
                               euler=euler, reward=reward, gt_q=gt_q, gt_action=gt_action,
                               extras={"boxes_left": int(alive.sum())}))
        if reward:
            alive[visible[pixel]] = False
    bg_h, bg_c, _ = add_noise(bg_height, bg_color, None, ps, noise, noise_rng)
    return Episode(episode_id=f"synthetic-{seed}-{episode:05d}", scene_seed=scene_seed, background_color=bg_c,
                   background_height=bg_h.astype(np.float32), attempts=records)


def add_noise(height: np.ndarray, color: np.ndarray, normals: np.ndarray | None, pixel_size: float,
              noise: dict | None, rng: np.random.Generator):
    """Sensor-like noise: Gaussian height and color noise; normals recomputed from the noisy height."""
    if not noise:
        return height, color, normals
    height = height + rng.normal(0.0, noise.get("height_std_m", 0.0), height.shape)
    color = np.clip(color + rng.normal(0.0, noise.get("color_std", 0.0), color.shape), 0, 255).astype(np.uint8)
    if normals is not None:
        normals = normals_from_height(height, pixel_size)
    return height, color, normals


def make_synthetic_dataset(path: str | os.PathLike, episodes: int, attempts_per_episode: int,
                           resolution: int | tuple[int, int] | list[int], seed: int, with_gt: bool = False,
                           noise: dict | None = None, progress: bool = False) -> Path:
    """Write a synthetic dataset of ``episodes`` bins x ``attempts_per_episode`` attempts to ``path``.

    ``noise``, e.g. ``{"height_std_m": 0.001, "color_std": 2.0}``, adds sensor-like noise.
    Returns the dataset path.
    """
    from sslbench.dataset.store import DatasetStore

    hw = (int(resolution), int(resolution)) if isinstance(resolution, (int, np.integer)) else tuple(map(int, resolution))
    meta = synthetic_meta(hw, seed, noise, episodes=episodes, attempts_per_episode=attempts_per_episode,
                          with_gt=with_gt)
    existed = Path(path).is_dir()  # an empty folder (DatasetStore.create refuses any other)
    store = DatasetStore.create(path, meta)
    from sslbench.progress import progress as progress_bar

    try:
        with progress_bar(enabled=progress) as bar:
            for e in bar.track(range(episodes), description="synthetic episodes"):
                store.append_episode(synthetic_episode(meta, e, attempts_per_episode, seed, with_gt, noise))
    except BaseException:  # no half-made dataset left behind: a rerun starts afresh
        store.close()
        shutil.rmtree(path, ignore_errors=True)
        if existed:
            Path(path).mkdir()
        raise
    store.close()
    return Path(path)
