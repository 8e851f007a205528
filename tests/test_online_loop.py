"""Online learning end to end on a tiny cell: run directory, determinism, resume after an interruption."""

from __future__ import annotations

import json

import pytest
import torch

from sslbench.online.config import OnlineConfig

NET = {"widths": [4, 8], "embed_dim": 8, "head_hidden": 8}


@pytest.fixture(scope="module")
def warm_start(tmp_path_factory):
    """A pretrained checkpoint: 1 epoch of dense pretraining on a tiny synthetic dataset with ground truth."""
    from sslbench.dataset import make_synthetic_dataset
    from sslbench.train.pretrain import PretrainConfig, pretrain

    root = tmp_path_factory.mktemp("warm")
    data = make_synthetic_dataset(root / "offline", episodes=2, attempts_per_episode=2, resolution=32, seed=0,
                                  with_gt=True)
    ckpt = root / "pretrain.pt"
    pretrain(PretrainConfig(data=str(data), out=str(ckpt), epochs=1, network=NET), progress=False)
    return ckpt


def tiny(ckpt, **kw) -> OnlineConfig:
    base = dict(init=str(ckpt), bins=2, max_attempts_per_bin=3, train_steps_per_attempt=1, replay_capacity=4,
                threads=1, exploration={"epsilon": 0.3},
                sim={"objects": "4-5", "resolution": 32, "camera_width": 160, "camera_height": 120},
                augment={"weak_shift_px": 2.5, "strong_shift_px": 7.5},
                ssl={"variant": "flexmatch", "tau": 0.95, "tau_lb": 0.9, "soft": True, "contextual": True})
    base.update(kw)
    return OnlineConfig(**base)


def lines(run_dir) -> list[dict]:
    rows = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
    for r in rows:
        r.pop("wall_time_s")
    return rows


def weights(run_dir) -> dict:
    return torch.load(run_dir / "checkpoint.pt", weights_only=True)["model"]


@pytest.fixture(scope="module")
def reference(warm_start, tmp_path_factory):
    from sslbench.online.loop import run_online

    out = tmp_path_factory.mktemp("ref") / "run"
    return out, run_online(tiny(warm_start), out, progress=False)


def test_run_directory_contents(reference, warm_start):
    from sslbench.dataset import DatasetStore

    out, res = reference
    assert res["kind"] == "online" and res["status"] == "ok"
    assert res["bins"] == 2 and 1 <= res["attempts"] <= 6
    assert 0.0 <= res["success_rate"] <= 1.0 and res["bin_completion_rate"] in (0.0, 0.5, 1.0)
    assert res["train_steps"] == res["attempts"]  # 1 step per attempt
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["kind"] == "online" and cfg["ssl"]["variant"] == "flexmatch" and cfg["ssl"]["soft"] is True
    assert cfg["network"]["widths"] == NET["widths"]  # resolved from the checkpoint
    rows = lines(out)
    assert [r["bins_done"] for r in rows] == [1, 2]
    assert rows[-1]["step"] == res["attempts"] == sum(r["bin_attempts"] for r in rows)
    for r in rows:
        assert {"step", "trailing_success_rate", "trailing_bin_completion_rate", "bins_done"} <= set(r)
        assert r["pseudo_label_fraction"] is not None
    successes = sum(r["bin_successes"] for r in rows)
    assert res["success_rate"] == pytest.approx(successes / res["attempts"])
    assert (out / "logs" / "episode_00000.mcap").is_file() and (out / "logs" / "episode_00001.mcap").is_file()
    store = DatasetStore.open(out / "dataset")  # every attempt went through the logger and is ingestable
    assert store.num_attempts == res["attempts"] and store.num_episodes == 2
    assert sum(store.attempt(i).reward for i in range(store.num_attempts)) == successes
    init = torch.load(warm_start, weights_only=True)["ema"]
    after = weights(out)
    assert any(not torch.equal(init[k], after[k]) for k in init)  # the network learned online


def test_same_seed_same_run_other_seed_differs(reference, warm_start, tmp_path):
    from sslbench.online.loop import run_online

    out, res = reference
    again = run_online(tiny(warm_start), tmp_path / "again", progress=False)
    assert lines(tmp_path / "again") == lines(out)
    assert {k: v for k, v in again.items() if k not in ("wall_time_s", "dataset")} == \
        {k: v for k, v in res.items() if k not in ("wall_time_s", "dataset")}
    a, b = weights(out), weights(tmp_path / "again")
    assert all(torch.equal(a[k], b[k]) for k in a)
    run_online(tiny(warm_start, seed=1, dataset=False), tmp_path / "seed1", progress=False)
    c = weights(tmp_path / "seed1")
    assert any(not torch.equal(a[k], c[k]) for k in a)


