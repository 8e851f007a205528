"""HDF5 export and import: the same layout as the zarr store, stored values copied bit for bit.

The file has groups ``attempts/``, ``episodes/`` and ``splits/<name>/`` with the committed rows of
each array, and two root attributes holding JSON: ``sslbench`` (meta, committed counts, splits) and
``user``. Both directions write to a temporary path and rename it at the end, after validation, so
a failure leaves nothing behind.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from sslbench.config import validate as validate_model
from sslbench.dataset.schema import DatasetMeta
from sslbench.dataset.store import (
    SMALL_CHUNK,
    SPLIT_ARRAYS,
    DatasetStore,
    create_array,
    check_schema_version,
    direct_chunks,
    looks_like_hdf5,
)
from sslbench.errors import UserError

BLOCK = 256


def _h5_dtype(arr) -> object:
    import h5py

    return h5py.string_dtype() if np.dtype(arr.dtype).kind in "OTU" or arr.dtype == object else np.dtype(arr.dtype)


def _write_dataset(group, name: str, store: DatasetStore, store_group: str, n: int) -> None:
    """Copy the committed rows of ``store_group/name`` into a new HDF5 dataset, block by block."""
    arr = store.raw_array(store_group, name)
    dtype = _h5_dtype(arr)
    is_map = len(arr.shape) >= 3
    chunks = (1, *arr.shape[1:]) if is_map and n else None
    ds = group.create_dataset(name, shape=(n, *arr.shape[1:]), dtype=dtype, chunks=chunks,
                              compression="gzip" if is_map and n else None, compression_opts=1 if is_map and n else None,
                              shuffle=bool(is_map and n))
    for start, values in zip(range(0, n, BLOCK), store.blocks(store_group, name, n, BLOCK)):
        stop = start + len(values)
        if not isinstance(dtype, np.dtype):
            values = np.array([str(v) for v in values.tolist()], dtype=object)
        ds[start:stop] = values


def export_hdf5(path: str | os.PathLike, out: str | os.PathLike, overwrite: bool = False) -> Path:
    """Write the committed content of the store at ``path`` to the HDF5 file ``out``."""
    import h5py

    store = DatasetStore.open(path)
    out = Path(out)
    if out.exists() and not overwrite:
        raise UserError(f"{out}: already exists; choose another --out or pass --force")
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp")
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["sslbench"] = json.dumps(store.attributes["sslbench"], sort_keys=True)
            f.attrs["user"] = json.dumps(store.attributes["user"], sort_keys=True)
            for group, names, n in (("attempts", store.attempt_array_names(), store.num_attempts),
                                    ("episodes", ("id", "scene_seed", "source_log", "first", "count",
                                                  "background_color", "background_height"), store.num_episodes)):
                g = f.create_group(group)
                for name in names:
                    _write_dataset(g, name, store, group, n)
            splits = f.create_group("splits")
            for name in store.splits:
                g = splits.create_group(name)
                for key, values in store.split_arrays(name).items():
                    g.create_dataset(key, data=values)
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return out


def _read_info(f, where: Path) -> tuple[dict, dict]:
    try:
        info = json.loads(f.attrs["sslbench"])
        user = json.loads(f.attrs.get("user", "{}"))
    except (KeyError, ValueError, TypeError):
        raise UserError(f"{where}: not an sslbench HDF5 export (no valid 'sslbench' attribute)") from None
    if not isinstance(info, dict) or "meta" not in info or "committed" not in info:
        raise UserError(f"{where}: not an sslbench HDF5 export ('sslbench' attribute lacks meta/committed)")
    check_schema_version(where, info["meta"].get("schema_version"))
    return info, user


def _copy_group(f, store_group, group: str, n: int, where: Path, level: int) -> None:
    """Create each array of HDF5 group ``group`` in the zarr group and copy its rows."""
    if group not in f:
        raise UserError(f"{where}: group {group!r} is missing")
    for name, ds in f[group].items():
        if ds.shape[0] != n:
            raise UserError(f"{where}: {group}/{name} has {ds.shape[0]} rows, expected {n}")
        is_string = h5_is_string(ds)
        dtype = str if is_string else ds.dtype
        tail = tuple(ds.shape[1:])
        chunk_rows = 1 if len(tail) >= 2 else SMALL_CHUNK
        arr = create_array(store_group, name, tail, dtype, chunk_rows, level, rows=n)
        direct = direct_chunks(arr)
        for start in range(0, n, BLOCK):
            stop = min(n, start + BLOCK)
            values = ds[start:stop]
            if is_string:
                values = np.array([v.decode() if isinstance(v, bytes) else str(v) for v in values], dtype=object)
            if direct is not None:
                direct.write(start, values)
            else:
                arr[start:stop] = values


def h5_is_string(ds) -> bool:
    import h5py

    return h5py.check_string_dtype(ds.dtype) is not None


def import_hdf5(file: str | os.PathLike, out: str | os.PathLike) -> Path:
    """Rebuild a zarr store at ``out`` from an HDF5 export; validated before it appears at ``out``."""
    import h5py
    import zarr

    from sslbench.dataset.validate import validate_store

    file, out = Path(file), Path(out)
    if not file.exists():
        raise UserError(f"{file}: no such file")
    if not file.is_file() or not looks_like_hdf5(file):
        raise UserError(f"{file}: not an HDF5 file")
    if out.exists():
        raise UserError(f"{out}: already exists; choose a new --out")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".partial"))
    try:
        with h5py.File(file, "r") as f:
            info, user = _read_info(f, file)
            meta = validate_model(DatasetMeta, info["meta"], where=f"{file}: meta")
            n, e = int(info["committed"]["attempts"]), int(info["committed"]["episodes"])
            store_dir = tmp / "data"
            DatasetStore.create(store_dir, meta)
            root = zarr.open_group(str(store_dir), mode="r+")
            level = meta.storage.zstd_level
            _copy_group(f, root["attempts"], "attempts", n, file, level)
            _copy_group(f, root["episodes"], "episodes", e, file, level)
            for name, g in f.get("splits", {}).items():
                sg = root["splits"].require_group(name)
                for key in SPLIT_ARRAYS:
                    values = np.asarray(g[key][:])
                    arr = create_array(sg, key, values.shape[1:], values.dtype, max(1, min(65536, len(values))), level,
                                        rows=len(values))
                    if len(values):
                        arr[:] = values
            root.attrs.update({"sslbench": {**info, "meta": meta.model_dump(mode="json")}, "user": user})
        validate_store(store_dir)
        os.replace(store_dir, out)
    except (OSError, KeyError) as exc:
        if isinstance(exc, FileNotFoundError) and not file.exists():
            raise
        raise UserError(f"{file}: not a readable sslbench HDF5 export ({type(exc).__name__}: {exc})") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out
