"""The dataset store: a zarr v3 directory of grasp attempts, appended one episode at a time.

Layout, schema version 2 (see datasets/README.md)::

    DATA/zarr.json                 group attributes: "sslbench" {meta, committed, splits}, "user" {...}
    DATA/attempts/{color,normals,gt_action} (N, 3, H, W) and {height,gt_q} (N, H, W), chunks of 16 attempts
    DATA/attempts/{pixel,euler,reward,episode,step,extras} (N[, k]), chunks of 1024 attempts
    DATA/episodes/{id,scene_seed,source_log,first,count}   (E,)
    DATA/episodes/background_color (E, 3, H, W), background_height (E, H, W), chunks of 16 episodes
    DATA/splits/<name>/{indices,neg_image,neg_pixels,neg_actions}

Every array is exactly as long as the committed count, so any zarr (or, after export, h5py) reader
sees real rows only. Height is a float32 array (metres) to every reader, stored as uint16 through
numcodecs' ``FixedScaleOffset`` filter; normals are the int8 ``round(127 n)`` themselves (a float32
filter for them made a 900-attempt split load 2-3x slower; the array's attributes say how to read them).

Crash safety: every file is replaced atomically (:class:`sslbench.dataset.zarrio.AtomicLocalStore`,
on every zarr release), and ``append_episode``/``append_episodes`` check everything first, then grow and write
each array, then write the committed counts (``sslbench.committed`` in DATA/zarr.json) last, in one
atomic replace: that is the commit. A process killed before it leaves arrays longer than the
committed count; readers and ``validate`` trust only the committed counts, and the next writer
trims the arrays back before it appends.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from sslbench.atomic import remove_dead_leftovers, temp_path
from sslbench.config import validate as validate_model
from sslbench.dataset import checks, zarrio
from sslbench.dataset.lock import WriterLock
from sslbench.dataset.encoding import decode_normals, encode_normals, normals_dtype
from sslbench.dataset.schema import SCHEMA_VERSION, Attempt, DatasetMeta, Episode
from sslbench.errors import UserError

#: Attempts (or episodes) per chunk of the map arrays: an append rewrites at most one partly filled
#: chunk per array, and a 900-attempt store has about 60 chunk files per map array.
MAP_CHUNK = 16
#: Rows per chunk of the small per-attempt arrays (pixel, euler, ...).
SMALL_CHUNK = 1024
#: Per-attempt map arrays.
MAP_ARRAYS = ("color", "height", "normals", "gt_q", "gt_action")
#: Arrays in attempts/ that every dataset has.
ATTEMPT_ARRAYS = ("color", "height", "normals", "pixel", "euler", "reward", "episode", "step", "extras")
EPISODE_ARRAYS = ("id", "scene_seed", "source_log", "first", "count", "background_color", "background_height")
SPLIT_ARRAYS = ("indices", "neg_image", "neg_pixels", "neg_actions")
#: Attributes of attempts/normals when stored as int8, for readers other than sslbench.
NORMALS_INT8_ATTRS = {"encoding": "int8 round(127 * n); read as value / 127, then normalize to unit length",
                      "scale_factor": 1.0 / 127.0}
#: What :meth:`DatasetStore.fingerprint` leaves out: nothing training sees depends on them.
FINGERPRINT_META_EXCLUDED = ("created", "tool_version", "schema_version")
FINGERPRINT_ARRAYS_EXCLUDED = ("extras", "id", "source_log")
#: Schema versions that ``sslbench dataset upgrade`` converts.
UPGRADABLE = (1,)


def looks_like_hdf5(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(8) == b"\x89HDF\r\n\x1a\n"
    except OSError:
        return False


def read_root_attrs(path: str | os.PathLike, any_version: bool = False) -> dict:
    """The root attributes of a store, with the checks that come before parsing the metadata.

    ``any_version``: accept an older schema version (for ``sslbench dataset upgrade``).
    """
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
    info = attrs.get("sslbench") if isinstance(attrs, dict) else None
    if not isinstance(info, dict) or not isinstance(info.get("meta"), dict):
        raise UserError(f"{p}: not an sslbench dataset (zarr group without 'sslbench' attributes)")
    check_schema_version(p, info["meta"].get("schema_version"), any_version=any_version)
    committed = info.get("committed")
    if (not isinstance(committed, dict) or not all(isinstance(committed.get(k), int) and committed[k] >= 0
                                                   for k in ("attempts", "episodes"))):
        raise UserError(f"{p}: zarr.json has no valid committed counts (sslbench.committed)")
    return attrs


def check_schema_version(where: Any, version: Any, any_version: bool = False) -> None:
    if not isinstance(version, int) or isinstance(version, bool):
        raise UserError(f"{where}: schema_version is {version!r}, expected an integer")
    if version > SCHEMA_VERSION:
        raise UserError(f"{where}: dataset schema version {version} is newer than this sslbench's "
                        f"version {SCHEMA_VERSION}; upgrade sslbench to read it")
    if version < SCHEMA_VERSION and not any_version:
        if version in UPGRADABLE:
            raise UserError(f"{where}: dataset schema version {version} is older than this sslbench's version "
                            f"{SCHEMA_VERSION}; convert it with 'sslbench dataset upgrade {where}'")
        raise UserError(f"{where}: dataset schema version {version} is not supported (this sslbench reads "
                        f"version {SCHEMA_VERSION})")


def _unreadable(where: str, exc: BaseException) -> UserError:
    text = str(exc).splitlines()[0] if str(exc) else ""
    return UserError(f"{where} is unreadable ({type(exc).__name__}{': ' + text if text else ''})")


def _publish(tmp: Path, path: Path) -> None:
    """Rename the finished store ``tmp`` to ``path`` (an empty directory there is replaced)."""
    try:
        os.rename(tmp, path)
    except OSError as exc:
        if path.exists():
            raise UserError(f"{path}: another writer created it meanwhile; rerun to append to it") from None
        raise UserError(f"{path}: cannot create the dataset ({exc.strerror})") from None


def _resize(arr, rows: int) -> None:
    """Set the array's length (axis 0) to ``rows``."""
    if arr.shape[0] != rows:
        arr.resize((rows, *arr.shape[1:]))


