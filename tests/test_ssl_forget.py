"""``PseudoLabeler.forget``: a sample whose row is taken over by a new attempt starts with an empty memory."""

from __future__ import annotations

import pytest
import torch

from sslbench.ssl import PseudoLabeler
from sslbench.ssl.thresholds import _histogram
from sslbench.train.config import SSLConfig


def flex(shape=(2, 3), n=3, contextual=True) -> PseudoLabeler:
    return PseudoLabeler(SSLConfig(variant="flexmatch", tau=0.9, contextual=contextual), shape, n, "cpu")


def valid_like(q):
    return torch.ones(q.shape, dtype=torch.bool)


@pytest.mark.parametrize("contextual", [False, True])
def test_a_forgotten_sample_keeps_none_of_its_old_classes(contextual):
    pl = flex(contextual=contextual)
    old = torch.tensor([[[0.99, 0.99, 0.02], [0.97, 0.5, 0.5]]])  # attempt A in row 0: confident at 4 pixels
    other = torch.tensor([[[0.01, 0.6, 0.99], [0.5, 0.98, 0.5]]])
    pl.select(old, valid_like(old), torch.tensor([0]))
    pl.select(other, valid_like(other), torch.tensor([2]))
    pl.forget([0])  # attempt B takes over row 0
    new = torch.tensor([[[0.6, 0.5, 0.5], [0.5, 0.5, 0.99]]])  # B is confident at one pixel only
    pl.select(new, valid_like(new), torch.tensor([0]))
    memory = pl.thresholder.memory
    assert memory[0].tolist() == [[-1, -1, -1], [-1, -1, 1]]  # without forget: A's 1, 1, 0, 1 would survive
    # the state equals that of a labeler that saw only the other sample and B
    fresh = flex(contextual=contextual)
    fresh.select(other, valid_like(other), torch.tensor([2]))
    fresh.select(new, valid_like(new), torch.tensor([0]))
    assert torch.equal(memory, fresh.thresholder.memory)
    assert torch.equal(pl.thresholder.counts, fresh.thresholder.counts)
    assert torch.equal(pl.thresholds(), fresh.thresholds())


def test_forget_counts_a_repeated_index_once_and_keeps_the_histogram_exact():
    pl = flex(n=4)
    q = torch.full((3, 2, 3), 0.99)
    pl.select(q, valid_like(q), torch.tensor([0, 1, 3]))
    pl.forget(torch.tensor([1, 1, 3]))
    th = pl.thresholder
    assert (th.memory[[1, 3]] == -1).all() and (th.memory[0] == 1).all()
    assert torch.equal(th.counts, _histogram(th.memory, torch.ones(4, dtype=torch.int64)))
    assert th.counts[..., 0].unique().tolist() == [3] and th.counts[..., 2].unique().tolist() == [1]


@pytest.mark.parametrize("variant", ["fixmatch", "freematch"])
def test_forget_leaves_variants_without_per_sample_state_unchanged(variant):
    pl = PseudoLabeler(SSLConfig(variant=variant, contextual=True), (2, 3), 3, "cpu")
    q = torch.rand(2, 2, 3, generator=torch.Generator().manual_seed(0))
    pl.select(q, valid_like(q), torch.tensor([0, 1]))
    before = {k: v.clone() for k, v in pl.state_dict().items()}
    pl.forget([0, 1])
    after = pl.state_dict()
    assert before.keys() == after.keys() and all(torch.equal(before[k], after[k]) for k in before)
