"""The augmentation inside the training step makes no host-device synchronization (issue 6: "no
host-device synchronization inside the step").

On CPU a sync cannot be observed directly, so the CPU tests forbid what would sync on CUDA: every
tensor -> Python conversion (``item``, ``tolist``, ``bool``/``float``/``int``, ``cpu``, ``numpy``),
every tensor built from host data (``torch.tensor``/``as_tensor``, and ``t[i] = 3.0`` where torch runs it
as a copy from a host tensor, as 2.13 does; on CUDA a blocking host-to-device copy), and the ops whose CUDA kernels read a value back to size their
output (``bincount``, ``nonzero``, ``unique``, ``masked_select``, boolean-mask indexing,
``repeat_interleave`` with tensor repeats). They are caught twice: at the Python level by
monkeypatching, and at the ATen level by a ``TorchDispatchMode`` that sees the ops torch itself runs
underneath (``aten._local_scalar_dense`` is every scalar read, ``aten.lift_fresh`` every tensor
made from Python data). The CUDA test runs the same calls under
``torch.cuda.set_sync_debug_mode("error")``.
"""

from __future__ import annotations

import contextlib

import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

from sslbench import augment as A
from sslbench.train.config import AugmentConfig

FORBIDDEN_ATEN = {
    "_local_scalar_dense",  # item(), bool(t), float(t), int(t), tolist() on devices
    "lift_fresh", "lift_fresh_copy",  # torch.tensor(data), t[i] = number: data from the host
    "bincount", "histc", "nonzero", "argwhere", "masked_select", "_unique", "_unique2", "unique_dim",
    "unique_consecutive", "repeat_interleave", "equal", "is_nonzero", "allclose", "_assert_async",
}


class _ForbidSyncOps(TorchDispatchMode):
    """Raise on ATen ops that read device data back to the host or take data from it."""

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        name = func.overloadpacket.__name__
        if name in FORBIDDEN_ATEN:
            raise AssertionError(f"host-device sync op inside the augmentation: {func}")
        if name in ("index", "index_put", "index_put_", "_index_put_impl_"):
            indices = args[1] if len(args) > 1 else kwargs.get("indices", ())
            if any(i is not None and i.dtype == torch.bool for i in indices):
                raise AssertionError(f"boolean-mask indexing (a data-dependent shape) inside the augmentation: {func}")
        return func(*args, **kwargs)


@contextlib.contextmanager
def no_host_sync(monkeypatch):
    """Make the host-sync conversions and host-data tensor constructors raise inside the block."""
    def boom(*_a, **_k):
        raise AssertionError("host-device sync inside the augmentation")

    with monkeypatch.context() as m:
        for name in ("item", "tolist", "cpu", "numpy", "__bool__", "__float__", "__int__", "__index__"):
            m.setattr(torch.Tensor, name, boom)
        for name in ("tensor", "as_tensor", "from_numpy", "bincount", "nonzero", "unique", "masked_select"):
            m.setattr(torch, name, boom)
        with _ForbidSyncOps():
            yield


