"""User errors of training and the online Agent: one clear error, and nothing written that blocks the retry.

Tiny sizes: 16x16 stores, a [4, 8] network, 1 epoch."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from sslbench.errors import UserError

NET = {"widths": [4, 8], "embed_dim": 8, "head_hidden": 8}
TINY_YAML = "epochs: 1\nnetwork:\n  widths: [4, 8]\n  embed_dim: 8\n  head_hidden: 8\n"
AGENT = dict(seed=0, threads=1, max_attempts_per_bin=3, train_steps_per_attempt=1, replay_capacity=4,
             optim={"batch_size": 2})


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """``ds.zarr`` (split), ``tiny.yaml`` (1 epoch) and ``warm.pt`` (a 1-epoch warm start)."""
    from sslbench.dataset import make_split, make_synthetic_dataset
    from sslbench.train.pretrain import PretrainConfig, pretrain

    root = tmp_path_factory.mktemp("user-errors")
    ds = make_synthetic_dataset(root / "ds.zarr", episodes=2, attempts_per_episode=3, resolution=16, seed=0)
    make_split(ds, train=3, eval=3, seed=0, negatives_per_image=1)
    (root / "tiny.yaml").write_text(TINY_YAML)
    gt = make_synthetic_dataset(root / "gt.zarr", episodes=1, attempts_per_episode=2, resolution=16, seed=1,
                                with_gt=True)
    pretrain(PretrainConfig(data=str(gt), out=str(root / "warm.pt"), epochs=1, network=NET), progress=False)
    return root


def files(path) -> list[str]:
    return sorted(str(p.relative_to(path)) for p in path.rglob("*"))


def new_agent(data, out, **kw):
    from sslbench.online import Agent
    from sslbench.sim.camera import make_camera
    from sslbench.sim.cell import bin_bounds

    return Agent.from_checkpoint(data / "warm.pt", out=out, camera=make_camera(64, 48), bounds=bin_bounds(),
                                 resolution=16, **{**AGENT, **kw})


def frames():
    """A 64x48 frame of the empty bin floor (the camera looks down from 0.6 m)."""
    return np.zeros((48, 64, 3), np.uint8), np.full((48, 64), 0.6, np.float32)


def fail_learner(monkeypatch):
    """Learner.create fails (as a bad setting the config cannot see would make it)."""
    from sslbench.train.step import Learner

    def broken(*args, **kwargs):
        raise ValueError("no learner")

    monkeypatch.setattr(Learner, "create", broken)


# -- Agent --------------------------------------------------------------------------------------------

def test_agent_resume_with_a_bad_device_or_threads_leaves_the_run_as_it_was(data, tmp_path):
    from sslbench.online import Agent

    run = tmp_path / "run"
    new_agent(data, run).close()
    before = (run / "agent.json").read_bytes()
    with pytest.raises(UserError, match="unknown device 'tpu'"):
        Agent.resume(run, device="tpu")
    with pytest.raises(UserError, match=r"Agent.resume: threads: Input should be greater than or equal to 1"):
        Agent.resume(run, threads=0)
    assert (run / "agent.json").read_bytes() == before
    Agent.resume(run).close()  # a plain resume still works (examples/robot_cell.py's)


def test_agent_resume_that_fails_to_build_keeps_agent_json(data, tmp_path, monkeypatch):
    from sslbench.online import Agent

    run = tmp_path / "run"
    new_agent(data, run).close()
    before = (run / "agent.json").read_bytes()
    fail_learner(monkeypatch)
    with pytest.raises(ValueError, match="no learner"):
        Agent.resume(run, threads=2)
    assert (run / "agent.json").read_bytes() == before  # still threads 1


@pytest.mark.parametrize("kw,message", [
    ({"device": "tpu"}, "unknown device 'tpu'"),
    ({"device": "cuda:7"}, "device 'cuda:7' requested but"),
    ({"optim": {"batch_size": -2}}, "optim.batch_size: Input should be greater than or equal to 1"),
    ({"optim": {"lr": -1}}, "optim.lr: Input should be greater than 0"),
])
def test_agent_from_checkpoint_that_fails_leaves_nothing(data, tmp_path, kw, message):
    out = tmp_path / "new"
    with pytest.raises(UserError, match=message):
        new_agent(data, out, **kw)
    assert not out.exists()
    new_agent(data, out).close()  # the corrected retry is not "already holds an agent run"
    assert (out / "agent.json").is_file()


def test_agent_from_checkpoint_writes_agent_json_only_once_built(data, tmp_path, monkeypatch):
    out = tmp_path / "new"
    fail_learner(monkeypatch)
    with pytest.raises(ValueError, match="no learner"):
        new_agent(data, out)
    assert not out.exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match="no learner"):
        new_agent(data, empty)
    assert empty.is_dir() and files(empty) == []  # the user's own empty directory stays


def test_agent_act_refuses_a_depth_frame_without_finite_values(data, tmp_path):
    color, depth = frames()
    with new_agent(data, tmp_path / "run") as agent:
        with pytest.raises(UserError, match="begin_bin: depth has no finite value"):
            agent.begin_bin(color, np.full_like(depth, np.nan))
        agent.begin_bin(color, depth)
        for bad in (np.nan, np.inf):
            with pytest.raises(UserError, match=r"act: depth has no finite value \(all NaN or inf\)"):
                agent.act(color, np.full_like(depth, bad))
        holes = depth.copy()
        holes[:10] = np.nan  # a real depth camera's holes are fine
        g = agent.act(color, holes)
        assert np.isfinite(g.point).all()


def test_agent_train_and_start_training_take_a_whole_number(data, tmp_path):
    with new_agent(data, tmp_path / "run") as agent:
        with pytest.raises(UserError, match=r"train\(steps\) takes a whole number, got 'x'"):
            agent.train("x")
        with pytest.raises(UserError, match=r"train\(steps\) takes a whole number, got \[1\]"):
            agent.train([1])
        with pytest.raises(UserError, match=r"start_training\(ratio\) takes a whole number, got 'x'"):
            agent.start_training("x")
        assert agent.train(1) == 0  # still fine: the buffer is empty


# -- OptimConfig ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("optim,message", [
    ({"lr": -1}, "optim.lr: Input should be greater than 0"),
    ({"lr": 0}, "optim.lr: Input should be greater than 0"),
    ({"lr": math.nan}, "optim.lr: Input should be greater than 0"),
    ({"batch_size": 0}, "optim.batch_size: Input should be greater than or equal to 1"),
    ({"batch_size": -4}, "optim.batch_size: Input should be greater than or equal to 1"),
    ({"weight_decay": -1e-4}, "optim.weight_decay: Input should be greater than or equal to 0"),
    ({"ema_momentum": 1.5}, "optim.ema_momentum: Input should be less than or equal to 1"),
    ({"ema_momentum": -0.1}, "optim.ema_momentum: Input should be greater than or equal to 0"),
    ({"betas": [0.9, 1.0]}, "optim.betas.1: Input should be less than 1"),
    ({"betas": [-0.1, 0.999]}, "optim.betas.0: Input should be greater than or equal to 0"),
    ({"actor_lr": -1}, "optim.actor_lr: Input should be greater than or equal to 0"),
])
def test_optim_numbers_are_range_checked(optim, message):
    from sslbench.config import validate
    from sslbench.train.config import TrainConfig

    with pytest.raises(UserError, match=message):
        validate(TrainConfig, {"data": "d", "optim": optim})


def test_optim_limits_keep_the_values_in_use_and_the_dump():
    from sslbench.train.config import OptimConfig

    assert OptimConfig().model_dump(mode="json") == {
        "lr": 1e-4, "actor_lr": None, "betas": [0.9, 0.999], "weight_decay": 1e-4, "batch_size": 4,
        "ema_momentum": 0.99, "alpha": 0.01, "target_entropy": None, "alpha_init": 0.01, "alpha_lr": 1e-4}
    edge = OptimConfig(actor_lr=0, weight_decay=0, batch_size=1, ema_momentum=1, betas=(0, 0.5))
    assert edge.actor_lr == 0 and edge.ema_momentum == 1 and edge.betas == (0, 0.5)  # 0 freezes the actor


# -- sslbench train ------------------------------------------------------------------------------------

def test_train_negative_lr_is_one_line_and_the_fixed_rerun_runs(data, tmp_path, cli):
    neg = tmp_path / "neglr.yaml"
    neg.write_text(TINY_YAML + "optim:\n  lr: -1\n")
    out = tmp_path / "R"
    code, _, err = cli("train", str(data / "ds.zarr"), "--config", str(neg), "--out", str(out), "--quiet")
    assert code == 2 and err.strip().splitlines() == [err.strip()] and "optim.lr" in err, err
    assert "Traceback" not in err and not out.exists()
    code, _, err = cli("train", str(data / "ds.zarr"), "--config", str(data / "tiny.yaml"), "--out", str(out),
                       "--quiet")
    assert code == 0, err
    assert json.loads((out / "result.json").read_text())["status"] == "ok"


def test_train_writes_config_json_only_after_the_learner_exists(data, tmp_path, monkeypatch):
    from sslbench.train.config import TrainConfig
    from sslbench.train.loop import Run, open_run

    cfg = TrainConfig(data=str(data / "ds.zarr"), epochs=1, network=NET)
    out = tmp_path / "R"
    with monkeypatch.context() as m:
        fail_learner(m)
        with pytest.raises(ValueError, match="no learner"):
            open_run(cfg, out)
    assert not out.exists()
    assert isinstance(open_run(cfg.model_copy(update={"optim": cfg.optim.model_copy(update={"lr": 1e-3})}), out),
                      Run)  # another optim is no "run with a different 'optim'"
    assert (out / "config.json").is_file()


def test_train_refuses_a_dataset_store_as_out(data, tmp_path, cli):
    import shutil

    store = tmp_path / "other.zarr"
    shutil.copytree(data / "ds.zarr", store)
    before = files(store)
    code, _, err = cli("train", str(data / "ds.zarr"), "--config", str(data / "tiny.yaml"), "--out", str(store),
                       "--quiet")
    assert code == 2 and err.strip().splitlines() == [f"error: --out {store}: is a dataset store (it has "
                                                      "zarr.json), not a run directory; give a new --out directory"]
    assert files(store) == before


def test_train_refuses_a_non_empty_directory_that_holds_no_run(data, tmp_path, cli):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    code, _, err = cli("train", str(data / "ds.zarr"), "--config", str(data / "tiny.yaml"), "--out", str(out),
                       "--quiet")
    assert code == 2 and err.strip() == (f"error: --out {out}: holds other files but no run (no config.json); "
                                         "give a new or empty --out directory")
    assert files(out) == ["notes.txt"]


def test_train_still_takes_an_empty_dir_a_runner_dir_and_a_leftover_temp_file(data, tmp_path):
    from sslbench.train.config import TrainConfig
    from sslbench.train.loop import Run, open_run

    cfg = TrainConfig(data=str(data / "ds.zarr"), epochs=1, network=NET)
    empty, runner, leftover = tmp_path / "empty", tmp_path / "runner", tmp_path / "leftover"
    for d in (empty, runner, leftover):
        d.mkdir()
    (runner / "run.json").write_text("{}")  # written by the runner before it trains
    (runner / ".lock").write_text("")
    (leftover / ".config.json.123-abcdef01.tmp").write_text("")  # a killed atomic write
    for d in (empty, runner, leftover):
        assert isinstance(open_run(cfg, d), Run)
        assert (d / "config.json").is_file()


# -- resolve_device ------------------------------------------------------------------------------------

def test_resolve_device_checks_the_cuda_index(monkeypatch):
    from sslbench.train.loop import resolve_device

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    with pytest.raises(UserError, match=r"device 'cuda:7' requested but this machine has 1 GPU \(cuda:0 to cuda:0\)"):
        resolve_device("cuda:7")
    with pytest.raises(UserError, match=r"device 'cuda:1' requested but this machine has 1 GPU "):
        resolve_device("cuda:1")
    assert resolve_device("cuda:0") == torch.device("cuda:0")
    assert resolve_device("cuda") == torch.device("cuda")
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    with pytest.raises(UserError, match=r"has 2 GPUs \(cuda:0 to cuda:1\)"):
        resolve_device("cuda:2")
    assert resolve_device("cuda:1") == torch.device("cuda:1")
