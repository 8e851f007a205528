"""Background-subtraction negatives (the paper's Large-Scale Evaluation Setup).

A pixel is background when its height and color do not differ from the episode's empty-bin image.
The raw background mask is cleaned with OpenCV morphology so that it only ever shrinks: an opening
removes background specks inside objects, and an erosion keeps ``margin_px`` away from every object.
Negatives are background pixels with a random action and reward 0.
"""

from __future__ import annotations

import numpy as np

from sslbench.config import StrictModel
from pydantic import Field


class NegativesConfig(StrictModel):
    """Thresholds of the background subtraction and how many negatives to draw per image."""

    per_image: int = Field(32, ge=0, description="negatives sampled per eval image")
    height_threshold_m: float = Field(0.005, gt=0, description="height difference that marks an object")
    color_threshold: int = Field(30, ge=1, le=255, description="max channel difference that marks an object")
    margin_px: int = Field(2, ge=0, description="distance kept from any object pixel")
    euler_low: list[float] = Field(default_factory=lambda: [-np.pi / 4, -np.pi / 4, -np.pi])
    euler_high: list[float] = Field(default_factory=lambda: [np.pi / 4, np.pi / 4, np.pi])


def raw_background(color: np.ndarray, height: np.ndarray, bg_color: np.ndarray, bg_height: np.ndarray,
                   cfg: NegativesConfig) -> np.ndarray:
    """Pixels (H, W) bool whose height and color both match the empty bin within the thresholds."""
    dh = np.abs(height.astype(np.float32) - bg_height.astype(np.float32))
    dc = np.abs(color.astype(np.int16) - bg_color.astype(np.int16)).max(axis=-1)
    return (dh <= cfg.height_threshold_m) & (dc <= cfg.color_threshold)


def clean_background(raw: np.ndarray, margin_px: int) -> np.ndarray:
    """Open the background mask (drop specks) then erode it by ``margin_px``; the result is a subset of ``raw``."""
    import cv2

    mask = raw.astype(np.uint8)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel, borderType=cv2.BORDER_REPLICATE)
    if margin_px > 0:
        size = 2 * margin_px + 1
        erode = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
        mask = cv2.erode(mask, erode, borderType=cv2.BORDER_REPLICATE)
    return (mask > 0) & raw


def background_mask(color: np.ndarray, height: np.ndarray, bg_color: np.ndarray, bg_height: np.ndarray,
                    cfg: NegativesConfig) -> np.ndarray:
    """The cleaned background (H, W) bool of one image against its empty-bin image."""
    return clean_background(raw_background(color, height, bg_color, bg_height, cfg), cfg.margin_px)


def sample_negatives(mask: np.ndarray, count: int, rng: np.random.Generator,
                     cfg: NegativesConfig) -> tuple[np.ndarray, np.ndarray]:
    """Up to ``count`` distinct background pixels (M, 2) (row, col) and random Euler actions (M, 3)."""
    flat = np.flatnonzero(mask.ravel())
    m = min(count, flat.size)
    chosen = np.sort(rng.choice(flat, size=m, replace=False)) if m else np.zeros(0, np.int64)
    rows, cols = np.divmod(chosen, mask.shape[1])
    actions = rng.uniform(cfg.euler_low, cfg.euler_high, size=(m, 3)).astype(np.float32)
    return np.stack([rows, cols], axis=1).astype(np.int32), actions
