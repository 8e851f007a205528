"""Named train/eval splits stored inside the dataset, disjoint and deterministic for a seed.

By default the split is by episode (consecutive states of one bin are near duplicates): episodes are
shuffled with the seed, train takes whole episodes in that order until it has ``train`` attempts (the
last one cut short; its other attempts are left out of every split), an optional ``val`` split does the
same with the next episodes (a validation set carved from the training side, to choose an epoch without
looking at eval), and eval with the remaining ones. So the first N attempts of ``train`` are a valid
smaller training set; ``val = 0`` gives exactly the train and eval splits of a split without val.
"""

from __future__ import annotations

import datetime as _dt
import os
from typing import Literal

import numpy as np

from sslbench.dataset.negatives import NegativesConfig, background_mask, sample_negatives
from sslbench.dataset.store import DatasetStore
from sslbench.errors import UserError


def episode_order(store: DatasetStore, seed: int) -> list[np.ndarray]:
    """The attempt indices of each episode, episodes in a seeded shuffled order."""
    first = store.column("first", "episodes")
    count = store.column("count", "episodes")
    order = np.random.default_rng(seed).permutation(len(first))
    return [np.arange(first[e], first[e] + count[e], dtype=np.int64) for e in order]


def take(blocks: list[np.ndarray], n: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """The first ``n`` attempts of the blocks in order, and the blocks not touched."""
    taken: list[np.ndarray] = []
    have = 0
    k = 0
    while have < n and k < len(blocks):
        part = blocks[k][: n - have]
        taken.append(part)
        have += len(part)
        k += 1
    return (np.concatenate(taken) if taken else np.zeros(0, np.int64)), blocks[k:]


def assign(store: DatasetStore, train: int, eval: int, seed: int, by: str,
           val: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Train, eval and val attempt indices; a clear error when the dataset is too small."""
    n = store.num_attempts
    if train < 1 or eval < 0 or val < 0:
        raise UserError(f"split sizes must be train >= 1, eval >= 0 and val >= 0, got train={train}, eval={eval}, "
                        f"val={val}")
    if train + eval + val > n:
        sizes = f"--train {train} --eval {eval}" + (f" --val {val}" if val else "")
        raise UserError(f"{store.path}: too small for {sizes}: it has {n} attempts "
                        f"in {store.num_episodes} episodes (needs {train + val + eval})")
    if by == "attempt":
        perm = np.random.default_rng(seed).permutation(n).astype(np.int64)
        return (perm[:train], np.sort(perm[train + val:train + val + eval]), np.sort(perm[train:train + val]))
    blocks = episode_order(store, seed)
    train_idx, rest = take(blocks, train)
    val_idx, rest = take(rest, val)
    if len(val_idx) < val:
        raise UserError(f"{store.path}: too small to split by episode: after --train {train} the remaining whole "
                        f"episodes hold {len(val_idx)} attempts, fewer than --val {val}")
    eval_idx, _ = take(rest, eval)
    if len(eval_idx) < eval:
        left = sum(len(b) for b in rest)
        raise UserError(f"{store.path}: too small to split by episode: after --train {train} the remaining "
                        f"whole episodes hold {left} attempts, fewer than --eval {eval} "
                        f"({n} attempts in {store.num_episodes} episodes; try --by attempt or smaller sizes)")
    return train_idx, np.sort(eval_idx), np.sort(val_idx)


def eval_negatives(store: DatasetStore, indices: np.ndarray, cfg: NegativesConfig, seed: int):
    """Negatives for each eval image: (neg_image (M,), neg_pixels (M, 2), neg_actions (M, 3))."""
    rng = np.random.default_rng([seed, 0x6E6567])
    episode = store.column("episode")
    images, pixels, actions = [], [], []
    block = 256
    backgrounds: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for start in range(0, len(indices), block):
        idx = indices[start:start + block]
        color, height, _ = store.read_maps(idx)
        for j, i in enumerate(idx):
            e = int(episode[i])
            if e not in backgrounds:
                backgrounds[e] = store.background(e)
            bg_color, bg_height = backgrounds[e]
            mask = background_mask(color[j], height[j], bg_color, bg_height, cfg)
            px, act = sample_negatives(mask, cfg.per_image, rng, cfg)
            images.append(np.full(len(px), start + j, dtype=np.int64))
            pixels.append(px)
            actions.append(act)
    if not images:
        return np.zeros(0, np.int64), np.zeros((0, 2), np.int32), np.zeros((0, 3), np.float32)
    return np.concatenate(images), np.concatenate(pixels), np.concatenate(actions)


def make_split(path: str | os.PathLike, train: int, eval: int, seed: int = 0, negatives_per_image: int = 32,
               by: Literal["episode", "attempt"] = "episode", negatives: NegativesConfig | None = None,
               val: int = 0) -> dict:
    """Store splits ``train`` and ``eval`` (with eval negatives), and ``val`` (with negatives drawn the same
    way) when ``val > 0``, in the dataset at ``path``.

    Replaces earlier splits of those names. Returns a summary: sizes, negatives, seed, by.
    """
    if by not in ("episode", "attempt"):
        raise UserError(f"--by must be 'episode' or 'attempt', got {by!r}")
    cfg = negatives or NegativesConfig(per_image=negatives_per_image)
    store = DatasetStore.open(path, mode="a")
    train_idx, eval_idx, val_idx = assign(store, train, eval, seed, by, val)
    store.check_values(np.concatenate([train_idx, eval_idx, val_idx]))  # corrupt values are refused, not split
    neg_image, neg_pixels, neg_actions = eval_negatives(store, eval_idx, cfg, seed)
    created = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    common = {"seed": int(seed), "by": by, "created": created}
    store.write_split("train", train_idx, common)
    store.write_split("eval", eval_idx, {**common, "negatives_config": cfg.model_dump()},
                      neg_image, neg_pixels, neg_actions)
    summary = {"train": int(len(train_idx)), "eval": int(len(eval_idx)), "negatives": int(len(neg_image)),
               "seed": int(seed), "by": by}
    if val > 0:
        v_image, v_pixels, v_actions = eval_negatives(store, val_idx, cfg, seed + 1)
        store.write_split("val", val_idx, {**common, "negatives_config": cfg.model_dump()}, v_image, v_pixels, v_actions)
        summary.update(val=int(len(val_idx)), val_negatives=int(len(v_image)))
    return summary
