"""sslbench study: a study recipe from nothing to one report row per setting, resumable, with one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from sslbench.cli import app
from sslbench.errors import UserError
from sslbench.study import load_study, run_study, study_rows, write_study_report

NET = {"widths": [8, 16], "embed_dim": 8, "head_hidden": 8}


def recipe(tmp_path, **changes):
    doc = {
        "description": "tiny study",
        "datasets": {"syn": {"path": str(tmp_path / "syn.zarr"),
                             "synthetic": {"episodes": 6, "attempts": 4, "resolution": 16, "seed": 0},
                             "split": {"train": 16, "eval": 8, "negatives": 2}}},
        "evaluation": {"data": "syn"},
        "settings": [
            {"name": "warm", "pretrain": {"data": "syn", "epochs": 2, "network": NET}},
            {"name": "on-warm", "seeds": [0, 1], "train": {"data": "syn", "init": "warm", "epochs": 2}},
            {"name": "on-scratch", "train": {"data": "syn", "epochs": 2, "network": NET, "train_size": 8}},
        ],
    }
    doc.update(changes)
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def test_study_runs_every_setting_and_reports_one_row_each(tmp_path):
    study = load_study(recipe(tmp_path))
    runs = tmp_path / "runs"
    run_study(study, runs, progress=False, log=lambda m: None)
    for name, seeds in (("warm", [0]), ("on-warm", [0, 1]), ("on-scratch", [0])):
        for seed in seeds:
            ev = json.loads((runs / name / f"seed{seed}" / "evaluation.json").read_text())
            assert ev["setting"] == name and ev["seed"] == seed and ev["sim"] is None
            assert ev["data"]["dense_gt_mse"] is not None and ev["data"]["eval_mse_attempts"] is not None
    # the warm-started runs start from the pretraining's checkpoint
    cfg = json.loads((runs / "on-warm" / "seed1" / "config.json").read_text())
    assert cfg["init"] == str(runs / "warm" / "seed0" / "checkpoint.pt") and cfg["seed"] == 1
    rows = {r["setting"]: r for r in study_rows(study, runs)}
    assert rows["on-warm"]["seeds_done"] == [0, 1] and rows["on-warm"]["dense_gt_mse"]["n"] == 2
    assert rows["on-warm"]["dense_gt_mse"]["low"] <= rows["on-warm"]["dense_gt_mse"]["mean"]
    assert rows["warm"]["dense_gt_mse"]["low"] is None  # one seed: the value alone
    assert rows["warm"]["sim_success_rate"] is None
    # each row names the success rate of the attempts it learned from (a train_size takes the split's first N)
    from sslbench.dataset import DatasetStore

    store = DatasetStore.open(tmp_path / "syn.zarr")
    train, reward = store.split_arrays("train")["indices"], store.column("reward")
    assert len(train) == 16 and 0 < reward[train].mean() < 1
    assert rows["on-warm"]["train_data_success_rate"]["mean"] == pytest.approx(float(reward[train].mean()))
    assert rows["on-scratch"]["train_data_success_rate"]["mean"] == pytest.approx(float(reward[train[:8]].mean()))
    ev = json.loads((runs / "on-scratch" / "seed0" / "evaluation.json").read_text())
    assert ev["train_data"]["attempts"] == 8
    assert json.loads((runs / "warm" / "seed0" / "evaluation.json").read_text())["train_data"]["attempts"] == 24
    written = write_study_report(study, runs, tmp_path / "report", "study.yaml")
    assert [p.name for p in written] == ["report.json", "report.md", "report.csv"]
    md = (tmp_path / "report" / "report.md").read_text()
    assert "| on-warm | 2 |" in md and "| warm | 1 |" in md
    # a rerun finds everything done and changes nothing
    before = (runs / "on-warm" / "seed0" / "evaluation.json").read_bytes()
    run_study(study, runs, progress=False, log=lambda m: pytest.fail(f"ran again: {m}"))
    assert (runs / "on-warm" / "seed0" / "evaluation.json").read_bytes() == before


def test_only_a_setting_whose_init_is_missing_is_refused(tmp_path):
    study = load_study(recipe(tmp_path))
    with pytest.raises(UserError, match="settings warm must be run first"):
        run_study(study, tmp_path / "runs", only="on-warm", progress=False, log=lambda m: None)


@pytest.mark.parametrize("change, message", [
    ({"settings": [{"name": "a", "train": {"data": "syn", "epochs": 2, "nope": 1}}]}, "nope"),
    ({"settings": [{"name": "a", "train": {"data": "other"}}]}, "data 'other' is not one of datasets"),
    ({"settings": [{"name": "a", "train": {"data": "syn", "init": "b"}}]}, "init 'b' is not a pretrain setting"),
    ({"settings": [{"name": "a", "train": {"data": "syn"}}, {"name": "a", "train": {"data": "syn"}}]},
     "repeated: a"),
    ({"settings": [{"name": "a"}]}, "exactly one of pretrain:, train: or checkpoint:"),
    ({"settings": [{"name": "a", "train": {"data": "syn", "init": "w.pt"}, "checkpoint": "w.pt"}]}, "exactly one of"),
    ({"pretrain": {"checkpoint": "w.pt", "train": {"data": "x"}}}, "pretrain.train.data is set"),
    ({"evaluation": {"data": "x"}}, "evaluation data 'x' is not one of datasets"),
    ({"datasets": {"syn": {"path": "s.zarr", "synthetic": {"episodes": 2}, "split": {"train": 4, "eval": 0}}}},
     "setting 'on-warm' trains on 'syn', whose split has no eval attempts"),
])
def test_bad_study_recipes_are_one_line(tmp_path, change, message):
    with pytest.raises(UserError, match=message) as err:
        load_study(recipe(tmp_path, **change))
    assert "\n" not in str(err.value)


def test_cli_reports_and_names_a_bad_only(tmp_path):
    path = recipe(tmp_path, settings=[{"name": "on", "train": {"data": "syn", "epochs": 1, "network": NET}}])
    proc = subprocess.run([sys.executable, "-c", "from sslbench.cli import main; main()", "study", str(path),
                           "--runs-dir", str(tmp_path / "runs"), "--out", str(tmp_path / "rep"), "--only", "zzz"],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "--only 'zzz' is not a setting" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and not (tmp_path / "rep").exists()
    r = CliRunner().invoke(app, ["study", str(path), "--runs-dir", str(tmp_path / "runs"), "--out", str(tmp_path / "rep")])
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "rep" / "report.json").read_text())["rows"][0]["setting"] == "on"


def test_a_shared_warm_start_by_path_and_a_checkpoint_setting(tmp_path):
    """The study's own pretrain: (an existing checkpoint here, so nothing is made), a checkpoint: setting that
    evaluates it as it is, and a training setting whose init is that checkpoint's path."""
    first = load_study(recipe(tmp_path))
    run_study(first, tmp_path / "made", only="warm", progress=False, log=lambda m: None)
    ckpt = tmp_path / "made" / "warm" / "seed0" / "checkpoint.pt"
    study = load_study(recipe(tmp_path, pretrain={"checkpoint": str(ckpt)}, settings=[
        {"name": "warm-start", "checkpoint": str(ckpt)},
        {"name": "on-warm", "train": {"data": "syn", "init": str(ckpt), "epochs": 1}},
    ]))
    runs = tmp_path / "runs"
    run_study(study, runs, progress=False, log=lambda m: None)
    ev = json.loads((runs / "warm-start" / "seed0" / "evaluation.json").read_text())
    assert ev["kind"] == "checkpoint" and ev["config"] == {"checkpoint": str(ckpt)}
    made = json.loads((tmp_path / "made" / "warm" / "seed0" / "evaluation.json").read_text())
    assert ev["data"]["dense_gt_mse"] == made["data"]["dense_gt_mse"]  # the same network, evaluated alike
    assert json.loads((runs / "on-warm" / "seed0" / "config.json").read_text())["init"] == str(ckpt)
    missing = load_study(recipe(tmp_path, settings=[{"name": "gone", "checkpoint": str(tmp_path / "no.pt")}]))
    with pytest.raises(UserError, match="checkpoint .*no.pt does not exist"):
        run_study(missing, tmp_path / "runs2", progress=False, log=lambda m: None)


