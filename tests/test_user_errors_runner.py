"""User errors of the runner commands (ablate, online, study, report): one `error:` line, exit 2, nothing written.

Audit items 5 (collect keys), 6 (bad devices), 12 (report writes all or nothing) and 13 (directories, --report)."""

from __future__ import annotations

import errno
import json
from pathlib import Path

import pytest
import yaml

from sslbench.errors import UserError
from sslbench.report.core import build_report, save_report

REPO = Path(__file__).resolve().parents[1]
NET = {"widths": [4, 8], "embed_dim": 8, "head_hidden": 8}


def _error_line(err: str) -> str:
    """The one error line (the simulator's import banner, a separate defect, may come before it)."""
    lines = [line for line in err.strip().splitlines() if not line.startswith("pybullet build time")]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    return lines[0]


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


# ------------------------------------------------------------------------------------------------ recipes

def ablate_recipe(tmp_path: Path, collect: dict | None = None, train: dict | None = None, blocks=None) -> Path:
    doc = {
        "dataset": {"path": str(tmp_path / "data.zarr"), "train_size": 8, "eval_size": 4,
                    "collect": {"attempts": 12, "resolution": 16, **(collect or {})}},
        "train": {"epochs": 1, "network": NET, **(train or {})},
        "grid": {"axes": {"seed": [0], "variant": ["on"]}, **({"blocks": blocks} if blocks else {})},
    }
    path = tmp_path / "grid.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def study_recipe(tmp_path: Path, collect: dict | None = None, train: dict | None = None) -> Path:
    datasets = {"syn": {"path": str(tmp_path / "syn.zarr"),
                        "synthetic": {"episodes": 2, "attempts": 4, "resolution": 16},
                        "split": {"train": 4, "eval": 4, "negatives": 1}}}
    if collect is not None:
        datasets["sim"] = {"path": str(tmp_path / "sim.zarr"), "collect": collect}
    doc = {"datasets": datasets, "evaluation": {"data": "syn"},
           "settings": [{"name": "on", "train": {"data": "syn", "epochs": 1, "network": NET, **(train or {})}}]}
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def online_recipe(tmp_path: Path, online: dict | None = None) -> Path:
    """recipes/online.yaml with its paths moved into tmp_path."""
    doc = yaml.safe_load((REPO / "recipes" / "online.yaml").read_text())
    doc["pretrain"]["checkpoint"] = str(tmp_path / "warm" / "pretrain.pt")
    doc["pretrain"]["collect"].update(out=str(tmp_path / "warm" / "offline"), logs=str(tmp_path / "warm" / "logs"))
    doc["online"].update(online or {})
    path = tmp_path / "online.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


# ------------------------------------------------------------------ item 5: collect settings checked at load

BAD_COLLECT = [({"wrkers": 2}, "unknown key 'wrkers'; did you mean 'workers'?"),
               ({"attempts": -16}, "attempts: Input should be greater than or equal to 1"),
               ({"resolution": 3}, "resolution: Input should be greater than or equal to 16")]


@pytest.mark.parametrize("collect, message", BAD_COLLECT)
def test_bad_collect_settings_fail_ablate_dry_run(tmp_path, cli, collect, message):
    path = ablate_recipe(tmp_path, collect=collect)
    code, out, err = cli("ablate", "--grid", str(path), "--dry-run", "--runs-dir", str(tmp_path / "runs"))
    line = _error_line(err)
    assert code == 2 and out == ""
    assert line == f"error: recipe {path} dataset.collect: {message}"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["grid.yaml"]


@pytest.mark.parametrize("collect, message", BAD_COLLECT)
def test_bad_collect_settings_fail_study_report_only(tmp_path, cli, collect, message):
    path = study_recipe(tmp_path, collect={"attempts": 12, "resolution": 16, **collect})
    code, _, err = cli("study", str(path), "--report-only", "--runs-dir", str(tmp_path / "runs"),
                       "--out", str(tmp_path / "rep"))
    assert code == 2
    assert _error_line(err) == f"error: study {path} datasets.sim.collect: {message}"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study.yaml"]


def test_good_collect_settings_and_the_shipped_recipes_still_load(tmp_path):
    from sslbench.online.recipe import load_online_recipe
    from sslbench.runner.recipe import load_recipe
    from sslbench.study import load_study

    load_recipe(ablate_recipe(tmp_path, collect={"workers": 2, "scene_set": "offline"}))
    load_study(study_recipe(tmp_path, collect={"attempts": 12, "policy": "model:@on"}))
    for name in ("ci", "quick", "paper", "table1"):
        load_recipe(REPO / "recipes" / f"{name}.yaml")
    load_study(REPO / "recipes" / "learning.yaml")
    for path in [REPO / "recipes" / "online.yaml", REPO / "recipes" / "online_paper.yaml",
                 *sorted((REPO / "docs" / "studies").glob("*.yaml"))]:
        load_online_recipe(path)


