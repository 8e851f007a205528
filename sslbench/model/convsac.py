"""ConvSAC: a fully-convolutional soft actor-critic over per-pixel grasp actions (paper, Problem Formulation).

Pixel encoder (U-Net) -> per-pixel embedding ``emb`` (B, E, H, W).
Actor: 1x1 convolutions -> per-pixel Gaussian (mean, log-std) over 3 pre-squash Euler angles; a tanh
squashes a sample into ``[euler_low, euler_high]``; ``log pi`` carries the tanh change-of-variables term.
Critic: the action map (scaled to [-1, 1]) concatenated with the embedding, 1x1 convolutions -> a logit
(``critic_logits``, what the BCE losses take), sigmoid -> Q (``critic``).
Episodes are one grasp long: no target network, no bootstrapping.

Layout: a 1x1 convolution is a matrix product over pixels, so the heads (and the encoder's last 1x1
layer) run on pixel columns ``(C, B*H*W)``: ``weight (C_out, C_in) @ x + bias``, one GEMM per layer
instead of a convolution per image. ``encode`` returns the embedding as a (B, E, H, W) view of its
columns (channel-major memory), so the heads read it without a copy. The critic's first layer on
``[emb, a]`` is computed as ``W_emb @ emb + W_a @ a + b`` (the same layer split by input channels), so
that a gradient that only needs to reach the action does not compute the embedding's part. The
parameters are still the ``nn.Conv2d`` modules (state dicts unchanged).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sslbench.train.config import NetworkConfig

#: The state channels the network reads: rgb in [0, 1], normals, height in metres.
IN_CHANNELS = 7


def _block(cin: int, cout: int) -> nn.Sequential:
    """Two 3x3 convolutions with GroupNorm and ReLU (batch-size independent, so eval == train)."""
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1),
        nn.GroupNorm(math.gcd(8, cout), cout),
        nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, padding=1),
        nn.GroupNorm(math.gcd(8, cout), cout),
        nn.ReLU(inplace=True),
    )


class PixelEncoder(nn.Module):
    """U-Net: one block per width going down (max-pool 2), back up with skip connections, 1x1 to ``embed_dim``.

    Any input size works: upsampled maps are resized to their skip connection's size.
    """

    def __init__(self, cfg: NetworkConfig):
        super().__init__()
        widths = list(cfg.widths)
        self.height_scale = cfg.height_scale
        self.state_skip = cfg.state_skip
        self.down = nn.ModuleList()
        cin = IN_CHANNELS
        for w in widths:
            self.down.append(_block(cin, w))
            cin = w
        self.up = nn.ModuleList()
        for w_skip in reversed(widths[:-1]):
            self.up.append(_block(cin + w_skip, w_skip))
            cin = w_skip
        self.out = nn.Conv2d(cin, cfg.embed_dim, 1)

    def normalize(self, s: Tensor) -> Tensor:
        """rgb centred to [-1, 1], normals as they are, height scaled (metres * height_scale)."""
        rgb, normals, height = s[:, 0:3], s[:, 3:6], s[:, 6:7]
        return torch.cat([rgb * 2.0 - 1.0, normals, height * self.height_scale], dim=1)

    def features(self, s: Tensor) -> Tensor:
        """The U-Net trunk: (B, widths[0], H, W) maps before the 1x1 layer to ``embed_dim``."""
        x = self.normalize(s)
        skips = []
        for i, block in enumerate(self.down):
            if i > 0:
                x = F.max_pool2d(x, 2, ceil_mode=True)
            x = block(x)
            skips.append(x)
        for block, skip in zip(self.up, reversed(skips[:-1])):
            x = F.interpolate(x, size=skip.shape[-2:], mode="nearest")
            x = block(torch.cat([x, skip], dim=1))
        return x

    def forward(self, s: Tensor) -> Tensor:
        x = self.features(s)
        b, _, h, w = x.shape
        emb = to_maps(pointwise(self.out, to_columns(x)), b, h, w)
        if self.state_skip:  # the pixel's own state beside its embedding, channel-major like the columns
            emb = to_maps(torch.cat([to_columns(emb), to_columns(self.normalize(s))]), b, h, w)
        return emb


def to_columns(maps: Tensor) -> Tensor:
    """(B, C, H, W) -> pixel columns (C, B*H*W); a view, no copy, when ``maps`` is channel-major."""
    return maps.transpose(0, 1).reshape(maps.shape[1], -1)


def to_maps(columns: Tensor, b: int, h: int, w: int) -> Tensor:
    """Pixel columns (C, B*H*W) -> a (B, C, H, W) view."""
    return columns.view(-1, b, h, w).transpose(0, 1)


def pointwise(conv: nn.Conv2d, x: Tensor) -> Tensor:
    """A 1x1 convolution on pixel columns (C_in, N) -> (C_out, N): ``weight @ x + bias``.

    The bias is added in place after the product: ``torch.addmm`` with a broadcast bias first copies the
    bias into the whole output, which made it twice as slow as ``mm`` + ``add_`` on CPU."""
    return torch.mm(conv.weight.flatten(1), x).add_(conv.bias[:, None])


def _head(cin: int, hidden: int, cout: int) -> nn.Sequential:
    """Three 1x1 convolutions with ReLU between them (run by :func:`run_head` on pixel columns)."""
    return nn.Sequential(
        nn.Conv2d(cin, hidden, 1), nn.ReLU(inplace=True),
        nn.Conv2d(hidden, hidden, 1), nn.ReLU(inplace=True),
        nn.Conv2d(hidden, cout, 1),
    )


def run_head(head: nn.Sequential, first: Tensor) -> Tensor:
    """A head on pixel columns, given its first layer's output ``first`` (hidden, N)."""
    x = first
    for layer in head[1:]:
        x = torch.relu_(x) if isinstance(layer, nn.ReLU) else pointwise(layer, x)
    return x


