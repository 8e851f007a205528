"""The dataset store: a zarr v3 directory of grasp attempts, appended one episode at a time.

Layout (see datasets/README.md)::

    DATA/zarr.json                 group attributes: "sslbench" {meta, committed, splits}, "user" {...}
    DATA/attempts/{color,normals,gt_action} (N, 3, H, W) and {height,gt_q} (N, H, W), one chunk per attempt
    DATA/attempts/{pixel,euler,reward,episode,step,extras} (N[, k]), chunks of 1024 attempts
    DATA/episodes/{id,scene_seed,source_log,first,count}   (E,)
    DATA/episodes/background_color (E, 3, H, W), background_height (E, H, W), one chunk per episode
    DATA/splits/<name>/{indices,neg_image,neg_pixels,neg_actions}

Crash safety: every file that holds committed data is replaced atomically (zarr's local store does
so, and so do :class:`DirectChunks` and :class:`DirectRows`; the one-row chunks of new attempts,
which no reader looks at before the commit, are written in place), and ``append_episode`` writes the
arrays first and the committed counts (``sslbench.committed``) last. Arrays grow in steps of ``GROW_ROWS`` rows; readers and ``validate``
trust only the committed counts, so a process killed mid-episode leaves every earlier episode
readable, and the next append overwrites the uncommitted tail.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from sslbench.config import validate as validate_model
from sslbench.dataset import checks
from sslbench.dataset.encoding import (
    decode_height,
    decode_normals,
    encode_height,
    encode_normals,
    height_dtype,
    normals_dtype,
)
from sslbench.dataset.schema import SCHEMA_VERSION, Attempt, DatasetMeta, Episode
from sslbench.errors import UserError

#: Rows per chunk of the small per-attempt arrays (pixel, euler, ...).
SMALL_CHUNK = 1024
#: Per-attempt map arrays, each stored with one chunk per attempt.
MAP_ARRAYS = ("color", "height", "normals", "gt_q", "gt_action")
#: Arrays in attempts/ that every dataset has.
ATTEMPT_ARRAYS = ("color", "height", "normals", "pixel", "euler", "reward", "episode", "step", "extras")
EPISODE_ARRAYS = ("id", "scene_seed", "source_log", "first", "count", "background_color", "background_height")
SPLIT_ARRAYS = ("indices", "neg_image", "neg_pixels", "neg_actions")


def _compressor(level: int, typesize_shuffle: bool = True):
    from zarr.codecs import BloscCodec

    return BloscCodec(cname="zstd", clevel=level, shuffle="shuffle" if typesize_shuffle else "noshuffle")


def create_array(group, name: str, tail: tuple[int, ...], dtype: Any, chunk_rows: int, level: int, rows: int = 0):
    """An empty array growing along axis 0, chunked ``chunk_rows`` along it (whole rows otherwise)."""
    kwargs: dict[str, Any] = {}
    if dtype is not str:
        kwargs["compressors"] = _compressor(level)
    return group.create_array(name, shape=(rows, *tail), chunks=(chunk_rows, *tail), dtype=dtype,
                              chunk_key_encoding={"name": "default", "separator": "."}, overwrite=True, **kwargs)


#: Arrays grow in steps of this many rows, so that appending rarely rewrites their metadata.
GROW_ROWS = 1024


def _grow(arr, n: int):
    """Make room for ``n`` rows along axis 0 (rows past the committed count are scratch space)."""
    if arr.shape[0] < n:
        arr.resize((-(-n // GROW_ROWS) * GROW_ROWS, *arr.shape[1:]))


def looks_like_hdf5(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(8) == b"\x89HDF\r\n\x1a\n"
    except OSError:
        return False


def read_root_attrs(path: str | os.PathLike) -> dict:
    """The ``sslbench`` attributes of a store, with the checks that come before parsing the metadata."""
    p = Path(path)
    if not p.exists():
        raise UserError(f"{p}: no such dataset (the path does not exist)")
    if p.is_file():
        hint = "; it is an HDF5 file: convert it with 'sslbench dataset import'" if looks_like_hdf5(p) else ""
        raise UserError(f"{p}: not an sslbench dataset (a file, not a zarr directory){hint}")
    meta_file = p / "zarr.json"
    try:
        root = json.loads(meta_file.read_text())
    except FileNotFoundError:
        raise UserError(f"{p}: not an sslbench dataset (no zarr.json)") from None
    except (OSError, ValueError) as exc:
        raise UserError(f"{p}: not an sslbench dataset (zarr.json unreadable: {exc})") from None
    attrs = root.get("attributes", {}) if isinstance(root, dict) else {}
    info = attrs.get("sslbench")
    if not isinstance(info, dict) or "meta" not in info:
        raise UserError(f"{p}: not an sslbench dataset (zarr group without 'sslbench' attributes)")
    check_schema_version(p, info["meta"].get("schema_version"))
    return attrs


def check_schema_version(where: Any, version: Any) -> None:
    if not isinstance(version, int):
        raise UserError(f"{where}: schema_version is {version!r}, expected an integer")
    if version > SCHEMA_VERSION:
        raise UserError(f"{where}: dataset schema version {version} is newer than this sslbench's "
                        f"version {SCHEMA_VERSION}; upgrade sslbench to read it")


class DatasetStore:
    """A zarr v3 store of episodes of grasp attempts. Use :meth:`create` or :meth:`open`.

    One writer at a time: appends, splits and attributes of two writers must not interleave.
    """

    def __init__(self, path: Path, group, mode: str):
        self.path = path
        self._group = group
        self._mode = mode
        attrs = group.attrs.asdict()
        self._info: dict = attrs["sslbench"]
        self._user: dict = attrs.get("user", {})
        self.meta: DatasetMeta = validate_model(DatasetMeta, self._info["meta"], where=f"{path}: meta")
        self._attempts = _ArrayCache(group["attempts"])
        self._episodes = _ArrayCache(group["episodes"])
        self._open_arrays()
        e = self.num_episodes
        ids = self._episodes["id"][:e] if e else []
        self._episode_ids: list[str] = [str(s) for s in ids]
        self._episode_set = set(self._episode_ids)

    # ----------------------------------------------------------------- creation and opening
    @classmethod
    def create(cls, path: str | os.PathLike, meta: DatasetMeta) -> "DatasetStore":
        """A new, empty store at ``path`` (which must not exist or be an empty directory)."""
        import zarr

        p = Path(path)
        if p.exists() and (p.is_file() or any(p.iterdir())):
            raise UserError(f"{p}: already exists; choose a new dataset path")
        meta = validate_model(DatasetMeta, meta.model_dump() if isinstance(meta, DatasetMeta) else meta, "meta")
        group = zarr.open_group(str(p), mode="w")
        h, w = meta.shape
        st = meta.storage
        a = group.create_group("attempts")
        create_array(a, "color", (3, h, w), "uint8", 1, st.zstd_level)
        create_array(a, "height", (h, w), height_dtype(st), 1, st.zstd_level)
        create_array(a, "normals", (3, h, w), normals_dtype(st), 1, st.zstd_level)
        create_array(a, "pixel", (2,), "int32", SMALL_CHUNK, st.zstd_level)
        create_array(a, "euler", (3,), "float32", SMALL_CHUNK, st.zstd_level)
        create_array(a, "reward", (), "uint8", SMALL_CHUNK, st.zstd_level)
        create_array(a, "episode", (), "int32", SMALL_CHUNK, st.zstd_level)
        create_array(a, "step", (), "int32", SMALL_CHUNK, st.zstd_level)
        create_array(a, "extras", (), str, SMALL_CHUNK, st.zstd_level)
        e = group.create_group("episodes")
        create_array(e, "id", (), str, SMALL_CHUNK, st.zstd_level)
        create_array(e, "scene_seed", (), "int64", SMALL_CHUNK, st.zstd_level)
        create_array(e, "source_log", (), str, SMALL_CHUNK, st.zstd_level)
        create_array(e, "first", (), "int64", SMALL_CHUNK, st.zstd_level)
        create_array(e, "count", (), "int32", SMALL_CHUNK, st.zstd_level)
        create_array(e, "background_color", (3, h, w), "uint8", 1, st.zstd_level)
        create_array(e, "background_height", (h, w), height_dtype(st), 1, st.zstd_level)
        group.create_group("splits")
        info = {"meta": meta.model_dump(mode="json"), "committed": {"attempts": 0, "episodes": 0}, "splits": {}}
        group.attrs.update({"sslbench": info, "user": {}})
        return cls(p, group, "a")

    @classmethod
    def open(cls, path: str | os.PathLike, mode: str = "r") -> "DatasetStore":
        """Open an existing store; ``mode`` "r" (read) or "a" (append, splits, attributes)."""
        import zarr

        if mode not in ("r", "a"):
            raise ValueError(f"mode must be 'r' or 'a', got {mode!r}")
        p = Path(path)
        read_root_attrs(p)
        try:
            group = zarr.open_group(str(p), mode="r" if mode == "r" else "r+")
            store = cls(p, group, mode)
        except UserError:
            raise
        except Exception as exc:  # noqa: BLE001 - any damage to the zarr layout is the user's file
            raise UserError(f"{p}: not a complete sslbench dataset ({type(exc).__name__}: {exc})") from None
        return store

    def _open_arrays(self) -> None:
        """Open every array a store has (reading its metadata), so damage shows at open time."""
        for group, names in (("attempts", self.attempt_array_names()), ("episodes", EPISODE_ARRAYS)):
            for name in names:
                try:
                    self._arrays(group)[name]
                except KeyError:
                    raise UserError(f"{self.path}: array {group}/{name} is missing") from None

    # ----------------------------------------------------------------- sizes and metadata
    @property
    def num_attempts(self) -> int:
        return int(self._info["committed"]["attempts"])

    @property
    def num_episodes(self) -> int:
        return int(self._info["committed"]["episodes"])

    @property
    def shape(self) -> tuple[int, int]:
        return self.meta.shape

    @property
    def has_gt(self) -> bool:
        return "gt_q" in self._attempts and "gt_action" in self._attempts

    @property
    def splits(self) -> dict[str, dict]:
        """Registered splits: name -> {size, negatives, seed, by, ...}."""
        return dict(self._info.get("splits", {}))

    def has_episode(self, episode_id: str) -> bool:
        return episode_id in self._episode_set

    @property
    def episode_ids(self) -> list[str]:
        return list(self._episode_ids)

    def _require_append(self) -> None:
        if self._mode != "a":
            raise UserError(f"{self.path}: opened read-only; open with mode='a' to change it")

    def _write_attributes(self, info: dict, user: dict) -> None:
        """Rewrite the root attributes: one atomic replace of DATA/zarr.json."""
        # one write for both keys (``attrs.update`` would rewrite zarr.json once per key)
        self._group.update_attributes({"sslbench": info, "user": user})
        self._info, self._user = info, user

    def _on_disk(self) -> tuple[dict, dict]:
        """The root attributes as they are on disk now (another handle may have changed ``user``)."""
        attrs = read_root_attrs(self.path)
        return attrs["sslbench"], attrs.get("user", {})

    def _commit(self, user_changes: dict | None = None, **changes: Any) -> None:
        """Apply ``changes`` to the ``sslbench`` attributes (committed counts, splits) and
        ``user_changes`` to the user attributes, in one write."""
        _, user = self._on_disk()
        self._write_attributes({**self._info, **changes}, {**user, **(user_changes or {})})

    def get_attr(self, key: str, default: Any = None) -> Any:
        """A user attribute (JSON value) stored with the dataset."""
        return self._user.get(key, default)

    def set_attr(self, key: str, value: Any) -> None:
        """Store a JSON-able user attribute (ingest keeps its log hashes here)."""
        self._require_append()
        value = self._json_attrs({key: value})[key]
        info, user = self._on_disk()
        if info.get("committed") != self._info.get("committed"):
            raise UserError(f"{self.path}: changed by another writer since it was opened; open it again")
        self._write_attributes(self._info, {**user, key: value})

    @staticmethod
    def _json_attrs(attrs: dict) -> dict:
        """``attrs`` as plain JSON values; a value that is not JSON-able raises :class:`UserError`."""
        out = {}
        for key, value in attrs.items():
            try:
                out[key] = json.loads(json.dumps(value))
            except (TypeError, ValueError) as exc:
                raise UserError(f"attribute {key!r} is not JSON-serializable ({exc})") from None
        return out

    # ----------------------------------------------------------------- appending
    def append_episode(self, ep: Episode, user_attrs: dict | None = None) -> range:
        """Append one episode; the store is valid (and committed) when this returns.

        Everything is checked before anything is written; a bad attempt raises :class:`UserError`.
        ``user_attrs``: user attributes (as :meth:`set_attr`) to set in the same atomic write as the
        committed counts (ingest records its logs so). Returns the store indices of the new attempts.
        """
        self._require_append()
        user_attrs = self._json_attrs(user_attrs or {})
        hw = self.shape
        st = self.meta.storage
        eid = str(ep.episode_id)
        if not eid:
            raise UserError("episode_id must be a non-empty string")
        if self.has_episode(eid):
            raise UserError(f"episode {eid!r} is already in {self.path}")
        where_ep = f"episode {eid!r}"
        checks.check_shape(where_ep, "background_color", ep.background_color, (*hw, 3), "uint8")
        checks.check_shape(where_ep, "background_height", ep.background_height, hw)
        checks.check_heights(lambda i: where_ep, np.asarray(ep.background_height)[None], st, "background_height")
        if not ep.attempts:
            raise UserError(f"{where_ep}: has no attempts")
        for k, att in enumerate(ep.attempts):
            checks.check_attempt_shapes(f"{where_ep} attempt {k}", att, hw)
        gt_q = self._gt_stack(ep, "gt_q")
        gt_action = self._gt_stack(ep, "gt_action")

        def where(k: int) -> str:
            return f"{where_ep} attempt {k}"

        color = np.stack([a.color for a in ep.attempts])
        height = np.stack([np.asarray(a.height, np.float32) for a in ep.attempts])
        normals = np.stack([np.asarray(a.normals, np.float32) for a in ep.attempts])
        pixel = np.array([[int(a.pixel[0]), int(a.pixel[1])] for a in ep.attempts], dtype=np.int64)
        euler = np.stack([np.asarray(a.euler, np.float32) for a in ep.attempts])
        reward = np.array([a.reward for a in ep.attempts])
        checks.check_heights(where, height, st)
        checks.check_normals(where, normals)
        checks.check_actions(where, pixel, euler, reward, hw)
        checks.check_ground_truth(where, gt_q, gt_action)

        n0, e0, k = self.num_attempts, self.num_episodes, len(ep.attempts)
        n1 = n0 + k
        a = self._attempts
        columns = {
            "color": color.transpose(0, 3, 1, 2),
            "height": encode_height(height, st),
            "normals": encode_normals(normals, st).transpose(0, 3, 1, 2),
            "pixel": pixel.astype(np.int32),
            "euler": euler,
            "reward": reward.astype(np.uint8),
            "episode": np.full(k, e0, dtype=np.int32),
            "step": np.arange(k, dtype=np.int32),
            "extras": np.array([json.dumps(x.extras, sort_keys=True) for x in ep.attempts], dtype=object),
        }
        if gt_q is not None:
            columns["gt_q"] = gt_q
            columns["gt_action"] = gt_action.transpose(0, 3, 1, 2)
        self._ensure_gt_arrays(gt_q is not None)
        writes = [("attempts", name, n0, values) for name, values in columns.items()]
        episode_columns = {
            "id": np.array([eid], dtype=object),
            "scene_seed": np.array([int(ep.scene_seed)], dtype=np.int64),
            "source_log": np.array([ep.source_log or ""], dtype=object),
            "first": np.array([n0], dtype=np.int64),
            "count": np.array([k], dtype=np.int32),
            "background_color": ep.background_color.transpose(2, 0, 1)[None],
            "background_height": encode_height(np.asarray(ep.background_height, np.float32), st)[None],
        }
        writes += [("episodes", name, e0, values) for name, values in episode_columns.items()]
        self._write_all(writes)
        self._commit(user_changes=user_attrs, committed={"attempts": n1, "episodes": e0 + 1})
        self._episode_ids.append(eid)
        self._episode_set.add(eid)
        return range(n0, n1)

    def _write_rows(self, group: str, name: str, start: int, values: np.ndarray) -> None:
        """Set the array's length to ``start + len(values)`` and write the rows from ``start``."""
        self._write_all([(group, name, start, values)])

    def _write_all(self, writes: list[tuple[str, str, int, np.ndarray]]) -> None:
        """:meth:`_write_rows` for several arrays: map arrays chunk by chunk (:class:`DirectChunks`),
        the others through zarr in one batch (one trip to zarr's event loop rather than one per array)."""
        import asyncio

        from zarr.core.sync import sync

        jobs = []
        for group, name, start, values in writes:
            arr = self._arrays(group)[name]
            _grow(arr, start + len(values))
            direct = self._direct(group, name)
            committed = self.num_attempts if group == "attempts" else self.num_episodes
            if direct is not None:
                # one row per chunk: the chunks of rows past the committed count hold no committed data
                direct.write(start, values, in_place=start >= committed)
            elif (rows := self._direct_rows(group, name)) is not None:
                rows.write(start, values)  # chunks of many rows, committed ones among them: replaced atomically
            else:
                jobs.append(arr.async_array.setitem(slice(start, start + len(values)), values))
        if jobs:
            async def _gather() -> None:
                await asyncio.gather(*jobs)

            sync(_gather())

    def _gt_stack(self, ep: Episode, name: str) -> np.ndarray | None:
        """The episode's stacked ground-truth map ``name``, checking it is given for all attempts or none."""
        present = [getattr(a, name) is not None for a in ep.attempts]
        if any(present) and not all(present):
            k = present.index(False)
            raise UserError(f"episode {ep.episode_id!r} attempt {k}: {name} is missing while other attempts have it")
        has = all(present)
        if self.num_attempts and has != (name in self._attempts):
            state = "has" if has else "lacks"
            other = "have none" if has else "have it"
            raise UserError(f"episode {ep.episode_id!r}: {state} {name} but the dataset's earlier attempts {other}")
        if not has:
            return None
        return np.stack([np.asarray(getattr(a, name), np.float32) for a in ep.attempts])

    def _ensure_gt_arrays(self, needed: bool) -> None:
        if not needed or "gt_q" in self._attempts:
            return
        h, w = self.shape
        level = self.meta.storage.zstd_level
        self._attempts.create("gt_q", (h, w), "float32", 1, level)
        self._attempts.create("gt_action", (3, h, w), "float32", 1, level)

    # ----------------------------------------------------------------- reading
    def _check_index(self, i: int) -> int:
        n = self.num_attempts
        if not 0 <= int(i) < n:
            raise UserError(f"attempt index {i} is outside 0..{n - 1} ({self.path} has {n} attempts)")
        return int(i)

    def attempt(self, i: int) -> Attempt:
        """Attempt ``i`` (store order), decoded to the in-memory types."""
        i = self._check_index(i)
        a, st = self._attempts, self.meta.storage
        return Attempt(
            color=np.ascontiguousarray(np.asarray(a["color"][i]).transpose(1, 2, 0)),
            height=decode_height(np.asarray(a["height"][i]), st),
            normals=np.ascontiguousarray(decode_normals(np.asarray(a["normals"][i]).transpose(1, 2, 0), st)),
            pixel=tuple(int(v) for v in a["pixel"][i]),
            euler=np.asarray(a["euler"][i], dtype=np.float32),
            reward=int(a["reward"][i]),
            gt_q=np.asarray(a["gt_q"][i]) if self.has_gt else None,
            gt_action=np.ascontiguousarray(np.asarray(a["gt_action"][i]).transpose(1, 2, 0)) if self.has_gt else None,
            extras=json.loads(str(a["extras"][i])),
        )

    def episode_of(self, i: int) -> tuple[int, int]:
        """(episode index, step within the episode) of attempt ``i``."""
        i = self._check_index(i)
        return int(self._attempts["episode"][i]), int(self._attempts["step"][i])

    def episode_record(self, e: int) -> dict:
        """Episode ``e``'s id, scene seed, source log, first attempt index and attempt count."""
        if not 0 <= e < self.num_episodes:
            raise UserError(f"episode index {e} is outside 0..{self.num_episodes - 1}")
        ep = self._episodes
        log = str(ep["source_log"][e])
        return {"episode_id": str(ep["id"][e]), "scene_seed": int(ep["scene_seed"][e]), "source_log": log or None,
                "first": int(ep["first"][e]), "count": int(ep["count"][e])}

    def background(self, e: int) -> tuple[np.ndarray, np.ndarray]:
        """Episode ``e``'s empty-bin (color uint8 (H,W,3), height float32 (H,W))."""
        ep = self._episodes
        return np.ascontiguousarray(np.asarray(ep["background_color"][e]).transpose(1, 2, 0)), decode_height(np.asarray(ep["background_height"][e]),
                                                                    self.meta.storage)

    def column(self, name: str, group: str = "attempts") -> np.ndarray:
        """A whole committed small column, e.g. ``column("reward")`` or ``column("first", "episodes")``."""
        n = self.num_attempts if group == "attempts" else self.num_episodes
        arr = self._arrays(group)[name]
        return np.asarray(arr[:n]) if n else np.zeros((0, *arr.shape[1:]), dtype=arr.dtype)

    def read_rows(self, name: str, indices: np.ndarray, group: str = "attempts") -> np.ndarray:
        """Stored (encoded) rows ``indices`` of array ``group/name``, in the order given."""
        arr = self._arrays(group)[name]
        idx = np.asarray(indices, dtype=np.int64)
        if idx.size == 0:
            return np.zeros((0, *arr.shape[1:]), dtype=arr.dtype)
        direct = self._direct(group, name)
        if direct is not None:
            return direct.read(idx)
        order = np.argsort(idx, kind="stable")
        sorted_idx = idx[order]
        lo, hi = int(sorted_idx[0]), int(sorted_idx[-1]) + 1
        if hi - lo == idx.size:  # a contiguous block: one slice
            block = np.asarray(arr[lo:hi])
        else:
            uniq, inverse = np.unique(sorted_idx, return_inverse=True)
            block = np.asarray(arr.get_orthogonal_selection((uniq,)))[inverse]
        out = np.empty_like(block)
        out[order] = block
        return out

    def read_maps(self, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Decoded (color uint8 (N,H,W,3), height float32 (N,H,W), normals float32 (N,H,W,3))."""
        st = self.meta.storage
        color = self.read_rows("color", indices).transpose(0, 2, 3, 1)
        normals = decode_normals(self.read_rows("normals", indices).transpose(0, 2, 3, 1), st)
        return color, decode_height(self.read_rows("height", indices), st), normals

    # ----------------------------------------------------------------- splits
    def write_split(self, name: str, indices: np.ndarray, info: dict, neg_image: np.ndarray | None = None,
                    neg_pixels: np.ndarray | None = None, neg_actions: np.ndarray | None = None) -> None:
        """Store split ``name``: unregister the old one, write the arrays, then register the new one.

        A crash in between leaves the dataset without that split, never with a half-written one.
        """
        self._require_append()
        if name in self.splits:
            self._commit(splits={k: v for k, v in self.splits.items() if k != name})
        neg_image = np.zeros(0, np.int64) if neg_image is None else neg_image
        neg_pixels = np.zeros((0, 2), np.int32) if neg_pixels is None else neg_pixels
        neg_actions = np.zeros((0, 3), np.float32) if neg_actions is None else neg_actions
        level = self.meta.storage.zstd_level
        g = self._group["splits"].require_group(name)
        for key, values in (("indices", np.asarray(indices, np.int64)), ("neg_image", np.asarray(neg_image, np.int64)),
                            ("neg_pixels", np.asarray(neg_pixels, np.int32)),
                            ("neg_actions", np.asarray(neg_actions, np.float32))):
            arr = create_array(g, key, values.shape[1:], values.dtype, max(1, min(65536, len(values))), level,
                                rows=len(values))
            if len(values):
                arr[:] = values
        splits = self.splits
        splits[name] = {**info, "size": int(len(indices)), "negatives": int(len(neg_image))}
        self._commit(splits=splits)

    def split_arrays(self, name: str) -> dict[str, np.ndarray]:
        """The stored arrays of split ``name``: indices, neg_image, neg_pixels, neg_actions."""
        if name not in self.splits:
            known = ", ".join(sorted(self.splits)) or "none; make them with 'sslbench dataset split'"
            raise UserError(f"{self.path}: no split named {name!r} (splits: {known})")
        g = self._group["splits"][name]
        return {key: np.asarray(g[key][:]) for key in SPLIT_ARRAYS}

    # ----------------------------------------------------------------- identity
    def fingerprint(self) -> str:
        """A content hash of the committed data, metadata (less creation time) and splits."""
        h = hashlib.blake2b(digest_size=16)
        meta = self.meta.model_dump(mode="json")
        meta.pop("created", None)
        meta.pop("tool_version", None)
        splits = {k: {kk: vv for kk, vv in v.items() if kk != "created"} for k, v in self.splits.items()}
        h.update(json.dumps({"meta": meta, "committed": self._info["committed"], "splits": splits},
                            sort_keys=True).encode())
        for group, names, n in (("attempts", self.attempt_array_names(), self.num_attempts),
                                ("episodes", EPISODE_ARRAYS, self.num_episodes)):
            for name in names:
                for block in self.blocks(group, name, n):
                    h.update(f"{group}/{name}".encode())
                    h.update(_as_bytes(block))
        for name in sorted(self.splits):
            for key, values in self.split_arrays(name).items():
                h.update(f"splits/{name}/{key}".encode())
                h.update(_as_bytes(values))
        return h.hexdigest()

    def attempt_array_names(self) -> tuple[str, ...]:
        return ATTEMPT_ARRAYS + (("gt_q", "gt_action") if self.has_gt else ())

    def blocks(self, group: str, name: str, n: int, rows: int = 256) -> Iterable[np.ndarray]:
        """The committed rows of ``group/name`` in blocks of ``rows``."""
        for start in range(0, n, rows):
            yield self.read_rows(name, np.arange(start, min(n, start + rows)), group)

    def raw_array(self, group: str, name: str):
        """The zarr array ``group/name`` itself (for export and validation)."""
        return self._arrays(group)[name]

    @property
    def attributes(self) -> dict:
        """A copy of the root attributes: ``sslbench`` (meta, committed, splits) and ``user``."""
        return json.loads(json.dumps({"sslbench": self._info, "user": self._user}))

    def _direct(self, group: str, name: str) -> DirectChunks | None:
        """The cached :class:`DirectChunks` of a map array (None for other arrays)."""
        cache = self._arrays(group)
        if name not in cache.direct:
            cache.direct[name] = direct_chunks(cache[name])
        return cache.direct[name]

    def _direct_rows(self, group: str, name: str) -> DirectRows | None:
        """The cached :class:`DirectRows` writer of a small array (None: write through zarr)."""
        cache = self._arrays(group)
        if name not in cache.rows:
            cache.rows[name] = direct_rows(cache[name])
        return cache.rows[name]

    def _arrays(self, group: str) -> "_ArrayCache":
        if group == "attempts":
            return self._attempts
        if group == "episodes":
            return self._episodes
        return _ArrayCache(self._group[group])


class _ArrayCache:
    """The arrays of a zarr group, opened once (opening reads and parses zarr.json every time)."""

    def __init__(self, group):
        self.group = group
        self._open: dict = {}
        self._absent: set = set()
        self.direct: dict = {}
        self.rows: dict = {}

    def __contains__(self, name: str) -> bool:
        # absence is remembered too (one writer at a time: only :meth:`create` adds arrays)
        if name not in self._open and name not in self._absent:
            if name in self.group:
                return True
            self._absent.add(name)
        return name in self._open or name not in self._absent

    def __getitem__(self, name: str):
        if name not in self._open:
            self._open[name] = self.group[name]
        return self._open[name]

    def create(self, name: str, tail: tuple[int, ...], dtype, chunk_rows: int, level: int):
        self._open[name] = create_array(self.group, name, tail, dtype, chunk_rows, level)
        self._absent.discard(name)
        return self._open[name]


class DirectChunks:
    """Fast whole-row I/O for arrays chunked one row per chunk, Blosc-compressed, on a local store.

    zarr's codec pipeline costs about 1 ms per chunk written and 0.3 ms per chunk read in Python; a
    900-attempt split has 2700 map chunks. This reads and writes the chunk files that the array's
    chunk key encoding names, with the array's own Blosc settings (the bytes codec is a no-op for
    native byte order), so zarr reads what it writes and the other way round. Files are replaced
    atomically. :func:`direct_chunks` returns None for any other layout, and zarr is used instead.
    """

    def __init__(self, arr, blosc):
        import numcodecs

        meta = arr.metadata
        self.root = Path(arr.store_path.store.root) / arr.store_path.path
        self.tail = tuple(arr.shape[1:])
        self.dtype = np.dtype(arr.dtype)
        self.key = meta.chunk_key_encoding.encode_chunk_key
        self.fill = np.asarray(meta.fill_value, dtype=self.dtype)
        self.codec = numcodecs.Blosc(cname=blosc.cname.name, clevel=blosc.clevel,
                                     shuffle={"noshuffle": 0, "shuffle": 1, "bitshuffle": 2}[blosc.shuffle.name],
                                     blocksize=blosc.blocksize, typesize=self.dtype.itemsize)

    def path(self, i: int) -> Path:
        return self.root / self.key((int(i),) + (0,) * len(self.tail))

    def read(self, indices: np.ndarray) -> np.ndarray:
        out = np.empty((len(indices), *self.tail), dtype=self.dtype)
        for j, i in enumerate(indices):
            try:
                raw = self.path(i).read_bytes()
            except FileNotFoundError:  # zarr skips chunks that equal the fill value
                out[j] = self.fill
                continue
            try:
                out[j] = np.frombuffer(self.codec.decode(raw), dtype=self.dtype).reshape(self.tail)
            except (RuntimeError, ValueError) as exc:
                raise UserError(f"{self.path(i)}: chunk of row {int(i)} is corrupt ({exc})") from None
        return out

    def write(self, start: int, values: np.ndarray, in_place: bool = False) -> None:
        """Write rows from ``start``, each chunk file replaced atomically; ``in_place``: written
        directly instead, for rows past the committed count (readers do not look at them, and a
        chunk that a crash left half-written is rewritten by the next append)."""
        values = np.ascontiguousarray(values, dtype=self.dtype)
        for j in range(len(values)):
            target = self.path(start + j)
            if in_place:
                with open(target, "wb") as f:
                    f.write(self.codec.encode(values[j]))
                continue
            tmp = target.with_name(f".{target.name}.partial")
            tmp.write_bytes(self.codec.encode(values[j]))
            os.replace(tmp, target)


class DirectRows:
    """Row writes, without zarr's codec pipeline, for the small arrays (chunks of many rows).

    Each chunk the rows fall in is taken from the last one this writer wrote (when its file is
    unchanged since) or read from its file, updated, encoded with the array's own codecs and
    replaced atomically, so zarr reads what this writes. :func:`direct_rows` returns None for any
    layout it does not know, and zarr is used instead.
    """

    def __init__(self, arr, encode, decode, fill):
        meta = arr.metadata
        self.root = Path(arr.store_path.store.root) / arr.store_path.path
        self.rows = int(meta.chunks[0])
        self.tail = tuple(arr.shape[1:])
        self.key = meta.chunk_key_encoding.encode_chunk_key
        self.encode, self.decode, self.fill = encode, decode, fill
        self._last: tuple[int, tuple, np.ndarray] | None = None  # chunk index, file stat, rows

    def path(self, c: int) -> Path:
        return self.root / self.key((int(c),) + (0,) * len(self.tail))

    @staticmethod
    def _stat(path: Path) -> tuple:
        st = path.stat()
        return st.st_ino, st.st_size, st.st_mtime_ns

    def _chunk(self, c: int) -> np.ndarray:
        path = self.path(c)
        if self._last is not None and self._last[0] == c:
            try:
                if self._stat(path) == self._last[1]:
                    return self._last[2]
            except FileNotFoundError:
                pass
        try:
            raw = path.read_bytes()
        except FileNotFoundError:  # zarr skips chunks that equal the fill value
            return self.fill()
        try:
            return self.decode(raw)
        except (RuntimeError, ValueError, TypeError) as exc:
            raise UserError(f"{path}: chunk {c} is corrupt ({exc})") from None

    def write(self, start: int, values: np.ndarray) -> None:
        n, r = len(values), self.rows
        for c in range(start // r, (start + n - 1) // r + 1):
            block = self._chunk(c)
            lo, hi = max(start, c * r), min(start + n, (c + 1) * r)
            block[lo - c * r:hi - c * r] = values[lo - start:hi - start]
            target = self.path(c)
            tmp = target.with_name(f".{target.name}.partial")
            tmp.write_bytes(self.encode(block))
            os.replace(tmp, target)
            self._last = (c, self._stat(target), block)


def direct_rows(arr) -> DirectRows | None:
    """:class:`DirectRows` for a numeric (bytes + Blosc) or string (vlen-utf8 + zstd) array on a
    local store, chunked along axis 0 only; else None."""
    import numcodecs
    from zarr.codecs import BloscCodec, BytesCodec, VLenUTF8Codec, ZstdCodec
    from zarr.storage import LocalStore

    meta = arr.metadata
    codecs = getattr(meta, "codecs", ())
    if (not isinstance(arr.store_path.store, LocalStore) or len(codecs) != 2 or len(meta.chunks) != len(arr.shape)
            or tuple(meta.chunks[1:]) != tuple(arr.shape[1:]) or not hasattr(meta.chunk_key_encoding, "encode_chunk_key")):
        return None
    shape = (int(meta.chunks[0]), *arr.shape[1:])
    if isinstance(codecs[0], VLenUTF8Codec) and isinstance(codecs[1], ZstdCodec):
        text, zstd = numcodecs.VLenUTF8(), numcodecs.Zstd(level=codecs[1].level, checksum=codecs[1].checksum)
        fill_value = str(meta.fill_value)

        def fill() -> np.ndarray:
            return np.full(shape, fill_value, dtype=object)

        def encode(block: np.ndarray) -> bytes:
            return bytes(zstd.encode(text.encode(block)))

        def decode(raw: bytes) -> np.ndarray:
            return np.asarray(text.decode(zstd.decode(raw)), dtype=object).reshape(shape)

        return DirectRows(arr, encode, decode, fill)
    if not (isinstance(codecs[0], BytesCodec) and isinstance(codecs[1], BloscCodec)):
        return None
    dtype = np.dtype(arr.dtype)
    if dtype.kind not in "biuf" or (dtype.itemsize > 1 and (codecs[0].endian is None
                                                            or codecs[0].endian.value != sys.byteorder)):
        return None
    blosc = codecs[1]
    codec = numcodecs.Blosc(cname=blosc.cname.name, clevel=blosc.clevel,
                            shuffle={"noshuffle": 0, "shuffle": 1, "bitshuffle": 2}[blosc.shuffle.name],
                            blocksize=blosc.blocksize, typesize=dtype.itemsize)
    fill_value = np.asarray(meta.fill_value, dtype=dtype)
    return DirectRows(arr, lambda block: bytes(codec.encode(np.ascontiguousarray(block))),
                      lambda raw: np.frombuffer(codec.decode(raw), dtype=dtype).reshape(shape).copy(),
                      lambda: np.full(shape, fill_value, dtype=dtype))


def direct_chunks(arr) -> DirectChunks | None:
    """:class:`DirectChunks` for ``arr`` when its layout allows, else None."""
    from zarr.codecs import BloscCodec, BytesCodec
    from zarr.storage import LocalStore

    meta = arr.metadata
    codecs = getattr(meta, "codecs", ())
    if (not isinstance(arr.store_path.store, LocalStore) or len(codecs) != 2
            or not isinstance(codecs[0], BytesCodec) or not isinstance(codecs[1], BloscCodec)
            or meta.chunks != (1, *arr.shape[1:]) or not hasattr(meta.chunk_key_encoding, "encode_chunk_key")):
        return None
    dtype = np.dtype(arr.dtype)
    if dtype.itemsize > 1 and (codecs[0].endian is None or codecs[0].endian.value != sys.byteorder):
        return None
    return DirectChunks(arr, codecs[1])


def _as_bytes(values: np.ndarray) -> bytes:
    if values.dtype == object or values.dtype.kind in "UT":
        return json.dumps([str(v) for v in values.tolist()]).encode()
    return np.ascontiguousarray(values).tobytes()
