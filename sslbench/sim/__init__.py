"""PyBullet bin-picking generator: the cell, the camera, suction physics, policies, ground truth, collection.

``CollectConfig`` and ``collect`` are imported lazily so that ``import sslbench.sim`` stays light.
"""

from __future__ import annotations

__all__ = ["CollectConfig", "collect"]


def __getattr__(name: str):
    if name in __all__:
        from sslbench.sim import collect as _collect

        return getattr(_collect, name)
    raise AttributeError(f"module 'sslbench.sim' has no attribute {name!r}")
