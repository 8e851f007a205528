"""The dataset layer: a versioned zarr v3 store of grasp attempts, HDF5 export, splits with
background-subtraction negatives, and the tensor reader the training code uses.

See datasets/README.md for the schema and docs/architecture.md for the contract.
"""

from sslbench.dataset.reader import SplitDataset, SplitTensors, load_split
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
