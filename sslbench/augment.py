"""Weak and strong augmentation of grasp states, batched on the input's device (paper, Weak-Strong
Augmentation Pipelines).

A state is ``(B, 7, H, W)`` float32 with channels ``[r, g, b]`` in [0, 1], ``[nx, ny, nz]`` and
``[height_m]`` (``docs/architecture.md``). Each call samples one :class:`GeoTransform` per sample and
applies it jointly (as ``torchvision.transforms.v2`` does for images with boxes and masks) to the
seven channels, the labeled grasp pixel and the grasp action.

Pixel geometry
--------------
A pixel ``(row, col)`` has its centre at the point ``p = (col, row)``; the image centre is
``c = ((W - 1) / 2, (H - 1) / 2)``. A :class:`GeoTransform` maps a point of the original frame into
the view::

    view(p) = R(angle) @ (p - c) + c + shift,      R(a) = [[cos a, -sin a], [sin a, cos a]]

in the (col, row) plane. Since col is world +x and row is world +y (``sslbench.geometry``), this is
a rotation about world z: the normals' (x, y) are rotated by ``angle`` and ``angle`` is added to
yaw (``actions[..., 2]``, wrapped into [-pi, pi)). Images are resampled with ``grid_sample``
(``align_corners=False``, so pixel centres land exactly on the sampling points; zero padding).
Colour and height are bilinear; normals are bilinear and then re-normalized to unit length (a
vector that interpolates to ~0, e.g. from padding only, stays 0). The grasp pixel goes through the
same map and is rounded (``torch.round``, half to even, as ``grid_sample``'s nearest mode); a pixel
is *inside* when the rounded position lies in the frame. Out-of-frame pixels are clamped into the
frame (so they can index safely) and flagged by ``inside = False``.

Randomness
----------
Every random number is drawn from the ``torch.Generator`` passed in, on the generator's device, and
moved to the input's device: the same generator state gives the same view. Pass a generator on the
input's device (``torch.Generator(device="cuda")``, as the training loop does) to keep the per-pixel
draws on the GPU; with a CPU generator each draw is a blocking host-to-device copy. The draws do not
depend on the data, so :func:`weak` and :func:`strong` are :func:`draw_weak` / :func:`draw_strong` (every
random number, in the same order) followed by :func:`apply_weak` / :func:`apply_strong`; the packed
engine (``sslbench.train.packed``) draws each run's numbers from its own generator, joins them with
:func:`cat_draws` and applies them to the batch of all runs at once.

No host-device synchronization: with the generator on the input's device, :func:`weak`,
:func:`strong`, :func:`warp_map` and :func:`map_pixels` never read device data back to the host
(no ``item``/``tolist``/``bool`` of a tensor, no ops with data-dependent output shapes such as
``bincount``, ``nonzero`` or boolean-mask indexing) and never copy host data to the device (no
``torch.tensor(..., device=...)``; constants are Python numbers or fill kernels), so they only queue
kernels (``tests/test_augment_sync.py``; on CUDA under ``torch.cuda.set_sync_debug_mode("error")``).

Strong pipeline (order): RandAugment colour ops on RGB (2 distinct ops per sample, each with its own
magnitude uniform in [0, 1] and, for the factor ops, a random sign), geometry, then noise: uniform
height noise in ``[-height_noise_m / 2, +height_noise_m / 2]`` (a range of ``height_noise_m``, the
paper's "5 mm range") on every pixel and a per-pixel zero-out of all three normal components with
probability ``normal_dropout``. Noise comes after the geometry so that bilinear resampling does not
blur it. Weak pipeline: mild colour jitter (brightness, contrast, saturation factors uniform in
``1 +- 0.2``), then geometry. RandAugment's ranges follow torchvision: brightness/contrast/sharpness
factor ``1 +- 0.9 m``, posterize 8..4 bits, solarize threshold ``1 - m``; AutoContrast and Equalize
have no magnitude. Equalize uses PIL's lookup table on 256 levels (tested against PIL).

The matching operation
----------------------
:func:`warp_map` resamples a per-pixel map between any two frames (``None`` = original) through one
composed affine map; :func:`map_pixels` does the same for pixel coordinates, so a map and a pixel
always move together. :func:`apply_transform` applies a given transform to a state (tests, replays).

Cost (1 thread, batch 4, 128x128, shared CPU): weak ~3.5 ms, strong ~13 ms, one warp_map ~1 ms;
a ConvSAC training step there takes over a second.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from sslbench.train.config import AugmentConfig

RGB = slice(0, 3)
NORMALS = slice(3, 6)
HEIGHT = 6
JITTER = 0.2  # weak colour jitter: brightness/contrast/saturation factor in [1 - JITTER, 1 + JITTER]
RANDAUGMENT_OPS_PER_SAMPLE = 2
MAX_FACTOR_DELTA = 0.9  # torchvision RandAugment: brightness/contrast/sharpness factor 1 +- 0.9 * m
GRAY_WEIGHTS = (0.2989, 0.587, 0.114)


@dataclass
class GeoTransform:
    """Per-sample rotation ``angle`` (B,) radians about the image centre, then ``shift`` (B, 2)
    pixels ``(d_col, d_row)``, mapping the original frame into the view. ``size`` ``(H, W)`` is
    the image size the centre refers to (filled by :func:`weak`/:func:`strong`; :func:`warp_map`
    takes it from the maps)."""

    angle: torch.Tensor
    shift: torch.Tensor
    size: tuple[int, int] | None = None

    def to(self, device: torch.device | str) -> "GeoTransform":
        return GeoTransform(self.angle.to(device), self.shift.to(device), self.size)


@dataclass
class View:
    """One augmented view: ``states`` (B,7,H,W), ``pixels`` (B,2) long (row, col) of the labeled
    grasp in the view, ``actions`` (B,3) Euler with the rotated yaw, ``inside`` (B,) bool (the
    labeled pixel is still in the frame) and the sampled transform ``tf``."""

    states: torch.Tensor
    pixels: torch.Tensor
    actions: torch.Tensor
    inside: torch.Tensor
    tf: GeoTransform


# ----------------------------------------------------------------------------------------------
# Random draws


def _uniform(shape: tuple[int, ...], low: float, high: float, generator: torch.Generator,
             device: torch.device) -> torch.Tensor:
    """Uniform in [low, high), drawn on the generator's device and moved to ``device``."""
    u = torch.rand(shape, generator=generator, device=generator.device)
    return (low + (high - low) * u).to(device)


