"""Pretraining augmentation: the bin's symmetries move normals and ground-truth approaches with the image."""

import itertools

import numpy as np
import pytest
import torch

from sslbench.geometry import normal_to_euler
from sslbench.ingest.heightmap import normals_from_height
from sslbench.model.convsac import cup_axis
from sslbench.train.pretrain import (PretrainAugmentConfig, augment_batch, axis_to_euler, dihedral,
                                     permute_colour)

ALL_FLIPS = list(itertools.product([False, True], repeat=3))


def _scene(n: int = 24, seed: int = 0) -> np.ndarray:
    """A heightmap with a tilted ramp and a bump: normals that differ in x and y everywhere."""
    rng = np.random.default_rng(seed)
    r, c = np.mgrid[0:n, 0:n].astype(np.float64)
    h = 0.002 * c + 0.0007 * r + 0.01 * np.exp(-((r - 8) ** 2 + (c - 15) ** 2) / 20.0)
    return (h + 1e-4 * rng.standard_normal((n, n))).astype(np.float32)


@pytest.mark.parametrize("flips", ALL_FLIPS)
def test_dihedral_normals_match_normals_of_the_moved_heightmap(flips):
    height = _scene()
    normals = normals_from_height(height, 0.005)  # (H, W, 3)
    maps = torch.from_numpy(np.concatenate([normals.transpose(2, 0, 1), height[None]], 0)).float()[None]
    out = dihedral(maps, (slice(0, 3),), torch.tensor([flips]))[0]
    moved_height = out[3].numpy()
    expected = normals_from_height(moved_height, 0.005).transpose(2, 0, 1)
    inner = (slice(None), slice(2, -2), slice(2, -2))  # the estimator's one-sided borders aside
    assert np.abs(out[:3].numpy()[inner] - expected[inner]).max() < 1e-4


def test_dihedral_gives_eight_distinct_images_and_inverts():
    maps = torch.arange(2 * 5 * 5, dtype=torch.float32).view(2, 1, 5, 5).repeat(1, 3, 1, 1)
    seen = {tuple(dihedral(maps[:1], (), torch.tensor([f]))[0, 0].flatten().tolist()) for f in ALL_FLIPS}
    assert len(seen) == 8
    # per sample: two different symmetries in one batch
    flips = torch.tensor([[True, False, False], [False, False, True]])
    out = dihedral(maps, (), flips)
    assert torch.equal(out[0], maps[0].flip(-1)) and torch.equal(out[1], maps[1].transpose(-1, -2))


def test_axis_to_euler_inverts_cup_axis_and_matches_normal_to_euler():
    rng = np.random.default_rng(1)
    n = rng.standard_normal((50, 3))
    n[:, 2] = np.abs(n[:, 2]) + 0.3
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    euler = torch.from_numpy(normal_to_euler(n)).float().T.reshape(1, 3, 5, 10)
    axis = cup_axis(euler)
    assert torch.allclose(axis.reshape(3, -1).T, torch.from_numpy(n).float(), atol=1e-5)
    assert torch.allclose(axis_to_euler(axis), euler, atol=1e-5)


def test_augment_batch_keeps_labels_on_their_pixels():
    g = torch.Generator().manual_seed(3)
    states = torch.rand(6, 7, 8, 8)
    gt_q = (torch.rand(6, 8, 8) > 0.5).float()
    axis = torch.nn.functional.normalize(torch.rand(6, 3, 8, 8) + torch.tensor([0, 0, 2.0]).view(1, 3, 1, 1), dim=1)
    s, q, a = augment_batch(states, gt_q, axis, PretrainAugmentConfig(dihedral=True, colour=True), g)
    # labels moved with the height channel: every (height, label) pair of a sample survives
    for i in range(6):
        before = sorted(zip(states[i, 6].flatten().tolist(), gt_q[i].flatten().tolist()))
        after = sorted(zip(s[i, 6].flatten().tolist(), q[i].flatten().tolist()))
        assert before == after
    assert torch.allclose(a.norm(dim=1), torch.ones(6, 8, 8), atol=1e-5)  # still unit axes
    # z is untouched by a mirror in x/y: the same multiset of z components per sample
    assert sorted(a[:, 2].flatten().tolist()) == pytest.approx(sorted(axis[:, 2].flatten().tolist()))
    # off: nothing drawn, nothing changed
    g2 = torch.Generator().manual_seed(3)
    s0, q0, a0 = augment_batch(states, gt_q, axis, PretrainAugmentConfig(dihedral=False, colour=False), g2)
    assert torch.equal(s0, states) and torch.equal(q0, gt_q) and torch.equal(a0, axis)
    assert g2.get_state().equal(torch.Generator().manual_seed(3).get_state())


def test_permute_colour_reorders_rgb_only():
    perms = list(itertools.permutations(range(3)))
    states = torch.rand(6, 7, 4, 4)
    out = permute_colour(states, torch.tensor(perms))
    for i, p in enumerate(perms):
        assert torch.equal(out[i, :3], states[i, list(p)])
    assert torch.equal(out[:, 3:], states[:, 3:])


def test_colour_draws_every_permutation():
    g = torch.Generator().manual_seed(0)
    states = torch.arange(3, dtype=torch.float32).view(1, 3, 1, 1).repeat(600, 1, 1, 1)
    states = torch.cat([states, torch.zeros(600, 4, 1, 1)], dim=1)
    s, _, _ = augment_batch(states, torch.zeros(600, 1, 1), torch.zeros(600, 3, 1, 1),
                            PretrainAugmentConfig(dihedral=False, colour=True), g)
    counts = {}
    for row in s[:, :3, 0, 0].long().tolist():
        counts[tuple(row)] = counts.get(tuple(row), 0) + 1
    assert len(counts) == 6 and min(counts.values()) > 60


def test_non_square_maps_are_flipped_but_never_transposed():
    g = torch.Generator().manual_seed(0)
    states = torch.rand(64, 7, 4, 6)
    gt_q = torch.rand(64, 4, 6)
    axis = torch.nn.functional.normalize(torch.rand(64, 3, 4, 6) + 1.0, dim=1)
    s, q, a = augment_batch(states, gt_q, axis, PretrainAugmentConfig(colour=False), g)
    assert s.shape == states.shape and q.shape == gt_q.shape
    flipped = [i for i in range(64) if not torch.equal(q[i], gt_q[i])]
    assert 40 < len(flipped) < 64  # 3 of 4 samples flipped, on average
    for i in range(64):
        assert any(torch.equal(q[i], gt_q[i].flip(dims)) for dims in [(), (-1,), (-2,), (-1, -2)])


def test_pretraining_defaults_augment_and_can_be_turned_off(tmp_path):
    from sslbench.train.pretrain import PretrainConfig

    assert PretrainConfig(data="x", out="y").augment == PretrainAugmentConfig(dihedral=True, colour=True)
    off = PretrainConfig(data="x", out="y", augment={"dihedral": False, "colour": False})
    assert not (off.augment.dihedral or off.augment.colour)
    with pytest.raises(ValueError, match="flips"):
        PretrainConfig(data="x", out="y", augment={"flips": True})
