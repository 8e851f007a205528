"""train(): run directory, determinism, resume, divergence, failure; evaluation with negatives."""

import json

import pytest
import torch

from sslbench.dataset import load_split, make_split, make_synthetic_dataset
from sslbench.errors import UserError
from sslbench.model import ConvSAC, load_policy
from sslbench.train import TrainConfig, train
from sslbench.train import evaluate as evaluate_mod
from sslbench.train import losses as losses_mod

NET = {"widths": [8, 16], "embed_dim": 8, "head_hidden": 8}
AUG = {"weak_shift_px": 1.0, "strong_shift_px": 3.0}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "ds.zarr"
    make_synthetic_dataset(path, episodes=6, attempts_per_episode=4, resolution=16, seed=0)
    make_split(path, train=16, eval=8, seed=0, negatives_per_image=4)
    return str(path)


def cfg(data, **kw):
    base = {"data": data, "epochs": 3, "seed": 0, "network": NET, "augment": AUG}
    return TrainConfig.model_validate({**base, **kw})


def metrics(run):
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    for x in lines:
        x.pop("wall_time_s")
    return lines


def test_run_directory_and_contract_keys(data, tmp_path):
    run = tmp_path / "run"
    res = train(cfg(data), run, progress=False)
    assert res["status"] == "ok" and res["epochs"] == 3 and res["train_size"] == 16
    for key in ("eval_mse", "eval_mse_attempts", "eval_mse_negatives", "eval_bce", "epochs", "status",
                "diverged_epoch", "reason", "pseudo_label_fraction_first", "pseudo_label_fraction_last",
                "train_size", "wall_time_s", "device"):
        assert key in res
    assert json.loads((run / "result.json").read_text()) == res
    resolved = json.loads((run / "config.json").read_text())
    assert resolved["ssl"]["variant"] == "on" and resolved["optim"]["lr"] == 1e-4
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [x["epoch"] for x in lines] == [1, 2, 3]
    for key in ("critic_loss", "actor_loss", "critic_loss_u", "actor_loss_u", "eval_mse", "eval_mse_attempts",
                "eval_mse_negatives", "eval_bce", "pseudo_label_fraction", "wall_time_s"):
        assert key in lines[0]
    raw = torch.load(run / "checkpoint.pt", weights_only=True)
    assert raw["epoch"] == 3 and "critic_opt" in raw
    q, euler = load_policy(run / "checkpoint.pt")(
        torch.zeros(16, 16, 3, dtype=torch.uint8).numpy(), torch.zeros(16, 16).numpy(),
        torch.tensor([0.0, 0.0, 1.0]).expand(16, 16, 3).numpy())
    assert q.shape == (16, 16) and euler.shape == (16, 16, 3)


def test_same_seed_same_numbers_other_seed_differs(data, tmp_path):
    c = cfg(data, epochs=2, ssl={"variant": "freematch"})
    train(c, tmp_path / "a", progress=False)
    train(c, tmp_path / "b", progress=False)
    train(c.model_copy(update={"seed": 1}), tmp_path / "c", progress=False)
    assert metrics(tmp_path / "a") == metrics(tmp_path / "b")
    assert metrics(tmp_path / "a") != metrics(tmp_path / "c")


