"""``sslbench train`` / ``sslbench pretrain`` from the command line, and pretraining as --init."""

import json
import subprocess
import sys

import pytest
import torch
from typer.testing import CliRunner

from sslbench.cli import app
from sslbench.dataset import make_split, make_synthetic_dataset
from sslbench.errors import UserError
from sslbench.model import load_policy
from sslbench.train.pretrain import PretrainConfig, pretrain

TINY_YAML = "network:\n  widths: [8, 16]\n  embed_dim: 8\n  head_hidden: 8\naugment:\n  strong_shift_px: 3.0\n"


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    ds = root / "ds.zarr"
    make_synthetic_dataset(ds, episodes=4, attempts_per_episode=3, resolution=16, seed=0)
    make_split(ds, train=6, eval=6, seed=0, negatives_per_image=2)
    gt = root / "gt.zarr"
    make_synthetic_dataset(gt, episodes=2, attempts_per_episode=3, resolution=16, seed=1, with_gt=True)
    (root / "tiny.yaml").write_text(TINY_YAML)
    return root


def test_train_flags_reach_the_resolved_config(data, tmp_path):
    out = tmp_path / "run"
    r = CliRunner().invoke(app, ["train", str(data / "ds.zarr"), "--variant", "freematch", "--tau", "0.9",
                                 "--tau-lb", "0.7", "--soft", "--contextual", "--topk", "full", "--epochs", "1",
                                 "--seed", "3", "--out", str(out), "--config", str(data / "tiny.yaml"), "--quiet"])
    assert r.exit_code == 0, r.output
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["ssl"]["variant"] == "freematch"
    assert (cfg["ssl"]["tau"], cfg["ssl"]["tau_lb"], cfg["ssl"]["soft"], cfg["ssl"]["contextual"]) == (0.9, 0.7, True, True)
    assert cfg["ssl"]["topk"] is None and cfg["seed"] == 3 and cfg["network"]["widths"] == [8, 16]
    assert "eval_mse" in r.output and json.loads((out / "result.json").read_text())["status"] == "ok"


def test_flags_override_yaml_and_say_so(data, tmp_path):
    yaml_path = tmp_path / "c.yaml"
    yaml_path.write_text(TINY_YAML + "epochs: 5\nssl:\n  variant: fixmatch\n  topk: 100\n")
    out = tmp_path / "run"
    r = CliRunner().invoke(app, ["train", str(data / "ds.zarr"), "--epochs", "1", "--topk", "5", "--out", str(out),
                                 "--config", str(yaml_path), "--quiet"])
    assert r.exit_code == 0, r.output
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["epochs"] == 1 and cfg["ssl"]["topk"] == 5 and cfg["ssl"]["variant"] == "fixmatch"
    assert "override" in r.output and "epochs=5" in r.output


@pytest.mark.parametrize("args,message", [
    (["--topk", "many"], "--topk 'many'"),
    (["--variant", "mixmatch"], "ssl.variant"),
    (["--tau", "1.5"], "ssl.tau"),
])
def test_bad_flags_are_one_line_errors(data, tmp_path, args, message):
    out = tmp_path / "never"
    proc = subprocess.run([sys.executable, "-c", "from sslbench.cli import main; main()", "train",
                           str(data / "ds.zarr"), "--out", str(out), *args], capture_output=True, text=True)
    assert proc.returncode == 2
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert "Traceback" not in proc.stderr and not out.exists()


def test_pretrain_learns_and_is_a_policy_and_an_init(data, tmp_path):
    ckpt = tmp_path / "pre.pt"
    summary = pretrain(PretrainConfig(data=str(data / "gt.zarr"), out=str(ckpt), epochs=6,
                                      network={"widths": [8, 16], "embed_dim": 8, "head_hidden": 8},
                                      optim={"lr": 3e-3}), progress=False)
    raw = torch.load(ckpt, weights_only=True)
    hist = raw["pretrain"]["history"]
    assert hist[-1]["critic_loss"] < hist[0]["critic_loss"] and hist[-1]["actor_loss"] < hist[0]["actor_loss"]
    assert summary["epochs"] == 6
    q, euler = load_policy(ckpt)(torch.zeros(16, 16, 3, dtype=torch.uint8).numpy(), torch.zeros(16, 16).numpy(),
                                 torch.tensor([0.0, 0.0, 1.0]).expand(16, 16, 3).numpy())
    assert q.shape == (16, 16)
    # --init: the run takes the checkpoint's network (recorded in config.json) and starts from its EMA weights
    out = tmp_path / "run"
    r = CliRunner().invoke(app, ["train", str(data / "ds.zarr"), "--epochs", "1", "--out", str(out),
                                 "--init", str(ckpt), "--quiet"])
    assert r.exit_code == 0, r.output
    assert json.loads((out / "config.json").read_text())["network"]["widths"] == [8, 16]


def test_pretrain_needs_ground_truth(data, tmp_path):
    with pytest.raises(UserError, match="no gt_q"):
        pretrain(PretrainConfig(data=str(data / "ds.zarr"), out=str(tmp_path / "x.pt"), epochs=1), progress=False)
    r = CliRunner().invoke(app, ["pretrain", str(data / "gt.zarr"), "--epochs", "1", "--out", str(tmp_path / "p.pt"),
                                 "--config", str(data / "tiny.yaml"), "--quiet"])
    assert isinstance(r.exception, UserError) and "augment" in str(r.exception)


def test_train_refuses_an_empty_eval_split(tmp_path):
    """A run scores itself on its eval split every epoch: without one it used to report 'diverged' at epoch 1."""
    ds = tmp_path / "noeval.zarr"
    make_synthetic_dataset(ds, episodes=4, attempts_per_episode=3, resolution=16, seed=0)
    make_split(ds, train=6, eval=0, seed=0, negatives_per_image=2)
    out = tmp_path / "never"
    proc = subprocess.run([sys.executable, "-c", "from sslbench.cli import main; main()", "train", str(ds),
                           "--out", str(out), "--epochs", "1"], capture_output=True, text=True)
    assert proc.returncode == 2, proc.stderr
    assert "eval split 'eval' is empty" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert "Traceback" not in proc.stderr and not out.exists()
