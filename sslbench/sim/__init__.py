"""PyBullet bin-picking generator: the cell, the camera, suction physics, policies, ground truth, collection.

Collection lives in :mod:`sslbench.sim.collect` (``CollectConfig``, ``collect``, ``run_episode``);
``sslbench.sim.CollectConfig`` is imported lazily so that ``import sslbench.sim`` stays light.
"""

from __future__ import annotations

import importlib

__all__ = ["CollectConfig"]


def __getattr__(name: str):
    if name == "CollectConfig":
        return importlib.import_module("sslbench.sim.collect").CollectConfig
    raise AttributeError(f"module 'sslbench.sim' has no attribute {name!r}")
