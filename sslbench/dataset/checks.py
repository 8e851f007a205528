"""Checks of attempt arrays, shared by ``append_episode`` (before anything is written) and ``validate``.

Each check raises :class:`UserError` with one line naming the field and the attempt.
Value checks are vectorized over a batch of attempts; ``where(i)`` names attempt ``i`` of the batch.
"""

from __future__ import annotations

import json
from typing import Callable

import numpy as np

from sslbench.dataset.encoding import height_range
from sslbench.dataset.schema import Attempt, DatasetMeta, StorageMeta
from sslbench.errors import UserError

Where = Callable[[int], str]

#: Normals must have unit length within this tolerance (int8 storage is within 0.6 %).
UNIT_TOLERANCE = 0.02


def check_shape(where: str, name: str, value: object, shape: tuple[int, ...], dtype: str | None = None) -> None:
    """``value`` must be an ndarray of ``shape`` (and of ``dtype`` when given)."""
    if not isinstance(value, np.ndarray):
        raise UserError(f"{where}: {name} must be a numpy array, got {type(value).__name__}")
    if value.shape != shape:
        raise UserError(f"{where}: {name} has shape {value.shape}, expected {shape}")
    if dtype is not None and value.dtype != np.dtype(dtype):
        raise UserError(f"{where}: {name} has dtype {value.dtype}, expected {dtype}")


def check_attempt_shapes(where: str, att: Attempt, hw: tuple[int, int]) -> None:
    """Shapes and types of one in-memory attempt."""
    h, w = hw
    check_shape(where, "color", att.color, (h, w, 3), "uint8")
    check_shape(where, "height", att.height, (h, w))
    check_shape(where, "normals", att.normals, (h, w, 3))
    check_shape(where, "euler", np.asarray(att.euler), (3,))
    if len(att.pixel) != 2:
        raise UserError(f"{where}: pixel must be (row, col), got {att.pixel!r}")
    if att.gt_q is not None:
        check_shape(where, "gt_q", att.gt_q, (h, w))
    if att.gt_action is not None:
        check_shape(where, "gt_action", att.gt_action, (h, w, 3))
    if not isinstance(att.extras, dict):
        raise UserError(f"{where}: extras must be a dict, got {type(att.extras).__name__}")
    try:
        json.dumps(att.extras)
    except (TypeError, ValueError) as exc:
        raise UserError(f"{where}: extras is not JSON-serializable ({exc})") from None


def _first(bad: np.ndarray) -> int | None:
    """Index of the first attempt whose per-attempt ``bad`` flag is set (bad: (N, ...))."""
    if bad.shape[0] == 0:
        return None
    flags = bad.reshape(bad.shape[0], -1).any(axis=1)
    hits = np.flatnonzero(flags)
    return int(hits[0]) if hits.size else None


#: Heights may exceed the top of the bounds (``z1 - z0``) by this much (sensor noise); more is corrupt data.
HEIGHT_MARGIN_M = 0.05


def top_of(meta: DatasetMeta) -> float:
    """The highest plausible height (metres above ``z0``) of a dataset: its bounds' z range plus a margin."""
    (z0, z1) = meta.bounds[2]
    return float(z1 - z0) + HEIGHT_MARGIN_M


def check_heights(where: Where, height: np.ndarray, storage: StorageMeta, name: str = "height",
                  top: float | None = None) -> None:
    """Heights (N, H, W) in metres: finite, within what the storage can hold and (with ``top``) no higher."""
    i = _first(~np.isfinite(height))
    if i is not None:
        n_bad = int((~np.isfinite(height[i])).sum())
        raise UserError(f"{where(i)}: {name} has {n_bad} non-finite (NaN/inf) values")
    lo, hi = height_range(storage)
    i = _first((height < lo) | (height > hi))
    if i is not None:
        raise UserError(f"{where(i)}: {name} ranges {float(height[i].min()):.4f}..{float(height[i].max()):.4f} m, "
                        f"outside the storable {lo:.4f}..{hi:.4f} m")
    if top is not None:
        i = _first(height > top)
        if i is not None:
            raise UserError(f"{where(i)}: {name} reaches {float(height[i].max()):.4f} m, above the bounds' "
                            f"top ({top - HEIGHT_MARGIN_M:.4f} m + {HEIGHT_MARGIN_M} m margin)")


def check_normals(where: Where, normals: np.ndarray) -> None:
    """Normals (N, H, W, 3): finite unit vectors."""
    i = _first(~np.isfinite(normals))
    if i is not None:
        raise UserError(f"{where(i)}: normals has non-finite (NaN/inf) values")
    norm = np.sqrt(np.einsum("...i,...i->...", normals.astype(np.float32), normals.astype(np.float32)))
    i = _first(np.abs(norm - 1.0) > UNIT_TOLERANCE)
    if i is not None:
        worst = float(np.abs(norm[i] - 1.0).max())
        raise UserError(f"{where(i)}: normals are not unit vectors (length off by up to {worst:.3f})")


def check_actions(where: Where, pixel: np.ndarray, euler: np.ndarray, reward: np.ndarray, hw: tuple[int, int]) -> None:
    """Pixels (N, 2) inside the image, finite Euler angles (N, 3), rewards (N,) in {0, 1}."""
    h, w = hw
    out = (pixel[:, 0] < 0) | (pixel[:, 0] >= h) | (pixel[:, 1] < 0) | (pixel[:, 1] >= w)
    i = _first(out)
    if i is not None:
        r, c = (int(v) for v in pixel[i])
        raise UserError(f"{where(i)}: pixel (row {r}, col {c}) is outside the {h}x{w} image")
    i = _first(~np.isfinite(euler))
    if i is not None:
        raise UserError(f"{where(i)}: euler has non-finite values {euler[i].tolist()}")
    i = _first((reward != 0) & (reward != 1))
    if i is not None:
        raise UserError(f"{where(i)}: reward is {reward[i].item()!r}, expected 0 or 1")


def check_ground_truth(where: Where, gt_q: np.ndarray | None, gt_action: np.ndarray | None) -> None:
    """Optional ground-truth maps: finite, ``gt_q`` within [0, 1]."""
    if gt_q is not None:
        i = _first(~np.isfinite(gt_q) | (gt_q < 0) | (gt_q > 1))
        if i is not None:
            raise UserError(f"{where(i)}: gt_q has values outside [0, 1] or non-finite")
    if gt_action is not None:
        i = _first(~np.isfinite(gt_action))
        if i is not None:
            raise UserError(f"{where(i)}: gt_action has non-finite values")
