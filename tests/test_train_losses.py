"""The losses of Eq. 1 and Eq. 2 on cases small enough to check by hand. The critic losses take the
critic's logits: the cases are written as probabilities q and passed as ``logit(q)``."""

import math

import pytest
import torch

from sslbench.train import losses

L = math.log


def test_labeled_critic_loss_by_hand():
    q = torch.logit(torch.tensor([0.5, 0.9]))
    r = torch.tensor([1.0, 0.0])
    expected = (-L(0.5) - L(0.1)) / 2  # BCE(0.5, 1) = -log 0.5, BCE(0.9, 0) = -log 0.1
    assert math.isclose(float(losses.labeled_critic_loss(q, r)), expected, rel_tol=1e-6)
    # a sample whose labeled pixel left the view drops out of the mean
    assert math.isclose(float(losses.labeled_critic_loss(q, r, torch.tensor([1.0, 0.0]))), -L(0.5), rel_tol=1e-6)
    assert float(losses.labeled_critic_loss(q, r, torch.zeros(2))) == 0.0


def test_labeled_actor_loss_by_hand():
    logp = torch.tensor([-1.0, 2.0])
    q = torch.tensor([0.5, 0.2])
    # (0.1 * -1 - 0.5 + 0.1 * 2 - 0.2) / 2 = -0.3
    assert math.isclose(float(losses.labeled_actor_loss(0.1, logp, q)), -0.3, rel_tol=1e-6)


def test_unlabeled_critic_loss_by_hand():
    lam = torch.tensor([[[1.0, 0.0], [0.0, 0.5]], [[0.0, 0.0], [0.0, 0.0]]])
    pseudo = torch.tensor([[[1, 0], [0, 0]], [[1, 1], [1, 1]]])
    q = torch.logit(torch.tensor([[[0.5, 0.3], [0.2, 0.9]], [[0.1, 0.1], [0.1, 0.1]]]))
    # image 0: (1 * -log 0.5 + 0.5 * -log 0.1) / N_u, N_u = 2*2 - 1 = 3; image 1: 0; batch mean
    expected = ((-L(0.5) - 0.5 * L(0.1)) / 3 + 0.0) / 2
    assert math.isclose(float(losses.unlabeled_critic_loss(lam, pseudo, q)), expected, rel_tol=1e-6)


def test_unlabeled_actor_loss_by_hand():
    lam = torch.tensor([[[1.0, 0.5], [0.0, 1.0]]])
    logp = torch.tensor([[[-2.0, 1.0], [5.0, 0.0]]])
    q = torch.tensor([[[0.4, 0.6], [0.9, 0.2]]])
    alpha = 0.5
    # 1 * (0.5*-2 - 0.4) + 0.5 * (0.5*1 - 0.6) + 0 + 1 * (0 - 0.2) = -1.4 - 0.05 - 0.2 = -1.65; / 3
    assert math.isclose(float(losses.unlabeled_actor_loss(lam, logp, q, alpha)), -1.65 / 3, rel_tol=1e-6)


def test_unlabeled_losses_vanish_with_zero_weights_and_pass_gradient_pixelwise():
    q = torch.full((1, 3, 3), 0.3, requires_grad=True)
    lam = torch.zeros(1, 3, 3)
    lam[0, 1, 2] = 1.0
    loss = losses.unlabeled_critic_loss(lam, torch.ones(1, 3, 3), torch.logit(q))
    loss.backward()
    # d/dq [-(1/8) log q] = -1/(8 q) at the one weighted pixel, 0 elsewhere (no reduction before weighting)
    expected = torch.zeros(1, 3, 3)
    expected[0, 1, 2] = -1 / (8 * 0.3)
    assert torch.allclose(q.grad, expected, atol=1e-6)
    assert float(losses.unlabeled_actor_loss(torch.zeros(1, 3, 3), torch.ones(1, 3, 3), q.detach(), 1.0)) == 0.0


def test_alpha_loss_gradient():
    log_alpha = torch.tensor(0.0, requires_grad=True)
    logp = torch.tensor([-1.0, -2.0], requires_grad=True)
    losses.alpha_loss(log_alpha, logp, target_entropy=-3.0).backward()
    # L = -log_alpha * mean(logp + target) -> dL/dlog_alpha = -mean(logp) - target = 1.5 + 3 = 4.5
    assert math.isclose(float(log_alpha.grad), 4.5, rel_tol=1e-6)
    assert logp.grad is None  # log pi is detached in the temperature loss


def test_alpha_loss_weight_drops_samples():
    """A sample of weight 0 (its labeled pixel left the weak view) does not move the temperature."""
    grads = []
    for dropped in (-1.0, -50.0):
        log_alpha = torch.tensor(0.0, requires_grad=True)
        losses.alpha_loss(log_alpha, torch.tensor([-2.0, dropped]), -3.0, torch.tensor([1.0, 0.0])).backward()
        grads.append(float(log_alpha.grad))
    assert grads == [pytest.approx(5.0), pytest.approx(5.0)]  # -(-2) - (-3), sample 1 ignored