def test_shipped_learning_study_loads_and_shares_the_warm_start():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "recipes"
    study = load_study(root / "learning.yaml")
    assert study.pretrain.model_dump(exclude_none=True) == yaml.safe_load((root / "quick.yaml").read_text())["pretrain"]
    kinds = {s.name: s.kind for s in study.settings}
    assert kinds["warm-start"] == "checkpoint" and kinds["on-scratch-n600"] == "train"
    assert study.evaluation.sim is not None and study.evaluation.sim.attempts == 200
    # the sweep of the learning issue: train sizes, learning rates, resolutions, collection policies
    train = {s.name: s.train for s in study.settings if s.kind == "train"}
    critic = [t for t in train.values() if t["optim"].get("actor_lr") == 0.0 and str(t.get("init", "")).endswith(".pt")]
    assert {60, 240, 600, 1000, 3000} <= {t["train_size"] for t in critic}
    assert {1.0e-4, 3.0e-4, 1.0e-3} <= {t["optim"]["lr"] for t in critic if t["train_size"] == 600}
    assert {study.datasets[t["data"]].collect["policy"] for t in critic if t["train_size"] == 600} >= {"heuristic"}
    assert len({study.datasets[t["data"]].collect.get("epsilon") for t in critic if t["train_size"] == 600}) >= 2
    resolutions = {study.datasets[(s.pretrain or {}).get("data", "")].collect["resolution"]
                   for s in study.settings if s.kind == "pretrain" and s.pretrain["data"] in ("offline32",)}
    assert resolutions == {32} and study.datasets["offline64"].collect is None
    for name in ("online64-large", "online64-weak", "online64-heuristic", "online32-train"):
        sp = study.datasets[name].split
        assert sp.train >= max(t["train_size"] for t in train.values() if t["data"] == name)


