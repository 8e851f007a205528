"""One training step for ON and SSL variants on tiny random batches (16x16, a tiny network)."""

import contextlib

import pytest
import torch

from sslbench.model import ConvSAC
from sslbench.train.config import TrainConfig
from sslbench.train.step import Batch, Learner, one_hot_pixels, train_step

NET = {"widths": [8, 16], "embed_dim": 8, "head_hidden": 8}


def make(variant="on", seed=0, **ssl):
    # shifts scaled to 16x16 images (the defaults are for 128x128)
    cfg = TrainConfig(data="unused", network=NET, ssl={"variant": variant, **ssl},
                      augment={"weak_shift_px": 1.0, "strong_shift_px": 3.0})
    torch.manual_seed(seed)
    net = ConvSAC(cfg.network)
    return cfg, Learner.create(cfg, net, (16, 16), num_samples=8)


def batch(seed=0, b=4):
    g = torch.Generator().manual_seed(seed)
    states = torch.rand(b, 7, 16, 16, generator=g)
    states[:, 3:6] = torch.nn.functional.normalize(states[:, 3:6] + torch.tensor([0, 0, 2.0]).view(1, 3, 1, 1), dim=1)
    states[:, 6] *= 0.1
    pixels = torch.randint(4, 12, (b, 2), generator=g)
    actions = (torch.rand(b, 3, generator=g) - 0.5) * 0.5
    rewards = torch.randint(0, 2, (b,), generator=g).float()
    return Batch(states, pixels, actions, rewards, torch.arange(b))


def params(net):
    return [p.detach().clone() for p in net.parameters()]


@contextlib.contextmanager
def no_host_sync(monkeypatch):
    """Make the usual host-sync conversions raise inside the block."""
    def boom(*_a, **_k):
        raise AssertionError("host-device sync inside the training step")
    with monkeypatch.context() as m:
        for name in ("tolist", "__float__", "__bool__", "__int__"):
            m.setattr(torch.Tensor, name, boom)
        yield


def test_on_step_updates_both_heads_and_ema(monkeypatch):
    cfg, learner = make("on")
    before, ema_before = params(learner.net), params(learner.ema)
    with no_host_sync(monkeypatch):
        stats = train_step(learner, batch(), torch.Generator().manual_seed(0))
    assert all(torch.isfinite(v).all() for v in stats.values() if v.dtype != torch.bool)
    assert not bool(stats["nonfinite"])
    assert float(stats["critic_loss_u"]) == 0.0 and float(stats["actor_loss_u"]) == 0.0
    net = learner.net
    changed = {n for (n, p), b in zip(net.named_parameters(), before) if not torch.equal(p, b)}
    assert any(n.startswith("encoder") for n in changed)
    assert any(n.startswith("critic_head") for n in changed)
    assert any(n.startswith("actor_head") for n in changed)
    # EMA moved by (1 - 0.99) of the step
    for e, e0, p in zip(learner.ema.parameters(), ema_before, net.parameters()):
        assert torch.allclose(e, 0.99 * e0 + 0.01 * p, atol=1e-7)


def test_actor_loss_does_not_reach_the_critic():
    """Two nets that differ only in the actor head get the same critic gradients (the actor's -Q term
    would otherwise leak into them)."""
    grads = []
    for actor_seed in (1, 2):
        cfg, learner = make("on")
        torch.manual_seed(actor_seed)
        for p in learner.net.actor_head.parameters():
            p.data.normal_(0, 0.5)
        train_step(learner, batch(), torch.Generator().manual_seed(0))
        grads.append([p.grad.clone() for p in learner.net.critic_parameters()])
    for g1, g2 in zip(*grads):
        assert torch.equal(g1, g2)


def test_step_is_deterministic():
    out = []
    for _ in range(2):
        cfg, learner = make("fixmatch", tau=0.5)
        gen = torch.Generator().manual_seed(7)
        for i in range(2):
            stats = train_step(learner, batch(i), gen)
        out.append((params(learner.net), stats))
    for a, b in zip(out[0][0], out[1][0]):
        assert torch.equal(a, b)
    assert all(torch.equal(out[0][1][k], out[1][1][k]) for k in out[0][1])