def test_bce_matches_torch_and_propagates_nan():
    q = torch.tensor([1e-8, 0.3, 0.7, 1.0 - 1e-7, 0.0, 1.0])
    y = torch.tensor([1.0, 0.0, 1.0, 0.0, 1.0, 0.0])
    assert torch.allclose(losses.bce(q, y), torch.nn.functional.binary_cross_entropy(q, y, reduction="none"),
                          rtol=1e-4)
    assert torch.isnan(losses.bce(torch.tensor([float("nan")]), torch.tensor([1.0]))).all()
    # the probability form's backward stays finite where q is exactly 0 or 1
    q = torch.tensor([0.0, 1.0, 0.0, 1.0, 0.5], requires_grad=True)
    losses.bce(q, torch.tensor([1.0, 0.0, 0.0, 1.0, 1.0])).sum().backward()
    assert torch.isfinite(q.grad).all()
    # logits: the same values as BCE of sigmoid(logit), and a NaN logit still gives a NaN loss
    z = torch.tensor([-3.0, -0.2, 0.0, 1.5, 4.0])
    t = torch.tensor([1.0, 0.0, 1.0, 0.0, 1.0])
    assert torch.allclose(losses.bce_with_logits(z, t), losses.bce(torch.sigmoid(z), t), rtol=1e-5)
    assert torch.isnan(losses.labeled_critic_loss(torch.tensor([float("nan")]), torch.tensor([1.0])))
    assert torch.isinf(losses.labeled_critic_loss(torch.tensor([float("inf")]), torch.tensor([0.0])))


@pytest.mark.parametrize("weight", [0.0, 1.0])
@pytest.mark.parametrize("target", [0.0, 1.0])
def test_saturated_pixels_give_finite_losses_and_gradients(weight, target):
    """Logits of +-20 saturate the float32 sigmoid (sigmoid(20) == 1.0 exactly); the critic losses (and the
    actor loss on Q = sigmoid(logit)) stay finite with finite gradients, whether the pixel counts or not."""
    assert float(torch.sigmoid(torch.tensor(20.0))) == 1.0
    z = torch.tensor([[[20.0, -20.0], [0.3, -0.7]]], requires_grad=True)
    lam = torch.tensor([[[weight, weight], [1.0, 0.5]]])
    pseudo = torch.full((1, 2, 2), target)
    loss = (losses.unlabeled_critic_loss(lam, pseudo, z)
            + losses.unlabeled_actor_loss(lam, torch.zeros(1, 2, 2), torch.sigmoid(z), 0.1))
    (g,) = torch.autograd.grad(loss, z)
    assert torch.isfinite(loss) and torch.isfinite(g).all()
    if weight == 0.0:
        assert torch.equal(g[0, 0], torch.zeros(2))
    else:  # the wrong-side saturated pixel is pulled back: d/dz = lam * (sigmoid(z) - y) / N_u
        wrong = 0 if target == 0.0 else 1
        assert float(g[0, 0, wrong]) == pytest.approx((1.0 if target == 0.0 else -1.0) / 3, rel=1e-5)
    zl = torch.tensor([20.0, -20.0, 20.0, -20.0], requires_grad=True)
    ll = losses.labeled_critic_loss(zl, torch.full((4,), target), torch.tensor([weight, weight, 1.0, 1.0]))
    (gl,) = torch.autograd.grad(ll, zl)
    assert torch.isfinite(ll) and torch.isfinite(gl).all()


def test_dense_pretraining_critic_loss_is_finite_at_saturated_pixels():
    from sslbench.train.pretrain import dense_critic_loss

    z = torch.tensor([[[20.0, -20.0], [30.0, 0.5]]], requires_grad=True)
    gt = torch.tensor([[[0.0, 1.0], [0.25, 0.5]]])
    loss = dense_critic_loss(z, gt)
    (g,) = torch.autograd.grad(loss, z)
    assert torch.isfinite(loss) and torch.isfinite(g).all()
    assert torch.allclose(g, (torch.sigmoid(z.detach()) - gt) / 4, atol=1e-7)


def test_anchor_loss_by_hand_and_excludes_the_labeled_pixel():
    q0 = torch.tensor([[[0.8, 0.2], [0.5, 0.1]]])
    q = torch.tensor([[[0.6, 0.2], [0.5, 0.9]]])
    unlabeled = torch.tensor([[[True, True], [True, False]]])
    # soft-target BCE(Q_0, Q) summed over the 3 unlabeled pixels, divided by N_u = 3
    bce = [-(t * L(p) + (1 - t) * L(1 - p)) for t, p in ((0.8, 0.6), (0.2, 0.2), (0.5, 0.5))]
    logit = torch.logit(q).requires_grad_(True)
    loss = losses.anchor_loss(logit, q0, unlabeled)
    assert math.isclose(float(loss), sum(bce) / 3, rel_tol=1e-6)
    loss.backward()
    # d/dz BCE(t, sigmoid(z)) = (q - t) / N_u: zero where Q equals the anchor's and at the labeled pixel
    expected = torch.tensor([[[0.6 - 0.8, 0.0], [0.0, 0.0]]]) / 3
    assert torch.allclose(logit.grad, expected, atol=1e-6)
