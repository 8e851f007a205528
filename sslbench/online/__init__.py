"""Online grasp learning in simulation (paper: Online training setting, Metrics, Table II, Fig. 3 left).

- :class:`OnlineConfig` (:mod:`sslbench.online.config`): one run's settings;
- :func:`run_online` (:mod:`sslbench.online.loop`): the loop, resumable and deterministic for a seed;
- :class:`OnlinePolicy` (:mod:`sslbench.online.policy`): argmax Q with the failure taboo and epsilon-greedy;
- :class:`ReplayBuffer` (:mod:`sslbench.online.buffer`), :class:`TrailingMetrics` (:mod:`sslbench.online.metrics`);
- :mod:`sslbench.online.recipe`: online recipes, the warm start, planning through :mod:`sslbench.runner`.
"""

from sslbench.online.config import ExplorationConfig, OnlineConfig, SimConfig
from sslbench.online.metrics import TrailingMetrics


def __getattr__(name: str):
    if name == "run_online":
        from sslbench.online.loop import run_online

        return run_online
    raise AttributeError(name)


__all__ = ["ExplorationConfig", "OnlineConfig", "SimConfig", "TrailingMetrics", "run_online"]
