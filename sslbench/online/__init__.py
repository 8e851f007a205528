"""Online grasp learning: one agent API for a physical cell and the simulated loop (paper: Online training
setting, Metrics, Table II, Fig. 3 left).

- :class:`Agent` (:mod:`sslbench.online.agent`): ``from_checkpoint`` / ``resume``, ``begin_bin``, ``act``,
  ``observe``, ``train`` (or ``start_training``), ``end_bin``, ``save``; every attempt goes through the
  GraspLogger into the run's MCAP logs; crash-safe per attempt;
- :class:`AgentConfig`, :class:`OnlineConfig` (:mod:`sslbench.online.config`): the agent's and a simulated run's settings;
- :func:`run_online` (:mod:`sslbench.online.loop`): the simulated cell (:class:`SimCell`) driven through the
  Agent, resumable and deterministic for a seed;
- :class:`OnlinePolicy` (:mod:`sslbench.online.policy`): argmax Q with the failure taboo and epsilon-greedy;
- :class:`ReplayBuffer` (:mod:`sslbench.online.buffer`), :class:`TrailingMetrics` (:mod:`sslbench.online.metrics`);
- :mod:`sslbench.online.recipe`: online recipes, the warm start, planning through :mod:`sslbench.runner`.
"""

from sslbench.online.config import AgentConfig, ExplorationConfig, OnlineConfig, SimConfig
from sslbench.online.metrics import TrailingMetrics

_LAZY = {"run_online": "sslbench.online.loop", "Agent": "sslbench.online.agent", "Grasp": "sslbench.online.agent",
         "SimCell": "sslbench.online.simcell"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(name)


__all__ = ["Agent", "AgentConfig", "ExplorationConfig", "Grasp", "OnlineConfig", "SimCell", "SimConfig",
           "TrailingMetrics", "run_online"]