@pytest.mark.parametrize("variant,extra", [("fixmatch", {}), ("flexmatch", {"contextual": True, "tau_lb": 0.5}),
                                           ("freematch", {"soft": True, "topk": 5})])
def test_ssl_step_adds_unlabeled_losses(variant, extra, monkeypatch):
    cfg, learner = make(variant, tau=0.5, **extra)
    with no_host_sync(monkeypatch):
        stats = train_step(learner, batch(), torch.Generator().manual_seed(0))
    # tau = 0.5: every candidate pixel has confidence >= 0.5, so FixMatch selects all of them
    frac = float(stats["pseudo_label_fraction"])
    assert 0.0 < frac <= 1.0
    if variant == "fixmatch":
        assert frac == pytest.approx(1.0)
    assert float(stats["critic_loss_u"]) > 0.0
    assert torch.isfinite(stats["actor_loss_u"])


def test_ssl_step_with_nothing_selected_equals_on_losses():
    """With tau = 1 (no pixel is that confident) lambda is 0 and the unlabeled losses vanish."""
    cfg, learner = make("fixmatch", tau=1.0)
    stats = train_step(learner, batch(), torch.Generator().manual_seed(0))
    assert float(stats["pseudo_label_fraction"]) == 0.0
    assert float(stats["critic_loss_u"]) == 0.0 and float(stats["actor_loss_u"]) == 0.0


def test_labeled_view_none_uses_the_original_state():
    cfg, learner = make("on")
    cfg2 = cfg.model_copy(update={"augment": cfg.augment.model_copy(update={"labeled_view": "none"})})
    learner.cfg = cfg2
    b = batch()
    stats = train_step(learner, b, torch.Generator().manual_seed(0))
    # the critic loss is BCE at the logged pixel of the original state, before the update
    cfg3, fresh = make("on")
    with torch.no_grad():
        emb = fresh.net.encode(b.states)
        idx = torch.arange(4)
        q = fresh.net.critic(emb[idx, :, b.pixels[:, 0], b.pixels[:, 1]][:, :, None, None],
                             b.actions[:, :, None, None]).flatten()
        ref = torch.nn.functional.binary_cross_entropy(q, b.rewards)
    assert torch.allclose(stats["critic_loss"], ref, atol=1e-6)


def test_one_hot_pixels():
    m = one_hot_pixels(torch.tensor([[0, 1], [3, 3]]), (4, 4), torch.tensor([True, False]))
    assert m.sum() == 1 and bool(m[0, 0, 1]) and not bool(m[1].any())


def _constant_critic(net, logit):
    """Make the critic output ``logit`` at every pixel and action (last layer: zero weights, bias)."""
    with torch.no_grad():
        net.critic_head[-1].weight.zero_()
        net.critic_head[-1].bias.fill_(logit)


def test_saturated_critic_keeps_the_step_finite(monkeypatch):
    """A critic saturated to exactly Q = 1.0 (logit 30) at every pixel, the pixels of weight 0 included,
    must not turn the gradients into NaN (the BCE is computed from logits)."""
    cfg, learner = make("fixmatch", tau=0.5)
    _constant_critic(learner.net, 30.0)
    b = batch()
    b.rewards[:] = torch.tensor([0.0, 1.0, 0.0, 1.0])
    with no_host_sync(monkeypatch):
        stats = train_step(learner, b, torch.Generator().manual_seed(0))
    for name, p in learner.net.named_parameters():
        assert p.grad is None or bool(torch.isfinite(p.grad).all()), name
        assert bool(torch.isfinite(p).all()), name
    assert not bool(stats["nonfinite"])
    # BCE(sigmoid(30), 0) = 30 (not the probability form's clamp at 100), BCE(sigmoid(30), 1) ~ 0
    assert float(stats["critic_loss"]) == pytest.approx(15.0, rel=1e-4)


