"""examples/robot_cell.py: the Agent driven as a physical cell would drive it, against the stand-in cell;
a crash between act and observe loses only that attempt, and a rerun continues to the same numbers."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "robot_cell.py"
NET = {"widths": [4, 8], "embed_dim": 8, "head_hidden": 8}


@pytest.fixture(scope="module")
def warm_start(tmp_path_factory):
    from sslbench.dataset import make_synthetic_dataset
    from sslbench.train.pretrain import PretrainConfig, pretrain

    root = tmp_path_factory.mktemp("warm")
    data = make_synthetic_dataset(root / "offline", episodes=2, attempts_per_episode=2, resolution=32, seed=0,
                                  with_gt=True)
    ckpt = root / "pretrain.pt"
    pretrain(PretrainConfig(data=str(data), out=str(ckpt), epochs=1, network=NET), progress=False)
    return ckpt


def example(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, str(EXAMPLE), *args], capture_output=True, text=True, env=env,
                          timeout=300)


def settings(ckpt, out) -> list[str]:
    return ["--checkpoint", str(ckpt), "--out", str(out), "--bins", "2", "--max-attempts", "3", "--objects", "4-5",
            "--resolution", "32", "--camera", "160x120", "--train-steps", "1", "--replay", "4", "--epsilon", "0.3"]


def rows(run_dir) -> list[dict]:
    out = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
    for r in out:
        r.pop("wall_time_s")
    return out


def test_example_runs_and_a_crash_between_act_and_observe_loses_only_that_attempt(warm_start, tmp_path):
    from sslbench.dataset import DatasetStore
    from sslbench.ingest import ingest_logs

    ref = example(*settings(warm_start, tmp_path / "ref"))
    assert ref.returncode == 0, ref.stderr
    assert "2 bins" in ref.stdout and "bin 1:" in ref.stdout
    crashed = example(*settings(warm_start, tmp_path / "run"), "--crash-after-act", "5")  # bin 1, 2nd attempt
    assert crashed.returncode == 3 and "bin 0:" in crashed.stdout and "bin 1:" not in crashed.stdout
    journal = tmp_path / "run" / "journal" / "bin_00001"
    assert sorted(p.name for p in journal.iterdir()) == ["attempt_000.npz", "begin.npz", "steps.json"]
    resumed = example(*settings(warm_start, tmp_path / "run"))
    assert resumed.returncode == 0, resumed.stderr
    assert "bin 0:" not in resumed.stdout and "bin 1:" in resumed.stdout  # it continued bin 1
    assert rows(tmp_path / "run") == rows(tmp_path / "ref")
    a = torch.load(tmp_path / "ref" / "checkpoint.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    stores = {}
    for name in ("ref", "run"):  # every attempt is in the run's logs: a dataset for ingest
        logs = sorted((tmp_path / name / "logs").glob("*.mcap"))
        assert [p.name for p in logs] == ["episode_00000.mcap", "episode_00001.mcap"]
        assert ingest_logs(logs, tmp_path / f"{name}-data", resolution=32).complete
        stores[name] = DatasetStore.open(tmp_path / f"{name}-data")
    assert stores["run"].num_attempts == stores["ref"].num_attempts == sum(r["bin_attempts"] for r in rows(tmp_path / "ref"))
    for i in range(stores["ref"].num_attempts):
        x, y = stores["ref"].attempt(i), stores["run"].attempt(i)
        assert x.pixel == y.pixel and x.reward == y.reward and (x.color == y.color).all()


def test_example_reports_a_bad_argument_in_one_line(tmp_path):
    run = example("--checkpoint", str(tmp_path / "none.pt"), "--out", str(tmp_path / "x"))
    assert run.returncode == 2 and run.stderr.strip().splitlines()[-1].startswith("error: checkpoint not found")
    assert "Traceback" not in run.stderr and not (tmp_path / "x").exists()
