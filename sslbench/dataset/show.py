"""``show``: one attempt as a PNG: color with the grasp pixel and approach arrow, height, normals.

Negatives are overlaid when the attempt is in the eval split.
"""

from __future__ import annotations

import io
import math
import os
from pathlib import Path

import numpy as np

from sslbench.atomic import write_bytes
from sslbench.dataset.store import DatasetStore
from sslbench.geometry import approach_direction


def eval_negatives_of(store: DatasetStore, index: int) -> np.ndarray:
    """Negative pixels (M, 2) of attempt ``index`` when it is in the eval split, else (0, 2)."""
    if "eval" not in store.splits:
        return np.zeros((0, 2), np.int64)
    arrays = store.split_arrays("eval")
    rows = np.flatnonzero(arrays["indices"] == index)
    if not rows.size:
        return np.zeros((0, 2), np.int64)
    return arrays["neg_pixels"][arrays["neg_image"] == rows[0]]


def render_attempt(path: str | os.PathLike, index: int, out: str | os.PathLike) -> dict:
    """Write the PNG for attempt ``index`` to ``out``; returns what was drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    store = DatasetStore.open(path)
    store.check_values(np.array([store._check_index(index)]))
    att = store.attempt(index)
    episode, step = store.episode_of(index)
    record = store.episode_record(episode)
    negatives = eval_negatives_of(store, index)
    h, w = store.shape
    r, c = att.pixel
    approach = approach_direction(att.euler)
    tilt = math.degrees(math.acos(float(np.clip(-approach[2], -1.0, 1.0))))
    length = 0.15 * max(h, w)
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.6), constrained_layout=True)
    axes[0].imshow(att.color)
    axes[0].set_title("color")
    im = axes[1].imshow(att.height * 1000.0, cmap="viridis")
    axes[1].set_title("height (mm above the bin floor)")
    fig.colorbar(im, ax=axes[1], fraction=0.046)
    axes[2].imshow(np.clip((att.normals + 1.0) / 2.0, 0.0, 1.0))
    axes[2].set_title("normals ((n + 1) / 2 as RGB)")
    mark = "lime" if att.reward else "red"
    for ax in axes:
        if len(negatives):
            ax.scatter(negatives[:, 1], negatives[:, 0], s=8, marker="x", c="orange", linewidths=0.8,
                       label=f"{len(negatives)} negatives")
        ax.plot(c, r, "o", ms=7, mfc="none", mec=mark, mew=2)
        ax.arrow(c, r, approach[0] * length, approach[1] * length, color=mark, width=0.004 * max(h, w),
                 length_includes_head=True)
        ax.set_xlim(-0.5, w - 0.5)
        ax.set_ylim(h - 0.5, -0.5)
        ax.set_xlabel("col (world +x)")
        ax.set_ylabel("row (world +y)")
    if len(negatives):
        axes[0].legend(loc="lower right", fontsize=8)
    roll, pitch, yaw = (math.degrees(float(v)) for v in att.euler)
    fig.suptitle(f"attempt {index}: episode {record['episode_id']!r} step {step}, pixel (row {r}, col {c}), "
                 f"euler ({roll:.0f}, {pitch:.0f}, {yaw:.0f}) deg, tilt {tilt:.0f} deg, reward {att.reward}")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    write_bytes(out, buf.getvalue())
    return {"out": str(Path(out)), "index": index, "reward": att.reward, "negatives": int(len(negatives))}
