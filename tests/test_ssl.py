"""Worked examples and invariants of the SSL weighting lambda (sslbench.ssl, paper Eqs. 2-10)."""

from __future__ import annotations

import io
import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch

import sslbench.ssl as ssl_pkg
from sslbench.ssl import PseudoLabeler, build_pseudo_labeler, confidence, pseudo_labels
from sslbench.ssl.thresholds import flex_map
from sslbench.train.config import SSLConfig


def T(values, dtype=torch.float32):
    return torch.tensor(values, dtype=dtype)


def labeler(shape=(1, 2), num_samples=2, **cfg) -> PseudoLabeler:
    return PseudoLabeler(SSLConfig(**cfg), shape, num_samples, "cpu")


def all_valid(q):
    return torch.ones(q.shape, dtype=torch.bool)


# -- helpers and construction --------------------------------------------------------------------


def test_two_class_helpers():
    q = T([[[0.2, 0.5, 0.51, 0.97]]])
    assert pseudo_labels(q).tolist() == [[[False, False, True, True]]]
    assert torch.allclose(confidence(q), T([[[0.8, 0.5, 0.51, 0.97]]]))
    # confidence and class are the max and argmax of the two-class view (1 - q, q)
    q2 = torch.stack((1 - q, q), -1)
    assert torch.equal(q2.amax(-1), confidence(q))
    assert torch.equal(q2.argmax(-1).bool(), pseudo_labels(q))


def test_on_variant_builds_nothing():
    assert build_pseudo_labeler(SSLConfig(variant="on"), (4, 4), 3) is None
    assert isinstance(build_pseudo_labeler(SSLConfig(variant="fixmatch"), (4, 4), 3), PseudoLabeler)
    with pytest.raises(ValueError, match="build_pseudo_labeler"):
        PseudoLabeler(SSLConfig(variant="on"), (4, 4), 3, "cpu")


# -- FixMatch (Eq. 3) ----------------------------------------------------------------------------


def test_fixmatch_fixed_threshold():
    pl = labeler((2, 2), variant="fixmatch", tau=0.95)
    q = T([[[0.97, 0.5], [0.02, 0.9]]])
    valid = torch.tensor([[[True, True], [False, True]]])
    # confidences 0.97, 0.5, 0.98 (invalid), 0.9
    assert pl.select(q, valid, torch.tensor([0])).tolist() == [[[True, False], [False, False]]]
    assert pl.select(q, all_valid(q), torch.tensor([0])).tolist() == [[[True, False], [True, False]]]
    assert torch.allclose(pl.thresholds(), T([0.95, 0.95]))
    # conf == tau is selected (Eq. 3 uses >=)
    assert pl.select(T([[[0.05, 0.95]]]), torch.ones(1, 1, 2, dtype=torch.bool), torch.tensor([1])).all()


# -- FlexMatch (Eqs. 5-6) and the lower bound ----------------------------------------------------


def test_flexmatch_worked_example_with_warmup():
    pl = labeler((1, 2), num_samples=2, variant="flexmatch", tau=0.9)
    assert torch.allclose(pl.thresholds(), T([0.0, 0.0]))  # nothing counted: beta = 0
    # step 1, sample 0: pixel 0 confident class 1, pixel 1 (conf 0.7) not counted
    mask = pl.select(T([[[0.95, 0.3]]]), torch.ones(1, 1, 2, dtype=torch.bool), torch.tensor([0]))
    # counts over the 2x2 (sample, pixel) memory: unused 3, class0 0, class1 1
    # warm-up: beta1 = 1/3, M(1/3) = 0.2, tau1 = 0.18; beta0 = 0 -> tau0 = 0
    assert torch.allclose(pl.thresholds(), T([0.0, 0.18]))
    assert mask.tolist() == [[[True, True]]]
    # step 2, sample 1: pixel 0 confident class 0, pixel 1 (conf 0.88 < 0.9) not counted
    # -> unused 2, class0 1, class1 1: beta = 1/2 each, M = 1/3 -> 0.3 each
    mask = pl.select(T([[[0.01, 0.12]]]), torch.ones(1, 1, 2, dtype=torch.bool), torch.tensor([1]))
    assert torch.allclose(pl.thresholds(), T([0.3, 0.3]))
    assert mask.tolist() == [[[True, True]]]
    assert pl.state_dict()["flexmatch_memory"].tolist() == [[[1, -1]], [[0, -1]]]
    # ... so with tau 0.85 it is counted: unused 1, class0 2, class1 1 -> (0.85, 0.85/3)
    pl2 = labeler((1, 2), num_samples=2, variant="flexmatch", tau=0.85)
    pl2.select(T([[[0.95, 0.3]]]), torch.ones(1, 1, 2, dtype=torch.bool), torch.tensor([0]))
    mask = pl2.select(T([[[0.01, 0.12]]]), torch.ones(1, 1, 2, dtype=torch.bool), torch.tensor([1]))
    assert torch.allclose(pl2.thresholds(), T([0.85, 0.85 / 3]))
    assert mask.tolist() == [[[True, True]]]
    # step 3, sample 0 again: an unconfident pixel keeps its memory, an invalid pixel is not counted
    pl.select(T([[[0.6, 0.99]]]), torch.tensor([[[True, False]]]), torch.tensor([0]))
    assert pl.state_dict()["flexmatch_memory"].tolist() == [[[1, -1]], [[0, -1]]]
    assert torch.allclose(pl.thresholds(), T([0.3, 0.3]))