def test_resume_after_interruption_gives_the_same_result(reference, warm_start, tmp_path, monkeypatch):
    from sslbench.online import loop

    out, res = reference
    real = loop.run_bin

    def interrupted(ccfg, index, cap, policy, on_attempt):
        def hook(obs, choice, pick):
            on_attempt(obs, choice, pick)  # the interruption comes after this attempt's training
            if index == 1:
                raise KeyboardInterrupt
        return real(ccfg, index, cap, policy, hook)

    monkeypatch.setattr(loop, "run_bin", interrupted)
    with pytest.raises(KeyboardInterrupt):
        loop.run_online(tiny(warm_start), tmp_path / "run", progress=False)
    assert not (tmp_path / "run" / "result.json").exists()
    assert [r["bins_done"] for r in lines(tmp_path / "run")] == [1]
    monkeypatch.setattr(loop, "run_bin", real)
    resumed = loop.run_online(tiny(warm_start), tmp_path / "run", progress=False)
    assert lines(tmp_path / "run") == lines(out)
    assert resumed["success_rate"] == res["success_rate"] and resumed["attempts"] == res["attempts"]
    a, b = weights(out), weights(tmp_path / "run")
    assert all(torch.equal(a[k], b[k]) for k in a)
    again = loop.run_online(tiny(warm_start), tmp_path / "run", progress=False)  # finished: returned as is
    assert again == resumed


def test_resume_refuses_other_settings(reference, warm_start):
    from sslbench.errors import UserError
    from sslbench.online.loop import run_online

    out, _ = reference
    with pytest.raises(UserError, match="different 'ssl'"):
        run_online(tiny(warm_start, ssl={"variant": "on"}), out, progress=False)


def test_network_other_than_the_checkpoint_is_refused(warm_start, tmp_path):
    from sslbench.errors import UserError
    from sslbench.online.loop import run_online

    with pytest.raises(UserError, match="network differs"):
        run_online(tiny(warm_start, network={"widths": [8, 16]}), tmp_path / "x", progress=False)


def test_replay_buffer_is_a_fifo_ring_and_samples_by_seed():
    from sslbench.online.buffer import ReplayBuffer

    buf = ReplayBuffer(3, (4, 4))
    for i in range(5):
        slot = buf.add(torch.full((7, 4, 4), float(i)), (i, 0), [0.0, 0.0, float(i)], i % 2)
        assert slot == i % 3
    assert len(buf) == 3
    assert buf.states[:, 0, 0, 0].tolist() == [3.0, 4.0, 2.0]  # attempts 3, 4 replaced 0, 1
    b1 = buf.sample(8, torch.Generator().manual_seed(0))
    b2 = buf.sample(8, torch.Generator().manual_seed(0))
    assert torch.equal(b1.index, b2.index) and b1.index.max() < 3
    assert torch.equal(b1.states[:, 0, 0, 0], buf.states[b1.index, 0, 0, 0])
    assert torch.equal(b1.rewards, buf.rewards[b1.index])
    copy = ReplayBuffer(3, (4, 4))
    copy.load_state_dict(buf.state_dict())
    assert copy.added == 5 and torch.equal(copy.states, buf.states) and torch.equal(copy.actions, buf.actions)


def test_online_loop_honours_sim_robot_panda(warm_start, tmp_path, monkeypatch):
    """``sim.robot: panda`` reaches the simulated cell of every bin (its logs say so); the default stays out
    of config.json, as before the setting existed."""
    from sslbench.dataset import DatasetStore
    from sslbench.online.loop import run_online
    from sslbench.sim import panda

    loads = []
    real = panda.load_panda

    def counting(client, bin_id):
        loads.append(client)
        return real(client, bin_id)

    monkeypatch.setattr(panda, "load_panda", counting)
    sim = {"objects": "4-5", "resolution": 32, "camera_width": 160, "camera_height": 120, "robot": "panda"}
    res = run_online(tiny(warm_start, sim=sim), tmp_path / "panda", progress=False)
    assert res["status"] == "ok" and len(loads) == 2  # one arm per bin
    assert json.loads((tmp_path / "panda" / "config.json").read_text())["sim"]["robot"] == "panda"
    store = DatasetStore.open(tmp_path / "panda" / "dataset")
    assert store.meta.source.generator["robot"] == "panda" and store.num_attempts == res["attempts"]
    reasons = {store.attempt(i).extras["reason"] for i in range(store.num_attempts)}
    from sslbench.sim.suction import PICK_REASONS

    assert reasons <= set(PICK_REASONS)
    loads.clear()
    run_online(tiny(warm_start, dataset=False), tmp_path / "floating", progress=False)
    assert loads == [] and "robot" not in json.loads((tmp_path / "floating" / "config.json").read_text())["sim"]


def test_sim_robot_is_validated(warm_start):
    from sslbench.config import validate
    from sslbench.errors import UserError

    with pytest.raises(UserError, match="sim.robot"):
        validate(OnlineConfig, {"init": str(warm_start), "sim": {"robot": "ur5"}})
    with pytest.raises(UserError, match="camera_height"):
        validate(OnlineConfig, {"init": str(warm_start), "sim": {"robot": "panda", "camera_height": 400}})