# --------------------------------------------------------------------- item 6: a bad device is refused first

@pytest.mark.parametrize("how", ["flag", "recipe", "block"])
@pytest.mark.parametrize("device", ["tpu", "cuda:7"])
def test_ablate_refuses_a_bad_device_before_collecting(tmp_path, cli, monkeypatch, how, device):
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)  # cuda:7 is refused on any machine
    monkeypatch.chdir(tmp_path)
    blocks = [{"name": "b", "train": {"device": device}}] if how == "block" else None
    path = ablate_recipe(tmp_path, train={"device": device} if how == "recipe" else None, blocks=blocks)
    flags = ["--device", device] if how == "flag" else []
    where = {"flag": "--device", "recipe": f"recipe {path} train.device",
             "block": f"recipe {path} grid block 'b' train.device"}[how]
    for dry in (["--dry-run"], []):  # the real run neither collects nor makes a run directory
        code, out, err = cli("ablate", "--grid", str(path), "--runs-dir", str(tmp_path / "runs"), *flags, *dry)
        assert code == 2 and out == ""
        line = _error_line(err)
        assert line.startswith(f"error: {where}: ") and repr(device) in line
        assert sorted(p.name for p in tmp_path.iterdir()) == ["grid.yaml"]


@pytest.mark.parametrize("how", ["flag", "recipe"])
def test_online_refuses_a_bad_device_before_the_warm_start(tmp_path, cli, monkeypatch, how):
    monkeypatch.chdir(tmp_path)
    path = online_recipe(tmp_path, online={"device": "tpu"} if how == "recipe" else None)
    flags = ["--device", "tpu"] if how == "flag" else []
    where = "--device" if how == "flag" else f"recipe {path} online.device"
    for dry in (["--dry-run"], []):
        code, out, err = cli("online", "--recipe", str(path), "--runs-dir", str(tmp_path / "runs"), *flags, *dry)
        assert code == 2 and out == ""
        line = _error_line(err)
        assert line.startswith(f"error: {where}: ") and line.endswith("device 'tpu'; use cpu or cuda[:N]")
        assert sorted(p.name for p in tmp_path.iterdir()) == ["online.yaml"]


def test_runs_on_other_machines_need_a_device_name_not_cuda_here(monkeypatch):
    import torch

    from sslbench.cli.ablate import check_device

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    check_device("cuda:1", "--device", here=False)  # ray / slurm: CUDA is on the workers' machines
    for name, here in (("cuda:1", True), ("tpu", False), ("cuda:x", False)):
        with pytest.raises(UserError, match=rf"^--device: .*device {name!r}"):
            check_device(name, "--device", here=here)


def test_study_refuses_a_bad_device_before_making_data_or_run_folders(tmp_path, cli):
    path = study_recipe(tmp_path, train={"device": "tpu"})
    code, _, err = cli("study", str(path), "--runs-dir", str(tmp_path / "runs"), "--out", str(tmp_path / "rep"))
    assert code == 2
    line = _error_line(err)
    assert line.startswith("error: study setting 'on': ") and line.endswith("device 'tpu'; use cpu or cuda[:N]")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study.yaml"]


# --------------------------------------------------------------------- item 12: report writes all or nothing

def make_run(root: Path, name: str, seed: int, mse: float) -> None:
    d = root / name
    d.mkdir(parents=True)
    ssl = {"variant": "on", "tau": 0.95, "tau_lb": None, "soft": False, "contextual": False, "topk": None}
    (d / "config.json").write_text(json.dumps({"data": "d", "train_size": 500, "epochs": 2, "seed": seed,
                                               "device": "cpu", "ssl": ssl}))
    (d / "metrics.jsonl").write_text("".join(json.dumps({"epoch": e, "eval_mse": mse}) + "\n" for e in (1, 2)))
    (d / "result.json").write_text(json.dumps({"eval_mse": mse, "status": "ok", "epochs": 2, "train_size": 500}))
    (d / "DONE").write_text("")


