"""sslbench.tracking: the no-op default and TensorBoard event files read back with TensorBoard's own reader."""

from __future__ import annotations

import math

import pytest

from sslbench.errors import UserError
from sslbench.tracking import KINDS, open_tracker, scalars


def test_none_tracker_writes_nothing(tmp_path):
    with open_tracker("none", tmp_path / "run") as t:
        t.log_metrics({"eval_mse": 0.1}, step=1)
    assert not (tmp_path / "run").exists()


def test_unknown_kind_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="unknown tracker 'wandb'; use one of none, tensorboard"):
        open_tracker("wandb", tmp_path)
    assert KINDS == ("none", "tensorboard")


def test_scalars_keeps_finite_numbers_only():
    line = {"epoch": 3, "eval_mse": 0.25, "val_mse": None, "bad": math.nan, "ok": True, "name": "x",
            "nested": {"a": 1.5, "b": [1, 2]}}
    assert scalars(line) == {"epoch": 3.0, "eval_mse": 0.25, "nested/a": 1.5}


def test_tensorboard_event_files(tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run = tmp_path / "run"
    t = open_tracker("tensorboard", run)
    for epoch in (1, 2, 3):
        t.log_metrics({"epoch": epoch, "eval_mse": 1.0 / epoch, "pseudo_label_fraction": None}, step=epoch)
    t.close()
    t.close()  # twice is harmless
    acc = EventAccumulator(str(run / "tensorboard"))
    acc.Reload()
    assert set(acc.Tags()["scalars"]) == {"epoch", "eval_mse"}
    events = acc.Scalars("eval_mse")
    assert [e.step for e in events] == [1, 2, 3]
    assert [e.value for e in events] == pytest.approx([1.0, 0.5, 1 / 3])
