"""Larger runs, excluded from the default test run (``pytest -m slow``)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from sslbench.dataset import DatasetStore, load_split, make_split, make_synthetic_dataset
from sslbench.dataset.validate import validate_store


@pytest.mark.slow
def test_train_3000_on_a_big_enough_dataset(tmp_path):
    data = make_synthetic_dataset(tmp_path / "ds", episodes=35, attempts_per_episode=100, resolution=8, seed=0)
    summary = make_split(data, train=3000, eval=400, seed=0, negatives_per_image=2)
    assert summary["train"] == 3000 and summary["eval"] == 400
    t = load_split(data, "train", size=3000)
    assert t.states.shape == (3000, 7, 8, 8)
    validate_store(data)


@pytest.mark.slow
def test_a_killed_writer_leaves_a_valid_store(tmp_path):
    """SIGKILL a real process mid-append: the store opens with whole episodes and validates."""
    script = textwrap.dedent(f"""
        from sslbench.dataset import make_synthetic_dataset
        make_synthetic_dataset({str(tmp_path / 'ds')!r}, episodes=10000, attempts_per_episode=7, resolution=48, seed=0)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], env={**os.environ, "OMP_NUM_THREADS": "1"})
    deadline = time.time() + 60
    while time.time() < deadline:
        try:
            if DatasetStore.open(tmp_path / "ds").num_episodes >= 3:
                break
        except Exception:  # noqa: BLE001 - the store may not exist yet
            pass
        time.sleep(0.05)
    time.sleep(0.037)  # land somewhere inside an episode
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    store = DatasetStore.open(tmp_path / "ds", mode="a")
    assert store.num_episodes >= 3 and store.num_attempts == 7 * store.num_episodes
    validate_store(store)
    from sslbench.dataset.synthetic import synthetic_episode

    store.append_episode(synthetic_episode(store.meta, 99999, 3, seed=1, with_gt=False, noise=None))
    validate_store(tmp_path / "ds")


@pytest.mark.slow
def test_bench_quick_meets_its_targets():
    from sslbench.dataset.bench import run

    figures = {f.name: f for f in run(quick=True)}
    assert set(figures) == {"dataset.load_900_split_s", "dataset.bytes_per_attempt", "dataset.bytes_per_attempt_noisy"}
    assert figures["dataset.bytes_per_attempt"].ok and figures["dataset.load_900_split_s"].ok
    assert figures["dataset.bytes_per_attempt_noisy"].ok is None and figures["dataset.bytes_per_attempt_noisy"].value > 0
