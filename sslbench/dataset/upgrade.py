"""``sslbench dataset upgrade``: convert a store of an older schema version to the current one.

Schema version 1 (sslbench 0.1 before this change) kept one chunk file per attempt and per map
array, height as raw uint16 steps, and arrays grown in steps of 1024 rows (only the committed rows
were data). The upgrade reads it with zarr's public API, appends its episodes to a new store in a
hidden directory beside it (``.NAME.upgrade.partial``; every value checked again), copies the
splits and user attributes, validates the result, and only then swaps the two directories. A kill
at any moment leaves the old store in place, or (between the two renames) both copies, from which
the next ``upgrade`` finishes the swap.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Iterator

import numpy as np

from sslbench.config import validate as validate_model
from sslbench.dataset import zarrio
from sslbench.dataset.encoding import decode_height, decode_normals
from sslbench.dataset.lock import WriterLock
from sslbench.dataset.schema import SCHEMA_VERSION, Attempt, DatasetMeta, Episode
from sslbench.dataset.store import SPLIT_ARRAYS, UPGRADABLE, DatasetStore, read_root_attrs
from sslbench.errors import UserError


def _names(path: Path) -> tuple[Path, Path]:
    """(the new store being built, the old store moved aside during the swap)."""
    return path.with_name(f".{path.name}.upgrade.partial"), path.with_name(f".{path.name}.old.partial")


def _move(src: Path, dst: Path) -> None:
    """One rename of the swap (a directory; atomic on one filesystem)."""
    os.replace(src, dst)


def _finish_swap(path: Path) -> bool:
    """Complete a swap that a kill interrupted (``path`` gone, both copies beside it); True if done."""
    new, old = _names(path)
    if path.exists() or not old.exists():
        return False
    if new.exists():
        _move(new, path)
        shutil.rmtree(old)
    else:  # the new copy never got there: put the old one back
        _move(old, path)
    return True


class LegacyV1:
    """Read access to a schema version 1 store (zarr's public API only)."""

    def __init__(self, path: Path, attrs: dict):
        self.path = path
        self.info = attrs["sslbench"]
        self.user = attrs.get("user", {})
        meta = dict(self.info["meta"])
        meta["schema_version"] = SCHEMA_VERSION
        self.meta = validate_model(DatasetMeta, meta, where=f"{path}: meta")
        self.n = int(self.info["committed"]["attempts"])
        self.e = int(self.info["committed"]["episodes"])
        self.root = zarrio.open_group(path, mode="r")

    def _rows(self, name: str, lo: int, hi: int) -> np.ndarray:
        try:
            with zarrio.quiet():
                values = np.asarray(self.root[name][lo:hi])
        except Exception as exc:  # noqa: BLE001 - a damaged old store is the user's file
            raise UserError(f"{self.path}: {name} is unreadable ({type(exc).__name__}: {exc})") from None
        if zarrio.is_string_array(self.root[name]):
            values = np.array([str(v) for v in values.tolist()], dtype=object)
        if len(values) != hi - lo:
            raise UserError(f"{self.path}: {name} has fewer rows than its {hi} committed ones")
        return values

    def has(self, name: str) -> bool:
        with zarrio.quiet():
            return name in self.root["attempts"]

    def episodes(self) -> Iterator[Episode]:
        st = self.meta.storage
        first = self._rows("episodes/first", 0, self.e)
        count = self._rows("episodes/count", 0, self.e)
        ids = self._rows("episodes/id", 0, self.e)
        seeds = self._rows("episodes/scene_seed", 0, self.e)
        logs = self._rows("episodes/source_log", 0, self.e)
        gt = self.has("gt_q") and self.has("gt_action")
        for k in range(self.e):
            lo, hi = int(first[k]), int(first[k]) + int(count[k])
            color = self._rows("attempts/color", lo, hi).transpose(0, 2, 3, 1)
            height = decode_height(self._rows("attempts/height", lo, hi), st)
            normals = self._rows("attempts/normals", lo, hi).transpose(0, 2, 3, 1)
            if st.normals != "int8":
                normals = decode_normals(normals, st)  # int8 normals are copied as stored (store.append_episode)
            pixel = self._rows("attempts/pixel", lo, hi)
            euler = self._rows("attempts/euler", lo, hi)
            reward = self._rows("attempts/reward", lo, hi)
            extras = self._rows("attempts/extras", lo, hi)
            gt_q = self._rows("attempts/gt_q", lo, hi) if gt else None
            gt_action = self._rows("attempts/gt_action", lo, hi).transpose(0, 2, 3, 1) if gt else None
            attempts = []
            for j in range(hi - lo):
                try:
                    x = json.loads(str(extras[j]))
                except ValueError:
                    raise UserError(f"{self.path}: attempt {lo + j}: extras is not JSON") from None
                attempts.append(Attempt(color=np.ascontiguousarray(color[j]), height=height[j],
                                        normals=np.ascontiguousarray(normals[j]),
                                        pixel=(int(pixel[j][0]), int(pixel[j][1])), euler=euler[j],
                                        reward=int(reward[j]), gt_q=None if gt_q is None else gt_q[j],
                                        gt_action=None if gt_action is None else np.ascontiguousarray(gt_action[j]),
                                        extras=x))
            bg_color = self._rows("episodes/background_color", k, k + 1)[0].transpose(1, 2, 0)
            bg_height = decode_height(self._rows("episodes/background_height", k, k + 1)[0], st)
            yield Episode(episode_id=str(ids[k]), scene_seed=int(seeds[k]), background_color=np.ascontiguousarray(bg_color),
                          background_height=bg_height, attempts=attempts, source_log=str(logs[k]) or None)

    def splits(self) -> Iterator[tuple[str, dict, dict[str, np.ndarray]]]:
        for name, info in sorted(self.info.get("splits", {}).items()):
            arrays = {}
            for key in SPLIT_ARRAYS:
                where = f"splits/{name}/{key}"
                with zarrio.quiet():
                    arr = self.root[where]
                arrays[key] = self._rows(where, 0, arr.shape[0])
            yield name, {k: v for k, v in info.items() if k not in ("size", "negatives")}, arrays


def upgrade_store(path: str | os.PathLike, progress: bool = False) -> dict:
    """Convert the store at ``path`` to the current schema version in place; returns a summary."""
    from sslbench.dataset.validate import validate_store

    p = Path(path)
    swapped = _finish_swap(p)
    attrs = read_root_attrs(p, any_version=True)
    version = attrs["sslbench"]["meta"]["schema_version"]
    if version == SCHEMA_VERSION:
        return {"path": str(p), "from": version, "to": SCHEMA_VERSION, "changed": swapped}
    if version not in UPGRADABLE:
        raise UserError(f"{p}: schema version {version} cannot be upgraded (this sslbench upgrades "
                        f"{', '.join(map(str, UPGRADABLE))} to {SCHEMA_VERSION})")
    lock = WriterLock(p).acquire()
    old = LegacyV1(p, attrs)
    new_dir, old_dir = _names(p)
    shutil.rmtree(new_dir, ignore_errors=True)  # a killed earlier upgrade's copy
    try:
        store = DatasetStore.create(new_dir, old.meta)
        from sslbench.progress import progress as progress_bar

        with progress_bar(enabled=progress) as bar:
            task = bar.add_task(f"upgrading {p.name}", total=old.e)
            for ep in old.episodes():
                store.append_episode(ep)
                bar.advance(task)
        for name, info, arrays in old.splits():
            store.write_split(name, arrays["indices"], info, arrays["neg_image"], arrays["neg_pixels"],
                              arrays["neg_actions"])
        store._commit(user_changes=old.user)
        if store.num_attempts != old.n or store.num_episodes != old.e:
            raise UserError(f"{p}: its episodes hold {store.num_attempts} attempts in {store.num_episodes} "
                            f"episodes, but {old.n} in {old.e} are committed")
        validate_store(new_dir)
    except BaseException:
        shutil.rmtree(new_dir, ignore_errors=True)
        raise
    store.close()
    lock.release()
    _move(p, old_dir)
    _move(new_dir, p)
    shutil.rmtree(old_dir)
    return {"path": str(p), "from": version, "to": SCHEMA_VERSION, "changed": True,
            "attempts": old.n, "episodes": old.e}
