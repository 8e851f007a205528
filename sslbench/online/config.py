"""The resolved configuration of one online-learning run (``RUN_DIR/config.json``).

The paper's online setting (Physical Robot Setup; Online training setting): warm start from the
pretrained ConvSAC, bins of 10-12 objects from the online object set, an episode ends when the bin is
clear or after 15 attempts, 10 training steps per grasp attempt, learning rate 1e-5 for actor and
critic, SR and BCR over the latest 15 bins.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from sslbench.config import StrictModel
from sslbench.sim.evaluate import SimEvalConfig
from sslbench.train.config import AugmentConfig, NetworkConfig, OptimConfig, SSLConfig, TrainConfig


class ExplorationConfig(StrictModel):
    """How the agent departs from ``argmax Q`` (see :mod:`sslbench.online.policy`).

    ``epsilon_greedy``: pixels near a failed attempt of the bin are taboo until the next success
    (``taboo_radius_m``); with probability ``epsilon`` a random object pixel with the network's action
    there, otherwise the allowed pixel of maximal Q with its action. ``greedy``: always ``argmax Q``.
    """

    rule: Literal["epsilon_greedy", "greedy"] = "epsilon_greedy"
    epsilon: float = Field(0.05, ge=0.0, le=1.0)
    taboo_radius_m: float = Field(0.02, ge=0.0, description="no retry within this distance of a failure of the "
                                  "bin since its last success; 0: off")

    def effective_epsilon(self) -> float:
        return 0.0 if self.rule == "greedy" else self.epsilon


class SimConfig(StrictModel):
    """The simulated cell the online agent grasps in (see :class:`sslbench.sim.CollectConfig`).

    ``robot: panda`` loads a Franka Panda that must reach every grasp first (:mod:`sslbench.sim.panda`;
    an unreachable grasp is a failed attempt). The default ``floating`` is left out of the dump, so the
    config (and the run id) of a run made before the field existed is unchanged."""

    objects: str = Field("10-12", description="objects per bin, N or LO-HI, from the online object set")
    scene_set: Literal["online", "offline"] = "online"
    resolution: int = Field(128, ge=16, le=512, description="heightmap cells per side")
    camera_width: int = Field(320, ge=32, le=1280)
    camera_height: int = Field(240, ge=24, le=960)
    noise: bool = Field(False, description="depth noise on the rendered frames")
    robot: Literal["floating", "panda"] = Field("floating", description="floating: the suction cup alone; panda: "
                                                "a Franka Panda must reach each grasp")

    @field_validator("objects")
    @classmethod
    def _objects(cls, v: str) -> str:
        from sslbench.sim.cell import parse_object_count

        parse_object_count(v)
        return v

    @model_validator(mode="after")
    def _panda_view(self) -> "SimConfig":
        if self.robot == "panda" and self.camera_height > self.camera_width:
            raise ValueError("robot panda needs camera_height <= camera_width (taller images see the arm's base)")
        return self

    dump_omits = {"robot": "floating"}


class AgentConfig(StrictModel):
    """How the online agent acts and learns: the part of a run that a physical cell and the simulated loop
    share (:class:`sslbench.online.Agent`; ``RUN_DIR/agent.json``)."""

    init: str = Field(..., description="warm-start checkpoint (sslbench pretrain)")
    seed: int = 0
    device: str = "cpu"
    threads: int | None = Field(None, ge=1, description="torch intra-op threads; None leaves torch's default")
    max_attempts_per_bin: int = Field(15, ge=1, le=15, description="an episode ends when clear or after this many")
    train_steps_per_attempt: int = Field(10, ge=0, description="training steps per grasp attempt (interleaved, "
                                         "or the background thread's ratio)")
    replay_capacity: int = Field(500, ge=1, description="replay buffer size (FIFO); also the PseudoLabeler's num_samples")
    window: int = Field(15, ge=1, description="SR/BCR over the latest this many bins")
    policy_net: Literal["train", "ema"] = Field("train", description="the network that acts: the trained one or its EMA")
    exploration: ExplorationConfig = Field(default_factory=ExplorationConfig)
    network: NetworkConfig | None = Field(None, description="None: the checkpoint's (it must match it otherwise)")
    optim: OptimConfig = Field(default_factory=lambda: OptimConfig(lr=1e-5))
    augment: AugmentConfig = Field(default_factory=AugmentConfig)
    ssl: SSLConfig = Field(default_factory=SSLConfig)

    def train_config(self, data: str = "online") -> TrainConfig:
        """The :class:`TrainConfig` the shared training step (``Learner``, ``train_step``) reads."""
        return TrainConfig(data=data, seed=self.seed, device=self.device, threads=self.threads,
                           network=self.network or NetworkConfig(), optim=self.optim, augment=self.augment,
                           ssl=self.ssl, init=self.init)


class OnlineEvaluationConfig(StrictModel):
    """What an online run measures when it ends, besides its windows.

    ``sim``: the final policy's closed-loop greedy success on held-out bins (``resolution`` None: the run's),
    exactly as ``sslbench evaluate RUN_DIR --sim`` plays them (the EMA weights, argmax Q with the failure
    taboo, no exploration), beside the heuristic's and a random policy's on the same bins. A run without
    training steps (``train_steps_per_attempt: 0``, the control) measures the warm start itself there."""

    sim: SimEvalConfig | None = Field(None, description="closed-loop greedy success of the final policy on "
                                      "held-out bins (None: not measured)")


class OnlineConfig(AgentConfig):
    """Everything one simulated online run needs; written fully resolved to ``RUN_DIR/config.json``.

    ``evaluation`` is left out of the dump while it measures nothing, so the config (and the run id) of a
    run made before the field existed is unchanged."""

    kind: Literal["online"] = "online"
    bins: int = Field(60, ge=1, description="episodes (bins) to run")
    sim: SimConfig = Field(default_factory=SimConfig)
    dataset: bool = Field(True, description="ingest the episode logs into RUN_DIR/dataset when the run ends")
    evaluation: OnlineEvaluationConfig = Field(default_factory=OnlineEvaluationConfig)

    dump_omits = {"evaluation": OnlineEvaluationConfig()}

    def agent_config(self) -> AgentConfig:
        """The agent's part of this config."""
        return AgentConfig(**{k: getattr(self, k) for k in AgentConfig.model_fields})


#: config keys that may change when a run directory is resumed
RESUMABLE_CHANGES = ("bins", "device", "threads", "dataset", "init")
#: agent settings that may change when an agent's run directory is resumed
AGENT_RESUMABLE_CHANGES = ("device", "threads", "init")
