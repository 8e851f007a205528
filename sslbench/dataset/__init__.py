"""The dataset layer: a versioned zarr v3 store of grasp attempts, HDF5 export, splits with
background-subtraction negatives, and the tensor reader the training code uses.

See datasets/README.md for the schema and docs/architecture.md for the contract. The reader
(``load_split``, ``SplitTensors``, ``SplitDataset``) imports torch, so it is loaded on first use.
"""

from typing import Any
from sslbench.dataset.schema import (
    SCHEMA_VERSION,
    Attempt,
    CameraMeta,
    DatasetMeta,
    Episode,
    Intrinsics,
    SourceMeta,
    StorageMeta,
)
from sslbench.dataset.splits import make_split
from sslbench.dataset.store import DatasetStore
from sslbench.dataset.synthetic import make_synthetic_dataset

__all__ = [
    "SCHEMA_VERSION",
    "Attempt",
    "CameraMeta",
    "DatasetMeta",
    "DatasetStore",
    "Episode",
    "Intrinsics",
    "SourceMeta",
    "SplitDataset",
    "SplitTensors",
    "StorageMeta",
    "load_split",
    "make_split",
    "make_synthetic_dataset",
]

_LAZY = {"SplitDataset", "SplitTensors", "load_split"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        from sslbench.dataset import reader

        return getattr(reader, name)
    raise AttributeError(f"module 'sslbench.dataset' has no attribute {name!r}")
