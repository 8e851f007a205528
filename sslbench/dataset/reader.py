"""The training-side reader: a whole split as stacked tensors in memory, and a torch Dataset over it.

States follow the network's layout ``(N, 7, H, W)`` float32: ``[r, g, b]`` in [0, 1], ``[nx, ny, nz]``,
``[height_m]``. Attempts are read and decoded in blocks straight into the preallocated tensor.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from sslbench.dataset.store import DatasetStore
from sslbench.errors import UserError

BLOCK = 128  # attempts read and decoded at a time


@dataclass
class SplitTensors:
    """One split in memory; negatives (M > 0) only for the eval split."""

    states: "torch.Tensor"  # (N, 7, H, W) float32  # noqa: F821
    pixels: "torch.Tensor"  # (N, 2) long (row, col)
    actions: "torch.Tensor"  # (N, 3) float32 Euler
    rewards: "torch.Tensor"  # (N,) float32
    indices: "torch.Tensor"  # (N,) long, attempt index in the store
    neg_image: "torch.Tensor"  # (M,) long, row into this split
    neg_pixels: "torch.Tensor"  # (M, 2) long
    neg_actions: "torch.Tensor"  # (M, 3) float32
    gt_q: "torch.Tensor | None" = None  # (N, H, W) float32
    gt_action: "torch.Tensor | None" = None  # (N, 3, H, W) float32

    def __len__(self) -> int:
        return int(self.states.shape[0])


def fill_states(store: DatasetStore, indices: np.ndarray, out: np.ndarray, threads: int | None = None) -> None:
    """Decode attempts ``indices`` into ``out`` (N, 7, H, W) float32, blocks in parallel threads.

    Attempts are read in store order (a block is then a few contiguous slices of the arrays) and
    put in their places in ``out``. Reading, Blosc decoding and the numpy conversions release the GIL;
    blocks write disjoint rows. ``threads`` defaults to torch's intra-op thread count (at most 4).
    """
    from concurrent.futures import ThreadPoolExecutor

    import torch

    indices = np.asarray(indices, dtype=np.int64)
    order = np.argsort(indices, kind="stable")
    in_order = bool(np.all(order == np.arange(len(order))))

    def block(start: int) -> None:
        rows = order[start:start + BLOCK]
        if in_order:
            fill_block(store, indices[rows], out[start:start + len(rows)])
        else:
            view = np.empty((len(rows), *out.shape[1:]), dtype=out.dtype)
            fill_block(store, indices[rows], view)
            out[rows] = view

    starts = range(0, len(indices), BLOCK)
    workers = max(1, min(len(starts), threads or min(4, torch.get_num_threads())))
    if workers == 1:
        for start in starts:
            block(start)
        return
    with ThreadPoolExecutor(max_workers=workers) as pool:
        list(pool.map(block, starts))


def fill_block(store: DatasetStore, idx: np.ndarray, view: np.ndarray) -> None:
    """Decode attempts ``idx`` into ``view`` (len(idx), 7, H, W)."""
    np.multiply(store.read_rows("color", idx), np.float32(1.0 / 255.0), out=view[:, 0:3])
    normals = view[:, 3:6]
    np.copyto(normals, store.read_rows("normals", idx), casting="unsafe")
    if store.meta.storage.normals == "int8":  # renormalize: 1 / |n| per pixel, in place
        inv = np.square(normals[:, 0])
        inv += np.square(normals[:, 1])
        inv += np.square(normals[:, 2])
        np.sqrt(inv, out=inv)
        np.maximum(inv, np.float32(1e-6), out=inv)
        np.reciprocal(inv, out=inv)
        normals *= inv[:, None]
    view[:, 6] = store.read_rows("height", idx)


def load_split(path: str | os.PathLike | DatasetStore, name: str, size: int | None = None) -> SplitTensors:
    """Load split ``name`` (its first ``size`` attempts when given) into memory as tensors."""
    import torch

    store = path if isinstance(path, DatasetStore) else DatasetStore.open(path)
    arrays = store.split_arrays(name)
    indices = arrays["indices"]
    if size is not None:
        if size < 1 or size > len(indices):
            raise UserError(f"split {name!r} of {store.path} has {len(indices)} attempts; cannot take the first {size}")
        indices = indices[:size]
    n = len(indices)
    h, w = store.shape
    states = torch.empty((n, 7, h, w), dtype=torch.float32)
    fill_states(store, indices, states.numpy())
    keep = arrays["neg_image"] < n
    gt_q = gt_action = None
    if store.has_gt:
        gt_q = torch.from_numpy(np.ascontiguousarray(store.read_rows("gt_q", indices), dtype=np.float32))
        gt_action = torch.from_numpy(np.ascontiguousarray(store.read_rows("gt_action", indices), dtype=np.float32))
    pixel = store.column("pixel")
    euler = store.column("euler")
    reward = store.column("reward")
    check_split(store, name, indices, states.numpy(), pixel[indices], euler[indices], reward[indices],
                None if gt_q is None else gt_q.numpy(), None if gt_action is None else gt_action.numpy(),
                arrays["neg_actions"][keep])
    return SplitTensors(
        states=states,
        pixels=torch.from_numpy(pixel[indices].astype(np.int64)),
        actions=torch.from_numpy(euler[indices].astype(np.float32)),
        rewards=torch.from_numpy(reward[indices].astype(np.float32)),
        indices=torch.from_numpy(indices.astype(np.int64)),
        neg_image=torch.from_numpy(arrays["neg_image"][keep].astype(np.int64)),
        neg_pixels=torch.from_numpy(arrays["neg_pixels"][keep].astype(np.int64)),
        neg_actions=torch.from_numpy(arrays["neg_actions"][keep].astype(np.float32)),
        gt_q=gt_q,
        gt_action=gt_action,
    )


def check_split(store: DatasetStore, name: str, indices: np.ndarray, states: np.ndarray, pixel: np.ndarray,
                euler: np.ndarray, reward: np.ndarray, gt_q: np.ndarray | None, gt_action: np.ndarray | None,
                neg_actions: np.ndarray) -> None:
    """Refuse a split whose loaded values training must not see (NaN/inf or implausible heights,
    non-finite actions or ground truth, pixels outside the image, rewards other than 0/1), in one line
    naming the attempt: corrupt data is an error, not a diverged run."""
    from sslbench.dataset import checks

    def where(i: int) -> str:
        return f"{store.path}: split {name!r} attempt {int(indices[i])}"

    checks.check_actions(where, pixel, euler, reward, store.shape)
    checks.check_heights(where, states[:, 6], store.meta.storage, top=checks.top_of(store.meta))
    checks.check_ground_truth(where, gt_q, gt_action)
    if neg_actions.size and not np.isfinite(neg_actions).all():
        raise UserError(f"{store.path}: split {name!r}: negative actions have non-finite values")


def _torch_dataset_base():
    import torch.utils.data

    return torch.utils.data.Dataset


class SplitDataset(_torch_dataset_base()):
    """A torch Dataset over :class:`SplitTensors`: item ``i`` is a dict of one attempt's tensors.

    Keys: ``state`` (7, H, W), ``pixel`` (2,), ``action`` (3,), ``reward`` (), ``index`` ()
    (+ ``gt_q`` (H, W) and ``gt_action`` (3, H, W) when the split has them).
    """

    def __init__(self, tensors: SplitTensors):
        self.tensors = tensors

    def __len__(self) -> int:
        return len(self.tensors)

    def __getitem__(self, i: int) -> dict:
        t = self.tensors
        item = {"state": t.states[i], "pixel": t.pixels[i], "action": t.actions[i], "reward": t.rewards[i],
                "index": t.indices[i]}
        if t.gt_q is not None:
            item["gt_q"] = t.gt_q[i]
            item["gt_action"] = t.gt_action[i]
        return item