def test_killed_run_resumes_to_the_same_numbers(data, tmp_path, monkeypatch):
    c = cfg(data, epochs=3, ssl={"variant": "flexmatch", "tau": 0.6, "contextual": True})
    full = train(c, tmp_path / "full", progress=False)

    real = evaluate_mod.evaluate
    calls = {"n": 0}

    def killed_in_epoch_2(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(evaluate_mod, "evaluate", killed_in_epoch_2)
    with pytest.raises(KeyboardInterrupt):
        train(c, tmp_path / "resumed", progress=False)
    monkeypatch.setattr(evaluate_mod, "evaluate", real)
    assert len(metrics(tmp_path / "resumed")) == 1
    resumed = train(c, tmp_path / "resumed", progress=False)
    assert metrics(tmp_path / "resumed") == metrics(tmp_path / "full")
    for key in ("eval_mse", "eval_mse_attempts", "eval_mse_negatives", "eval_bce", "pseudo_label_fraction_last"):
        assert resumed[key] == full[key]
    assert resumed["resumed_with_changes"] == full["resumed_with_changes"] == []  # same device and threads
    # a finished run is not trained again; a longer --epochs continues it
    assert train(c, tmp_path / "resumed", progress=False)["epochs"] == 3
    assert train(c.model_copy(update={"epochs": 4}), tmp_path / "resumed", progress=False)["epochs"] == 4


def test_resume_on_other_threads_is_recorded(data, tmp_path):
    """device / threads may change on resume, but that can change the numbers: result.json says so."""
    run = tmp_path / "r"
    before = torch.get_num_threads()
    try:
        first = train(cfg(data, epochs=1), run, progress=False)
        assert first["resumed_with_changes"] == []
        second = train(cfg(data, epochs=2, threads=1), run, progress=False)
        change = {"epoch": 1, "key": "threads", "from": None, "to": 1}
        assert second["epochs"] == 2 and second["resumed_with_changes"] == [change]
        assert json.loads((run / "result.json").read_text())["resumed_with_changes"] == [change]
        # kept by the checkpoint; a further resume on the same settings adds nothing
        assert train(cfg(data, epochs=3, threads=1), run, progress=False)["resumed_with_changes"] == [change]
    finally:
        torch.set_num_threads(before)


def test_other_config_in_same_run_dir_is_a_user_error(data, tmp_path):
    train(cfg(data, epochs=1), tmp_path / "r", progress=False)
    with pytest.raises(UserError, match="different 'seed'"):
        train(cfg(data, epochs=1, seed=5), tmp_path / "r", progress=False)


def test_nan_loss_is_diverged_not_a_crash(data, tmp_path, monkeypatch):
    real = losses_mod.labeled_critic_loss
    calls = {"n": 0}

    def nan_from_epoch_2(q, r, w=None):  # 16 samples / batch 4 = 4 steps per epoch
        calls["n"] += 1
        loss = real(q, r, w)
        return loss * float("nan") if calls["n"] > 4 else loss

    monkeypatch.setattr(losses_mod, "labeled_critic_loss", nan_from_epoch_2)
    res = train(cfg(data), tmp_path / "d", progress=False)
    assert res["status"] == "diverged" and res["diverged_epoch"] == 2 and res["epochs"] == 1
    assert json.loads((tmp_path / "d" / "result.json").read_text())["status"] == "diverged"


def test_exception_is_recorded_as_failed(data, tmp_path, monkeypatch):
    def broken(*a, **k):
        raise RuntimeError("evaluation exploded")

    monkeypatch.setattr(evaluate_mod, "evaluate", broken)
    res = train(cfg(data, epochs=1), tmp_path / "f", progress=False)
    assert res["status"] == "failed" and "evaluation exploded" in res["reason"]


def test_user_errors_write_nothing(data, tmp_path):
    with pytest.raises(UserError):
        train(cfg(str(tmp_path / "nope.zarr")), tmp_path / "x", progress=False)
    with pytest.raises(UserError, match="cannot take"):
        train(cfg(data, train_size=1000), tmp_path / "x", progress=False)
    with pytest.raises(UserError, match="checkpoint not found"):
        train(cfg(data, init=str(tmp_path / "none.pt")), tmp_path / "x", progress=False)
    assert not (tmp_path / "x").exists()


def test_evaluate_matches_per_query_computation(data):
    torch.manual_seed(0)
    net = ConvSAC(TrainConfig(data=data, network=NET).network).eval()
    split = load_split(data, "eval")
    assert split.neg_image.numel() > 0
    got = evaluate_mod.evaluate(net, split, "cpu", batch_size=3)  # batches that split the negatives
    errs_att, errs_neg = [], []
    with torch.no_grad():
        def q_at(i, px, a):
            emb = net.encode(split.states[i:i + 1])
            amap = a.view(1, 3, 1, 1).expand(1, 3, *emb.shape[-2:])
            return net.critic(emb, amap)[0, px[0], px[1]]
        for i in range(len(split)):
            errs_att.append((q_at(i, split.pixels[i], split.actions[i]) - split.rewards[i]) ** 2)
        for j in range(split.neg_image.numel()):
            errs_neg.append(q_at(int(split.neg_image[j]), split.neg_pixels[j], split.neg_actions[j]) ** 2)
    att, neg = torch.stack(errs_att), torch.stack(errs_neg)
    assert got["eval_mse_attempts"] == pytest.approx(float(att.mean()), rel=1e-5)
    assert got["eval_mse_negatives"] == pytest.approx(float(neg.mean()), rel=1e-5)
    assert got["eval_mse"] == pytest.approx(float(torch.cat([att, neg]).mean()), rel=1e-5)


def test_constant_predictor_baselines(data):
    split = load_split(data, "eval")
    train_rewards = torch.tensor([1.0, 0.0, 0.0, 0.0])  # success rate 0.25
    targets = torch.cat([split.rewards, torch.zeros(split.neg_image.numel())])
    rate, best = evaluate_mod.constant_predictor_mse(train_rewards, split)
    assert rate == pytest.approx(float(((targets - 0.25) ** 2).mean()))
    p = float(targets.mean())
    assert best == pytest.approx(p * (1 - p), abs=1e-6) and best <= rate


def test_tensorboard_tracking_gets_each_epoch_and_leaves_the_run_id(data, tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from sslbench.runner.store import run_id

    run = tmp_path / "run"
    res = train(cfg(data, tracking="tensorboard"), run, progress=False)
    assert res["status"] == "ok"
    acc = EventAccumulator(str(run / "tensorboard"))
    acc.Reload()
    mse = acc.Scalars("eval_mse")
    assert [e.step for e in mse] == [1, 2, 3]
    assert mse[-1].value == pytest.approx(res["eval_mse"], rel=1e-6)
    assert run_id(cfg(data, tracking="tensorboard"), "fp") == run_id(cfg(data), "fp")
    # tracking is no change to the run: resuming without it finds the run done
    assert train(cfg(data), run, progress=False)["eval_mse"] == res["eval_mse"]
    assert not (tmp_path / "plain").exists()
    train(cfg(data, epochs=1), tmp_path / "plain", progress=False)
    assert not (tmp_path / "plain" / "tensorboard").exists()


def test_cpu_training_flushes_denormals():
    """resolve_device('cpu') turns on flush-to-zero: long runs grew denormal weights and Adam moments that made
    each CPU step 10x slower (docs/learning.md)."""
    from sslbench.train.loop import resolve_device

    if not torch.set_flush_denormal(False):  # off (earlier tests in this process turned it on)
        pytest.skip("this CPU has no flush-to-zero mode")
    tiny = torch.tensor([1e-39], dtype=torch.float32)  # a denormal float32, made while the mode is off
    assert (tiny * 1.0).item() > 0.0  # kept while the mode is off
    resolve_device("cpu")
    assert (tiny * 1.0).item() == 0.0 and (torch.tensor([1e-30]) * 1.0).item() == pytest.approx(1e-30)


def test_an_anchored_run_logs_its_anchor_term_per_epoch(data, tmp_path):
    """With optim.anchor_weight each metrics line has anchor_loss (L^a before its weight, the epoch's mean);
    a run without it has no such key."""
    warm = tmp_path / "warm"
    train(cfg(data, epochs=1), warm, progress=False)
    assert all("anchor_loss" not in line for line in metrics(warm))
    run = tmp_path / "anchored"
    train(cfg(data, init=str(warm / "checkpoint.pt"), optim={"anchor_weight": 5.0, "lr": 3e-3}), run, progress=False)
    lines = metrics(run)
    assert len(lines) == 3 and all(0.0 < line["anchor_loss"] < 10.0 for line in lines)
    assert lines[0]["anchor_loss"] != lines[-1]["anchor_loss"]