def test_weak_to_original_matching_does_not_fade_at_the_coverage_edge(monkeypatch):
    """A constant Q map of the weak view is the same constant at every candidate pixel of the original
    frame (bilinear matching normalized by its support; partly covered pixels are not candidates)."""
    cfg, learner = make("fixmatch", tau=0.5, pseudo_label_net="train")
    cfg = cfg.model_copy(update={"augment": cfg.augment.model_copy(update={"weak_rotation_deg": 30.0})})
    learner.cfg = cfg
    _constant_critic(learner.net, float(torch.logit(torch.tensor(0.9))))
    seen = {}
    real = learner.labeler.select

    def select(q, valid, index):
        seen["q"], seen["valid"] = q.clone(), valid.clone()
        return real(q, valid, index)

    monkeypatch.setattr(learner.labeler, "select", select)
    train_step(learner, batch(b=8), torch.Generator().manual_seed(3))
    q, valid = seen["q"], seen["valid"]
    assert int(valid.sum()) > 0.5 * valid.numel()
    assert torch.allclose(q[valid], torch.full_like(q[valid], 0.9), atol=1e-5)
    # the rotated weak view leaves some original pixels (partly) uncovered: those are not candidates
    assert int((~valid).sum()) > 8


def test_auto_alpha_ignores_samples_whose_labeled_pixel_left_the_view(monkeypatch):
    """With alpha='auto' the temperature loss is weighted like the labeled losses."""
    from sslbench.train import losses as losses_mod

    cfg = TrainConfig(data="unused", network=NET, optim={"alpha": "auto"},
                      augment={"weak_shift_px": 1.0, "strong_shift_px": 3.0})
    torch.manual_seed(0)
    learner = Learner.create(cfg, ConvSAC(cfg.network), (16, 16), num_samples=8)
    seen = {}
    real = losses_mod.alpha_loss

    def alpha_loss(log_alpha, logp, target, weight=None):
        seen["weight"] = weight
        return real(log_alpha, logp, target, weight)

    monkeypatch.setattr(losses_mod, "alpha_loss", alpha_loss)
    from sslbench import augment

    real_weak = augment.weak

    def weak(*args, **kwargs):  # sample 0's labeled pixel left the weak view
        view = real_weak(*args, **kwargs)
        view.inside[0] = False
        return view

    monkeypatch.setattr(augment, "weak", weak)
    train_step(learner, batch(), torch.Generator().manual_seed(0))
    assert torch.equal(seen["weight"], torch.tensor([0.0, 1.0, 1.0, 1.0]))
    assert learner.log_alpha.grad is not None and bool(torch.isfinite(learner.log_alpha.grad))


def _anchored(weight, seed=0, labeled_view="none", actor_lr=0.0):
    cfg = TrainConfig(data="unused", network=NET, init="warm.pt",
                      optim={"anchor_weight": weight, "lr": 3e-3, "actor_lr": actor_lr},
                      augment={"weak_shift_px": 1.0, "strong_shift_px": 3.0, "labeled_view": labeled_view})
    torch.manual_seed(seed)
    return Learner.create(cfg, ConvSAC(cfg.network), (16, 16), num_samples=8)


def _q_map(net, states):
    with torch.no_grad():
        return net(states)[0]


@pytest.mark.parametrize("labeled_view", ["none", "weak"])
def test_anchor_keeps_the_q_map_near_the_init_away_from_the_labels(monkeypatch, labeled_view):
    b = batch()
    free, anchored = _anchored(0.0, labeled_view=labeled_view), _anchored(30.0, labeled_view=labeled_view)
    assert free.anchor is None and anchored.anchor is not None
    q_init = _q_map(anchored.net, b.states)
    drift = {}
    for name, learner in (("free", free), ("anchored", anchored)):
        gen = torch.Generator().manual_seed(0)
        with no_host_sync(monkeypatch):
            for _ in range(30):
                stats = train_step(learner, b, gen)
        assert not bool(stats["nonfinite"])
        assert ("anchor_loss" in stats) == (name == "anchored")  # reported only with the anchor
        assert name == "free" or float(stats["anchor_loss"]) >= 0.0
        away = ~one_hot_pixels(b.pixels, (16, 16))
        drift[name] = float((_q_map(learner.net, b.states) - q_init).abs()[away].mean())
    # the anchor network itself stays the init's, frozen
    assert torch.equal(_q_map(anchored.anchor, b.states), q_init)
    assert drift["anchored"] < 0.5 * drift["free"], drift


