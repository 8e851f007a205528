"""Ingest: sslbench MCAP logs and ROS 2 bags into the dataset store.

``ingest_logs`` and ``IngestReport`` are imported lazily, so that ``sslbench.ingest.heightmap`` (used by
the simulator's policies) stays light.
"""

from __future__ import annotations

__all__ = ["ingest_logs", "IngestReport"]


def __getattr__(name: str):
    if name in __all__:
        from sslbench.ingest import core

        return getattr(core, name)
    raise AttributeError(f"module 'sslbench.ingest' has no attribute {name!r}")