def test_learning_study_training_steps_rows_differ_only_in_epochs():
    """The steps rows of recipes/learning.yaml vary only the epochs of the critic at 600 grasps (same warm start,
    data and seeds), so the three compare pairwise by seed."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    learning = load_study(root / "recipes" / "learning.yaml")
    rows = {s.name: s for s in learning.settings if s.kind == "train"}
    reference = rows["on-warm-critic-n600"]
    epochs = {}
    for name in ("on-warm-critic-n600-epochs2", "on-warm-critic-n600", "on-warm-critic-n600-epochs18"):
        s = rows[name]
        others = {k: v for k, v in s.train.items() if k != "epochs"}
        assert others == {k: v for k, v in reference.train.items() if k != "epochs"}, name
        assert s.seeds == reference.seeds, name
        epochs[name] = s.train["epochs"]
    assert list(epochs.values()) == [2, 6, 18]


@pytest.mark.parametrize("how", ["SIGTERM", "Ctrl-C", "SIGKILL"])
def test_killing_a_study_stops_its_workers(tmp_path, how, kill_mid_run):
    """Three long settings on two workers: the one still queued is not started after the kill either."""
    study = recipe(tmp_path, settings=[{"name": "long", "seeds": [0, 1, 2],
                                        "train": {"data": "syn", "epochs": 10_000, "network": NET}}])
    runs = tmp_path / "runs"
    code, stderr = kill_mid_run(tmp_path, ["study", str(study), "--runs-dir", str(runs), "--workers", "2"],
                                lambda: len(list(runs.glob("long/seed*/config.json"))) >= 2, how)
    assert code != 0 and "Traceback" not in stderr, stderr
    assert not list(runs.glob("long/seed*/evaluation.json"))


def _crash_for_bad_seed0(study_json: str, name: str, seed: int, runs: str) -> None:
    """A setting process that dies without a result (as one killed from outside or out of memory would)."""
    import os

    from sslbench.study import Study, run_setting

    if name == "bad":
        os._exit(3)
    study = Study.model_validate_json(study_json)
    run_setting(study, next(s for s in study.settings if s.name == name), seed, Path(runs), progress=False)


def test_a_setting_process_that_dies_without_a_result_is_its_failure_naming_it(tmp_path, monkeypatch):
    import sslbench.study

    monkeypatch.setattr(sslbench.study, "_setting_process", _crash_for_bad_seed0)
    study = load_study(recipe(tmp_path, settings=[{"name": "bad", "train": {"data": "syn", "epochs": 2, "network": NET}},
                                                  {"name": "good", "train": {"data": "syn", "epochs": 2, "network": NET}}]))
    runs = tmp_path / "runs"
    with pytest.raises(RuntimeError, match="study: bad seed 0: its process ended with exit code 3 without a result"):
        run_study(study, runs, workers=2, progress=False, log=lambda m: None)
    assert sorted(p.parts[-3] for p in runs.glob("*/seed0/evaluation.json")) == ["good"]


def test_a_failing_setting_lets_the_rest_of_its_wave_finish(tmp_path):
    """Two workers, one setting fails: the other's evaluation is written, then the failure is raised."""
    study = load_study(recipe(tmp_path, settings=[
        {"name": "bad", "train": {"data": "syn", "epochs": 2, "network": NET, "init": str(tmp_path / "missing.pt")}},
        {"name": "good", "train": {"data": "syn", "epochs": 2, "network": NET}}]))
    runs = tmp_path / "runs"
    with pytest.raises(UserError, match="checkpoint not found"):
        run_study(study, runs, workers=2, progress=False, log=lambda m: None)
    assert sorted(p.parts[-3] for p in runs.glob("*/seed0/evaluation.json")) == ["good"]