def test_anchor_is_part_of_the_learner_state():
    learner = _anchored(1.0)
    train_step(learner, batch(), torch.Generator().manual_seed(0))
    sd = learner.state_dict()
    other = _anchored(1.0, seed=5)
    other.load_state_dict(sd)
    assert all(torch.equal(a, b) for a, b in zip(other.anchor.state_dict().values(), sd["anchor"].values()))
    with pytest.raises(ValueError, match="no anchor network"):
        other.load_state_dict(make("on")[1].state_dict())
    assert "anchor" not in make("on")[1].state_dict()


def test_anchor_weight_needs_init_and_is_left_out_of_the_dump_when_off():
    with pytest.raises(ValueError, match="anchor_weight needs init"):
        TrainConfig(data="unused", optim={"anchor_weight": 1.0})
    assert "anchor_weight" not in TrainConfig(data="unused").model_dump()["optim"]
    on = TrainConfig(data="unused", init="warm.pt", optim={"anchor_weight": 2.0})
    assert on.model_dump()["optim"]["anchor_weight"] == 2.0
    assert TrainConfig.model_validate(on.model_dump()) == on


def test_anchor_loss_moves_the_critic_only():
    """Alone (no labeled sample counts), the anchor term updates the encoder and the critic head, not the actor."""
    from sslbench.train.step import anchor_critic_loss

    learner = _anchored(1.0, actor_lr=1e-3)
    net, b = learner.net, batch()
    with torch.no_grad():  # move the network off its anchor so that the term has a gradient
        for p in net.critic_parameters():
            p.add_(0.05 * torch.randn_like(p))
    net.zero_grad(set_to_none=True)
    labeled = one_hot_pixels(b.pixels, (16, 16))
    anchor_critic_loss(net, learner.anchor, b.states, net.encode(b.states), labeled).backward()
    assert all(p.grad is None for p in net.actor_parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in net.critic_parameters())
    assert all(p.grad is None for p in learner.anchor.parameters())


@pytest.mark.parametrize("variant", ["on", "fixmatch"])
def test_a_frozen_actor_skips_its_pass_and_the_critic_update_is_the_same(variant):
    """At actor_lr 0 the actor's backward pass and step are skipped: the actor stays as it was, its optimizer
    holds no state, and the critic's update is the same to the bit as with the actor's pass run (at a learning
    rate of 1e-30, whose step is below the rounding of every parameter but those at exactly 0)."""
    def learner(actor_lr):
        cfg = TrainConfig(data="unused", network=NET, ssl={"variant": variant, "tau": 0.5},
                          optim={"lr": 3e-3, "actor_lr": actor_lr},
                          augment={"weak_shift_px": 1.0, "strong_shift_px": 3.0})
        torch.manual_seed(0)
        return Learner.create(cfg, ConvSAC(cfg.network), (16, 16), num_samples=8)

    frozen, moving = learner(0.0), learner(1e-30)
    actor_before = [p.detach().clone() for p in frozen.net.actor_parameters()]
    stats = [train_step(one, batch(), torch.Generator().manual_seed(5)) for one in (frozen, moving)]
    assert all(torch.equal(a, b) for a, b in zip(actor_before, frozen.net.actor_parameters()))
    assert frozen.actor_opt.state_dict()["state"] == {} and moving.actor_opt.state_dict()["state"] != {}
    assert all(torch.equal(a, b) for a, b in zip(frozen.net.critic_parameters(), moving.net.critic_parameters()))
    assert not all(torch.equal(a, b) for a, b in zip(params(frozen.net), params(learner(0.0).net)))  # it learned
    assert all(torch.equal(stats[0][k], stats[1][k]) for k in stats[0])