def _batch(b: int = 3, h: int = 40, w: int = 56, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    states = torch.rand((b, 7, h, w), generator=g)
    states[:, 3:6] = torch.nn.functional.normalize(states[:, 3:6] - 0.5, dim=1)
    pixels = torch.stack([torch.randint(0, h, (b,), generator=g), torch.randint(0, w, (b,), generator=g)], 1)
    actions = torch.rand((b, 3), generator=g) * 2 - 1
    return states, pixels, actions


def _ssl_step_augmentation(states, pixels, actions, gen, cfg):
    """Everything the SSL training step asks of the module: both views, the four warp_maps (weak ->
    original bilinear, original -> strong nearest on float and bool maps, weak -> strong) and the
    labeled pixel between frames."""
    weak = A.weak(states, pixels, actions, gen, cfg)
    strong = A.strong(states, pixels, actions, gen, cfg)
    q = torch.rand((states.shape[0], 1, *states.shape[-2:]), generator=gen, device=gen.device).to(states.device)
    q_o, valid_o = A.warp_map(q, weak.tf, None, "bilinear")
    maps, valid_s = A.warp_map(torch.cat([valid_o[:, None].float(), q_o], 1), None, strong.tf, "nearest")
    mask, _ = A.warp_map(valid_o[:, None], None, strong.tf)
    direct, valid_ws = A.warp_map(q, weak.tf, strong.tf, "nearest")
    moved, inside = A.map_pixels(weak.pixels, weak.tf, strong.tf)
    return [weak.states, weak.pixels, weak.actions, weak.inside, strong.states, strong.pixels,
            strong.actions, strong.inside, q_o, valid_o, maps, valid_s, mask, direct, valid_ws, moved, inside]


def test_the_guard_catches_syncs(monkeypatch):
    """The guard itself works: each kind of sync raises inside it."""
    t = torch.rand(4)
    attempts = [
        lambda: t.sum().item(), lambda: bool(t.sum() > 0), lambda: float(t[0]), lambda: t.tolist(),
        lambda: torch.tensor([1.0, 2.0]), lambda: t[t > 0.5], lambda: torch.bincount((t * 3).long()),
        lambda: t.nonzero(), lambda: t.unique(), lambda: t.masked_select(t > 0.5),
        lambda: torch.repeat_interleave(t, torch.ones(4, dtype=torch.long)),
    ]
    if "lift_fresh" in _aten_ops(lambda: t.new_zeros(3).__setitem__(0, 2.0)):
        # t[i] = number copies a tensor made from the host number on torch 2.13; torch 2.16 runs it as
        # fill_ with the number as a kernel argument, which reads nothing back and takes no host data
        attempts.append(lambda: t.new_zeros(3).__setitem__(0, 2.0))
    for attempt in attempts:
        with no_host_sync(monkeypatch), pytest.raises(AssertionError):
            attempt()


def _aten_ops(fn) -> set[str]:
    """The names of the ATen ops that ``fn`` runs."""
    seen: set[str] = set()

    class Trace(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            seen.add(func.overloadpacket.__name__)
            return func(*args, **(kwargs or {}))

    with Trace():
        fn()
    return seen


def test_weak_strong_warp_map_make_no_host_sync(monkeypatch):
    states, pixels, actions = _batch()
    cfg = AugmentConfig()
    with no_host_sync(monkeypatch):
        guarded = _ssl_step_augmentation(states, pixels, actions, torch.Generator().manual_seed(3), cfg)
    # the guard changes nothing: the same calls outside it give the same tensors
    plain = _ssl_step_augmentation(states, pixels, actions, torch.Generator().manual_seed(3), cfg)
    for a, b in zip(guarded, plain):
        assert torch.equal(a, b)


@pytest.mark.parametrize("op", range(len(A.RANDAUGMENT_OPS)))
def test_each_colour_op_makes_no_host_sync(monkeypatch, op):
    """Each RandAugment op alone (equalize's histogram included), so a sync in one op that a sampled
    pipeline happens to skip is still caught."""
    rgb = _batch(b=2)[0][:, :3]
    magnitude, sign = torch.tensor([0.3, 0.8]), torch.tensor([1.0, -1.0])
    with no_host_sync(monkeypatch):
        A._randaugment_op(rgb, op, magnitude, sign)
        A.color_jitter(rgb, torch.Generator().manual_seed(0))


def test_equalize_histogram_matches_bincount():
    """The scatter_add_ histogram gives the same result as a bincount-based reference."""
    rgb = (torch.rand((3, 3, 17, 23), generator=torch.Generator().manual_seed(5)) * 255).round() / 255
    rgb[1, 2] = 0.25  # a single-level channel: left as it is
    levels = A._to_levels(rgb).reshape(3, 3, -1)
    ref = torch.empty_like(rgb)
    for i in range(3):
        for c in range(3):
            hist = torch.bincount(levels[i, c], minlength=256)
            step = (levels.shape[-1] - int(hist[hist > 0][-1])) // 255
            if step <= 0:
                ref[i, c] = rgb[i, c]
                continue
            cum = hist.cumsum(0)
            lut = torch.cat([torch.zeros(1, dtype=torch.long), ((cum[:-1] + step // 2) // step).clamp(0, 255)])
            ref[i, c] = lut[levels[i, c]].reshape(17, 23).float() / 255.0
    assert torch.equal(A.equalize(rgb), ref)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_augmentation_makes_no_host_sync():
    """On CUDA with a CUDA generator (as the training loop passes), under sync debug mode 'error'."""
    dev = torch.device("cuda")
    states, pixels, actions = (t.to(dev) for t in _batch(b=4, h=128, w=128))
    cfg = AugmentConfig()
    _ssl_step_augmentation(states, pixels, actions, torch.Generator(device=dev).manual_seed(0), cfg)  # warm-up
    for op in range(len(A.RANDAUGMENT_OPS)):
        A._randaugment_op(states[:, :3], op, torch.rand(4, device=dev), torch.ones(4, device=dev))
    torch.cuda.synchronize()
    gen = torch.Generator(device=dev).manual_seed(1)
    magnitude, sign = torch.rand(4, device=dev), -torch.ones(4, device=dev)
    previous = torch.cuda.get_sync_debug_mode()
    torch.cuda.set_sync_debug_mode("error")
    try:
        out = _ssl_step_augmentation(states, pixels, actions, gen, cfg)
        for op in range(len(A.RANDAUGMENT_OPS)):
            A._randaugment_op(states[:, :3], op, magnitude, sign)
    finally:
        torch.cuda.set_sync_debug_mode(previous)
    assert all(t.device.type == "cuda" for t in out)
