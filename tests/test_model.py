"""ConvSAC network: shapes, bounds, the tanh-corrected log-probability, the checkpoint and the policy."""

import math

import numpy as np
import pytest
import torch

from sslbench.errors import UserError
from sslbench.model import ConvSAC, load_policy, model_payload
from sslbench.train.config import NetworkConfig

TINY = NetworkConfig(widths=[8, 16], embed_dim=8, head_hidden=8)


def tiny(seed=0):
    torch.manual_seed(seed)
    return ConvSAC(TINY)


@pytest.mark.parametrize("hw", [(16, 16), (17, 13)])
def test_shapes_any_size(hw):
    net = tiny()
    s = torch.rand(2, 7, *hw)
    emb = net.encode(s)
    assert emb.shape == (2, 8, *hw)
    mean, log_std = net.actor(emb)
    assert mean.shape == log_std.shape == (2, 3, *hw)
    a, logp = net.sample(emb, torch.Generator().manual_seed(0))
    assert a.shape == (2, 3, *hw) and logp.shape == (2, *hw)
    q = net.critic(emb, a)
    assert q.shape == (2, *hw) and bool(((q > 0) & (q < 1)).all())


def test_actions_inside_bounds_and_mean_is_deterministic():
    net = tiny()
    with torch.no_grad():
        net.actor_head[-1].bias.fill_(5.0)  # push means far out: the squash must still keep the bounds
    emb = net.encode(torch.rand(1, 7, 16, 16))
    low = torch.tensor(TINY.euler_low).view(1, 3, 1, 1)
    high = torch.tensor(TINY.euler_high).view(1, 3, 1, 1)
    a, _ = net.sample(emb, torch.Generator().manual_seed(1))
    det = net.deterministic(emb)
    for x in (a, det):
        assert bool(((x >= low) & (x <= high)).all())
    assert torch.equal(det, net.deterministic(emb))
    assert torch.allclose(det, net.squash(net.actor(emb)[0]))


def test_log_prob_is_tanh_corrected_gaussian():
    """log pi(a) = sum_i [log N(u_i; mean, std) - log(half_i * (1 - tanh(u_i)^2))], checked independently."""
    net = tiny()
    emb = net.encode(torch.rand(1, 7, 8, 8))
    g = torch.Generator().manual_seed(3)
    a, logp = net.sample(emb, g)
    mean, log_std = net.actor(emb)
    eps = torch.randn(mean.shape, generator=torch.Generator().manual_seed(3))
    u = mean + log_std.exp() * eps
    half = torch.tensor([(h - l) / 2 for l, h in zip(TINY.euler_low, TINY.euler_high)]).view(1, 3, 1, 1)
    ref = torch.distributions.Normal(mean, log_std.exp()).log_prob(u) - torch.log(half * (1 - torch.tanh(u) ** 2))
    assert torch.allclose(logp, ref.sum(1), atol=1e-4)
    assert torch.allclose(a, net.squash(u))


def test_sample_is_seeded_and_reparameterized():
    net = tiny()
    emb = net.encode(torch.rand(1, 7, 8, 8))
    a1, _ = net.sample(emb, torch.Generator().manual_seed(5))
    a2, _ = net.sample(emb, torch.Generator().manual_seed(5))
    assert torch.equal(a1, a2)
    a1.sum().backward()
    assert net.actor_head[-1].weight.grad is not None and net.actor_head[-1].weight.grad.abs().sum() > 0


def test_log_std_is_clamped():
    net = tiny()
    with torch.no_grad():
        net.actor_head[-1].bias[3:].fill_(100.0)
    _, log_std = net.actor(net.encode(torch.rand(1, 7, 8, 8)))
    assert float(log_std.max().detach()) == TINY.log_std_max


def test_policy_roundtrip(tmp_path):
    net, ema = tiny(0), tiny(1)
    path = tmp_path / "m.pt"
    torch.save(model_payload(net, ema), path)
    raw = torch.load(path, weights_only=True)  # the documented format loads safely
    assert raw["format"] == "sslbench.convsac"
    policy = load_policy(path)
    rng = np.random.default_rng(0)
    color = rng.integers(0, 255, (16, 12, 3), dtype=np.uint8)
    height = rng.random((16, 12), dtype=np.float32) * 0.1
    normals = np.zeros((16, 12, 3), np.float32)
    normals[..., 2] = 1
    q, euler = policy(color, height, normals)
    assert q.shape == (16, 12) and euler.shape == (16, 12, 3)
    assert q.dtype == np.float32 and euler.dtype == np.float32
    # the policy is the EMA network's deterministic output
    s = torch.cat([torch.from_numpy(color).float().permute(2, 0, 1) / 255, torch.from_numpy(normals).permute(2, 0, 1),
                   torch.from_numpy(height)[None]])[None]
    with torch.no_grad():
        q_ref, a_ref = ema(s)
    assert np.allclose(q, q_ref[0].numpy(), atol=1e-6)
    assert np.allclose(euler, a_ref[0].permute(1, 2, 0).numpy(), atol=1e-6)
    assert np.all(euler[..., 2] <= math.pi)


def test_load_policy_errors(tmp_path):
    with pytest.raises(UserError, match="not found"):
        load_policy(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(UserError, match="cannot read"):
        load_policy(bad)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(1)}, other)
    with pytest.raises(UserError, match="not an sslbench"):
        load_policy(other)
    with pytest.raises(UserError, match="policy input shapes"):
        torch.save(model_payload(tiny()), tmp_path / "ok.pt")
        load_policy(tmp_path / "ok.pt")(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 5), np.float32),
                                         np.zeros((4, 4, 3), np.float32))


def test_critic_is_the_sigmoid_of_critic_logits():
    net = tiny()
    emb = net.encode(torch.rand(2, 7, 9, 7))
    a = net.deterministic(emb)
    z = net.critic_logits(emb, a)
    assert z.shape == (2, 9, 7)
    assert torch.equal(net.critic(emb, a), torch.sigmoid(z))
