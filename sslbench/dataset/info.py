"""``info``: the summary of a store as a dict (the CLI prints it as a table or JSON)."""

from __future__ import annotations

import os
from pathlib import Path

from sslbench.dataset.store import DatasetStore


def disk_bytes(path: str | os.PathLike) -> int:
    """Total size in bytes of the files under ``path``."""
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())


def dataset_info(path: str | os.PathLike) -> dict:
    """Attempts, episodes, successes, resolution, splits, schema version, source and more."""
    store = DatasetStore.open(path)
    meta = store.meta
    n = store.num_attempts
    successes = int(store.column("reward").sum()) if n else 0
    size = disk_bytes(store.path)
    return {
        "path": str(store.path),
        "attempts": n,
        "episodes": store.num_episodes,
        "successes": successes,
        "success_rate": successes / n if n else None,
        "resolution": list(meta.resolution),
        "pixel_size": meta.pixel_size,
        "bounds": meta.bounds,
        "splits": {name: {"size": s["size"], "negatives": s["negatives"], "seed": s.get("seed"), "by": s.get("by")}
                   for name, s in sorted(store.splits.items())},
        "schema_version": meta.schema_version,
        "source": meta.source.model_dump(mode="json"),
        "object_set": meta.object_set,
        "noise": meta.noise,
        "ground_truth": store.has_gt,
        "created": meta.created,
        "tool_version": meta.tool_version,
        "bytes": size,
        "bytes_per_attempt": size / n if n else None,
        "fingerprint": store.fingerprint(),
    }