def _write_column(arr, start: int, values: np.ndarray) -> None:
    """Grow ``arr`` to ``start + len(values)`` rows and write the rows from ``start``."""
    _resize(arr, start + len(values))
    arr[start:start + len(values)] = values


class DatasetStore:
    """A zarr v3 store of episodes of grasp attempts. Use :meth:`create` or :meth:`open`.

    One writer at a time: appends, splits and attributes of two writers must not interleave.
    """

    def __init__(self, path: Path, group, mode: str):
        self.path = path
        self._group = group
        self._mode = mode
        self._lock: WriterLock | None = None
        attrs = group.attrs.asdict()
        self._info: dict = attrs["sslbench"]
        self._user: dict = attrs.get("user", {})
        self.meta: DatasetMeta = validate_model(DatasetMeta, self._info["meta"], where=f"{path}: meta")
        self._attempts = _ArrayCache(path, group, "attempts", self.meta)
        self._episodes = _ArrayCache(path, group, "episodes", self.meta)
        self._open_arrays()
        e = self.num_episodes
        ids = self.column("id", "episodes") if e else []
        self._episode_ids: list[str] = [str(s) for s in ids]
        self._episode_set = set(self._episode_ids)

    # ----------------------------------------------------------------- creation and opening
    @classmethod
    def create(cls, path: str | os.PathLike, meta: DatasetMeta) -> "DatasetStore":
        """A new, empty store at ``path`` (which must not exist or be an empty directory).

        The store is built in a hidden directory beside ``path`` and renamed into place complete, so
        a kill (or Ctrl-C) during creation leaves no half-made dataset at ``path``, only the hidden
        directory, which the next :meth:`create` removes. Returns the store opened for appending
        (holding the writer lock).
        """
        p = Path(path)
        if p.exists() and (p.is_file() or any(p.iterdir())):
            raise UserError(f"{p}: already exists; choose a new dataset path")
        meta = validate_model(DatasetMeta, meta.model_dump() if isinstance(meta, DatasetMeta) else meta, "meta")
        zarrio.check_codecs()
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"{p.parent}: cannot create the dataset's folder ({exc.strerror})") from None
        remove_dead_leftovers(p)
        tmp = temp_path(p, zarrio.PARTIAL, kind="create")
        try:
            group = zarrio.open_group(tmp, mode="w-")
            h, w = meta.shape
            a = group.create_group("attempts")
            e = group.create_group("episodes")
            group.create_group("splits")
            for g, name in [(a, n) for n in ATTEMPT_ARRAYS] + [(e, n) for n in EPISODE_ARRAYS]:
                tail, dtype, rows, filters = array_spec(meta, name)
                arr = zarrio.create_array(g, name, (0, *tail), (rows, *tail), dtype, meta.storage.zstd_level,
                                          filters)
                if name == "normals" and meta.storage.normals == "int8":
                    arr.attrs.update(NORMALS_INT8_ATTRS)
            info = {"meta": meta.model_dump(mode="json"), "committed": {"attempts": 0, "episodes": 0},
                    "splits": {}}
            group.update_attributes({"sslbench": info, "user": {}})
            _publish(tmp, p)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return cls.open(p, mode="a")

    @classmethod
    def open(cls, path: str | os.PathLike, mode: str = "r") -> "DatasetStore":
        """Open an existing store; ``mode`` "r" (read) or "a" (append, splits, attributes)."""
        if mode not in ("r", "a"):
            raise ValueError(f"mode must be 'r' or 'a', got {mode!r}")
        p = Path(path)
        read_root_attrs(p)
        zarrio.check_codecs()
        try:
            group = zarrio.open_group(p, mode="r" if mode == "r" else "r+")
            store = cls(p, group, mode)
        except UserError:
            raise
        except Exception as exc:  # noqa: BLE001 - any damage to the zarr layout is the user's file
            raise UserError(f"{p}: not a complete sslbench dataset ({type(exc).__name__}: {exc})") from None
        if mode == "a":
            store._lock = WriterLock(p).acquire()
            store._trim()
        return store

    def close(self) -> None:
        """Release the writer lock (also released when the store is garbage-collected or the process ends)."""
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def __enter__(self) -> "DatasetStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _open_arrays(self) -> None:
        """Open every array a store has (reading its metadata), so damage shows at open time."""
        for group, names in (("attempts", self.attempt_array_names()), ("episodes", EPISODE_ARRAYS)):
            for name in names:
                self._arrays(group)[name]

    def _trim(self) -> None:
        """Cut every array back to the committed count (a writer killed mid-append left it longer)
        and remove the temporary files of killed writes."""
        for group, names, n in (("attempts", self.attempt_array_names(), self.num_attempts),
                                ("episodes", EPISODE_ARRAYS, self.num_episodes)):
            for name in names:
                _resize(self._arrays(group)[name], n)
        for leftover in self.path.rglob(f"*{zarrio.PARTIAL}"):
            if leftover.name.startswith(".") and leftover.is_file():
                leftover.unlink(missing_ok=True)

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
                out[key] = json.loads(json.dumps(value, allow_nan=False))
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
        return self.append_episodes([ep], user_attrs)

    def append_episodes(self, eps: Sequence[Episode], user_attrs: dict | None = None) -> range:
        """Append several episodes in one write per array and one commit (all of them or none).

        As :meth:`append_episode`, which it is for one episode; a batch costs about what one episode
        does (each array is grown and written once), so ingest appends episodes in batches.
        """
        self._require_append()
        user_attrs = self._json_attrs(user_attrs or {})
        if not eps:
            raise UserError("no episode to append")
        n0, e0 = self.num_attempts, self.num_episodes
        parts: list[tuple[dict, dict]] = []
        has_gt: bool | None = None
        batch_ids: set[str] = set()
        n = n0
        for i, ep in enumerate(eps):
            attempts, episode, gt = self._episode_columns(ep, n, e0 + i, batch_ids, has_gt)
            has_gt = gt
            batch_ids.add(ep.episode_id)
            parts.append((attempts, episode))
            n += len(ep.attempts)
        self._ensure_gt_arrays(bool(has_gt))
        for group, start, index in (("attempts", n0, 0), ("episodes", e0, 1)):
            for name in parts[0][index]:
                columns = [part[index][name] for part in parts]
                values = columns[0] if len(columns) == 1 else np.concatenate(columns)
                _write_column(self._arrays(group)[name], start, values)
        self._commit(user_changes=user_attrs, committed={"attempts": n, "episodes": e0 + len(eps)})
        for ep in eps:
            self._episode_ids.append(ep.episode_id)
            self._episode_set.add(ep.episode_id)
        return range(n0, n)

    def _episode_columns(self, ep: Episode, n0: int, e0: int, batch_ids: set[str],
                         batch_gt: bool | None) -> tuple[dict, dict, bool]:
        """The checked attempt and episode columns of ``ep`` as the ``e0``-th episode from attempt ``n0``,
        and whether it has ground truth. ``batch_ids``/``batch_gt``: the episodes before it in the same
        append (their ids, and whether they have ground truth; None for the first)."""
        hw = self.shape
        st = self.meta.storage
        eid = ep.episode_id
        if not isinstance(eid, str) or not eid:
            raise UserError(f"episode_id must be a non-empty string, got {eid!r}")
        if self.has_episode(eid) or eid in batch_ids:
            raise UserError(f"episode {eid!r} is already in {self.path}")
        where_ep = f"episode {eid!r}"
        checks.check_shape(where_ep, "background_color", ep.background_color, (*hw, 3), "uint8")
        checks.check_shape(where_ep, "background_height", ep.background_height, hw)
        top = checks.top_of(self.meta)
        checks.check_heights(lambda i: where_ep, np.asarray(ep.background_height)[None], st, "background_height", top)
        if not ep.attempts:
            raise UserError(f"{where_ep}: has no attempts")
        for k, att in enumerate(ep.attempts):
            checks.check_attempt_shapes(f"{where_ep} attempt {k}", att, hw)
        gt_q = self._gt_stack(ep, "gt_q", batch_gt)
        gt_action = self._gt_stack(ep, "gt_action", batch_gt)

        def where(k: int) -> str:
            return f"{where_ep} attempt {k}"

        color = np.stack([a.color for a in ep.attempts])
        height = np.stack([np.asarray(a.height, np.float32) for a in ep.attempts])
        # normals already in the stored int8 form (an upgrade copying an older store) are kept verbatim:
        # decoding renormalizes, so decode -> encode could move a value by one step
        stored_normals = None
        if st.normals == "int8" and all(np.asarray(a.normals).dtype == np.int8 for a in ep.attempts):
            stored_normals = np.stack([np.asarray(a.normals) for a in ep.attempts])
            normals = decode_normals(stored_normals, st)
        else:
            normals = np.stack([np.asarray(a.normals, np.float32) for a in ep.attempts])
        pixel = np.array([[int(a.pixel[0]), int(a.pixel[1])] for a in ep.attempts], dtype=np.int64)
        euler = np.stack([np.asarray(a.euler, np.float32) for a in ep.attempts])
        reward = np.array([a.reward for a in ep.attempts])
        checks.check_heights(where, height, st, top=top)
        checks.check_normals(where, normals)
        checks.check_actions(where, pixel, euler, reward, hw)
        checks.check_ground_truth(where, gt_q, gt_action)
        try:
            extras = [json.dumps(x.extras, sort_keys=True, allow_nan=False) for x in ep.attempts]
        except ValueError as exc:
            raise UserError(f"{where_ep}: extras is not valid JSON ({exc})") from None
        scene_seed = ep.scene_seed
        if isinstance(scene_seed, bool) or not isinstance(scene_seed, (int, np.integer)):
            raise UserError(f"{where_ep}: scene_seed must be an integer, got {scene_seed!r}")

        k = len(ep.attempts)
        attempts = {
            "color": color.transpose(0, 3, 1, 2),
            "height": height,
            "normals": (encode_normals(normals, st) if stored_normals is None else stored_normals).transpose(0, 3, 1, 2),
            "pixel": pixel.astype(np.int32),
            "euler": euler,
            "reward": reward.astype(np.uint8),
            "episode": np.full(k, e0, dtype=np.int32),
            "step": np.arange(k, dtype=np.int32),
            "extras": np.array(extras, dtype=object),
        }
        if gt_q is not None:
            attempts["gt_q"] = gt_q
            attempts["gt_action"] = gt_action.transpose(0, 3, 1, 2)
        episode = {
            "id": np.array([eid], dtype=object),
            "scene_seed": np.array([int(scene_seed)], dtype=np.int64),
            "source_log": np.array([ep.source_log or ""], dtype=object),
            "first": np.array([n0], dtype=np.int64),
            "count": np.array([k], dtype=np.int32),
            "background_color": ep.background_color.transpose(2, 0, 1)[None],
            "background_height": np.asarray(ep.background_height, np.float32)[None],
        }
        return attempts, episode, gt_q is not None

    def _gt_stack(self, ep: Episode, name: str, batch_gt: bool | None = None) -> np.ndarray | None:
        """The episode's stacked ground-truth map ``name``, checking it is given for all attempts or none,
        and as the dataset's earlier attempts (and those before it in the same append, ``batch_gt``) have it."""
        present = [getattr(a, name) is not None for a in ep.attempts]
        if any(present) and not all(present):
            k = present.index(False)
            raise UserError(f"episode {ep.episode_id!r} attempt {k}: {name} is missing while other attempts have it")
        has = all(present)
        earlier = (name in self._attempts) if self.num_attempts else batch_gt
        if earlier is not None and has != earlier:
            state = "has" if has else "lacks"
            other = "have none" if has else "have it"
            raise UserError(f"episode {ep.episode_id!r}: {state} {name} but the dataset's earlier attempts {other}")
        if not has:
            return None
        return np.stack([np.asarray(getattr(a, name), np.float32) for a in ep.attempts])

    def _ensure_gt_arrays(self, needed: bool) -> None:
        if not needed or "gt_q" in self._attempts:
            return
        for name in ("gt_q", "gt_action"):
            self._attempts.create(name)

    # ----------------------------------------------------------------- reading
    def _check_index(self, i: int) -> int:
        n = self.num_attempts
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 0 <= int(i) < n:
            raise UserError(f"attempt index {i} is outside 0..{n - 1} ({self.path} has {n} attempts)")
        return int(i)

    def attempt(self, i: int) -> Attempt:
        """Attempt ``i`` (store order), decoded to the in-memory types."""
        i = self._check_index(i)
        idx = np.array([i])
        row = {name: self.read_rows(name, idx)[0] for name in self.attempt_array_names()}
        return Attempt(
            color=np.ascontiguousarray(row["color"].transpose(1, 2, 0)),
            height=row["height"],
            normals=np.ascontiguousarray(self._normals(row["normals"].transpose(1, 2, 0))),
            pixel=tuple(int(v) for v in row["pixel"]),
            euler=np.asarray(row["euler"], dtype=np.float32),
            reward=int(row["reward"]),
            gt_q=row["gt_q"] if self.has_gt else None,
            gt_action=np.ascontiguousarray(row["gt_action"].transpose(1, 2, 0)) if self.has_gt else None,
            extras=self._extras(i, row["extras"]),
        )

    def _normals(self, normals: np.ndarray) -> np.ndarray:
        """Stored normals (..., 3) as float32 unit vectors (int8 storage is divided out and renormalized)."""
        return decode_normals(normals, self.meta.storage)

    def _extras(self, i: int, text: Any) -> dict:
        try:
            value = json.loads(str(text))
        except ValueError:
            value = None
        if not isinstance(value, dict):
            raise UserError(f"{self.path}: attempt {i}: extras is not a JSON object")
        return value

    def episode_of(self, i: int) -> tuple[int, int]:
        """(episode index, step within the episode) of attempt ``i``."""
        i = self._check_index(i)
        idx = np.array([i])
        return int(self.read_rows("episode", idx)[0]), int(self.read_rows("step", idx)[0])

    def episode_record(self, e: int) -> dict:
        """Episode ``e``'s id, scene seed, source log, first attempt index and attempt count."""
        if not 0 <= e < self.num_episodes:
            raise UserError(f"episode index {e} is outside 0..{self.num_episodes - 1}")
        idx = np.array([e])
        row = {name: self.read_rows(name, idx, "episodes")[0] for name in ("id", "scene_seed", "source_log",
                                                                           "first", "count")}
        log = str(row["source_log"])
        return {"episode_id": str(row["id"]), "scene_seed": int(row["scene_seed"]), "source_log": log or None,
                "first": int(row["first"]), "count": int(row["count"])}

    def background(self, e: int) -> tuple[np.ndarray, np.ndarray]:
        """Episode ``e``'s empty-bin (color uint8 (H,W,3), height float32 (H,W))."""
        idx = np.array([e])
        color = self.read_rows("background_color", idx, "episodes")[0]
        return np.ascontiguousarray(color.transpose(1, 2, 0)), self.read_rows("background_height", idx, "episodes")[0]

    def column(self, name: str, group: str = "attempts") -> np.ndarray:
        """A whole committed small column, e.g. ``column("reward")`` or ``column("first", "episodes")``."""
        n = self.num_attempts if group == "attempts" else self.num_episodes
        arr = self._arrays(group)[name]
        if not n:
            return np.zeros((0, *arr.shape[1:]), dtype=object if zarrio.is_string_array(arr) else arr.dtype)
        return self._read(arr, f"{group}/{name}", slice(0, n))

    def _read(self, arr, where: str, selection) -> np.ndarray:
        """``arr[selection]`` (a slice, or sorted unique indices), any damage a :class:`UserError`."""
        try:
            with zarrio.quiet():
                if isinstance(selection, slice):
                    values = np.asarray(arr[selection])
                else:
                    values = np.asarray(arr.get_orthogonal_selection((selection,)))
            if zarrio.is_string_array(arr):
                values = np.array([str(v) for v in values.ravel().tolist()], dtype=object).reshape(values.shape)
            return values
        except UserError:
            raise
        except Exception as exc:  # noqa: BLE001 - a damaged chunk file is the user's file
            raise _unreadable(f"{self.path}: {where}", exc) from None

    def read_rows(self, name: str, indices: np.ndarray, group: str = "attempts") -> np.ndarray:
        """Rows ``indices`` of array ``group/name``, in the order given (height in metres; normals
        as stored: int8 ``round(127 n)`` by default)."""
        arr = self._arrays(group)[name]
        idx = np.asarray(indices, dtype=np.int64)
        if idx.size == 0:
            return np.zeros((0, *arr.shape[1:]), dtype=object if zarrio.is_string_array(arr) else arr.dtype)
        n = self.num_attempts if group == "attempts" else self.num_episodes
        if idx.min() < 0 or idx.max() >= n:
            raise UserError(f"{self.path}: {group}/{name}: row {int(idx.max() if idx.max() >= n else idx.min())} "
                            f"is outside the {n} committed rows")
        where = f"{group}/{name}"
        if idx.size == 1 or np.all(np.diff(idx) == 1):  # a contiguous block in store order: one slice
            return self._read(arr, where, slice(int(idx[0]), int(idx[-1]) + 1))
        uniq, inverse = np.unique(idx, return_inverse=True)
        # runs of indices less than a chunk apart are read as one slice each (zarr's orthogonal
        # selection is several times slower than slices), then picked out
        runs = np.split(uniq, np.flatnonzero(np.diff(uniq) > MAP_CHUNK) + 1)
        parts = []
        for run in runs:
            lo, hi = int(run[0]), int(run[-1]) + 1
            block = self._read(arr, where, slice(lo, hi))
            parts.append(block if hi - lo == len(run) else block[run - lo])
        return np.concatenate(parts)[inverse.reshape(-1)]

    def read_maps(self, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Decoded (color uint8 (N,H,W,3), height float32 (N,H,W), normals float32 (N,H,W,3))."""
        color = self.read_rows("color", indices).transpose(0, 2, 3, 1)
        normals = self._normals(self.read_rows("normals", indices).transpose(0, 2, 3, 1))
        return color, self.read_rows("height", indices), normals

    def check_values(self, indices: np.ndarray, block: int = 256) -> None:
        """Refuse corrupt stored values of attempts ``indices`` (and their episodes' backgrounds) in one
        line: non-finite or implausible heights, non-finite actions or ground truth, pixels outside
        the image, rewards other than 0/1. Split, export and show call it on what they read; the
        training reader checks the tensors it loads (:func:`sslbench.dataset.reader.load_split`)."""
        idx = np.unique(np.asarray(indices, dtype=np.int64))
        if not idx.size:
            return
        self._check_index(int(idx[0]))
        self._check_index(int(idx[-1]))
        st, top = self.meta.storage, checks.top_of(self.meta)

        def name(k: np.ndarray):
            return lambda i: f"{self.path}: attempt {int(k[i])}"

        checks.check_actions(name(idx), self.read_rows("pixel", idx), self.read_rows("euler", idx),
                             self.read_rows("reward", idx), self.shape)
        for start in range(0, len(idx), block):
            part = idx[start:start + block]
            checks.check_heights(name(part), self.read_rows("height", part), st, top=top)
            if self.has_gt:
                checks.check_ground_truth(name(part), self.read_rows("gt_q", part), self.read_rows("gt_action", part))
        episodes = np.unique(self.read_rows("episode", idx))
        checks.check_heights(lambda e: f"{self.path}: episode {int(episodes[e])}",
                             self.read_rows("background_height", episodes, "episodes"), st, "background_height", top)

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
        with zarrio.quiet():
            g = self._group["splits"].require_group(name)
        for key, values in (("indices", np.asarray(indices, np.int64)), ("neg_image", np.asarray(neg_image, np.int64)),
                            ("neg_pixels", np.asarray(neg_pixels, np.int32)),
                            ("neg_actions", np.asarray(neg_actions, np.float32))):
            rows = max(1, min(65536, len(values)))
            arr = zarrio.create_array_overwrite(g, key, values.shape, (rows, *values.shape[1:]), values.dtype, level)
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
        out = {}
        for key in SPLIT_ARRAYS:
            where = f"splits/{name}/{key}"
            try:
                with zarrio.quiet():
                    arr = self._group[where]
            except Exception as exc:  # noqa: BLE001 - a damaged split is the user's file
                raise _unreadable(f"{self.path}: {where}", exc) from None
            out[key] = self._read(arr, where, slice(None))
        return out

    # ----------------------------------------------------------------- identity
    def fingerprint(self) -> str:
        """A content hash of what training sees, reproducible across runs, machines and paths.

        Covered: the metadata that describes the data (resolution, bounds, pixel size, camera, source
        kind and generator settings, object set, noise model, storage), the committed counts, every
        attempt's state, action and reward (and ground truth), each episode's seed, extent and
        background, and the splits (their settings and arrays). Left out: creation time, sslbench
        version, schema version, episode ids, source log paths, the attempts' ``extras`` (wall-clock
        times, debug values) and user attributes.
        """
        h = hashlib.blake2b(digest_size=16)
        meta = self.meta.model_dump(mode="json")
        for key in FINGERPRINT_META_EXCLUDED:
            meta.pop(key, None)
        splits = {k: {kk: vv for kk, vv in v.items() if kk != "created"} for k, v in self.splits.items()}
        h.update(json.dumps({"meta": meta, "committed": self._info["committed"], "splits": splits},
                            sort_keys=True).encode())
        for group, names, n in (("attempts", self.attempt_array_names(), self.num_attempts),
                                ("episodes", EPISODE_ARRAYS, self.num_episodes)):
            for name in names:
                if name in FINGERPRINT_ARRAYS_EXCLUDED:
                    continue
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

    def _arrays(self, group: str) -> "_ArrayCache":
        if group == "attempts":
            return self._attempts
        if group == "episodes":
            return self._episodes
        raise KeyError(group)


def array_spec(meta: DatasetMeta, name: str) -> tuple[tuple[int, ...], Any, int, list | None]:
    """(row shape, dtype, rows per chunk, filters) of attempts/NAME or episodes/NAME in schema version 2."""
    h, w = meta.shape
    st = meta.storage
    height = [zarrio.height_filter(st.height_step_m, st.height_offset_m)] if st.height == "uint16" else None
    specs: dict[str, tuple[tuple[int, ...], Any, int, list | None]] = {
        "color": ((3, h, w), "uint8", MAP_CHUNK, None),
        "height": ((h, w), "float32", MAP_CHUNK, height),
        "normals": ((3, h, w), normals_dtype(st), MAP_CHUNK, None),
        "gt_q": ((h, w), "float32", MAP_CHUNK, None),
        "gt_action": ((3, h, w), "float32", MAP_CHUNK, None),
        "pixel": ((2,), "int32", SMALL_CHUNK, None),
        "euler": ((3,), "float32", SMALL_CHUNK, None),
        "reward": ((), "uint8", SMALL_CHUNK, None),
        "episode": ((), "int32", SMALL_CHUNK, None),
        "step": ((), "int32", SMALL_CHUNK, None),
        "extras": ((), str, SMALL_CHUNK, None),
        "id": ((), str, SMALL_CHUNK, None),
        "scene_seed": ((), "int64", SMALL_CHUNK, None),
        "source_log": ((), str, SMALL_CHUNK, None),
        "first": ((), "int64", SMALL_CHUNK, None),
        "count": ((), "int32", SMALL_CHUNK, None),
        "background_color": ((3, h, w), "uint8", MAP_CHUNK, None),
        "background_height": ((h, w), "float32", MAP_CHUNK, height),
    }
    return specs[name]


class _ArrayCache:
    """The arrays of a zarr group, opened once (opening reads and parses zarr.json every time)."""

    def __init__(self, path: Path, root, name: str, meta: DatasetMeta):
        # no reference to the DatasetStore: a cycle would keep a dropped store (and its writer lock) alive
        self.path = path
        self.meta = meta
        self.name = name
        with zarrio.quiet():
            self.group = root[name]
        self._open: dict = {}
        self._absent: set = set()

    def __contains__(self, name: str) -> bool:
        # absence is remembered too (one writer at a time: only :meth:`create` adds arrays)
        if name in self._open:
            return True
        if name in self._absent:
            return False
        with zarrio.quiet():
            present = name in self.group
        if not present:
            self._absent.add(name)
        return present

    def __getitem__(self, name: str):
        if name not in self._open:
            where = f"{self.path}: array {self.name}/{name}"
            try:
                with zarrio.quiet(), zarrio.write_empty_chunks():
                    arr = self.group[name]
            except KeyError as exc:
                if (self.path / self.name / name / "zarr.json").exists():  # zarr 3.0: an unknown codec is a KeyError
                    raise _unreadable(where, exc) from None
                raise UserError(f"{where} is missing") from None
            except Exception as exc:  # noqa: BLE001 - unreadable metadata is the user's file
                raise _unreadable(where, exc) from None
            if not hasattr(arr, "shape") or not hasattr(arr, "resize"):
                raise UserError(f"{where} is a group, expected an array")
            self._open[name] = arr
        return self._open[name]

    def create(self, name: str):
        meta = self.meta
        tail, dtype, rows, filters = array_spec(meta, name)
        with zarrio.write_empty_chunks():
            arr = zarrio.create_array(self.group, name, (0, *tail), (rows, *tail), dtype, meta.storage.zstd_level,
                                      filters)
        self._open[name] = arr
        self._absent.discard(name)
        return arr


def _as_bytes(values: np.ndarray) -> bytes:
    if values.dtype == object or values.dtype.kind in "UT":
        return json.dumps([str(v) for v in values.tolist()]).encode()
    return np.ascontiguousarray(values).tobytes()
