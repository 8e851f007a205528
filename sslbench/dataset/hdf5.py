"""HDF5 export and import: the same layout as the zarr store, the values every reader sees.

The file has groups ``attempts/``, ``episodes/`` and ``splits/<name>/`` with the committed rows of
each array, and two root attributes holding JSON: ``sslbench`` (meta, committed counts, splits) and
``user``. Height is float32 metres as the store gives it (already quantized as ``meta.storage`` says,
so importing it stores the same uint16 values again: the round trip is lossless); normals are the
stored values. Exports of schema version 1 held the uint16 height values; import decodes them. Both
directions write to a temporary path and rename it at the end, after validation, so a failure
leaves nothing behind.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from sslbench.atomic import create_exclusive, remove_dead_leftovers, temp_path
from sslbench.config import validate as validate_model
from sslbench.dataset.schema import SCHEMA_VERSION, DatasetMeta
from sslbench.dataset.encoding import decode_height
from sslbench.dataset.store import (
    SPLIT_ARRAYS,
    DatasetStore,
    _write_column,
    check_schema_version,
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
    if out.is_dir():
        raise UserError(f"{out}: is a directory; --out names the HDF5 file to write")
    if out.exists() and not overwrite:
        raise UserError(f"{out}: already exists; choose another --out or pass --force")
    store.check_values(np.arange(store.num_attempts))  # corrupt values are refused, not exported
    out.parent.mkdir(parents=True, exist_ok=True)
    remove_dead_leftovers(out)  # of killed exports
    tmp = temp_path(out)
    os.close(create_exclusive(tmp))  # mode 0666 less the umask, as the renamed file keeps it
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


def refuse_unsafe(f, where: Path, group=None, prefix: str = "") -> None:
    """Refuse what would make import read other files than ``where``: external links, soft links,
    datasets with external storage, virtual datasets; and anything but groups and datasets."""
    import h5py

    group = f if group is None else group
    for name in group:
        path = f"{prefix}{name}"
        link = group.get(name, getlink=True)
        if isinstance(link, h5py.ExternalLink):
            raise UserError(f"{where}: {path} is an external link to {link.filename}:{link.path}; refused "
                            "(an export holds its data itself)")
        if isinstance(link, h5py.SoftLink):
            raise UserError(f"{where}: {path} is a soft link to {link.path}; refused (an export has none)")
        obj = group.get(name)
        if isinstance(obj, h5py.Group):
            refuse_unsafe(f, where, obj, f"{path}/")
        elif isinstance(obj, h5py.Dataset):
            if obj.external:
                raise UserError(f"{where}: {path} keeps its data in external files ({obj.external[0][0]!r}); "
                                "refused (an export holds its data itself)")
            if obj.is_virtual:
                raise UserError(f"{where}: {path} is a virtual dataset (data mapped from other files); refused")
        else:
            raise UserError(f"{where}: {path} is neither a group nor a dataset")


def _dataset(f, path: str, where: Path):
    """The HDF5 dataset at ``path``, or one line naming what is there instead."""
    import h5py

    obj = f.get(path)
    if obj is None:
        raise UserError(f"{where}: {path} is missing")
    if not isinstance(obj, h5py.Dataset):
        raise UserError(f"{where}: {path} is a group, expected an array")
    return obj


def _read_info(f, where: Path) -> tuple[dict, dict]:
    try:
        info = json.loads(f.attrs["sslbench"])
        user = json.loads(f.attrs.get("user", "{}"))
    except (KeyError, ValueError, TypeError):
        raise UserError(f"{where}: not an sslbench HDF5 export (no valid 'sslbench' attribute)") from None
    if not isinstance(info, dict) or "meta" not in info or "committed" not in info:
        raise UserError(f"{where}: not an sslbench HDF5 export ('sslbench' attribute lacks meta/committed)")
    check_schema_version(where, info["meta"].get("schema_version"), any_version=True)
    return info, user


def _copy_group(f, store: DatasetStore, group: str, n: int, where: Path, legacy: bool) -> None:
    """Copy the rows of each array of HDF5 group ``group`` into the store's array of that name."""
    if group not in f:
        raise UserError(f"{where}: group {group!r} is missing")
    st = store.meta.storage
    for name in f[group]:
        ds = _dataset(f, f"{group}/{name}", where)
        if not ds.shape or ds.shape[0] != n:
            raise UserError(f"{where}: {group}/{name} has {ds.shape[0] if ds.shape else 0} rows, expected {n}")
        if group == "attempts" and name in ("gt_q", "gt_action"):
            store._ensure_gt_arrays(True)
        try:
            arr = store.raw_array(group, name)
        except UserError:
            raise UserError(f"{where}: {group}/{name} is not an array of an sslbench dataset") from None
        if tuple(ds.shape[1:]) != tuple(arr.shape[1:]):
            raise UserError(f"{where}: {group}/{name} has rows of shape {tuple(ds.shape[1:])}, expected "
                            f"{tuple(arr.shape[1:])}")
        is_string = h5_is_string(ds)
        for start in range(0, n, BLOCK):
            stop = min(n, start + BLOCK)
            values = ds[start:stop]
            if is_string:
                values = np.array([v.decode() if isinstance(v, bytes) else str(v) for v in values], dtype=object)
            elif legacy and name in ("height", "background_height"):
                values = decode_height(values, st)
            _write_column(arr, start, values)


