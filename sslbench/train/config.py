"""The resolved configuration of one training run (``sslbench train``, the runner, online learning)."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import Field, model_validator

from sslbench.config import StrictModel
from sslbench.sim.evaluate import SimEvalConfig


class NetworkConfig(StrictModel):
    """Fully-convolutional ConvSAC network (paper, Problem Formulation)."""

    widths: list[int] = Field(default_factory=lambda: [32, 64, 128], min_length=1,
                              description="U-Net encoder widths per level")
    embed_dim: int = Field(64, description="pixel embedding channels")
    head_hidden: int = Field(64, description="hidden channels of the 1x1 actor and critic heads")
    state_skip: bool = Field(False, description="the heads also read the pixel's own (normalized) state: the "
                             "embedding a head sees is [encoder output, rgb, normals, height] (docs/learning.md)")
    height_scale: float = Field(10.0, gt=0, description="input normalisation: height channel in metres times this")
    log_std_min: float = -5.0
    log_std_max: float = 2.0
    euler_low: list[float] = Field(default_factory=lambda: [-math.pi / 4, -math.pi / 4, -math.pi])
    euler_high: list[float] = Field(default_factory=lambda: [math.pi / 4, math.pi / 4, math.pi])


#: an Adam beta: in [0, 1)
Beta = Annotated[float, Field(ge=0, lt=1)]


class OptimConfig(StrictModel):
    """Paper, Technical Details: Adam (0.9, 0.999), weight decay 1e-4, lr 1e-4, batch 4, EMA 0.99."""

    lr: float = Field(1e-4, gt=0)
    actor_lr: float | None = Field(None, ge=0, description="the actor head's learning rate; None: lr (the paper "
                                   "uses one rate for both; 0 keeps the actor of --init)")
    betas: tuple[Beta, Beta] = (0.9, 0.999)
    weight_decay: float = Field(1e-4, ge=0)
    batch_size: int = Field(4, ge=1)
    ema_momentum: float = Field(0.99, ge=0, le=1)
    alpha: float | Literal["auto"] = Field(0.01, description="entropy coefficient, or 'auto' to tune it")
    target_entropy: float | None = Field(None, description="for alpha='auto'; default -3 (action dims)")
    alpha_init: float = Field(0.01, gt=0, description="initial alpha for alpha='auto'")
    alpha_lr: float = Field(1e-4, gt=0, description="learning rate of log alpha for alpha='auto'")
    anchor_weight: float = Field(0.0, ge=0, description="weight of the warm-start anchor loss: the critic's Q map "
                                 "is kept near the --init network's on the unlabeled pixels (losses.anchor_loss; "
                                 "needs init; 0: off, the paper's losses; docs/learning.md)")

    dump_omits = {"anchor_weight": 0.0}  # left out when off: configs and run ids made before it are unchanged


class AugmentConfig(StrictModel):
    """Paper, Weak-Strong Augmentation Pipelines."""

    weak_rotation_deg: float = 10.0
    weak_shift_px: float = 10.0
    strong_rotation_deg: float = 180.0
    strong_shift_px: float = 30.0
    height_noise_m: float = 0.005
    normal_dropout: float = 0.1
    labeled_view: Literal["weak", "none"] = Field("weak", description="view the labeled loss sees")


class SSLConfig(StrictModel):
    """SSL-ConvSAC options (paper, Methodology). ``variant='on'`` is the baseline without SSL."""

    variant: Literal["on", "fixmatch", "flexmatch", "freematch"] = "on"
    tau: float = Field(0.95, gt=0.0, le=1.0)
    tau_lb: float | None = Field(None, ge=0.0, le=1.0, description="lower bound on adaptive thresholds")
    soft: bool = False
    contextual: bool = False
    topk: int | None = Field(None, ge=1, description="keep the k most confident pseudo-labels per image; None = full")
    freematch_momentum: float = 0.95
    pseudo_label_net: Literal["train", "ema"] = "train"
    unlabeled_weight: float = 1.0
    flexmatch_warmup: bool = Field(
        True, description="FlexMatch warm-up (USB's thresh_warmup): beta(c) = sigma(c) / max(sigma(0), sigma(1), "
        "n_unused), the not-yet-counted entries take part in the normalizer; False divides by max_c sigma(c) "
        "only (PseudoLabeler's flexmatch_warmup; docs/method.md)")
    soft_normalization: Literal["mean", "max"] = Field(
        "mean", description="with soft=True: 'mean' scales the per-image softmax of the kept pixels' confidences "
        "by their number (mean weight 1, lambda can exceed 1); 'max' divides by the image's largest weight "
        "(lambda in (0, 1]) (PseudoLabeler's soft_normalization; docs/method.md)")


class EvaluationConfig(StrictModel):
    """What a run measures besides the eval MSE (docs/learning.md says why each one)."""

    val_split: str | None = Field(None, description="a split carved from the training side (sslbench dataset split "
                                  "--val N): val_mse per epoch, to choose an epoch without looking at eval")
    dense: bool = Field(True, description="dense ground-truth figures at the end, where the eval split has gt_q")
    sim: SimEvalConfig | None = Field(None, description="closed-loop greedy success in the simulator at the end "
                                      "(resolution None: the dataset's)")


class TrainConfig(StrictModel):
    """Everything one run needs; written fully resolved to ``RUN_DIR/config.json``."""

    data: str = Field(..., description="dataset store path")
    train_split: str = "train"
    eval_split: str = "eval"
    train_size: int | None = Field(None, ge=1, description="use the first N attempts of the train split")
    epochs: int = Field(10, ge=1)
    seed: int = 0
    device: str = "cpu"
    threads: int | None = Field(None, ge=1, description="torch intra-op threads; None leaves torch's default")
    init: str | None = Field(None, description="checkpoint to start from (e.g. from pretrain)")
    tracking: Literal["none", "tensorboard"] = Field("none", description="also send each epoch's metrics line to "
                                                     "a tracker (sslbench.tracking; not part of the run's identity)")
    network: NetworkConfig = Field(default_factory=NetworkConfig)
    optim: OptimConfig = Field(default_factory=OptimConfig)
    augment: AugmentConfig = Field(default_factory=AugmentConfig)
    ssl: SSLConfig = Field(default_factory=SSLConfig)
    evaluation: EvaluationConfig = Field(default_factory=EvaluationConfig)

    @model_validator(mode="after")
    def _check(self) -> "TrainConfig":
        if len(self.network.euler_low) != 3 or len(self.network.euler_high) != 3:
            raise ValueError("network.euler_low and network.euler_high need 3 values each")
        if self.optim.anchor_weight > 0 and self.init is None:
            raise ValueError("optim.anchor_weight needs init (the network the critic is anchored to)")
        return self
