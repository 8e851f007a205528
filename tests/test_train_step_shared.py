"""The unlabeled losses share one critic forward on the strong view (``step.unlabeled_losses``): the
gradients each parameter group receives must equal those of the separate computation of Eq. 2, where
the critic loss scores the sampled action as a constant and the actor loss goes through a frozen critic.
Also: the heads on pixel columns compute the same maps as plain 1x1 convolutions."""

import copy

import pytest
import torch

from sslbench.model import ConvSAC
from sslbench.train import step as step_mod
from sslbench.train.config import NetworkConfig, TrainConfig
from sslbench.train.step import Batch, Learner, train_step, unlabeled_losses

TINY = NetworkConfig(widths=[8, 16], embed_dim=8, head_hidden=8)


def tiny(seed=0):
    torch.manual_seed(seed)
    return ConvSAC(TINY)


def clone_gen(gen):
    g = torch.Generator(device=gen.device)
    g.set_state(gen.get_state())
    return g


def reference_grads(net, states, lam, target, alpha, gen, w=1.0):
    """Eq. 2 computed the separate way, on plain tensors with hand-written formulas:
    critic loss with the sample detached -> d/d(encoder, critic head);
    actor loss through a second critic forward on the detached embedding -> d/d(actor head)."""
    emb = net.encode(states)
    a, logp = net.sample(emb.detach(), gen)
    n_u = states.shape[-1] * states.shape[-2] - 1
    target = target.float()
    q_c = net.critic(emb, a.detach())
    bce = -(target * torch.log(q_c) + (1 - target) * torch.log(1 - q_c))
    critic = (lam * bce).flatten(1).sum(1).div(n_u).mean() * w
    q_a = net.critic(emb.detach(), a)
    actor = (lam * (alpha * logp - q_a)).flatten(1).sum(1).div(n_u).mean() * w
    g_c = torch.autograd.grad(critic, net.critic_parameters())
    g_a = torch.autograd.grad(actor, net.actor_parameters())
    return list(g_c), list(g_a)


@pytest.mark.parametrize("alpha", [0.0, 0.1])
def test_shared_critic_forward_gives_the_separate_gradients(alpha):
    net = tiny(0)
    ref_net = copy.deepcopy(net)
    g = torch.Generator().manual_seed(0)
    states = torch.rand(3, 7, 12, 10, generator=g)
    lam = torch.rand(3, 12, 10, generator=g) * (torch.rand(3, 12, 10, generator=g) > 0.3)
    target = (torch.rand(3, 12, 10, generator=g) > 0.5).float()
    gen = torch.Generator().manual_seed(5)
    ref_c, ref_a = reference_grads(ref_net, states, lam, target, torch.tensor(alpha), clone_gen(gen))

    critic, actor, logp = unlabeled_losses(net, net.encode(states), lam, target, torch.tensor(alpha), gen)
    assert logp.shape == (3, 12, 10)
    actor.backward(inputs=net.actor_parameters(), retain_graph=True)
    critic.backward(inputs=net.critic_parameters())
    for p, r in zip(net.critic_parameters(), ref_c):
        assert torch.allclose(p.grad, r, rtol=1e-4, atol=1e-7)
    for p, r in zip(net.actor_parameters(), ref_a):
        assert torch.allclose(p.grad, r, rtol=1e-4, atol=1e-7)
    # the actor loss does not update the critic, and the critic loss does not update the actor
    assert any(r.abs().sum() > 0 for r in ref_a) and any(r.abs().sum() > 0 for r in ref_c)