@pytest.fixture
def first_report(tmp_path, cli):
    """A report of two runs in OUT (with a file of the user's beside it), then a third run: the next report differs."""
    runs, out = tmp_path / "runs", tmp_path / "out"
    make_run(runs, "on-s0", 0, 1e-3)
    make_run(runs, "on-s1", 1, 2e-3)
    code, _, err = cli("report", str(runs), "--out", str(out), "--no-figures")
    assert code == 0, err
    (out / "notes.txt").write_text("mine")
    make_run(runs, "on-s2", 2, 4e-3)
    return runs, out


def test_a_folder_where_the_report_writes_a_file_leaves_out_unchanged(tmp_path, cli, first_report):
    runs, out = first_report
    (out / "table1.md").unlink()
    (out / "table1.md").mkdir()
    before = _files(out)
    code, _, err = cli("report", str(runs), "--out", str(out), "--no-figures")
    assert code == 2
    assert "table1.md is a directory" in _error_line(err)
    assert _files(out) == before and sorted(p.name for p in out.iterdir() if p.name.startswith(".report.")) == []
    fresh = tmp_path / "fresh"
    (fresh / "table1.md").mkdir(parents=True)
    code, _, err = cli("report", str(runs), "--out", str(fresh), "--no-figures")
    assert code == 2 and [p.name for p in fresh.iterdir()] == ["table1.md"]


def test_a_write_failing_partway_leaves_out_unchanged(first_report, monkeypatch):
    import sslbench.report.core as core

    runs, out = first_report
    before = _files(out)
    real, calls = core.write_bytes, []

    def full_after_three(path, data, fsync=True):
        calls.append(path)
        if len(calls) > 3:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        real(path, data, fsync)

    monkeypatch.setattr(core, "write_bytes", full_after_three)
    with pytest.raises(OSError, match="No space left"):
        save_report(build_report(runs), out, figures=False)
    assert _files(out) == before and not [p for p in out.iterdir() if p.name.startswith(".report.")]
    calls.clear()
    with pytest.raises(OSError, match="No space left"):
        save_report(build_report(runs), out.parent / "new", figures=False)
    assert not (out.parent / "new").exists()  # a folder it made is removed again
    monkeypatch.setattr(core, "write_bytes", real)
    written = save_report(build_report(runs), out, figures=False)  # the rerun writes it all, keeps the user's file
    assert (out / "notes.txt").read_text() == "mine" and all(p.is_file() for p in written)
    assert json.loads((out / "report.json").read_text()) != json.loads(before["report.json"])
    assert not [p for p in out.iterdir() if p.name.startswith(".report.")]


def test_a_file_where_the_report_writes_a_folder_is_refused_before_writing(first_report, monkeypatch):
    import sslbench.report.core as core

    runs, out = first_report
    (out / "metric-x").write_text("x")
    before = _files(out)
    monkeypatch.setattr(core, "report_files", lambda *a, **k: {"metric-x/report.md": b"new", "report.md": b"new"})
    with pytest.raises(UserError, match="metric-x is a file where the report writes a folder"):
        save_report(build_report(runs), out, figures=False)
    assert _files(out) == before


# ------------------------------------------------------------ item 13: a directory as recipe, --report checked first

def test_a_directory_given_as_recipe_says_so(tmp_path, cli):
    code, _, err = cli("ablate", "--grid", str(tmp_path), "--dry-run")
    assert code == 2 and _error_line(err) == f"error: recipe {str(tmp_path)!r} is a directory; give the YAML file"
    code, _, err = cli("study", str(tmp_path), "--report-only")
    assert code == 2 and _error_line(err) == f"error: study {str(tmp_path)!r} is a directory; give the YAML file"


@pytest.mark.parametrize("command", ["ablate", "online"])
def test_a_bad_report_path_is_refused_before_the_runs(tmp_path, cli, monkeypatch, command):
    monkeypatch.chdir(tmp_path)
    path = ablate_recipe(tmp_path) if command == "ablate" else online_recipe(tmp_path)
    flag = "--grid" if command == "ablate" else "--recipe"
    (tmp_path / "afile").write_text("")
    afile = tmp_path / "afile"
    for report, message in ((afile, f"--report {str(afile)!r} exists and is not a directory"),
                            (afile / "rep", f"--report {str(afile / 'rep')!r}: {afile} is a file, not a folder")):
        for dry in (["--dry-run"], []):  # the real run neither collects nor runs anything
            code, out, err = cli(command, flag, str(path), "--runs-dir", str(tmp_path / "runs"), "--report",
                                 str(report), *dry)
            assert code == 2 and out == ""
            assert _error_line(err) == f"error: {message}"
            assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["afile", path.name])
