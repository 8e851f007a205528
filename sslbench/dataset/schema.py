"""What one grasp attempt is: the in-memory records and the typed dataset metadata.

An :class:`Attempt` is the paper's sample ``{s, a, r}`` in heightmap space: the 7-channel state
(color, height, normals), the action at one pixel (the pixel and three Euler angles of the suction
approach, see :mod:`sslbench.geometry`) and the 0/1 reward. An :class:`Episode` is one bin: its
empty-bin background, taken before the objects were placed, and the attempts made on it in order.
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from sslbench.config import StrictModel

#: Major version of the on-disk layout. A store with a larger version is refused; version 1 (one chunk
#: per attempt, uint16/int8 arrays, arrays grown in steps of 1024 rows) is converted by
#: ``sslbench dataset upgrade``. Version 2: chunks of 16 attempts, height and normals float32 arrays
#: quantized by a FixedScaleOffset filter, every array as long as the committed count.
SCHEMA_VERSION = 2


#: Heightmaps larger than this are refused (a 100000 x 100000 map would need tens of GiB; collect caps at 512 too).
MAX_RESOLUTION = 512
MIN_RESOLUTION = 8


def check_resolution(value: int, what: str) -> None:
    """A heightmap size given by the user, within MIN_RESOLUTION..MAX_RESOLUTION, or a one-line UserError."""
    from sslbench.errors import UserError

    if not MIN_RESOLUTION <= value <= MAX_RESOLUTION:
        raise UserError(f"{what} {value}: heightmaps must be {MIN_RESOLUTION} to {MAX_RESOLUTION} cells along a side")


@dataclass
class Attempt:
    """One grasp attempt: state, action at one pixel, reward (and optional ground-truth maps)."""

    color: np.ndarray  # uint8 (H, W, 3)
    height: np.ndarray  # float32 (H, W), metres above the bin floor
    normals: np.ndarray  # float32 (H, W, 3), unit vectors, z up
    pixel: tuple[int, int]  # (row, col)
    euler: np.ndarray  # float32 (3,), (roll, pitch, yaw), radians
    reward: int  # 0 or 1
    gt_q: np.ndarray | None = None  # float32 (H, W)
    gt_action: np.ndarray | None = None  # float32 (H, W, 3)
    extras: dict = field(default_factory=dict)  # JSON-able


@dataclass
class Episode:
    """One bin: its empty-bin background and the attempts made on it, in order."""

    episode_id: str
    scene_seed: int
    background_color: np.ndarray  # uint8 (H, W, 3)
    background_height: np.ndarray  # float32 (H, W)
    attempts: list[Attempt] = field(default_factory=list)
    source_log: str | None = None


class Intrinsics(StrictModel):
    """Pinhole intrinsics of the camera the heightmaps were projected from (pixels)."""

    width: int = Field(..., ge=1)
    height: int = Field(..., ge=1)
    fx: float = Field(..., gt=0)
    fy: float = Field(..., gt=0)
    cx: float
    cy: float


class CameraMeta(StrictModel):
    """Intrinsics and the 4x4 camera-to-world extrinsics (OpenCV camera axes)."""

    intrinsics: Intrinsics
    extrinsics: list[list[float]]

    @field_validator("extrinsics")
    @classmethod
    def _four_by_four(cls, v: list[list[float]]) -> list[list[float]]:
        if len(v) != 4 or any(len(row) != 4 for row in v):
            raise ValueError("extrinsics must be a 4x4 matrix")
        return v


class SourceMeta(StrictModel):
    """Where the attempts came from: a simulator (with its settings) or a robot cell."""

    kind: Literal["simulation", "robot"]
    generator: dict[str, Any] | None = None
    cell: str | None = None


class StorageMeta(StrictModel):
    """How height and normals are stored. The defaults stay within 0.05 mm and 0.4 degree.

    ``height="uint16"`` stores ``round((h + height_offset_m) / height_step_m)``;
    ``normals="int8"`` stores ``round(127 * n)`` and renormalizes on read.
    """

    height: Literal["uint16", "float32"] = "uint16"
    height_step_m: float = Field(1e-4, gt=0, le=1e-3, description="uint16 step; error <= step / 2 <= 0.5 mm")
    height_offset_m: float = Field(0.1, ge=0, description="lowest storable height is -offset")
    normals: Literal["int8", "float32"] = "int8"
    zstd_level: int = Field(3, ge=1, le=9, description="Blosc/zstd level of every array")


class ProjectionMeta(StrictModel):
    """How ingest made the normals from the projected height (see ``sslbench.ingest.heightmap``).

    ``normal_smoothing="bilateral"`` smooths the height (OpenCV's bilateral filter over a
    ``smoothing_kernel_px`` disc, height differences weighted with ``smoothing_sigma_m``) before the
    normals are taken; the stored height is the projected one either way. ``"none"``: normals of
    the height as projected. A dataset without ``projection`` was made without smoothing.
    """

    normal_smoothing: Literal["none", "bilateral"] = "none"
    smoothing_kernel_px: int = Field(5, ge=3, le=15, description="odd diameter of the filter, cells")
    smoothing_sigma_m: float = Field(0.005, gt=0, le=0.1, description="height-difference scale, metres")

    @field_validator("smoothing_kernel_px")
    @classmethod
    def _odd(cls, v: int) -> int:
        if v % 2 == 0:
            raise ValueError("smoothing_kernel_px must be odd")
        return v


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _tool_version() -> str:
    from sslbench import __version__

    return __version__


class DatasetMeta(StrictModel):
    """Dataset metadata, stored once at creation. See datasets/README.md."""

    schema_version: int = SCHEMA_VERSION
    resolution: list[int] = Field(..., description="[H, W] of every heightmap")
    bounds: list[list[float]] = Field(..., description="[[x0,x1],[y0,y1],[z0,z1]] metres")
    pixel_size: float = Field(..., gt=0, description="metres per heightmap pixel")
    camera: CameraMeta
    source: SourceMeta
    object_set: list[str] = Field(default_factory=list)
    created: str = Field(default_factory=_now)
    tool_version: str = Field(default_factory=_tool_version)
    noise: dict[str, Any] | None = None
    storage: StorageMeta = Field(default_factory=StorageMeta)
    projection: ProjectionMeta | None = Field(None, description="normal smoothing; absent: none (stored only when set)")

    @field_validator("resolution")
    @classmethod
    def _hw(cls, v: list[int]) -> list[int]:
        if len(v) != 2 or min(v) < 1 or max(v) > MAX_RESOLUTION:
            raise ValueError(f"resolution must be [H, W] with sizes 1 to {MAX_RESOLUTION}")
        return v

    @field_validator("bounds")
    @classmethod
    def _bounds(cls, v: list[list[float]]) -> list[list[float]]:
        if len(v) != 3 or any(len(b) != 2 or b[1] <= b[0] for b in v):
            raise ValueError("bounds must be [[x0,x1],[y0,y1],[z0,z1]] with x0 < x1 etc.")
        return v

    @model_validator(mode="after")
    def _version(self) -> "DatasetMeta":
        if self.schema_version < 1:
            raise ValueError("schema_version must be >= 1")
        return self

    # datasets made before ``projection`` existed (and simulated ones) keep their bytes and fingerprint
    dump_omits = {"projection": None}

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.resolution[0]), int(self.resolution[1])
