"""Splits, background negatives and the tensor reader."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sslbench.dataset import DatasetStore, SplitDataset, load_split, make_split, make_synthetic_dataset
from sslbench.dataset.negatives import NegativesConfig, background_mask
from sslbench.errors import UserError

NOISE = {"height_std_m": 0.001, "color_std": 2.0}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    path = tmp_path_factory.mktemp("splits") / "ds"
    return make_synthetic_dataset(path, episodes=8, attempts_per_episode=5, resolution=24, seed=1, with_gt=True)


def episodes_of(store: DatasetStore, indices: np.ndarray) -> set[int]:
    return set(store.column("episode")[indices].tolist())


def test_split_is_disjoint_by_episode_and_deterministic(data):
    summary = make_split(data, train=12, eval=10, seed=4, negatives_per_image=5)
    assert summary["train"] == 12 and summary["eval"] == 10
    store = DatasetStore.open(data)
    train, ev = store.split_arrays("train"), store.split_arrays("eval")
    assert not set(train["indices"]) & set(ev["indices"])
    assert not episodes_of(store, train["indices"]) & episodes_of(store, ev["indices"])
    # train is whole episodes in a shuffled order: the first 10 attempts are the first two episodes
    first_two = store.column("episode")[train["indices"][:10]]
    assert len(set(first_two[:5])) == 1 and len(set(first_two[5:10])) == 1
    again_train = train["indices"].copy()
    make_split(data, train=12, eval=10, seed=4, negatives_per_image=5)
    again = DatasetStore.open(data)
    np.testing.assert_array_equal(again.split_arrays("train")["indices"], again_train)
    np.testing.assert_array_equal(again.split_arrays("eval")["neg_pixels"], ev["neg_pixels"])
    make_split(data, train=12, eval=10, seed=5, negatives_per_image=5)
    assert not np.array_equal(DatasetStore.open(data).split_arrays("train")["indices"], again_train)


def test_split_too_small_is_a_clear_error(data):
    with pytest.raises(UserError, match=r"too small for --train 3000 --eval 400: it has 40 attempts in 8 episodes"):
        make_split(data, train=3000, eval=400)
    with pytest.raises(UserError, match="too small to split by episode"):
        make_split(data, train=22, eval=16)  # 40 attempts, but train cuts an episode short
    summary = make_split(data, train=22, eval=18, by="attempt", negatives_per_image=0)
    assert summary == {"train": 22, "eval": 18, "negatives": 0, "seed": 0, "by": "attempt"}


def test_no_negative_lies_on_an_object(tmp_path):
    """Negatives of a noisy dataset against the object masks of its noise-free twin (same scenes)."""
    clean = make_synthetic_dataset(tmp_path / "clean", episodes=3, attempts_per_episode=4, resolution=32, seed=2)
    noisy = make_synthetic_dataset(tmp_path / "noisy", episodes=3, attempts_per_episode=4, resolution=32, seed=2,
                                   noise=NOISE)
    make_split(noisy, train=4, eval=8, seed=0, negatives_per_image=40)
    store_clean, store_noisy = DatasetStore.open(clean), DatasetStore.open(noisy)
    ev = store_noisy.split_arrays("eval")
    assert len(ev["neg_image"]) > 8 * 20
    for row, index in enumerate(ev["indices"]):
        att = store_clean.attempt(int(index))
        _, bg_height = store_clean.background(store_clean.episode_of(int(index))[0])
        objects = np.abs(att.height - bg_height) > 1e-4
        px = ev["neg_pixels"][ev["neg_image"] == row]
        assert len(px) > 0
        assert not objects[px[:, 0], px[:, 1]].any()
        assert len({tuple(p) for p in px.tolist()}) == len(px)  # distinct pixels
    assert np.all(np.abs(ev["neg_actions"][:, :2]) <= np.pi / 4) and np.all(np.abs(ev["neg_actions"][:, 2]) <= np.pi)


def test_background_mask_only_shrinks_the_raw_difference():
    bg_h = np.zeros((20, 20), np.float32)
    height = bg_h.copy()
    height[5:9, 5:9] = 0.05  # an object
    height[15, 15] = 0.004  # below the threshold: background
    color = np.full((20, 20, 3), 100, np.uint8)
    bg_c = color.copy()
    color[12, 3] = 200  # a color-only object pixel
    mask = background_mask(color, height, bg_c, bg_h, NegativesConfig(margin_px=1))
    assert not mask[5:9, 5:9].any() and not mask[12, 3]
    assert not mask[4, 6] and not mask[9, 6]  # the margin around the object
    assert mask[15, 15] and mask[0, 0]


def test_load_split_matches_the_store(data):
    make_split(data, train=15, eval=10, seed=0, negatives_per_image=6)
    store = DatasetStore.open(data)
    tr = load_split(data, "train")
    ev = load_split(data, "eval")
    h, w = store.shape
    assert tr.states.shape == (15, 7, h, w) and tr.states.dtype == torch.float32
    assert tr.pixels.dtype == torch.long and tr.actions.shape == (15, 3) and tr.rewards.shape == (15,)
    assert tr.neg_image.shape == (0,) and ev.neg_image.shape == (60,) and ev.neg_pixels.dtype == torch.long
    assert tr.gt_q.shape == (15, h, w) and tr.gt_action.shape == (15, 3, h, w)
    for row in (0, 7, 14):
        att = store.attempt(int(tr.indices[row]))
        s = tr.states[row].numpy()
        np.testing.assert_allclose(s[0:3], att.color.transpose(2, 0, 1) / 255.0, atol=1e-6)
        np.testing.assert_allclose(s[3:6], att.normals.transpose(2, 0, 1), atol=1e-6)
        np.testing.assert_allclose(s[6], att.height, atol=1e-6)
        assert tuple(tr.pixels[row].tolist()) == att.pixel and tr.rewards[row].item() == att.reward
        np.testing.assert_array_equal(tr.gt_action[row].numpy(), att.gt_action.transpose(2, 0, 1))
    small = load_split(data, "eval", size=4)
    assert len(small) == 4 and small.neg_image.max().item() < 4 and len(small.neg_image) == 24
    torch.testing.assert_close(small.states, ev.states[:4])
    item = SplitDataset(tr)[3]
    assert item["state"].shape == (7, h, w) and item["index"].item() == tr.indices[3].item()
    assert len(SplitDataset(tr)) == 15
    with pytest.raises(UserError, match="no split named 'valid'"):
        load_split(data, "valid")
    with pytest.raises(UserError, match="cannot take the first 16"):
        load_split(data, "train", size=16)
