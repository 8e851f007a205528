"""The packed engine (sslbench.train.packed, sslbench.ssl.packed): a packed run is the run alone.

Tolerance: every number a packed run writes (metrics.jsonl, result.json) equals the run trained alone within
a relative 1e-4 (absolute 1e-6; the actor's median angle, an order statistic, within 0.05 degrees) after 2-3
epochs, for every variant and option in one pack; the step and the pseudo-labeler are checked directly (the
labeler bitwise). The differences are float32 rounding (the batched
kernels sum in another order, ~1e-7 a step); a pseudo-label or top-k decision that sits on a threshold can
make them larger as training goes on, as any other change of summation order can.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest
import torch

from sslbench.dataset import load_split, make_split, make_synthetic_dataset
from sslbench.errors import UserError
from sslbench.model.convsac import ConvSAC
from sslbench.ssl import PseudoLabeler, confidence
from sslbench.ssl.packed import PackedPseudoLabeler
from sslbench.train import evaluate as evaluate_mod
from sslbench.train.config import SSLConfig, TrainConfig
from sslbench.train.loop import train
from sslbench.train.packed import (
    PackedLearner,
    SplitCache,
    draw_run,
    pack_key,
    packed_step,
    partition,
    split_prefix,
    train_pack,
)
from sslbench.train.step import Batch, Learner, train_step

NET = {"widths": [4, 8], "embed_dim": 8, "head_hidden": 8}
AUG = {"weak_shift_px": 1.0, "strong_shift_px": 3.0}
RTOL, ATOL = 1e-4, 1e-6
#: a median jumps to a neighbouring value when two values swap order: an absolute tolerance (degrees)
ORDER_STATISTICS = {"actor_angle_deg_median": 0.05}
#: one run of every kind in one pack: ON at two train sizes, FixMatch, FlexMatch / FreeMatch with and without
#: lower bound, soft weighting (both normalizations), contextual curriculum, top-k, warm-up off
CASES = [
    ("on-n12", {"variant": "on"}, 12),
    ("on-n24", {"variant": "on"}, 24),
    ("fix", {"variant": "fixmatch", "tau": 0.9}, 12),
    ("flex-lb05-soft-ctx-top5", {"variant": "flexmatch", "tau_lb": 0.5, "soft": True, "contextual": True, "topk": 5}, 12),
    ("flex-lb07-n24", {"variant": "flexmatch", "tau_lb": 0.7}, 24),
    ("flex-nowarmup-top100", {"variant": "flexmatch", "flexmatch_warmup": False, "topk": 100}, 12),
    ("free-lb07-ctx", {"variant": "freematch", "tau_lb": 0.7, "contextual": True}, 12),
    ("free-soft-max-top5", {"variant": "freematch", "soft": True, "soft_normalization": "max", "topk": 5}, 12),
]


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("packed") / "ds"
    make_synthetic_dataset(path, episodes=10, attempts_per_episode=4, resolution=16, seed=0, with_gt=True)
    make_split(path, train=24, eval=8, seed=0, negatives_per_image=2)
    return str(path)


def config(data: str, seed: int, ssl: dict, train_size: int | None = 12, epochs: int = 2, **kw) -> TrainConfig:
    return TrainConfig.model_validate({"data": data, "epochs": epochs, "seed": seed, "train_size": train_size,
                                       "network": NET, "optim": {"lr": 1e-3}, "augment": AUG, "ssl": ssl, **kw})


def read_run(d: Path) -> tuple[dict, list[dict]]:
    res = json.loads((d / "result.json").read_text())
    lines = [json.loads(x) for x in (d / "metrics.jsonl").read_text().splitlines()]
    for row in [res, *lines]:
        row.pop("wall_time_s")
    return res, lines


def assert_close_runs(a: Path, b: Path) -> None:
    """Same keys, same non-float values, floats within the stated tolerance."""
    (ra, ma), (rb, mb) = read_run(a), read_run(b)
    assert len(ma) == len(mb)
    for x, y in [(ra, rb), *zip(ma, mb)]:
        assert x.keys() == y.keys()
        for k in x:
            if isinstance(x[k], float) and isinstance(y[k], float):
                atol = ORDER_STATISTICS.get(k, ATOL)
                assert math.isclose(x[k], y[k], rel_tol=RTOL, abs_tol=atol), (a.name, k, x[k], y[k])
            else:
                assert x[k] == y[k], (a.name, k, x[k], y[k])


def learners(variants: list[dict], shape=(16, 16), n=8, **kw) -> list[Learner]:
    out = []
    for i, ssl in enumerate(variants):
        cfg = config("unused", i, ssl, train_size=None, **kw)
        torch.manual_seed(i)
        out.append(Learner.create(cfg, ConvSAC(cfg.network), shape, n))
    return out


# -- the pseudo-labeler ------------------------------------------------------------------------------


def test_packed_labeler_is_each_runs_labeler_bitwise():
    h, w, b = 6, 5, 4
    cfgs = [None, {"variant": "fixmatch"}, {"variant": "fixmatch", "tau": 0.8, "soft": True},
            {"variant": "flexmatch", "tau_lb": 0.5}, {"variant": "flexmatch", "tau_lb": 0.7, "contextual": True, "topk": 3},
            {"variant": "flexmatch", "tau_lb": 0.9, "soft": True, "topk": 5},
            {"variant": "freematch", "tau_lb": 0.5, "contextual": True},
            {"variant": "freematch", "soft": True, "topk": 3, "soft_normalization": "max"},
            {"variant": "flexmatch", "flexmatch_warmup": False}]

    def make():
        out = []
        for i, c in enumerate(cfgs):
            cfg = None if c is None else SSLConfig(**c)
            out.append(None if cfg is None else PseudoLabeler(cfg, (h, w), 7 + i, flexmatch_warmup=cfg.flexmatch_warmup,
                                                               soft_normalization=cfg.soft_normalization))
        return out

    alone, mirrors = make(), make()
    packed = PackedPseudoLabeler(mirrors, (h, w), "cpu")
    g = torch.Generator().manual_seed(0)
    p = len(cfgs)
    for step in range(6):
        q = torch.rand(p, b, h, w, generator=g)
        q[:, :, 0, 0] = 0.97
        valid = torch.rand(p, b, h, w, generator=g) > 0.2
        idx = torch.randint(0, 7, (p, b), generator=g)
        idx[:, 2] = idx[:, 0]  # a sample drawn twice in a batch
        mask, above = packed.select(q, valid, idx)
        valid_s = torch.rand(p, b, h, w, generator=g) > 0.1
        lam = packed.weights(mask, confidence(q), valid_s)
        for r, lab in enumerate(alone):
            if lab is None:
                assert not mask[r].any() and not lam[r].any()
                continue
            m = lab.select(q[r], valid[r], idx[r])
            assert torch.equal(m, mask[r]), (step, r)
            a = lab.above_lower_bound(q[r], valid[r])
            assert (a is None) == (not packed.has_lower_bound[r])
            assert a is None or torch.equal(a, above[r])
            assert torch.equal(lab.weights(m, confidence(q[r]), valid_s[r]), lam[r]), (step, r)
            mine, theirs = lab.state_dict(), mirrors[r].state_dict()  # the run's checkpoint state is live
            assert mine.keys() == theirs.keys() and all(torch.equal(mine[k], theirs[k]) for k in mine)
    assert 0.0 < mask.float().mean() < 1.0 and (lam > 1.0).any()  # thresholds and soft weights did act


# -- the step ------------------------------------------------------------------------------------------


def biases_normalised_away(net: torch.nn.Module) -> set[str]:
    """The biases of convolutions that feed a per-channel GroupNorm: the norm subtracts them again, so their
    gradient is zero in exact arithmetic and only rounding noise reaches them, which Adam scales to steps of up to
    its learning rate. Two engines that sum in another order (vmap against one run's step, and on another CPU)
    move them apart by up to that much; every other parameter agrees to rounding."""
    out = set()
    for prefix, module in net.named_modules():
        if isinstance(module, torch.nn.Sequential):
            kids = list(module.named_children())
            for (name, conv), (_, norm) in zip(kids, kids[1:]):
                if (isinstance(conv, torch.nn.Conv2d) and conv.bias is not None and isinstance(norm, torch.nn.GroupNorm)
                        and norm.num_groups == norm.num_channels):
                    out.add(f"{prefix}.{name}.bias" if prefix else f"{name}.bias")
    return out


@pytest.mark.parametrize("mode,extra", [
    ("grouped", {}), ("vmap", {}),
    ("grouped", {"augment": {**AUG, "labeled_view": "none"}, "optim": {"lr": 1e-3, "alpha": "auto"}}),
    ("grouped", {"ssl_all": {"pseudo_label_net": "ema", "unlabeled_weight": 0.5}}),
    ("grouped", {"network": {**NET, "state_skip": True}, "optim": {"lr": 1e-3, "actor_lr": 1e-4}}),
    ("grouped", {"optim": {"lr": 1e-3, "actor_lr": 0.0}}),  # the actor's pass skipped in both engines
])
def test_packed_step_is_each_runs_train_step(mode, extra):
    extra = dict(extra)
    ssl_all = extra.pop("ssl_all", {})  # SSL settings of the whole pack (ON runs then pack apart)
    variants = [{**v, **ssl_all} for _, v, _ in CASES if not ssl_all or v["variant"] != "on"]
    alone, mirrors = learners(variants, **extra), learners(variants, **extra)
    pk = PackedLearner(mirrors, mode)
    p, b, n, (h, w) = len(variants), 4, 8, (16, 16)
    g = torch.Generator().manual_seed(0)
    data = torch.rand(n, 7, h, w, generator=g)
    gens_alone = [torch.Generator().manual_seed(100 + r) for r in range(p)]
    gens_pack = [torch.Generator().manual_seed(100 + r) for r in range(p)]
    steps = 4
    for _ in range(steps):
        idx = torch.stack([torch.randperm(n, generator=g)[:b] for _ in range(p)])
        px = torch.randint(0, h, (p, b, 2), generator=g)
        act = torch.rand(p, b, 3, generator=g) - 0.5
        rew = torch.randint(0, 2, (p, b), generator=g).float()
        ref = [train_step(lrn, Batch(data[idx[r]], px[r], act[r], rew[r], idx[r]), gens_alone[r])
               for r, lrn in enumerate(alone)]
        draws = [draw_run(lrn.cfg, b, (h, w), gens_pack[r], lrn.labeler is not None, torch.device("cpu"))
                 for r, lrn in enumerate(mirrors)]
        stats = packed_step(pk, Batch(data[idx.flatten()], px.flatten(0, 1), act.flatten(0, 1), rew.flatten(),
                                      idx.flatten()), draws)
        for r in range(p):
            for key, value in ref[r].items():
                assert torch.allclose(stats[key][r], value.to(stats[key].dtype), rtol=RTOL, atol=ATOL), (r, key)
    for r in range(p):  # the generators were used alike
        assert torch.equal(gens_alone[r].get_state(), gens_pack[r].get_state())
        pk.sync(r)
        noise_driven = biases_normalised_away(alone[r].ema)
        for (name, x), (_, y) in zip(alone[r].ema.named_parameters(), mirrors[r].ema.named_parameters()):
            if name in noise_driven:  # Adam steps them by rounding noise: at most ~lr a step
                assert (x - y).abs().max() <= steps * alone[r].cfg.optim.lr, (r, name)
            else:
                assert torch.allclose(x, y, rtol=1e-4, atol=1e-5), (r, name)
        sa, sp = alone[r].critic_opt.state_dict(), mirrors[r].critic_opt.state_dict()
        assert sa["state"].keys() == sp["state"].keys() and sa["state"][0]["step"] == sp["state"][0]["step"]


@pytest.mark.parametrize("state_skip", [False, True])
def test_grouped_encoder_is_the_encoder(state_skip):
    net_cfg = {"widths": [4, 8, 16], "embed_dim": 8, "head_hidden": 8, "state_skip": state_skip}
    nets = []
    for seed in range(10, 13):
        torch.manual_seed(seed)
        nets.append(ConvSAC(TrainConfig(data="x", network=net_cfg).network))
    lrn = learners([{"variant": "on"}] * 3, network=net_cfg)
    for lr, net in zip(lrn, nets):
        lr.net.load_state_dict(net.state_dict())
    pk = PackedLearner(lrn)
    s = torch.rand(3, 2, 7, 15, 13)  # odd sizes: ceil-mode pooling and resized skips
    emb = pk.net.encode(pk.params, pk.buffers, s)
    for r, net in enumerate(nets):
        assert torch.allclose(emb[r], net.encode(s[r]), atol=1e-5)


def test_an_encoder_the_grouped_form_does_not_know_trains_through_vmap():
    from torch import nn

    from sslbench.train.packed import PackedNet, grouped_supported

    lrn = learners([{"variant": "on"}] * 2)
    assert PackedNet(lrn[0].net).mode == "grouped"
    for x in lrn:
        x.net.encoder.down[0].append(nn.Identity())
    assert not grouped_supported(lrn[0].net)
    pk = PackedLearner(lrn)
    assert pk.net.mode == "vmap"
    s = torch.rand(2, 3, 7, 16, 16)
    emb = pk.net.encode(pk.params, pk.buffers, s)
    assert all(torch.allclose(emb[r], lrn[r].net.encode(s[r]), atol=1e-5) for r in range(2))


def test_no_host_sync_in_the_packed_step():
    import inspect

    from sslbench.ssl import packed as ssl_packed
    from sslbench.train import packed as train_packed

    pattern = re.compile(r"\.item\(|\.tolist\(|\.cpu\(|\.numpy\(|\.nonzero\(|torch\.unique|(?<![.\w])bool\(")
    for fn in (train_packed.packed_step, train_packed.grouped_encode, train_packed.draw_run,
               ssl_packed.PackedPseudoLabeler.select, ssl_packed.PackedPseudoLabeler.weights, ssl_packed._Group.step):
        code = [ln for ln in inspect.getsource(fn).splitlines() if not ln.lstrip().startswith("#")]
        assert not [ln for ln in code if pattern.search(ln.split('"""')[0])], fn.__name__


# -- whole runs ------------------------------------------------------------------------------------------


def test_every_variant_packed_equals_the_run_alone(data, tmp_path):
    cfgs = [config(data, seed, ssl, n) for seed, (_, ssl, n) in enumerate(CASES)]
    assert len({pack_key(c) for c in cfgs}) == 1  # one pack
    for (name, _, _), cfg in zip(CASES, cfgs):
        train(cfg, tmp_path / "alone" / name, progress=False)
    results, shares = train_pack(cfgs, [tmp_path / "packed" / name for name, _, _ in CASES])
    assert all(r["status"] == "ok" for r in results) and all(s > 0 for s in shares)
    for name, _, _ in CASES:
        a, b = tmp_path / "alone" / name, tmp_path / "packed" / name
        assert sorted(p.name for p in a.iterdir()) == sorted(p.name for p in b.iterdir())
        assert json.loads((a / "config.json").read_text()) == json.loads((b / "config.json").read_text())
        assert_close_runs(a, b)
    fractions = [json.loads((tmp_path / "packed" / n / "result.json").read_text())["pseudo_label_fraction_last"]
                 for n, _, _ in CASES]
    assert len({f for f in fractions if f is not None}) > 2  # the runs did differ


def test_a_killed_pack_resumes_to_the_uninterrupted_numbers(data, tmp_path, monkeypatch):
    """Killed in a step, every run resumes from the same epoch: the resumed pack is the pack that was killed,
    and its numbers are the uninterrupted ones exactly. Killed between two runs' checkpoints, the runs resume
    from different epochs in separate packs: the same numbers within the tolerance."""
    from sslbench.train import packed as packed_mod

    cases = [c for c in CASES if c[2] == 12][:5]
    cfgs = [config(data, seed, ssl, 12, epochs=3) for seed, (_, ssl, _) in enumerate(cases)]
    train_pack(cfgs, [tmp_path / "full" / name for name, _, _ in cases])

    def kill_at(module, name, n):
        real, calls = getattr(module, name), {"n": 0}

        def killed(*a, **k):
            calls["n"] += 1
            if calls["n"] == n:
                raise KeyboardInterrupt
            return real(*a, **k)

        monkeypatch.setattr(module, name, killed)
        return real

    for where, module, name, n, epochs_done, exact in [
            ("in-step", packed_mod, "packed_step", 5, [1] * 5, True),  # the 2nd step of epoch 2 (3 steps an epoch)
            ("in-checkpoints", evaluate_mod, "evaluate", len(cases) + 2, [2, 1, 1, 1, 1], False)]:
        dirs = [tmp_path / where / name for name, _, _ in cases]
        real = kill_at(module, name, n)
        with pytest.raises(KeyboardInterrupt):
            train_pack(cfgs, dirs)
        monkeypatch.setattr(module, name, real)
        assert [len((d / "metrics.jsonl").read_text().splitlines()) for d in dirs] == epochs_done
        results, _ = train_pack(cfgs, dirs)
        assert [r["epochs"] for r in results] == [3] * len(cases)
        for (case, _, _), d in zip(cases, dirs):
            if exact:
                assert read_run(d) == read_run(tmp_path / "full" / case)
            else:
                assert_close_runs(d, tmp_path / "full" / case)


def test_a_packed_run_continues_alone_and_a_lone_run_in_a_pack(data, tmp_path):
    """The checkpoints are one format: either engine resumes the other's runs."""
    fix, flex = config(data, 0, {"variant": "fixmatch"}), config(data, 1, {"variant": "flexmatch", "tau_lb": 0.5})
    longer = [c.model_copy(update={"epochs": 3}) for c in (fix, flex)]
    for name, c in zip(("fix", "flex"), longer):
        train(c, tmp_path / "alone" / name, progress=False)
    train_pack([fix, flex], [tmp_path / "mixed" / "fix", tmp_path / "mixed" / "flex"])  # 2 epochs packed,
    train(longer[0], tmp_path / "mixed" / "fix", progress=False)  # the third alone
    train(flex, tmp_path / "mixed2" / "flex", progress=False)  # 2 epochs alone,
    train_pack([longer[1]], [tmp_path / "mixed2" / "flex"])  # the third packed
    assert_close_runs(tmp_path / "alone" / "fix", tmp_path / "mixed" / "fix")
    assert_close_runs(tmp_path / "alone" / "flex", tmp_path / "mixed2" / "flex")


def test_a_frozen_actor_packs_with_a_checkpoint_that_holds_actor_state():
    """At actor_lr 0 neither engine steps the actor, so its optimizer state is not stacked: a run resumed from a
    checkpoint that holds some (made before the actor's pass was skipped) packs with a run that holds none, and
    the pack skips the actor's pass too."""
    frozen = learners([{"variant": "on"}, {"variant": "fixmatch"}], optim={"lr": 1e-3, "actor_lr": 0.0})
    moving = learners([{"variant": "on"}], optim={"lr": 1e-3, "actor_lr": 1e-30})[0]
    g = torch.Generator().manual_seed(0)
    b = Batch(torch.rand(4, 7, 16, 16, generator=g), torch.randint(0, 16, (4, 2), generator=g),
              torch.rand(4, 3, generator=g) - 0.5, torch.tensor([1.0, 0.0, 1.0, 0.0]), torch.arange(4))
    train_step(moving, b, torch.Generator().manual_seed(1))
    state = moving.actor_opt.state_dict()["state"]
    assert state
    frozen[0].actor_opt.load_state_dict({**frozen[0].actor_opt.state_dict(), "state": state})
    actor_before = [p.detach().clone() for lrn in frozen for p in lrn.net.actor_parameters()]
    pk = PackedLearner(frozen)
    draws = [draw_run(lrn.cfg, 2, (16, 16), torch.Generator().manual_seed(2 + r), lrn.labeler is not None,
                      torch.device("cpu")) for r, lrn in enumerate(frozen)]
    packed_step(pk, Batch(b.states, b.pixels, b.actions, b.rewards, b.index), draws)
    assert pk.actor_opt.state_dict()["state"] == {} and pk.critic_opt.state_dict()["state"] != {}
    for r in range(2):
        pk.sync(r)
    after = [p.detach() for lrn in frozen for p in lrn.net.actor_parameters()]
    assert all(torch.equal(x, y) for x, y in zip(actor_before, after))


def test_partition_packs_runs_that_can_share_an_optimizer(data, tmp_path):
    from sslbench.train.loop import open_run

    cfgs = [config(data, 0, {"variant": "on"}), config(data, 1, {"variant": "fixmatch"}, 24),
            config(data, 2, {"variant": "on"}, 10),  # 10 is not a multiple of the batch: its own pack
            config(data, 3, {"variant": "on"}, network={"widths": [4, 8], "embed_dim": 4, "head_hidden": 8})]
    runs = [open_run(c, tmp_path / f"r{i}") for i, c in enumerate(cfgs)]
    packs = partition(runs)
    assert sorted(len(p) for p in packs) == [1, 1, 2]
    runs[0].state["epoch"] = 1  # a run one epoch ahead cannot share the others' Adam step count
    assert sorted(len(p) for p in partition(runs)) == [1, 1, 1, 1]
    assert [len(p) for p in partition(runs[1:2] * 6, pack=4)] == [4, 2]


def test_a_failing_run_does_not_stop_the_pack(data, tmp_path):
    cfgs = [config(data, 0, {"variant": "on"}), config(data, 1, {"variant": "on"}, eval_split="nosuchsplit")]
    results, _ = train_pack(cfgs, [tmp_path / "a", tmp_path / "b"])
    assert results[0]["status"] == "ok" and isinstance(results[1], Exception) and "nosuchsplit" in str(results[1])


def test_a_run_with_the_warm_start_anchor_is_not_packed(data, tmp_path):
    cfgs = [config(data, 0, {"variant": "on"}),
            config(data, 1, {"variant": "on"}, init=str(tmp_path / "warm.pt"), optim={"anchor_weight": 1.0})]
    results, _ = train_pack(cfgs, [tmp_path / "a", tmp_path / "b"])
    assert results[0]["status"] == "ok"
    assert isinstance(results[1], UserError)
    assert "anchor_weight" in str(results[1]) and "--engine local" in str(results[1])
    assert not (tmp_path / "b").exists()
    anchored = Learner.create(cfgs[1], ConvSAC(cfgs[1].network), (16, 16), 12)
    with pytest.raises(ValueError, match="anchor"):
        PackedLearner([anchored])


def test_split_cache_gives_load_splits_prefixes(data):
    full = load_split(data, "eval")
    for n in (3, 8):
        mine, theirs = split_prefix(full, n), load_split(data, "eval", size=n)
        for field in ("states", "pixels", "actions", "rewards", "indices", "neg_image", "neg_pixels", "neg_actions",
                      "gt_q", "gt_action"):
            assert torch.equal(getattr(mine, field), getattr(theirs, field)), (n, field)
    cache = SplitCache({(data, "train"): 24})
    small, big = cache(data, "train", size=12), cache(data, "train", size=24)
    assert small.states.data_ptr() == big.states.data_ptr()  # one copy of the data


def test_the_gpu_figures_compute_on_any_device():
    """``sslbench bench --device cuda`` measures them on a GPU; here the same code on the CPU, tiny."""
    from sslbench.train.bench import gpu_figures

    figures = {f.name: f for f in gpu_figures("cpu", res=16, packs=(1, 2), network=NET, reps=1)}
    assert set(figures) == {"train.packed_steps_per_s_p1", "train.packed_steps_per_s_p2", "train.paper_grid_hours"}
    assert all(math.isfinite(f.value) and f.value > 0 for f in figures.values())
    grid = figures["train.paper_grid_hours"]
    assert grid.ok == (grid.value <= 1.0) and "225 runs" in grid.detail and "packs of 2" in grid.detail


def test_a_diverging_run_diverges_alone(data, tmp_path):
    """NaN parameters in one run of a pack reach no other run: it diverges, the other trains as it would alone."""
    a, b = config(data, 0, {"variant": "fixmatch"}, epochs=1), config(data, 1, {"variant": "flexmatch", "tau_lb": 0.5},
                                                                       epochs=1)
    for name, c in (("a", a), ("b", b)):
        train(c, tmp_path / "pack" / name, progress=False)
    ckpt_path = tmp_path / "pack" / "b" / "checkpoint.pt"
    ckpt = torch.load(ckpt_path, weights_only=True)
    ckpt["model"] = {k: torch.full_like(v, float("nan")) for k, v in ckpt["model"].items()}
    torch.save(ckpt, ckpt_path)
    (tmp_path / "pack" / "b" / "result.json").unlink()  # so that the run is continued, not taken as done
    longer = [c.model_copy(update={"epochs": 2}) for c in (a, b)]
    results, _ = train_pack(longer, [tmp_path / "pack" / "a", tmp_path / "pack" / "b"])
    assert results[1]["status"] == "diverged" and results[1]["diverged_epoch"] == 2
    train(longer[0], tmp_path / "alone", progress=False)
    assert_close_runs(tmp_path / "alone", tmp_path / "pack" / "a")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_no_host_sync_in_the_packed_step_on_cuda():
    variants = [v for _, v, _ in CASES]
    lrn = []
    for i, ssl in enumerate(variants):
        cfg = config("unused", i, ssl, train_size=None, device="cuda")
        torch.manual_seed(i)
        lrn.append(Learner.create(cfg, ConvSAC(cfg.network).cuda(), (16, 16), 8))
    pk = PackedLearner(lrn)
    p, b, dev = len(variants), 4, torch.device("cuda")
    gens = [torch.Generator(device=dev).manual_seed(r) for r in range(p)]
    idx = torch.randint(0, 8, (p * b,), device=dev)
    batch = Batch(torch.rand(p * b, 7, 16, 16, device=dev), torch.randint(0, 16, (p * b, 2), device=dev),
                  torch.rand(p * b, 3, device=dev) - 0.5, torch.randint(0, 2, (p * b,), device=dev).float(), idx)
    packed_step(pk, batch, [draw_run(x.cfg, b, (16, 16), gens[r], x.labeler is not None, dev) for r, x in enumerate(lrn)])
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        for _ in range(2):
            draws = [draw_run(x.cfg, b, (16, 16), gens[r], x.labeler is not None, dev) for r, x in enumerate(lrn)]
            packed_step(pk, batch, draws)
    finally:
        torch.cuda.set_sync_debug_mode("default")


def test_runs_with_a_shorter_last_batch_pack_together(data, tmp_path):
    """10 attempts at batch 4: every epoch ends with a batch of 2, in both runs at the same step."""
    cfgs = [config(data, 0, {"variant": "fixmatch"}, 10), config(data, 1, {"variant": "freematch", "topk": 5}, 10)]
    for i, c in enumerate(cfgs):
        train(c, tmp_path / "alone" / str(i), progress=False)
    results, _ = train_pack(cfgs, [tmp_path / "packed" / str(i) for i in range(2)])
    assert [r["status"] for r in results] == ["ok", "ok"]
    for i in range(2):
        assert_close_runs(tmp_path / "alone" / str(i), tmp_path / "packed" / str(i))