def test_flexmatch_without_warmup_and_lower_bound():
    pl = PseudoLabeler(SSLConfig(variant="flexmatch", tau=0.9), (1, 2), 2, "cpu", flexmatch_warmup=False)
    pl.select(T([[[0.95, 0.3]]]), torch.ones(1, 1, 2, dtype=torch.bool), torch.tensor([0]))
    # normalizer max_c sigma = 1: beta1 = 1, beta0 = 0
    assert torch.allclose(pl.thresholds(), T([0.0, 0.9]))

    pl = labeler((1, 2), num_samples=2, variant="flexmatch", tau=0.9, tau_lb=0.8)
    mask = pl.select(T([[[0.95, 0.3]]]), torch.ones(1, 1, 2, dtype=torch.bool), torch.tensor([0]))
    assert torch.allclose(pl.thresholds(), T([0.8, 0.8]))  # max(0, 0.8), max(0.18, 0.8)
    assert mask.tolist() == [[[True, False]]]  # 0.95 >= 0.8, 0.7 < 0.8


def test_flexmatch_contextual_worked_example():
    pl = labeler((1, 2), num_samples=2, variant="flexmatch", tau=0.9, contextual=True)
    pl.select(T([[[0.95, 0.3]]]), torch.ones(1, 1, 2, dtype=torch.bool), torch.tensor([0]))
    # pixel 0: unused 1, class1 1 -> beta1 = 1; pixel 1: unused 2 -> beta 0
    assert torch.allclose(pl.thresholds(), T([[[0.0, 0.9], [0.0, 0.0]]]))
    pl.select(T([[[0.01, 0.04]]]), torch.ones(1, 1, 2, dtype=torch.bool), torch.tensor([1]))
    # pixel 0: class0 1, class1 1 -> both 0.9; pixel 1: unused 1, class0 1 -> tau0 0.9, tau1 0
    assert torch.allclose(pl.thresholds(), T([[[0.9, 0.9], [0.9, 0.0]]]))


def flexmatch_reference(steps, shape, num_samples, tau, contextual, warmup=True):
    """Plain-python FlexMatch: a dict memory and explicit counting, no tensors."""
    h, w = shape
    memory = {(n, i, j): -1 for n in range(num_samples) for i in range(h) for j in range(w)}
    out = []
    for q, valid, idx in steps:
        for b, n in enumerate(idx):
            for i in range(h):
                for j in range(w):
                    p = q[b][i][j]
                    if valid[b][i][j] and max(p, 1 - p) >= tau:
                        memory[(n, i, j)] = int(p > 0.5)
        cells = [[(i, j)] for i in range(h) for j in range(w)] if contextual else [
            [(i, j) for i in range(h) for j in range(w)]]
        thr = []
        for cell in cells:
            counts = {-1: 0, 0: 0, 1: 0}
            for (n, i, j), c in memory.items():
                if (i, j) in cell:
                    counts[c] += 1
            norm = max(counts.values()) if warmup else max(counts[0], counts[1])
            beta = [counts[c] / max(norm, 1) for c in (0, 1)]
            thr.append([b_ / (2 - b_) * tau for b_ in beta])
        out.append(np.array(thr).reshape((h, w, 2) if contextual else (2,)))
    return out