def sample_transform(batch: int, max_rotation_deg: float, max_shift_px: float, size: tuple[int, int],
                     generator: torch.Generator, device: torch.device | str = "cpu") -> GeoTransform:
    """Angles uniform in +-max_rotation_deg and shifts uniform in +-max_shift_px (each axis)."""
    device = torch.device(device)
    max_angle = math.radians(max_rotation_deg)
    angle = _uniform((batch,), -max_angle, max_angle, generator, device)
    shift = _uniform((batch, 2), -max_shift_px, max_shift_px, generator, device)
    return GeoTransform(angle, shift, (int(size[0]), int(size[1])))


# ----------------------------------------------------------------------------------------------
# Point geometry: (B, 3, 3) homogeneous matrices acting on (col, row, 1) pixel coordinates


def _centre(size: tuple[int, int]) -> tuple[float, float]:
    h, w = size
    return (w - 1) / 2.0, (h - 1) / 2.0


def _rigid(angle: torch.Tensor, t_col: torch.Tensor, t_row: torch.Tensor) -> torch.Tensor:
    """(B, 3, 3) matrices ``[[cos, -sin, t_col], [sin, cos, t_row], [0, 0, 1]]``."""
    cos, sin = torch.cos(angle), torch.sin(angle)
    zero, one = torch.zeros_like(angle), torch.ones_like(angle)
    rows = [torch.stack([cos, -sin, t_col], -1), torch.stack([sin, cos, t_row], -1),
            torch.stack([zero, zero, one], -1)]
    return torch.stack(rows, dim=-2)


def view_matrix(tf: GeoTransform | None, size: tuple[int, int], batch: int, device: torch.device) -> torch.Tensor:
    """(B, 3, 3) float32: original-frame point -> view point, ``R (p - c) + c + shift``."""
    if tf is None:
        return torch.eye(3, device=device).expand(batch, 3, 3)
    cx, cy = _centre(size)
    angle, shift = tf.angle.to(device, torch.float32), tf.shift.to(device, torch.float32)
    cos, sin = torch.cos(angle), torch.sin(angle)
    t_col = cx - cos * cx + sin * cy + shift[:, 0]
    t_row = cy - sin * cx - cos * cy + shift[:, 1]
    return _rigid(angle, t_col, t_row)