def embedding_channels(cfg: NetworkConfig) -> int:
    """Channels of the pixel embedding the heads read: ``embed_dim`` (+ the 7 state channels with
    ``state_skip``)."""
    return cfg.embed_dim + (IN_CHANNELS if cfg.state_skip else 0)


class ConvSAC(nn.Module):
    """Pixel encoder + Gaussian actor head + critic head; see the module docstring for the equations."""

    def __init__(self, cfg: NetworkConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = PixelEncoder(cfg)
        emb_dim = embedding_channels(cfg)
        self.actor_head = _head(emb_dim, cfg.head_hidden, 6)
        self.critic_head = _head(emb_dim + 3, cfg.head_hidden, 1)
        low = torch.tensor(cfg.euler_low, dtype=torch.float32)
        high = torch.tensor(cfg.euler_high, dtype=torch.float32)
        self.register_buffer("action_mid", ((high + low) / 2).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("action_half", ((high - low) / 2).view(1, 3, 1, 1), persistent=False)

    # parameter groups: the critic loss trains encoder + critic head, the actor loss the actor head
    def critic_parameters(self) -> list[nn.Parameter]:
        return [*self.encoder.parameters(), *self.critic_head.parameters()]

    def actor_parameters(self) -> list[nn.Parameter]:
        return list(self.actor_head.parameters())

    def encode(self, s: Tensor) -> Tensor:
        """State (B, 7, H, W) -> pixel embedding (B, E, H, W) (E = :func:`embedding_channels`)."""
        return self.encoder(s)

    def actor(self, emb: Tensor) -> tuple[Tensor, Tensor]:
        """Pre-squash Gaussian ``(mean, log_std)``, each (B, 3, H, W); log-std clamped."""
        b, _, h, w = emb.shape
        out = run_head(self.actor_head, pointwise(self.actor_head[0], to_columns(emb)))
        mean, log_std = to_maps(out, b, h, w).chunk(2, dim=1)
        return mean, log_std.clamp(self.cfg.log_std_min, self.cfg.log_std_max)

    def squash(self, u: Tensor) -> Tensor:
        """Pre-squash value -> Euler angles in ``[euler_low, euler_high]``."""
        return self.action_mid + self.action_half * torch.tanh(u)

    def deterministic(self, emb: Tensor) -> Tensor:
        """The deterministic action ``pi(s)``: the squashed mean (B, 3, H, W)."""
        return self.squash(self.actor(emb)[0])

    def sample(self, emb: Tensor, generator: torch.Generator | None = None,
               noise: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Reparameterized sample ``a`` (B, 3, H, W) and ``log pi(a|s)`` (B, H, W), tanh-corrected.

        ``noise``: the standard-normal draw (B, 3, H, W) to use instead of drawing it from ``generator``
        (the packed engine draws each run's noise from the run's own generator)."""
        mean, log_std = self.actor(emb)
        std = log_std.exp()
        eps = noise if noise is not None else torch.randn(mean.shape, generator=generator, device=mean.device,
                                                          dtype=mean.dtype)
        u = mean + std * eps
        gauss_logp = -0.5 * eps.pow(2) - log_std - 0.5 * math.log(2 * math.pi)
        # |da/du| = half * (1 - tanh(u)^2); 2*(log 2 - u - softplus(-2u)) = log(1 - tanh(u)^2), stable
        log_det = torch.log(self.action_half) + 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))
        logp = (gauss_logp - log_det).sum(dim=1)
        return self.squash(u), logp

    def critic_logits(self, emb: Tensor, a: Tensor) -> Tensor:
        """The critic's logit map (B, H, W) of action map ``a`` (B, 3, H, W): ``critic = sigmoid(critic_logits)``.

        The critic losses take these logits (BCE with logits stays finite, with finite gradients, where the
        sigmoid saturates to exactly 0 or 1 in float32)."""
        b, e, h, w = emb.shape
        a_n = (a - self.action_mid) / self.action_half
        layer = self.critic_head[0]
        weight = layer.weight.flatten(1)  # (hidden, E + 3): the embedding's columns, then the action's
        first = torch.mm(weight[:, :e], to_columns(emb)).addmm_(weight[:, e:], to_columns(a_n)).add_(layer.bias[:, None])
        return run_head(self.critic_head, first).view(b, h, w)

    def critic(self, emb: Tensor, a: Tensor) -> Tensor:
        """Q map in [0, 1], (B, H, W), of action map ``a`` (B, 3, H, W): the sigmoid of :meth:`critic_logits`."""
        return torch.sigmoid(self.critic_logits(emb, a))

    def forward(self, s: Tensor) -> tuple[Tensor, Tensor]:
        """Deterministic policy output: ``(Q(s, pi(s)) (B, H, W), pi(s) (B, 3, H, W))``."""
        emb = self.encode(s)
        a = self.deterministic(emb)
        return self.critic(emb, a), a


def cup_axis(euler: Tensor) -> Tensor:
    """The cup axis ``R(euler) @ (0, 0, 1)`` (pointing back from the surface; the cup travels along its
    negative) of Euler maps ``(B, 3, ...)`` -> ``(B, 3, ...)``; the third column of
    :func:`sslbench.geometry.euler_to_matrix`. A head-on action's axis is the surface normal."""
    r, p, y = euler[:, 0], euler[:, 1], euler[:, 2]
    cr, sr, cp, sp, cy, sy = r.cos(), r.sin(), p.cos(), p.sin(), y.cos(), y.sin()
    return torch.stack([cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr], dim=1)


def approach_angle_deg(a: Tensor, b: Tensor) -> Tensor:
    """Angle in degrees between the cup axes of Euler maps ``a`` and ``b`` (B, 3, ...) -> (B, ...)."""
    cos = (cup_axis(a) * cup_axis(b)).sum(dim=1)
    return torch.rad2deg(torch.acos(cos.clamp(-1.0, 1.0)))


def at_pixels(maps: Tensor, pixels: Tensor) -> Tensor:
    """Pick per-sample pixels from maps (B, C, H, W) at ``pixels`` (B, 2) (row, col) -> (B, C, 1, 1)."""
    b = torch.arange(maps.shape[0], device=maps.device)
    return maps[b, :, pixels[:, 0], pixels[:, 1]][:, :, None, None]