@pytest.mark.parametrize("contextual", [False, True])
@pytest.mark.parametrize("warmup", [False, True])
def test_flexmatch_matches_plain_reference(contextual, warmup):
    gen = torch.Generator().manual_seed(3)
    shape, n = (3, 4), 5
    steps = []
    for _ in range(6):
        q = torch.rand(3, *shape, generator=gen) ** 3  # many confident class-0 pixels
        q = torch.where(torch.rand(q.shape, generator=gen) < 0.3, 1 - q, q)
        valid = torch.rand(q.shape, generator=gen) < 0.8
        idx = torch.randint(0, n, (3,), generator=gen)
        steps.append((q, valid, idx))
    pl = PseudoLabeler(SSLConfig(variant="flexmatch", tau=0.8, contextual=contextual), shape, n, "cpu",
                       flexmatch_warmup=warmup)
    # the reference reads the batch row by row, so a sample drawn twice keeps its last row: as ours
    expected = flexmatch_reference([(q.tolist(), v.tolist(), i.tolist()) for q, v, i in steps],
                                   shape, n, 0.8, contextual, warmup)
    for (q, valid, idx), want in zip(steps, expected):
        mask = pl.select(q, valid, idx)
        got = pl.thresholds()
        assert np.allclose(got.numpy(), want, atol=1e-6)
        thr = torch.from_numpy(want).float()
        per_pixel = torch.where(q > 0.5, thr[..., 1], thr[..., 0])
        assert torch.equal(mask, valid & (confidence(q) >= per_pixel))


def test_flexmatch_duplicate_samples_in_a_batch_count_once():
    pl = labeler((2, 2), num_samples=3, variant="flexmatch", tau=0.9)
    q = T([[[0.99, 0.99], [0.99, 0.5]], [[0.01, 0.5], [0.5, 0.5]]])
    pl.select(q, all_valid(q), torch.tensor([1, 1]))
    th = pl.thresholder
    # rows apply in order: row 1 overrides pixel (0,0) only, row 0's other confident pixels stay
    assert th.memory[1].tolist() == [[0, 1], [1, -1]]
    # the sample is counted once: 12 entries = 9 unused + 1 class0 + 2 class1
    assert th.counts.sum(dim=(0, 1)).tolist() == [9, 1, 2]
    rebuilt = labeler((2, 2), num_samples=3, variant="flexmatch", tau=0.9)
    rebuilt.load_state_dict(pl.state_dict())
    assert torch.equal(rebuilt.thresholder.counts, th.counts)


def test_flex_map():
    assert torch.allclose(flex_map(T([0.0, 0.5, 1.0])), T([0.0, 1 / 3, 1.0]))


# -- FreeMatch (Eqs. 7-9) ------------------------------------------------------------------------


def test_freematch_updates_before_masking():
    pl = labeler((1, 2), variant="freematch", freematch_momentum=0.5)
    assert torch.allclose(pl.thresholds(), T([0.5, 0.5]))  # tau_t = p_t = 1/2
    mask = pl.select(T([[[0.9, 0.6]]]), torch.ones(1, 1, 2, dtype=torch.bool), torch.tensor([0]))
    # mean conf 0.75 -> tau_t = 0.625; mean q 0.75 -> p_t = (0.375, 0.625); tau = (0.375, 0.625)
    assert torch.allclose(pl.thresholder.tau_t, T([[0.625]]))
    assert torch.allclose(pl.thresholder.p_t, T([[[0.375, 0.625]]]))
    assert torch.allclose(pl.thresholds(), T([0.375, 0.625]))
    assert mask.tolist() == [[[True, False]]]  # 0.6 would pass the pre-update 0.5
    # step 2 (an invalid pixel does not enter the means): conf 0.8, q 0.2
    pl.select(T([[[0.2, 0.99]]]), torch.tensor([[[True, False]]]), torch.tensor([1]))
    # tau_t = 0.5*0.625 + 0.5*0.8 = 0.7125; p_t = (0.5*0.375 + 0.5*0.8, 0.5*0.625 + 0.5*0.2) = (0.5875, 0.4125)
    assert torch.allclose(pl.thresholds(), T([0.7125, 0.4125 / 0.5875 * 0.7125]))


def test_freematch_default_momentum_and_lower_bound():
    pl = labeler((1, 2), variant="freematch", tau_lb=0.52)  # momentum 0.95 (paper)
    pl.select(T([[[0.9, 0.6]]]), torch.ones(1, 1, 2, dtype=torch.bool), torch.tensor([0]))
    tau_t = 0.95 * 0.5 + 0.05 * 0.75
    p1, p0 = 0.95 * 0.5 + 0.05 * 0.75, 0.95 * 0.5 + 0.05 * 0.25
    assert torch.allclose(pl.thresholds(), T([max(p0 / p1 * tau_t, 0.52), max(tau_t, 0.52)]))