def original_matrix(tf: GeoTransform | None, size: tuple[int, int], batch: int, device: torch.device) -> torch.Tensor:
    """(B, 3, 3) float32: view point -> original-frame point (the inverse of :func:`view_matrix`)."""
    if tf is None:
        return torch.eye(3, device=device).expand(batch, 3, 3)
    cx, cy = _centre(size)
    angle, shift = tf.angle.to(device, torch.float32), tf.shift.to(device, torch.float32)
    cos, sin = torch.cos(angle), torch.sin(angle)
    qx, qy = cx + shift[:, 0], cy + shift[:, 1]  # R^T (q - c - shift) + c
    t_col = cx - cos * qx - sin * qy
    t_row = cy + sin * qx - cos * qy
    return _rigid(-angle, t_col, t_row)


def _apply(matrix: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Apply (B, 3, 3) matrices to (B, N, 2) points."""
    return points @ matrix[:, :2, :2].transpose(1, 2) + matrix[:, None, :2, 2]


def to_view(points: torch.Tensor, tf: GeoTransform | None, size: tuple[int, int]) -> torch.Tensor:
    """Original-frame points (B, N, 2) float (col, row) -> view points; ``None`` is the identity."""
    if tf is None:
        return points
    return _apply(view_matrix(tf, size, points.shape[0], points.device), points.float())


def to_original(points: torch.Tensor, tf: GeoTransform | None, size: tuple[int, int]) -> torch.Tensor:
    """View points (B, N, 2) float (col, row) -> original-frame points."""
    if tf is None:
        return points
    return _apply(original_matrix(tf, size, points.shape[0], points.device), points.float())


def _in_frame(points: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """(B, ...) bool: the (col, row) point (last axis) rounds to a pixel of the frame."""
    return _cr_in_frame(points[..., 0], points[..., 1], size)


def _cr_in_frame(col: torch.Tensor, row: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Bool: the point (col, row) rounds to a pixel of the frame."""
    h, w = size
    c, r = torch.round(col), torch.round(row)
    return (c >= 0) & (c <= w - 1) & (r >= 0) & (r <= h - 1)


def _size_of(src: GeoTransform | None, dst: GeoTransform | None, size) -> tuple[int, int] | None:
    if size is not None:
        return (int(size[0]), int(size[1]))
    for tf in (src, dst):
        if tf is not None and tf.size is not None:
            return tf.size
    return None


def map_pixels(pixels: torch.Tensor, src: GeoTransform | None, dst: GeoTransform | None,
               size: tuple[int, int] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Move (B, 2) long ``(row, col)`` pixels of frame ``src`` into frame ``dst`` (``None`` = the
    original frame) by the exact affine map, rounded. Returns ``(pixels, inside)``: the pixels
    clamped into the frame and (B,) bool, true where the rounded position is in the frame.
    ``size`` (H, W) defaults to the transforms' ``size``."""
    if src is None and dst is None:
        return pixels.clone(), torch.ones(pixels.shape[0], dtype=torch.bool, device=pixels.device)
    hw = _size_of(src, dst, size)
    if hw is None:
        raise ValueError("map_pixels needs the image size: pass size=(H, W) or a GeoTransform with size")
    pts = pixels.flip(-1).to(torch.float32)[:, None, :]  # (B, 1, 2) as (col, row)
    moved = to_view(to_original(pts, src, hw), dst, hw)[:, 0]
    inside = _in_frame(moved, hw)
    rc = torch.round(moved).flip(-1).long()
    rc = torch.stack([rc[:, 0].clamp(0, hw[0] - 1), rc[:, 1].clamp(0, hw[1] - 1)], dim=-1)
    return rc, inside


def _scale_offset(sx: float, ox: float, sy: float, oy: float, device: torch.device) -> torch.Tensor:
    """The (3, 3) float32 matrix ``[[sx, 0, ox], [0, sy, oy], [0, 0, 1]]``, built on ``device`` by
    fill kernels: ``torch.tensor(..., device=cuda)`` would be a blocking host-to-device copy."""
    m = torch.eye(3, device=device)
    for (i, j), v in (((0, 0), sx), ((0, 2), ox), ((1, 1), sy), ((1, 2), oy)):
        m[i, j].fill_(v)  # a Python number: a fill kernel (``m[i, j] = v`` copies from the host)
    return m


def _normalized(matrix: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """A pixel-coordinate matrix (B, 3, 3) as ``affine_grid``'s (B, 2, 3) theta (align_corners=False):
    pixel ``u = (x_n + 1) * W / 2 - 0.5``, so ``theta = P^-1 M P`` with ``P`` that map."""
    h, w = size
    p = _scale_offset(w / 2.0, w / 2.0 - 0.5, h / 2.0, h / 2.0 - 0.5, matrix.device)
    p_inv = _scale_offset(2.0 / w, 1.0 / w - 1.0, 2.0 / h, 1.0 / h - 1.0, matrix.device)
    return (p_inv @ matrix @ p)[:, :2]


def _pixel_grid(matrix: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """(B, H, W, 2) normalized sampling grid of ``matrix`` (output pixel -> input pixel)."""
    b = matrix.shape[0]
    return F.affine_grid(_normalized(matrix, size), [b, 1, size[0], size[1]], align_corners=False)


def _grid_in_frame(grid: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """(B, H, W) bool: the normalized grid point rounds to a pixel of the frame."""
    h, w = size
    col = (grid[..., 0] + 1.0) * (w / 2.0) - 0.5  # Python-number scales: no host-to-device copy
    row = (grid[..., 1] + 1.0) * (h / 2.0) - 0.5
    return _cr_in_frame(col, row, size)


def warp_map(maps: torch.Tensor, src: GeoTransform | None, dst: GeoTransform | None,
             mode: str = "nearest") -> tuple[torch.Tensor, torch.Tensor]:
    """The matching operation: a per-pixel map (B, C, H, W) given in frame ``src`` resampled into
    frame ``dst`` (``None`` = the original frame), e.g. weak -> original, original -> strong,
    weak -> strong. Returns ``(maps_in_dst, valid)``; ``valid`` (B, H, W) bool is true where the
    source location rounds to a pixel of the source frame and, when both are views, that source
    pixel itself shows a part of the original frame (not padding). Invalid pixels are 0.
    ``mode`` is ``"nearest"`` or ``"bilinear"``; non-float maps (bool, long) are sampled nearest
    and returned in their dtype."""
    if mode not in ("nearest", "bilinear"):
        raise ValueError(f"warp_map: mode must be 'nearest' or 'bilinear', not {mode!r}")
    b, _, h, w = maps.shape
    device = maps.device
    if src is None and dst is None:
        return maps.clone(), torch.ones(b, h, w, dtype=torch.bool, device=device)
    size = (h, w)
    to_orig = original_matrix(dst, size, b, device)
    grid = _pixel_grid(view_matrix(src, size, b, device) @ to_orig, size)
    valid = _grid_in_frame(grid, size)
    if src is not None and dst is not None:
        valid = valid & _grid_in_frame(_pixel_grid(to_orig, size), size)
    floating = maps.is_floating_point()
    values = maps if floating else maps.to(torch.float32)
    out = F.grid_sample(values, grid.to(values.dtype), mode=mode if floating else "nearest",
                        padding_mode="zeros", align_corners=False)
    out = out * valid[:, None].to(out.dtype)
    if not floating:
        out = out.round().to(maps.dtype)
    return out, valid


# ----------------------------------------------------------------------------------------------
# Geometry of a whole state


def wrap_angle(angle: torch.Tensor) -> torch.Tensor:
    """Wrap angles into [-pi, pi)."""
    wrapped = torch.remainder(angle + math.pi, 2 * math.pi) - math.pi
    return torch.where(wrapped >= math.pi, wrapped - 2 * math.pi, wrapped)


def rotate_normals(normals: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotate the (x, y) part of normal maps (B, 3, H, W) by per-sample ``angle`` (B,)."""
    cos, sin = torch.cos(angle)[:, None, None], torch.sin(angle)[:, None, None]
    nx, ny, nz = normals[:, 0], normals[:, 1], normals[:, 2]
    return torch.stack([cos * nx - sin * ny, sin * nx + cos * ny, nz], dim=1)


def renormalize(normals: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """Unit length where the vector is longer than ``eps``; 0 elsewhere."""
    length2 = (normals * normals).sum(dim=1, keepdim=True)  # (Tensor.norm is slow on CPU here)
    inv = torch.where(length2 > eps * eps, torch.rsqrt(length2.clamp_min(eps * eps)), torch.zeros_like(length2))
    return normals * inv


def apply_transform(states: torch.Tensor, pixels: torch.Tensor, actions: torch.Tensor,
                    tf: GeoTransform) -> tuple[View, torch.Tensor]:
    """Apply ``tf`` jointly to the state, the labeled pixel and the action. Returns the view and
    the (B, H, W) bool mask of view pixels that come from the original frame."""
    h, w = states.shape[-2:]
    tf = GeoTransform(tf.angle.to(states.device), tf.shift.to(states.device), (h, w))
    out, from_frame = warp_map(states, None, tf, mode="bilinear")
    out[:, NORMALS] = renormalize(rotate_normals(out[:, NORMALS], tf.angle))
    new_pixels, inside = map_pixels(pixels, None, tf)
    yaw = wrap_angle(actions[:, 2] + tf.angle.to(actions.dtype))
    new_actions = torch.cat([actions[:, :2], yaw[:, None]], dim=1)
    return View(out, new_pixels, new_actions, inside, tf), from_frame


# ----------------------------------------------------------------------------------------------
# Colour ops on RGB (B, 3, H, W) in [0, 1]; per-sample parameters are (B,) tensors.


def _per_sample(v: torch.Tensor) -> torch.Tensor:
    return v[:, None, None, None]


def _blend(image: torch.Tensor, degenerate: torch.Tensor, factor: torch.Tensor) -> torch.Tensor:
    """``factor * image + (1 - factor) * degenerate``, clamped to [0, 1] (PIL's ImageEnhance)."""
    return torch.lerp(degenerate, image, _per_sample(factor)).clamp(0.0, 1.0)


def grayscale(rgb: torch.Tensor) -> torch.Tensor:
    """(B, 1, H, W) luma (ITU-R 601-2, as PIL and torchvision)."""
    r, g, b = GRAY_WEIGHTS
    return r * rgb[:, 0:1] + g * rgb[:, 1:2] + b * rgb[:, 2:3]


def brightness(rgb: torch.Tensor, factor: torch.Tensor) -> torch.Tensor:
    return _blend(rgb, torch.zeros_like(rgb), factor)


def contrast(rgb: torch.Tensor, factor: torch.Tensor) -> torch.Tensor:
    mean = grayscale(rgb).mean(dim=(1, 2, 3), keepdim=True)
    return _blend(rgb, mean, factor)


def saturation(rgb: torch.Tensor, factor: torch.Tensor) -> torch.Tensor:
    return _blend(rgb, grayscale(rgb), factor)


def sharpness(rgb: torch.Tensor, factor: torch.Tensor) -> torch.Tensor:
    """Blend with PIL's smoothing filter ([[1,1,1],[1,5,1],[1,1,1]] / 13); border pixels unchanged.
    The 3x3 box sum is two shifted-slice sums (faster than a depthwise conv on CPU)."""
    rows = rgb[:, :, :-2] + rgb[:, :, 1:-1] + rgb[:, :, 2:]
    box = rows[..., :-2] + rows[..., 1:-1] + rows[..., 2:]
    blurred = rgb.clone()
    blurred[:, :, 1:-1, 1:-1] = (box + 4.0 * rgb[:, :, 1:-1, 1:-1]) / 13.0
    return _blend(rgb, blurred, factor)


def autocontrast(rgb: torch.Tensor) -> torch.Tensor:
    """Stretch each channel of each image to [0, 1]; constant channels are left as they are."""
    low = rgb.amin(dim=(2, 3), keepdim=True)
    high = rgb.amax(dim=(2, 3), keepdim=True)
    span = high - low
    flat = span <= 1e-6
    scale = torch.where(flat, torch.ones_like(span), 1.0 / span.clamp_min(1e-6))
    low = torch.where(flat, torch.zeros_like(low), low)
    return ((rgb - low) * scale).clamp(0.0, 1.0)


def _to_levels(rgb: torch.Tensor) -> torch.Tensor:
    """[0, 1] -> integer levels 0..255 (long)."""
    return (rgb.clamp(0.0, 1.0) * 255.0).round().long()


def equalize(rgb: torch.Tensor) -> torch.Tensor:
    """Histogram equalization per image and channel on 256 levels, PIL's lookup table, batched:
    one ``scatter_add_`` into a (B * 3 * 256,) zero tensor with per-(image, channel) offsets builds
    all (B, 3) histograms (not ``torch.bincount``, whose CUDA version reads the input's min and max
    back to the host). Images whose channel has (almost) a single level are left as they are."""
    b, c, h, w = rgb.shape
    levels = _to_levels(rgb).reshape(b, c, h * w)
    offsets = 256 * torch.arange(b * c, device=rgb.device).reshape(b, c, 1)
    bins = (levels + offsets).flatten()
    hist = torch.zeros(b * c * 256, dtype=torch.long, device=rgb.device)
    hist = hist.scatter_add_(0, bins, torch.ones_like(bins)).reshape(b, c, 256)
    cum = hist.cumsum(-1)
    last = cum.argmax(dim=-1, keepdim=True)  # the highest level present
    step = (h * w - hist.gather(-1, last)) // 255
    lut = (cum[..., :-1] + step // 2) // step.clamp_min(1)
    lut = torch.cat([torch.zeros_like(lut[..., :1]), lut.clamp(0, 255)], dim=-1)
    out = lut.gather(-1, levels).reshape(b, c, h, w).to(rgb.dtype) / 255.0
    return torch.where((step > 0)[..., None], out, rgb)


def posterize(rgb: torch.Tensor, bits: torch.Tensor) -> torch.Tensor:
    """Keep the ``bits`` (B,) long (1..8) most significant bits of each 8-bit level."""
    bucket = _per_sample(torch.pow(2.0, (8 - bits).to(rgb.dtype)))
    levels = torch.round(rgb.clamp(0.0, 1.0) * 255.0)
    return torch.floor(levels / bucket) * bucket / 255.0


def solarize(rgb: torch.Tensor, threshold: torch.Tensor) -> torch.Tensor:
    """Invert the values at or above ``threshold`` (B,) in [0, 1]."""
    return torch.where(rgb >= _per_sample(threshold), 1.0 - rgb, rgb)


def _randaugment_op(rgb: torch.Tensor, op: int, magnitude: torch.Tensor, sign: torch.Tensor) -> torch.Tensor:
    """RandAugment op number ``op`` at per-sample ``magnitude`` in [0, 1] (torchvision's ranges)."""
    factor = 1.0 + sign * MAX_FACTOR_DELTA * magnitude
    if op == 0:
        return autocontrast(rgb)
    if op == 1:
        return brightness(rgb, factor)
    if op == 2:
        return contrast(rgb, factor)
    if op == 3:
        return equalize(rgb)
    if op == 4:
        return posterize(rgb, 8 - torch.round(4.0 * magnitude).long())  # 8 .. 4 bits
    if op == 5:
        return sharpness(rgb, factor)
    return solarize(rgb, 1.0 - magnitude)  # threshold 1 .. 0


RANDAUGMENT_OPS = ("autocontrast", "brightness", "contrast", "equalize", "posterize", "sharpness", "solarize")


def randaugment_draws(b: int, generator: torch.Generator, device: torch.device | str,
                      num_ops: int = RANDAUGMENT_OPS_PER_SAMPLE) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The random numbers of :func:`randaugment` for ``b`` samples: ``(chosen (b, num_ops) long, magnitude
    (b, num_ops), sign (b, num_ops))``, drawn in this order."""
    n = len(RANDAUGMENT_OPS)
    chosen = torch.rand((b, n), generator=generator, device=generator.device).argsort(dim=1)[:, :num_ops]
    chosen = chosen.to(device)
    magnitude = _uniform((b, num_ops), 0.0, 1.0, generator, device)
    sign = torch.where(_uniform((b, num_ops), 0.0, 1.0, generator, device) < 0.5, -1.0, 1.0)
    return chosen, magnitude, sign


def apply_randaugment(rgb: torch.Tensor, chosen: torch.Tensor, magnitude: torch.Tensor,
                      sign: torch.Tensor) -> torch.Tensor:
    """The ops ``chosen`` (B, num_ops) at ``magnitude`` and ``sign`` (B, num_ops), applied in sequence.
    Batched: each op is computed for the whole batch and each sample picks its own result by index."""
    n = len(RANDAUGMENT_OPS)
    samples = torch.arange(rgb.shape[0], device=rgb.device)
    out = rgb
    for slot in range(chosen.shape[1]):
        candidates = torch.stack([_randaugment_op(out, op, magnitude[:, slot], sign[:, slot]) for op in range(n)])
        out = candidates[chosen[:, slot], samples]  # (B, 3, H, W): each sample's own op
    return out


def randaugment(rgb: torch.Tensor, generator: torch.Generator,
                num_ops: int = RANDAUGMENT_OPS_PER_SAMPLE) -> torch.Tensor:
    """``num_ops`` distinct random ops per sample, each at its own random magnitude, applied in
    sequence. Batched: each op is computed for the whole batch and each sample picks its own result
    by index (no host sync; 7 ops on B samples cost less than a per-sample Python loop)."""
    return apply_randaugment(rgb, *randaugment_draws(rgb.shape[0], generator, rgb.device, num_ops))


def jitter_factors(b: int, generator: torch.Generator, device: torch.device | str,
                   strength: float = JITTER) -> torch.Tensor:
    """The (3, b) brightness, contrast and saturation factors of :func:`color_jitter`, uniform in 1 +- strength."""
    return _uniform((3, b), 1.0 - strength, 1.0 + strength, generator, device)


def apply_jitter(rgb: torch.Tensor, factors: torch.Tensor) -> torch.Tensor:
    """Brightness, contrast, then saturation by ``factors`` (3, B)."""
    return saturation(contrast(brightness(rgb, factors[0]), factors[1]), factors[2])


def color_jitter(rgb: torch.Tensor, generator: torch.Generator, strength: float = JITTER) -> torch.Tensor:
    """Mild brightness, contrast and saturation jitter (factors uniform in 1 +- strength)."""
    return apply_jitter(rgb, jitter_factors(rgb.shape[0], generator, rgb.device, strength))


# ----------------------------------------------------------------------------------------------
# Noise


def height_noise_draw(shape: tuple[int, ...], range_m: float, generator: torch.Generator,
                      device: torch.device | str) -> torch.Tensor:
    """Uniform noise in [-range_m / 2, range_m / 2) of ``shape``."""
    return _uniform(tuple(shape), -range_m / 2, range_m / 2, generator, device)


def height_noise(height: torch.Tensor, range_m: float, generator: torch.Generator) -> torch.Tensor:
    """Add uniform noise in [-range_m / 2, range_m / 2) to height maps (B, 1, H, W)."""
    return height + height_noise_draw(tuple(height.shape), range_m, generator, height.device)


def normal_keep_draw(shape: tuple[int, ...], p: float, generator: torch.Generator,
                     device: torch.device | str) -> torch.Tensor:
    """(B, 1, H, W) bool of ``shape``: False (zero the normal) with probability ``p``."""
    return _uniform(tuple(shape), 0.0, 1.0, generator, device) >= p


def normal_dropout(normals: torch.Tensor, p: float, generator: torch.Generator) -> torch.Tensor:
    """Zero the whole normal vector of each pixel with probability ``p`` (binary noise)."""
    b, _, h, w = normals.shape
    return normals * normal_keep_draw((b, 1, h, w), p, generator, normals.device).to(normals.dtype)


# ----------------------------------------------------------------------------------------------
# Pipelines


def _check(states: torch.Tensor, pixels: torch.Tensor, actions: torch.Tensor) -> None:
    if states.dim() != 4 or states.shape[1] != 7:
        raise ValueError(f"augment: states must be (B, 7, H, W), got {tuple(states.shape)}")
    b = states.shape[0]
    if tuple(pixels.shape) != (b, 2) or tuple(actions.shape) != (b, 3):
        raise ValueError(f"augment: pixels must be (B, 2) and actions (B, 3) for B={b}, got "
                         f"{tuple(pixels.shape)} and {tuple(actions.shape)}")


@dataclass
class WeakDraws:
    """The random numbers of one weak view of B samples: colour-jitter ``factors`` (3, B), geometry ``tf``."""

    factors: torch.Tensor
    tf: GeoTransform


@dataclass
class StrongDraws:
    """The random numbers of one strong view of B samples: RandAugment ``chosen``, ``magnitude``, ``sign``
    (B, ops), geometry ``tf``, normal zero-out ``keep`` (B, 1, H, W) bool and ``height_noise`` (B, 1, H, W) m."""

    chosen: torch.Tensor
    magnitude: torch.Tensor
    sign: torch.Tensor
    tf: GeoTransform
    keep: torch.Tensor
    height_noise: torch.Tensor


def draw_weak(b: int, size: tuple[int, int], generator: torch.Generator, cfg: AugmentConfig,
              device: torch.device | str) -> WeakDraws:
    """Every random number :func:`weak` takes from ``generator``, in the same order (jitter, geometry)."""
    factors = jitter_factors(b, generator, device)
    tf = sample_transform(b, cfg.weak_rotation_deg, cfg.weak_shift_px, size, generator, device)
    return WeakDraws(factors, tf)


def draw_strong(b: int, size: tuple[int, int], generator: torch.Generator, cfg: AugmentConfig,
                device: torch.device | str) -> StrongDraws:
    """Every random number :func:`strong` takes from ``generator``, in the same order (RandAugment, geometry,
    normal zero-out, height noise)."""
    chosen, magnitude, sign = randaugment_draws(b, generator, device)
    tf = sample_transform(b, cfg.strong_rotation_deg, cfg.strong_shift_px, size, generator, device)
    shape = (b, 1, int(size[0]), int(size[1]))
    keep = normal_keep_draw(shape, cfg.normal_dropout, generator, device)
    noise = height_noise_draw(shape, cfg.height_noise_m, generator, device)
    return StrongDraws(chosen, magnitude, sign, tf, keep, noise)


def cat_draws(draws: list):
    """Draws of several batches (all :class:`WeakDraws` or all :class:`StrongDraws`) as one batch, in order:
    a batch of the views of many runs, each drawn from its own generator."""
    tf = GeoTransform(torch.cat([d.tf.angle for d in draws]), torch.cat([d.tf.shift for d in draws]), draws[0].tf.size)
    if isinstance(draws[0], WeakDraws):
        return WeakDraws(torch.cat([d.factors for d in draws], dim=1), tf)
    fields = ("chosen", "magnitude", "sign")
    a, m, s = (torch.cat([getattr(d, f) for d in draws]) for f in fields)
    return StrongDraws(a, m, s, tf, torch.cat([d.keep for d in draws]), torch.cat([d.height_noise for d in draws]))


def apply_weak(states: torch.Tensor, pixels: torch.Tensor, actions: torch.Tensor, draws: WeakDraws) -> View:
    """The weak view of ``states`` with the given draws: colour jitter, then geometry."""
    _check(states, pixels, actions)
    rgb = apply_jitter(states[:, RGB], draws.factors)
    view, _ = apply_transform(torch.cat([rgb, states[:, 3:]], dim=1), pixels, actions, draws.tf)
    return view


def apply_strong(states: torch.Tensor, pixels: torch.Tensor, actions: torch.Tensor, draws: StrongDraws) -> View:
    """The strong view of ``states`` with the given draws: RandAugment, geometry, then noise."""
    _check(states, pixels, actions)
    rgb = apply_randaugment(states[:, RGB], draws.chosen, draws.magnitude, draws.sign)
    view, _ = apply_transform(torch.cat([rgb, states[:, 3:]], dim=1), pixels, actions, draws.tf)
    s = view.states  # a fresh tensor: modified in place
    normals = s[:, NORMALS] * draws.keep.to(s.dtype)  # normal_dropout
    height = s[:, HEIGHT:] + draws.height_noise  # height_noise
    s[:, NORMALS] = normals
    s[:, HEIGHT:] = height
    return view


def weak(states: torch.Tensor, pixels: torch.Tensor, actions: torch.Tensor, generator: torch.Generator,
         cfg: AugmentConfig) -> View:
    """Weak view: mild colour jitter, rotation within +-weak_rotation_deg, shift within +-weak_shift_px."""
    _check(states, pixels, actions)
    b, _, h, w = states.shape
    return apply_weak(states, pixels, actions, draw_weak(b, (h, w), generator, cfg, states.device))


def strong(states: torch.Tensor, pixels: torch.Tensor, actions: torch.Tensor, generator: torch.Generator,
           cfg: AugmentConfig) -> View:
    """Strong view: RandAugment on RGB, rotation within +-strong_rotation_deg, shift within
    +-strong_shift_px, uniform height noise of range height_noise_m, normal zero-out."""
    _check(states, pixels, actions)
    b, _, h, w = states.shape
    return apply_strong(states, pixels, actions, draw_strong(b, (h, w), generator, cfg, states.device))


__all__ = [
    "GeoTransform", "View", "weak", "strong", "WeakDraws", "StrongDraws", "draw_weak", "draw_strong", "cat_draws",
    "apply_weak", "apply_strong", "randaugment_draws", "apply_randaugment", "jitter_factors", "apply_jitter", "height_noise_draw",
    "normal_keep_draw", "warp_map", "map_pixels", "sample_transform",
    "apply_transform", "view_matrix", "original_matrix", "to_view", "to_original", "wrap_angle", "rotate_normals", "renormalize",
    "randaugment", "color_jitter", "autocontrast", "brightness", "contrast", "equalize", "posterize",
    "sharpness", "solarize", "saturation", "grayscale", "height_noise", "normal_dropout", "RANDAUGMENT_OPS",
]
