"""``validate``: check a store's layout, values and splits; trust only the committed counts.

Raises :class:`UserError` with one line naming the field and attempt at the first problem;
returns the list of what was checked otherwise.
"""

from __future__ import annotations

import json
import os

import numpy as np

from sslbench.dataset import checks, zarrio
from sslbench.dataset.encoding import decode_normals
from sslbench.dataset.store import EPISODE_ARRAYS, DatasetStore, array_spec
from sslbench.errors import UserError

BLOCK = 256


def expected_arrays(store: DatasetStore) -> dict[tuple[str, str], tuple[tuple[int, ...], str | None]]:
    """(group, name) -> (shape after axis 0, dtype or None for strings) of every array a store must have."""
    out: dict[tuple[str, str], tuple[tuple[int, ...], str | None]] = {}
    for group, names in (("attempts", store.attempt_array_names()), ("episodes", EPISODE_ARRAYS)):
        for name in names:
            tail, dtype, _, _ = array_spec(store.meta, name)
            out[(group, name)] = (tail, None if dtype is str else dtype)
    return out


def check_layout(store: DatasetStore) -> list[str]:
    """Every array exists with the right row shape and dtype, holds the committed rows, and has a chunk
    file for each chunk of them (zarr would read a missing chunk as zeros)."""
    notes = []
    for (group, name), (tail, dtype) in expected_arrays(store).items():
        arr = store.raw_array(group, name)
        need = store.num_attempts if group == "attempts" else store.num_episodes
        chunks = -(-need // int(arr.chunks[0])) if need else 0
        try:
            present = int(arr.nchunks_initialized)
        except Exception as exc:  # noqa: BLE001 - an unlistable array is damage
            raise UserError(f"{store.path}: {group}/{name} cannot be listed ({type(exc).__name__})") from None
        if present < chunks:
            raise UserError(f"{store.path}: {group}/{name} is missing {chunks - present} of the {chunks} chunk files "
                            f"of its {need} committed rows (deleted or lost files)")
        if tuple(arr.shape[1:]) != tail:
            raise UserError(f"{store.path}: {group}/{name} has rows of shape {tuple(arr.shape[1:])}, "
                            f"expected {tail} (resolution {store.shape[0]}x{store.shape[1]})")
        if dtype is not None and (zarrio.is_string_array(arr) or np.dtype(arr.dtype) != np.dtype(dtype)):
            raise UserError(f"{store.path}: {group}/{name} has dtype {arr.dtype}, expected {dtype}")
        if dtype is None and not zarrio.is_string_array(arr):
            raise UserError(f"{store.path}: {group}/{name} has dtype {arr.dtype}, expected strings")
        if arr.shape[0] < need:
            raise UserError(f"{store.path}: {group}/{name} has {arr.shape[0]} rows but {need} are committed")
        if arr.shape[0] > need:
            notes.append(f"{group}/{name}: {arr.shape[0] - need} rows past the committed {need} (an interrupted "
                         f"append; the next append removes them)")
    return notes


def check_episodes(store: DatasetStore) -> None:
    """The episode table and each attempt's (episode, step) agree; episode ids are unique."""
    first = store.column("first", "episodes")
    count = store.column("count", "episodes")
    ids = store.episode_ids
    if len(set(ids)) != len(ids):
        dup = next(i for i in ids if ids.count(i) > 1)
        raise UserError(f"{store.path}: episode id {dup!r} appears more than once")
    starts = np.concatenate([[0], np.cumsum(count)[:-1]]) if len(count) else np.zeros(0)
    bad = np.flatnonzero((first != starts) | (count < 1))
    if bad.size:
        e = int(bad[0])
        raise UserError(f"{store.path}: episode {e} ({ids[e]!r}) starts at attempt {first[e]} with {count[e]} "
                        f"attempts, expected start {int(starts[e])}")
    if int(count.sum()) != store.num_attempts:
        raise UserError(f"{store.path}: episodes hold {int(count.sum())} attempts but {store.num_attempts} "
                        f"are committed")
    episode = store.column("episode")
    step = store.column("step")
    want_episode = np.repeat(np.arange(len(count)), count)
    want_step = np.arange(store.num_attempts) - np.repeat(first, count)
    bad = np.flatnonzero((episode != want_episode) | (step != want_step))
    if bad.size:
        i = int(bad[0])
        raise UserError(f"attempt {i}: episode/step ({episode[i]}, {step[i]}) disagree with the episode table "
                        f"({want_episode[i]}, {want_step[i]})")


def attempt_namer(store: DatasetStore, offset: int = 0):
    """``where(i)`` for attempt ``offset + i``: its index, episode id and step."""
    episode = store.column("episode")
    step = store.column("step")
    ids = store.episode_ids

    def where(i: int) -> str:
        k = offset + i
        return f"attempt {k} (episode {ids[int(episode[k])]!r}, step {int(step[k])})"

    return where


def check_values(store: DatasetStore) -> None:
    """Value ranges of every committed attempt and background, block by block."""
    st = store.meta.storage
    n = store.num_attempts
    pixel, euler, reward = store.column("pixel"), store.column("euler"), store.column("reward")
    checks.check_actions(attempt_namer(store), pixel, euler, reward, store.shape)
    for k, text in enumerate(store.column("extras")):
        try:
            if not isinstance(json.loads(str(text)), dict):
                raise ValueError("not an object")
        except ValueError as exc:
            raise UserError(f"{attempt_namer(store)(k)}: extras is not a JSON object ({exc})") from None
    for start in range(0, n, BLOCK):
        idx = np.arange(start, min(n, start + BLOCK))
        where = attempt_namer(store, start)
        store.read_rows("color", idx)  # decodes every chunk: a damaged file is an error
        checks.check_heights(where, store.read_rows("height", idx), st, top=checks.top_of(store.meta))
        checks.check_normals(where, decode_normals(store.read_rows("normals", idx).transpose(0, 2, 3, 1), st))
        if store.has_gt:
            checks.check_ground_truth(where, store.read_rows("gt_q", idx), store.read_rows("gt_action", idx))
    ids = store.episode_ids
    bg = store.read_rows("background_height", np.arange(store.num_episodes), "episodes")
    store.read_rows("background_color", np.arange(store.num_episodes), "episodes")
    checks.check_heights(lambda e: f"episode {ids[e]!r}", bg, st, "background_height", checks.top_of(store.meta))


def check_splits(store: DatasetStore) -> list[str]:
    """Each split: indices inside the store and unique, negatives consistent; train and eval disjoint."""
    lines = []
    h, w = store.shape
    members: dict[str, set[int]] = {}
    for name, info in sorted(store.splits.items()):
        arrays = store.split_arrays(name)
        idx = arrays["indices"]
        where = f"split {name!r}"
        if len(idx) != info.get("size", len(idx)):
            raise UserError(f"{where}: holds {len(idx)} attempts but its record says {info['size']}")
        if idx.size and (idx.min() < 0 or idx.max() >= store.num_attempts):
            raise UserError(f"{where}: attempt index {int(idx.max() if idx.max() >= store.num_attempts else idx.min())}"
                            f" is outside the store's 0..{store.num_attempts - 1}")
        if len(np.unique(idx)) != len(idx):
            raise UserError(f"{where}: lists an attempt more than once")
        m = len(arrays["neg_image"])
        if len(arrays["neg_pixels"]) != m or len(arrays["neg_actions"]) != m:
            raise UserError(f"{where}: negative arrays have different lengths")
        if m:
            img, px = arrays["neg_image"], arrays["neg_pixels"]
            bad = np.flatnonzero((img < 0) | (img >= len(idx)))
            if bad.size:
                raise UserError(f"{where}: negative {int(bad[0])} points to image {int(img[bad[0]])} outside the split")
            bad = np.flatnonzero((px[:, 0] < 0) | (px[:, 0] >= h) | (px[:, 1] < 0) | (px[:, 1] >= w))
            if bad.size:
                r, c = (int(v) for v in px[bad[0]])
                raise UserError(f"{where}: negative {int(bad[0])} pixel (row {r}, col {c}) is outside the {h}x{w} image")
            if not np.isfinite(arrays["neg_actions"]).all():
                raise UserError(f"{where}: negative actions have non-finite values")
        members[name] = set(idx.tolist())
        lines.append(f"split {name}: {len(idx)} attempts, {m} negatives")
    names = sorted(members)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            shared = members[a] & members[b]
            if shared:
                raise UserError(f"splits {a!r} and {b!r} share {len(shared)} attempts (e.g. attempt {min(shared)})")
    if len(names) > 1:
        lines.append(f"splits disjoint: {', '.join(names)}")
    return lines


def validate_store(path: str | os.PathLike | DatasetStore) -> list[str]:
    """Run every check; returns one line per thing checked, raises :class:`UserError` on a problem."""
    store = path if isinstance(path, DatasetStore) else DatasetStore.open(path)
    lines = [f"schema version {store.meta.schema_version}, metadata valid ({store.meta.source.kind})"]
    notes = check_layout(store)
    lines.append(f"layout: {len(expected_arrays(store))} arrays, resolution {store.shape[0]}x{store.shape[1]}")
    lines.extend(notes)
    check_episodes(store)
    lines.append(f"episodes: {store.num_episodes} with unique ids, consistent with {store.num_attempts} attempts")
    check_values(store)
    lines.append("values: finite heights in range, unit normals, pixels inside the image, rewards in {0, 1}"
                 + (", ground truth finite" if store.has_gt else ""))
    lines.extend(check_splits(store))
    return lines