def test_freematch_contextual_worked_example():
    pl = labeler((1, 3), variant="freematch", freematch_momentum=0.5, contextual=True)
    q = T([[[0.9, 0.6, 0.5]], [[0.7, 0.2, 0.5]]])
    valid = torch.tensor([[[True, True, False]], [[True, False, False]]])
    mask = pl.select(q, valid, torch.tensor([0, 1]))
    # pixel 0: mean conf 0.8, mean q 0.8 -> tau_t 0.65, p_t (0.35, 0.65) -> tau (0.35, 0.65)
    # pixel 1: only image 0: conf 0.6, q 0.6 -> tau_t 0.55, p_t (0.45, 0.55) -> tau (0.45, 0.55)
    # pixel 2: never valid -> keeps 1/2
    assert torch.allclose(pl.thresholds(), T([[[0.35, 0.65], [0.45, 0.55], [0.5, 0.5]]]))
    assert mask.tolist() == [[[True, True, False]], [[True, False, False]]]


# -- contextual == global on a 1x1 image ---------------------------------------------------------


@pytest.mark.parametrize("variant", ["flexmatch", "freematch"])
def test_contextual_on_1x1_equals_global(variant):
    gen = torch.Generator().manual_seed(0)
    glob = labeler((1, 1), num_samples=4, variant=variant, tau=0.7)
    ctx = labeler((1, 1), num_samples=4, variant=variant, tau=0.7, contextual=True)
    for _ in range(8):
        q = torch.rand(3, 1, 1, generator=gen)
        valid = torch.rand(3, 1, 1, generator=gen) < 0.8
        idx = torch.randperm(4, generator=gen)[:3]
        assert torch.equal(glob.select(q, valid, idx), ctx.select(q, valid, idx))
        assert torch.allclose(glob.thresholds(), ctx.thresholds().reshape(2))


# -- weights: validity, top-k, soft --------------------------------------------------------------


def test_topk_keeps_the_k_most_confident_selected_pixels():
    pl = labeler((2, 2), variant="fixmatch", topk=2)
    conf = T([[[0.99, 0.7], [0.95, 0.8]], [[0.9, 0.6], [0.6, 0.6]]])
    mask = torch.tensor([[[False, True], [True, True]], [[True, False], [False, False]]])
    lam = pl.weights(mask, conf, torch.ones(2, 2, 2, dtype=torch.bool))
    # image 0: 0.99 is not selected; of 0.7, 0.95, 0.8 keep 0.95 and 0.8; image 1 keeps its only one
    assert lam.tolist() == [[[0.0, 0.0], [1.0, 1.0]], [[1.0, 0.0], [0.0, 0.0]]]
    # validity is applied before top-k: an invalid pixel does not use up a slot
    valid = torch.tensor([[[True, True], [False, True]], [[True, True], [True, True]]])
    lam = pl.weights(mask, conf, valid)
    assert lam[0].tolist() == [[0.0, 1.0], [0.0, 1.0]]


def test_soft_weighting_mean_and_max_normalization():
    conf = T([[[0.9, 0.6, 0.99]]])
    mask = torch.tensor([[[True, True, False]]])
    valid = torch.ones(1, 1, 3, dtype=torch.bool)
    e0, e1 = math.exp(0.9), math.exp(0.6)
    lam = labeler((1, 3), variant="fixmatch", soft=True).weights(mask, conf, valid)
    assert torch.allclose(lam, T([[[2 * e0 / (e0 + e1), 2 * e1 / (e0 + e1), 0.0]]]))  # 1.1489, 0.8511
    assert lam[0, 0, 0] > 1.0  # documented: the mean normalization can exceed 1
    lam = PseudoLabeler(SSLConfig(variant="fixmatch", soft=True), (1, 3), 1, "cpu",
                        soft_normalization="max").weights(mask, conf, valid)
    assert torch.allclose(lam, T([[[1.0, math.exp(0.6 - 0.9), 0.0]]]))


def test_soft_after_topk():
    conf = T([[[0.9, 0.6, 0.8, 0.55]]])
    mask = torch.ones(1, 1, 4, dtype=torch.bool)
    lam = labeler((1, 4), variant="fixmatch", soft=True, topk=2).weights(mask, conf, mask)
    e0, e2 = math.exp(0.9), math.exp(0.8)
    assert torch.allclose(lam, T([[[2 * e0 / (e0 + e2), 0.0, 2 * e2 / (e0 + e2), 0.0]]]))


