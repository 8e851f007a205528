"""SSL variants through ``sslbench.train.train`` on a tiny synthetic dataset: Table I's grid trains,
result.json records the pseudo-label fractions, the curriculum state survives a resume."""

from __future__ import annotations

import itertools
import json
import shutil
from pathlib import Path

import pytest
import torch

from sslbench.dataset import make_synthetic_dataset, make_split
from sslbench.ssl import build_pseudo_labeler
from sslbench.train import TrainConfig, train

TINY_NET = {"widths": [8, 16], "embed_dim": 8, "head_hidden": 8}


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("ssl_train") / "ds"
    make_synthetic_dataset(path, episodes=4, attempts_per_episode=3, resolution=16, seed=0)
    make_split(path, train=9, eval=3, seed=0, negatives_per_image=4)
    return str(path)


def config(data: str, epochs: int = 1, train_size: int | None = None, **ssl) -> TrainConfig:
    return TrainConfig(data=data, epochs=epochs, seed=0, threads=1, network=TINY_NET, train_size=train_size,
                       optim={"lr": 1e-3}, ssl=ssl)


def table_one() -> list[dict]:
    """ON, FixMatch, and FlexMatch / FreeMatch x lower bound x soft x contextual x top-k (paper, Table I)."""
    grid = [{"variant": "on"}, {"variant": "fixmatch", "tau": 0.95}]
    for variant, lb, soft, ctx, k in itertools.product(("flexmatch", "freematch"), (0.5, 0.7, 0.9),
                                                       (False, True), (False, True), (5, 100, None)):
        grid.append({"variant": variant, "tau_lb": lb, "soft": soft, "contextual": ctx, "topk": k})
    return grid


def test_every_table_one_variant_trains(data, tmp_path):
    grid = table_one()
    assert len(grid) == 74
    for i, ssl in enumerate(grid):
        out = tmp_path / f"run{i}"
        res = train(config(data, train_size=4, **ssl), out, progress=False)  # one step per epoch
        full_low = ssl.get("tau_lb") == 0.5 and ssl.get("topk") is None
        assert res["status"] in (("ok", "diverged") if full_low else ("ok",)), (ssl, res)
        on_disk = json.loads((out / "result.json").read_text())
        assert on_disk["status"] == res["status"]
        if ssl["variant"] == "on":
            assert on_disk["pseudo_label_fraction_first"] is None
            continue
        first, last = on_disk["pseudo_label_fraction_first"], on_disk["pseudo_label_fraction_last"]
        if res["status"] == "ok":
            assert 0.0 <= first <= 1.0 and 0.0 <= last <= 1.0, (ssl, on_disk)
            line = json.loads((out / "metrics.jsonl").read_text().splitlines()[-1])
            assert line["pseudo_label_fraction"] == last
        if ssl.get("tau_lb") == 0.5 and ssl["variant"] == "flexmatch" and res["status"] == "ok":
            # FlexMatch's warm-up starts every threshold at 0, so tau_lb 0.5 accepts every pixel
            assert first == 1.0


def _numbers(out: Path) -> list[dict]:
    lines = [json.loads(s) for s in (out / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in line.items() if k != "wall_time_s"} for line in lines]


def test_resume_continues_the_curriculum_identically(data, tmp_path):
    # tau 0.51: the untrained network's confidences lie just above 0.5, so the thresholds that the
    # counted memory raises (up to 0.51) reject pixels that a fresh memory (thresholds 0) accepts
    ssl = {"variant": "flexmatch", "contextual": True, "soft": True, "tau": 0.51}
    straight, resumed, reset = tmp_path / "straight", tmp_path / "resumed", tmp_path / "reset"
    train(config(data, 2, **ssl), straight, progress=False)
    train(config(data, 1, **ssl), resumed, progress=False)
    shutil.copytree(resumed, reset)
    train(config(data, 2, **ssl), resumed, progress=False)
    assert _numbers(resumed) == _numbers(straight)
    a = torch.load(straight / "checkpoint.pt", weights_only=True)
    b = torch.load(resumed / "checkpoint.pt", weights_only=True)
    assert torch.equal(a["labeler"]["flexmatch_memory"], b["labeler"]["flexmatch_memory"])
    assert (a["labeler"]["flexmatch_memory"] >= 0).any()  # the curriculum counted something

    # the same resume with the curriculum state forgotten ends differently: the test can fail
    ckpt = torch.load(reset / "checkpoint.pt", weights_only=True)
    fresh = build_pseudo_labeler(config(data, **ssl).ssl, (16, 16), 9)
    ckpt["labeler"] = fresh.state_dict()
    torch.save(ckpt, reset / "checkpoint.pt")
    train(config(data, 2, **ssl), reset, progress=False)
    assert _numbers(reset)[0] == _numbers(straight)[0]
    assert _numbers(reset)[1]["pseudo_label_fraction"] != _numbers(straight)[1]["pseudo_label_fraction"]
    assert _numbers(reset)[1]["critic_loss_u"] != _numbers(straight)[1]["critic_loss_u"]


@pytest.mark.parametrize("variant", ["flexmatch", "freematch"])
def test_low_lower_bound_with_full_pseudo_labels_never_crashes(data, tmp_path, variant):
    cfg = TrainConfig(data=data, epochs=2, seed=0, threads=1, network=TINY_NET, optim={"lr": 0.5},
                      ssl={"variant": variant, "tau_lb": 0.5, "topk": None, "unlabeled_weight": 10.0})
    res = train(cfg, tmp_path / variant, progress=False)
    assert res["status"] in ("ok", "diverged"), res
    if res["status"] == "diverged":
        assert res["diverged_epoch"] in (1, 2) and res["reason"]
