"""Reduced-precision storage of height and normals (see :class:`StorageMeta`).

Height as uint16 steps of ``height_step_m`` above ``-height_offset_m`` (error <= step / 2);
normals as int8 ``round(127 * n)``, renormalized on read (error < 0.4 degree).

Schema version 2 stores height through a zarr filter (:mod:`sslbench.dataset.zarrio`), so readers get
float32 metres back; :func:`encode_height` / :func:`decode_height` are the same arithmetic, used to
read schema version 1 stores and HDF5 exports (which held the uint16 values themselves). Normals
are stored as int8 in both versions.
"""

from __future__ import annotations

import numpy as np

from sslbench.dataset.schema import StorageMeta

UINT16_MAX = np.iinfo(np.uint16).max


def height_dtype(storage: StorageMeta) -> str:
    return "uint16" if storage.height == "uint16" else "float32"


def normals_dtype(storage: StorageMeta) -> str:
    return "int8" if storage.normals == "int8" else "float32"


def height_range(storage: StorageMeta) -> tuple[float, float]:
    """The lowest and highest height (metres) the storage can hold."""
    if storage.height == "float32":
        return -np.inf, np.inf
    lo = -storage.height_offset_m
    return lo, lo + UINT16_MAX * storage.height_step_m


def encode_height(height: np.ndarray, storage: StorageMeta) -> np.ndarray:
    """Height (metres, any shape) to its stored form; the caller checks :func:`height_range` first."""
    h = np.asarray(height, dtype=np.float32)
    if storage.height == "float32":
        return h
    q = np.rint((h.astype(np.float64) + storage.height_offset_m) / storage.height_step_m)
    return np.clip(q, 0, UINT16_MAX).astype(np.uint16)


def decode_height(stored: np.ndarray, storage: StorageMeta) -> np.ndarray:
    """Stored height back to float32 metres."""
    if storage.height == "float32":
        return np.asarray(stored, dtype=np.float32)
    return (stored.astype(np.float32) * np.float32(storage.height_step_m) - np.float32(storage.height_offset_m))


def encode_normals(normals: np.ndarray, storage: StorageMeta) -> np.ndarray:
    n = np.asarray(normals, dtype=np.float32)
    if storage.normals == "float32":
        return n
    return np.clip(np.rint(n * 127.0), -127, 127).astype(np.int8)


def decode_normals(stored: np.ndarray, storage: StorageMeta) -> np.ndarray:
    """Stored normals back to float32 unit vectors (last axis of size 3)."""
    if storage.normals == "float32":
        return np.asarray(stored, dtype=np.float32)
    n = stored.astype(np.float32)
    norm = np.sqrt(np.einsum("...i,...i->...", n, n))[..., None]
    return n / np.maximum(norm, np.float32(1e-6))