@pytest.mark.parametrize("soft", [False, True])
@pytest.mark.parametrize("topk", [None, 5])
@pytest.mark.parametrize("variant", ["fixmatch", "flexmatch", "freematch"])
def test_lambda_invariants(variant, soft, topk):
    gen = torch.Generator().manual_seed(1)
    pl = labeler((8, 8), num_samples=6, variant=variant, soft=soft, topk=topk, tau=0.8)
    for _ in range(3):
        q = torch.rand(4, 8, 8, generator=gen)
        valid = torch.rand(4, 8, 8, generator=gen) < 0.7
        mask = pl.select(q, valid, torch.randperm(6, generator=gen)[:4])
        assert mask.dtype == torch.bool and not (mask & ~valid).any()
        strong_valid = torch.rand(4, 8, 8, generator=gen) < 0.7  # another view's validity
        conf = confidence(q)
        lam = pl.weights(mask, conf, strong_valid)
        assert lam.shape == (4, 8, 8)
        assert (lam[~strong_valid] == 0).all() and (lam[~mask] == 0).all()
        kept = lam > 0
        per_image = kept.flatten(1).sum(1)
        if topk is not None:
            assert (per_image <= topk).all()
        if soft:
            assert (lam <= math.exp(0.5) + 1e-6).all() and (lam >= 0).all()
            # mean weight 1 over the kept pixels of every image that kept any
            sums = lam.flatten(1).sum(1)
            assert torch.allclose(sums, per_image.to(sums.dtype), atol=1e-5)
        else:
            assert set(lam.unique().tolist()) <= {0.0, 1.0}


def test_weights_of_an_image_without_selected_pixels_are_zero():
    lam = labeler((2, 2), variant="fixmatch", soft=True, topk=1).weights(
        torch.zeros(1, 2, 2, dtype=torch.bool), torch.full((1, 2, 2), 0.9), torch.ones(1, 2, 2, dtype=torch.bool))
    assert torch.equal(lam, torch.zeros(1, 2, 2))


# -- state -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("variant,contextual", [("flexmatch", False), ("flexmatch", True),
                                                ("freematch", False), ("freematch", True), ("fixmatch", False)])
def test_state_dict_round_trip_continues_identically(variant, contextual):
    gen = torch.Generator().manual_seed(2)
    batches = [(torch.rand(2, 4, 4, generator=gen), torch.rand(2, 4, 4, generator=gen) < 0.8,
                torch.randperm(5, generator=gen)[:2]) for _ in range(6)]
    a = labeler((4, 4), num_samples=5, variant=variant, contextual=contextual, tau=0.7)
    for q, v, i in batches[:3]:
        a.select(q, v, i)
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    b = labeler((4, 4), num_samples=5, variant=variant, contextual=contextual, tau=0.7)
    b.load_state_dict(torch.load(buf, weights_only=True))
    for q, v, i in batches[3:]:
        assert torch.equal(a.select(q, v, i), b.select(q, v, i))
        assert torch.equal(a.thresholds(), b.thresholds())
    assert all(isinstance(t, torch.Tensor) for t in a.state_dict().values())


def test_load_state_dict_refuses_a_wrong_shape():
    pl = labeler((4, 4), num_samples=5, variant="flexmatch")
    with pytest.raises(ValueError, match="flexmatch_memory"):
        pl.load_state_dict({"flexmatch_memory": torch.full((5, 2, 2), -1, dtype=torch.int8)})
    with pytest.raises(KeyError):
        labeler((4, 4), variant="freematch").load_state_dict({})


# -- no host-device synchronization ----------------------------------------------------------------


def test_no_host_sync_in_the_source():
    pattern = re.compile(r"\.item\(|\.tolist\(|\.cpu\(|\.numpy\(|Counter\(|\.nonzero\(|torch\.unique|(?<![.\w])bool\(")
    pkg = Path(ssl_pkg.__file__).parent
    for name in ("thresholds.py", "weighting.py", "labeler.py"):
        code = [ln for ln in (pkg / name).read_text().splitlines() if not ln.lstrip().startswith("#")]
        hits = [ln for ln in code if pattern.search(ln.split('"""')[0])]
        assert not hits, f"{name}: {hits}"


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("variant", ["fixmatch", "flexmatch", "freematch"])
def test_no_host_sync_on_cuda(variant):
    pl = PseudoLabeler(SSLConfig(variant=variant, contextual=True, soft=True, topk=5, tau_lb=0.5),
                       (16, 16), 8, "cuda")
    q = torch.rand(4, 16, 16, device="cuda")
    valid = torch.rand(4, 16, 16, device="cuda") < 0.8
    idx = torch.arange(4, device="cuda")
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        for _ in range(2):
            lam = pl.weights(pl.select(q, valid, idx), confidence(q), valid)
    finally:
        torch.cuda.set_sync_debug_mode("default")
    assert lam.device.type == "cuda"