def test_train_step_gradients_are_labeled_plus_weighted_unlabeled(monkeypatch):
    """In a whole SSL step, each parameter group's gradient is that of its own joint loss
    L = L^l + w_u L^u, with L^u from the separate reference computation (no leak of the actor's -Q into
    the critic, nor of the critic loss into the actor through the shared action)."""
    w_u = 0.7
    cfg = TrainConfig(data="unused", network=TINY.model_dump(),
                      ssl={"variant": "fixmatch", "tau": 0.5, "unlabeled_weight": w_u},
                      augment={"weak_shift_px": 1.0, "strong_shift_px": 3.0})
    torch.manual_seed(0)
    learner = Learner.create(cfg, ConvSAC(cfg.network), (16, 16), num_samples=8)
    net = learner.net
    g = torch.Generator().manual_seed(1)
    b = 4
    batch = Batch(torch.rand(b, 7, 16, 16, generator=g), torch.randint(4, 12, (b, 2), generator=g),
                  (torch.rand(b, 3, generator=g) - 0.5) * 0.5, torch.randint(0, 2, (b,), generator=g).float(),
                  torch.arange(b))
    seen = {}
    real_labeled, real_unlabeled = step_mod.labeled_losses, step_mod.unlabeled_losses

    def labeled(net_, emb, *args):
        out = real_labeled(net_, emb, *args)
        seen["g_l_c"] = torch.autograd.grad(out[0], net_.critic_parameters(), retain_graph=True, allow_unused=True)
        seen["g_l_a"] = torch.autograd.grad(out[1], net_.actor_parameters(), retain_graph=True)
        return out

    def unlabeled(net_, emb_s, lam, target, alpha, gen):
        # the reference re-encodes the strong view with a copy of the network, same sample noise
        states = seen["strong_states"]
        seen["ref"] = reference_grads(copy.deepcopy(net_), states, lam, target, alpha, clone_gen(gen))
        return real_unlabeled(net_, emb_s, lam, target, alpha, gen)

    from sslbench import augment

    orig_strong = augment.strong

    def strong(*args, **kwargs):
        view = orig_strong(*args, **kwargs)
        seen["strong_states"] = view.states.clone()
        return view

    monkeypatch.setattr(step_mod, "labeled_losses", labeled)
    monkeypatch.setattr(step_mod, "unlabeled_losses", unlabeled)
    monkeypatch.setattr(augment, "strong", strong)
    train_step(learner, batch, torch.Generator().manual_seed(0))

    ref_c, ref_a = seen["ref"]
    for p, gl, gu in zip(net.critic_parameters(), seen["g_l_c"], ref_c):
        expected = (gl if gl is not None else torch.zeros_like(p)) + w_u * gu
        assert torch.allclose(p.grad, expected, rtol=1e-4, atol=1e-7)
    for p, gl, gu in zip(net.actor_parameters(), seen["g_l_a"], ref_a):
        assert torch.allclose(p.grad, gl + w_u * gu, rtol=1e-4, atol=1e-7)


def test_heads_on_pixel_columns_equal_1x1_convolutions():
    """actor / critic / encoder output against the plain convolutional definition of the same modules."""
    net = tiny(3)
    s = torch.rand(2, 7, 9, 11)
    emb = net.encode(s)
    enc = net.encoder
    assert torch.allclose(emb, enc.out(enc.features(s)), atol=1e-6)
    mean, log_std = net.actor(emb)
    ref_mean, ref_log_std = net.actor_head(emb).chunk(2, dim=1)
    assert torch.allclose(mean, ref_mean, atol=1e-6)
    assert torch.allclose(log_std, ref_log_std.clamp(TINY.log_std_min, TINY.log_std_max), atol=1e-6)
    a = net.deterministic(emb)
    a_n = (a - net.action_mid) / net.action_half
    ref_q = torch.sigmoid(net.critic_head(torch.cat([emb, a_n], dim=1))).squeeze(1)
    assert torch.allclose(net.critic(emb, a), ref_q, atol=1e-6)
    # at single pixels (the labeled losses) and with a contiguous (B, E, H, W) embedding
    emb_c = emb.detach().contiguous()
    assert torch.allclose(net.critic(emb_c, a), ref_q, atol=1e-6)
    px = emb_c[:, :, 2:3, 5:6]
    assert torch.allclose(net.critic(px, a[:, :, 2:3, 5:6]), ref_q[:, 2:3, 5:6], atol=1e-6)
