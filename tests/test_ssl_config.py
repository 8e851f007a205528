"""SSLConfig's labeler options reach the PseudoLabeler of a run, with the same defaults."""

import inspect

import pytest
import torch

from sslbench.model import ConvSAC
from sslbench.ssl import PseudoLabeler
from sslbench.train.config import SSLConfig, TrainConfig
from sslbench.train.step import Learner

NET = {"widths": [8], "embed_dim": 8, "head_hidden": 8}
OPTIONS = ("flexmatch_warmup", "soft_normalization")


def learner(**ssl):
    cfg = TrainConfig(data="unused", network=NET, ssl=ssl)
    torch.manual_seed(0)
    return Learner.create(cfg, ConvSAC(cfg.network), (8, 8), num_samples=4)


@pytest.mark.parametrize("name", OPTIONS)
def test_sslconfig_defaults_equal_the_labeler_defaults(name):
    param = inspect.signature(PseudoLabeler.__init__).parameters[name]
    assert param.default is not inspect.Parameter.empty
    assert SSLConfig.model_fields[name].default == param.default
    assert getattr(SSLConfig(), name) == param.default


def test_default_options_reach_the_labeler():
    lab = learner(variant="flexmatch").labeler
    assert lab.thresholder.warmup is SSLConfig().flexmatch_warmup
    assert lab.soft_normalization == SSLConfig().soft_normalization


def test_non_default_options_reach_the_labeler():
    lab = learner(variant="flexmatch", flexmatch_warmup=False, soft=True, soft_normalization="max").labeler
    assert lab.thresholder.warmup is False
    assert lab.soft_normalization == "max"
    # and they act: 'max' normalization puts the image's largest weight at exactly 1
    selected = torch.zeros(1, 8, 8, dtype=torch.bool)
    selected[0, :2] = True
    conf = torch.rand(1, 8, 8, generator=torch.Generator().manual_seed(0)) * 0.5 + 0.5
    lam = lab.weights(selected, conf, torch.ones(1, 8, 8, dtype=torch.bool))
    assert float(lam.max()) == pytest.approx(1.0)
    lam_mean = learner(variant="flexmatch", soft=True).labeler.weights(selected, conf, torch.ones(1, 8, 8, dtype=torch.bool))
    assert float(lam_mean[selected].mean()) == pytest.approx(1.0) and float(lam_mean.max()) > 1.0


def test_on_variant_has_no_labeler():
    assert learner(variant="on", flexmatch_warmup=False).labeler is None
