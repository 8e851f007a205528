"""What the store needs from zarr, through zarr's public API only (zarr 3.0 to the newest).

- :class:`AtomicLocalStore`: zarr's ``LocalStore`` whose every write replaces the file atomically
  (a temporary file beside it, then a rename), on every zarr release: zarr 3.0's ``LocalStore``
  truncates and rewrites in place, so a kill mid-write would destroy a chunk that holds committed
  rows. Files get mode 0666 less the user's umask. Reads are ``LocalStore``'s own, and any zarr v3
  reader (``zarr.open_group(path)``) reads the files.
- :func:`height_filter`: the height quantization as numcodecs' ``FixedScaleOffset`` filter, so the
  array is float32 metres to every reader and uint16 on disk.
"""

from __future__ import annotations

import contextlib
import os
import warnings
from pathlib import Path
from typing import Iterator

from sslbench.errors import UserError

#: Suffix of the temporary file of a write in progress (a killed writer can leave one; ``open(mode="a")`` removes them).
PARTIAL = ".partial"


@contextlib.contextmanager
def quiet() -> Iterator[None]:
    """Silence the warnings zarr and numcodecs give for numcodecs codecs and string arrays
    ("not in the Zarr version 3 specification"): the store uses them on purpose."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*(specification|numcodecs|Numcodecs|crc32c).*")
        warnings.filterwarnings("ignore", category=DeprecationWarning, module="numcodecs.*")
        try:
            from zarr.errors import UnstableSpecificationWarning
        except ImportError:  # zarr < 3.1
            pass
        else:
            warnings.simplefilter("ignore", UnstableSpecificationWarning)
        yield


def _zarr_local_store():
    from zarr.storage import LocalStore

    return LocalStore


def _write_atomic(path: Path, data, exclusive: bool = False) -> None:
    """``data`` (bytes-like) to ``path`` through a temporary file and a rename (or a link, when
    ``exclusive``: then an existing file is left as it is)."""
    import uuid

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:12]}{PARTIAL}")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        _rename(tmp, path, exclusive)
    finally:
        _discard(tmp)


def _rename(tmp: Path, path: Path, exclusive: bool) -> None:
    """Put ``tmp`` in place of ``path``: the moment a write takes effect."""
    if exclusive:
        try:
            os.link(tmp, path)
        except FileExistsError:
            pass
    else:
        os.replace(tmp, path)


def _discard(tmp: Path) -> None:
    try:
        os.unlink(tmp)
    except FileNotFoundError:
        pass


class AtomicLocalStore(_zarr_local_store()):
    """``zarr.storage.LocalStore`` with atomic, umask-respecting writes on every zarr release.

    Only the write methods are overridden (``set``, ``set_if_not_exists`` and zarr >= 3.2's
    synchronous ``set_sync``); partial writes are declared unsupported so that zarr never patches a
    file in place.
    """

    supports_partial_writes: bool = False

    async def set(self, key: str, value) -> None:
        import asyncio

        if self.read_only:
            raise ValueError("store is read-only")
        await asyncio.to_thread(_write_atomic, self.root / key, value.to_bytes())

    async def set_if_not_exists(self, key: str, value) -> None:
        import asyncio

        if self.read_only:
            raise ValueError("store is read-only")
        await asyncio.to_thread(_write_atomic, self.root / key, value.to_bytes(), True)

    def set_sync(self, key: str, value) -> None:
        if self.read_only:
            raise ValueError("store is read-only")
        _write_atomic(self.root / key, value.to_bytes())

    async def set_partial_values(self, key_start_values) -> None:  # zarr 3.0 declares it abstract
        raise NotImplementedError("AtomicLocalStore does not write parts of files")


def open_group(path: str | os.PathLike, mode: str):
    """The zarr group at ``path``: mode "r" (read), "r+" (write) or "w-" (create; must not exist)."""
    import zarr

    store = AtomicLocalStore(str(path), read_only=(mode == "r"))
    with quiet():
        return zarr.open_group(store=store, mode=mode)


def fixed_scale_offset_class():
    """numcodecs' ``FixedScaleOffset`` as a zarr v3 array-to-array codec for the installed zarr."""
    try:
        from zarr.codecs.numcodecs import FixedScaleOffset  # zarr >= 3.1.3

        return FixedScaleOffset
    except ImportError:
        pass
    try:
        with quiet():
            from numcodecs.zarr3 import FixedScaleOffset  # zarr < 3.1.3 with numcodecs <= 0.16.3

        return FixedScaleOffset
    except ImportError:
        pass
    raise UserError(f"zarr {_version('zarr')} with numcodecs {_version('numcodecs')} cannot read the dataset's "
                    "quantized height (numcodecs >= 0.16.4 needs zarr >= 3.1.3): "
                    "pip install 'zarr>=3.1.3' or 'numcodecs<0.16.4'")


def check_codecs() -> None:
    """Raise the one-line :class:`UserError` of :func:`fixed_scale_offset_class` before zarr would
    fail on the codec name with a KeyError."""
    fixed_scale_offset_class()


def _version(name: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(name)
    except PackageNotFoundError:
        return "(not installed)"


def height_filter(step_m: float, offset_m: float):
    """float32 metres <-> uint16 ``round((h + offset_m) / step_m)`` (the caller checks the range first)."""
    cls = fixed_scale_offset_class()
    with quiet():
        return cls(offset=-float(offset_m), scale=1.0 / float(step_m), dtype="<f4", astype="<u2")


def blosc(level: int):
    from zarr.codecs import BloscCodec

    return BloscCodec(cname="zstd", clevel=level, shuffle="shuffle")


def create_array(group, name: str, shape: tuple[int, ...], chunks: tuple[int, ...], dtype, level: int,
                 filters: list | None = None):
    """A new array in ``group``: Blosc/zstd for numbers, zarr's default (vlen-utf8 + zstd) for strings."""
    kwargs = {}
    if dtype is not str:
        kwargs["compressors"] = [blosc(level)]
    if filters:
        kwargs["filters"] = filters
    with quiet():
        if dtype is not str:
            kwargs["fill_value"] = 0
        return group.create_array(name, shape=shape, chunks=chunks, dtype=dtype, **kwargs)


def create_array_overwrite(group, name: str, shape: tuple[int, ...], chunks: tuple[int, ...], dtype, level: int):
    """A new numeric array replacing any array ``name`` in ``group`` (the split arrays)."""
    with quiet():
        return group.create_array(name, shape=shape, chunks=chunks, dtype=dtype, compressors=[blosc(level)],
                                  fill_value=0, overwrite=True)


@contextlib.contextmanager
def write_empty_chunks() -> Iterator[None]:
    """Arrays opened inside write every chunk, also one that equals the fill value (zarr skips those by
    default), so that a chunk file missing from a committed row is damage that ``validate`` can see."""
    import zarr

    with zarr.config.set({"array.write_empty_chunks": True}):
        yield


def is_string_array(arr) -> bool:
    import numpy as np

    try:
        kind = np.dtype(arr.dtype).kind
    except TypeError:  # zarr >= 3.1 data types that are not numpy dtypes
        return True
    return kind in "OTU"