def h5_is_string(ds) -> bool:
    import h5py

    return h5py.check_string_dtype(ds.dtype) is not None


def import_hdf5(file: str | os.PathLike, out: str | os.PathLike) -> Path:
    """Rebuild a zarr store at ``out`` from an HDF5 export; validated before it appears at ``out``."""
    import h5py

    from sslbench.dataset.validate import validate_store

    file, out = Path(file), Path(out)
    if not file.exists():
        raise UserError(f"{file}: no such file")
    if not file.is_file() or not looks_like_hdf5(file):
        raise UserError(f"{file}: not an HDF5 file")
    if out.exists():
        raise UserError(f"{out}: already exists; choose a new --out")
    out.parent.mkdir(parents=True, exist_ok=True)
    remove_dead_leftovers(out)  # of killed imports
    tmp = temp_path(out, ".partial", kind="import")
    tmp.mkdir()
    try:
        with h5py.File(file, "r") as f:
            refuse_unsafe(f, file)
            info, user = _read_info(f, file)
            meta = validate_model(DatasetMeta, info["meta"], where=f"{file}: meta")
            n, e = int(info["committed"]["attempts"]), int(info["committed"]["episodes"])
            legacy = int(info["meta"].get("schema_version")) < SCHEMA_VERSION
            meta = meta.model_copy(update={"schema_version": SCHEMA_VERSION})
            store_dir = tmp / "data"
            store = DatasetStore.create(store_dir, meta)
            _copy_group(f, store, "attempts", n, file, legacy)
            _copy_group(f, store, "episodes", e, file, legacy)
            store._write_attributes({**info, "meta": meta.model_dump(mode="json"), "splits": {}}, user)
            for name, g in f.get("splits", {}).items():
                split = info.get("splits", {}).get(name)
                if split is None:
                    raise UserError(f"{file}: splits/{name} is not in the 'sslbench' attribute's splits")
                arrays = {key: np.asarray(_dataset(f, f"splits/{name}/{key}", file)[:]) for key in SPLIT_ARRAYS}
                store.write_split(name, arrays["indices"], {k: v for k, v in split.items()
                                                            if k not in ("size", "negatives")},
                                  arrays["neg_image"], arrays["neg_pixels"], arrays["neg_actions"])
        validate_store(store_dir)
        os.replace(store_dir, out)
    except (OSError, KeyError) as exc:
        if isinstance(exc, FileNotFoundError) and not file.exists():
            raise
        raise UserError(f"{file}: not a readable sslbench HDF5 export ({type(exc).__name__}: {exc})") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out
