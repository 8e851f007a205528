"""The runner on real (tiny) training runs: local engine, skip/lock/failure, SIGKILL and restart, Ray."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from sslbench.runner.ablate import execute, plan_grid, prepare_dataset
from sslbench.runner.engines import EngineOptions
from sslbench.runner.recipe import load_recipe
from sslbench.runner.store import RunLock, read_json

RECIPES = Path(__file__).resolve().parents[1] / "recipes"
RUN_JSON_KEYS = {"run_id", "name", "axes", "recipe", "recipe_hash", "dataset_fingerprint", "sslbench_version",
                 "git_commit", "device", "compute_time_s", "processes", "earlier_compute_s"}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    from sslbench.dataset import make_synthetic_dataset

    path = tmp_path_factory.mktemp("data") / "ds"
    make_synthetic_dataset(path, episodes=8, attempts_per_episode=5, resolution=16, seed=0)
    return path


def ci_recipe(tmp_path: Path, dataset: Path, name="ci.yaml", train=None, grid=None) -> Path:
    """recipes/ci.yaml on the synthetic dataset (no PyBullet), optionally with other train/grid settings."""
    data = yaml.safe_load((RECIPES / "ci.yaml").read_text())
    data["dataset"]["path"] = str(dataset)
    data["dataset"].pop("collect")
    data["train"].update(train or {})
    if grid is not None:
        data["grid"] = grid
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def plan_for(recipe_path: Path, runs: Path, only=None):
    recipe = load_recipe(recipe_path)
    probe = plan_grid(recipe, recipe_path, runs, None)
    fingerprint = prepare_dataset(recipe, probe.train_size, progress=False)
    return plan_grid(recipe, recipe_path, runs, fingerprint, only=only)


def results(runs: Path) -> dict[str, dict]:
    """Every DONE run's result and metrics, minus timings."""
    out = {}
    for done in sorted(runs.glob("*/DONE")):
        res = read_json(done.parent / "result.json")
        metrics = [json.loads(line) for line in (done.parent / "metrics.jsonl").read_text().splitlines()]
        for row in [res, *metrics]:
            row.pop("wall_time_s", None)
        out[done.parent.name] = {"result": res, "metrics": metrics}
    return out


@pytest.fixture(scope="module")
def local_grid(tmp_path_factory, dataset):
    tmp = tmp_path_factory.mktemp("local")
    recipe = ci_recipe(tmp, dataset)
    runs = tmp / "runs"
    plan = plan_for(recipe, runs, only="topk=full")  # 5 of recipes/ci.yaml's 7 runs: every variant
    summary = execute(plan, EngineOptions(workers=2, threads=1), runs)
    return recipe, runs, plan, summary


def test_local_engine_runs_the_ci_grid(local_grid):
    recipe, runs, plan, summary = local_grid
    assert summary.ok and summary.count("ok", "diverged") == len(plan.runs) == 5
    for run in plan.runs:
        d = Path(run.run_dir)
        assert (d / "DONE").exists() and (d / "checkpoint.pt").exists()
        meta = read_json(d / "run.json")
        assert RUN_JSON_KEYS <= set(meta)
        assert meta["run_id"] == run.run_id and d.name.endswith(run.run_id) and meta["axes"] == run.axes
        assert meta["compute_time_s"] > 0 and meta["dataset_fingerprint"] == plan.dataset_fingerprint
        assert meta["torch_threads"] == 1
        cfg = read_json(d / "config.json")
        assert cfg["ssl"]["variant"] == run.axes["variant"] and cfg["epochs"] == 1 and cfg["threads"] == 1
        assert cfg["network"]["widths"] == [4, 8] and "freematch_momentum" in cfg["ssl"]  # every default
        assert read_json(d / "result.json")["status"] in ("ok", "diverged")
    names = {Path(r.run_dir).name for r in plan.runs}
    assert "on-n24-seed0-" + next(r.run_id for r in plan.runs if r.axes["train_size"] == 24) in names


def test_done_runs_are_skipped(local_grid):
    recipe, runs, plan, _ = local_grid
    stamps = {p: p.stat().st_mtime_ns for p in runs.glob("*/result.json")}
    again = plan_for(recipe, runs, only="topk=full")
    assert [r.run_id for r in again.runs] == [r.run_id for r in plan.runs]
    summary = execute(again, EngineOptions(workers=2, threads=1), runs)
    assert summary.outcomes == [] and summary.skipped_done == 5
    assert stamps == {p: p.stat().st_mtime_ns for p in runs.glob("*/result.json")}


def test_a_locked_run_is_left_to_its_owner(tmp_path, dataset):
    recipe = ci_recipe(tmp_path, dataset)
    runs = tmp_path / "runs"
    plan = plan_for(recipe, runs, only="variant=on")
    held = plan.runs[0]
    with RunLock(held.run_dir) as lock:
        assert lock.acquire()
        summary = execute(plan, EngineOptions(workers=1, threads=2), runs)
    by_id = {o["run_id"]: o["status"] for o in summary.outcomes}
    assert by_id[held.run_id] == "locked" and not (Path(held.run_dir) / "DONE").exists()
    assert by_id[plan.runs[1].run_id] == "ok" and summary.ok
    meta = read_json(Path(plan.runs[1].run_dir) / "run.json")
    assert meta["threads"] == meta["torch_threads"] == 2  # the thread budget is in effect inside the run


def test_two_ablate_processes_never_run_a_run_twice(tmp_path):
    """Started together on an unsplit dataset: one splits it, and each run is trained by one of them."""
    from sslbench.dataset import make_synthetic_dataset

    dataset = make_synthetic_dataset(tmp_path / "ds", episodes=8, attempts_per_episode=5, resolution=16, seed=0)
    recipe = ci_recipe(tmp_path, dataset)
    args = ["ablate", "--grid", str(recipe), "--runs-dir", str(tmp_path / "runs"), "--workers", "1",
            "--only", "topk=full"]
    procs = [_cli(*args) for _ in range(2)]
    outs = [p.communicate(timeout=300)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0]
    trained = [int(re.search(r"finished in \S+: (\d+) ok", out).group(1)) for out in outs]
    assert sum(trained) == 5 and len(list((tmp_path / "runs").glob("*/DONE"))) == 5


def test_a_failing_run_is_recorded_and_the_grid_goes_on(tmp_path, dataset):
    recipe = ci_recipe(tmp_path, dataset, train={"eval_split": "nosuchsplit"})
    runs = tmp_path / "runs"
    plan = plan_for(recipe, runs, only="variant=on|fixmatch")
    summary = execute(plan, EngineOptions(workers=1, threads=1), runs)
    assert summary.failed == 3 and not summary.ok  # every run was tried
    for run in plan.runs:
        d = Path(run.run_dir)
        res = read_json(d / "result.json")
        assert res["status"] == "failed" and "nosuchsplit" in res["reason"]
        assert not (d / "DONE").exists() and read_json(d / "run.json")["run_id"] == run.run_id


def _cli(*args: str, **kw) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, "-c", "from sslbench.cli import main; main()", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def test_cli_user_errors_exit_2_and_write_nothing(tmp_path, dataset):
    recipe = ci_recipe(tmp_path, dataset)
    proc = _cli("ablate", "--grid", str(recipe), "--runs-dir", str(tmp_path / "runs"), "--only", "seeed=1")
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and "did you mean 'seed'" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "runs").exists()
    proc = _cli("ablate", "--grid", str(recipe), "--runs-dir", str(tmp_path / "runs"), "--dry-run",
                "--only", "variant=flexmatch|freematch")
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0 and "4 runs (of 7 in the grid), 0 already done" in out
    assert not (tmp_path / "runs").exists()


def test_sigkill_mid_grid_then_restart_matches_an_uninterrupted_grid(tmp_path, dataset, local_grid):
    """Two epochs per run, so a killed run has a checkpoint to resume from."""
    grid = {"axes": {"seed": [0], "train_size": [12]},
            "blocks": [{"name": "on", "axes": {"variant": ["on"], "train_size": [12, 24]}},
                       {"name": "flex", "axes": {"variant": ["flexmatch"], "tau_lb": [0.5], "topk": ["full"]}}]}
    recipe = ci_recipe(tmp_path, dataset, train={"epochs": 2}, grid=grid)
    args = ["ablate", "--grid", str(recipe), "--threads-per-run", "1"]
    reference = tmp_path / "reference"
    assert execute(plan_for(recipe, reference), EngineOptions(workers=2, threads=1), reference).ok

    runs = tmp_path / "runs"
    # one worker while killing: a loaded machine cannot let all three runs finish before the kill lands
    proc = _cli(*args, "--workers", "1", "--runs-dir", str(runs))
    deadline = time.monotonic() + 300
    while not list(runs.glob("*/DONE")) and time.monotonic() < deadline:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate()
    survivors = {p.parent.name: p.parent.joinpath("result.json").read_bytes() for p in runs.glob("*/DONE")}
    assert 1 <= len(survivors) < 3
    for lock in runs.glob("*/.lock"):  # the killed grid's workers die with it and release their locks
        for _ in range(100):
            probe = RunLock(lock.parent)
            if probe.acquire():
                probe.release()
                break
            time.sleep(0.1)
        else:
            pytest.fail(f"{lock} still held after the ablate process was killed")

    proc = _cli(*args, "--workers", "2", "--runs-dir", str(runs))
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert results(runs) == results(reference) and len(results(runs)) == 3
    for name, content in survivors.items():  # completed runs were kept, not run again
        assert (runs / name / "result.json").read_bytes() == content



@pytest.mark.parametrize("how", ["SIGTERM", "Ctrl-C", "SIGKILL"])
def test_killing_ablate_stops_its_workers(tmp_path, dataset, how, kill_mid_run):
    """SIGTERM, or Ctrl-C (SIGINT to the terminal's process group), stops the runs in flight, the forkserver
    and the ablate process, with one line and no traceback; after SIGKILL the workers notice and exit."""
    recipe = ci_recipe(tmp_path, dataset, train={"epochs": 10_000})  # runs that would take minutes
    runs = tmp_path / "runs"
    code, stderr = kill_mid_run(tmp_path, ["ablate", "--grid", str(recipe), "--runs-dir", str(runs), "--workers", "2",
                                            "--only", "variant=on"],
                                 lambda: len(list(runs.glob("*/config.json"))) >= 2, how)  # written in both workers
    if how == "SIGKILL":
        assert code == -signal.SIGKILL
    else:
        assert code == 128 + (signal.SIGTERM if how == "SIGTERM" else signal.SIGINT), stderr
        assert "interrupted: 2 runs in flight stopped; rerun the same command to resume" in stderr
        assert "Traceback" not in stderr and "leaked" not in stderr, stderr  # workers exit cleanly on SIGTERM
    assert not list(runs.glob("*/DONE"))


def _engine_with_a_sleeper():
    """A local engine whose one worker is busy for two minutes; returns it and the worker process."""
    import multiprocessing

    from sslbench.runner.engines import LocalEngine

    engine = LocalEngine(EngineOptions(workers=1, threads=1))
    engine.groups[0] = [{"name": "sleeper"}]
    engine.units.submit(0, time.sleep, 120)
    assert engine.units.wait(timeout=1.0) == []  # started, still sleeping
    (proc,) = multiprocessing.active_children()
    assert engine.running() == 1 and proc.is_alive()
    return engine, proc


def test_a_signal_is_raised_by_poll_and_close_stops_the_run_in_flight(capfd):
    """The handler only records the signal (no exit from inside another ``except``); the next poll exits 143 and
    close stops the worker and says so."""
    engine, proc = _engine_with_a_sleeper()
    t0 = time.monotonic()
    engine._interrupt(signal.SIGTERM, None)  # what the handler does when the signal comes
    with pytest.raises(SystemExit) as poll_exit:
        engine.poll(timeout=0.1)
    with pytest.raises(SystemExit) as close_exit:
        engine.close()
    assert poll_exit.value.code == close_exit.value.code == 128 + signal.SIGTERM
    assert not proc.is_alive() and engine.pending() == 0 and time.monotonic() - t0 < 20
    assert "interrupted: 1 run in flight stopped; rerun the same command to resume" in capfd.readouterr().err


def test_closing_the_engine_on_an_error_stops_the_run_in_flight():
    """Reached through an error of the caller's (no signal), close stops the worker rather than wait two minutes."""
    engine, proc = _engine_with_a_sleeper()
    t0 = time.monotonic()
    engine.close()
    assert not proc.is_alive() and time.monotonic() - t0 < 20


def _fake_run(task: dict) -> dict:
    return {"run_id": task["run_id"], "name": task["name"], "status": "ok"}


def test_a_run_whose_process_dies_is_a_failed_outcome_and_the_others_go_on():
    """Killed or out of memory: that run is recorded as failed with the reason, the other run's outcome comes back."""
    from sslbench.runner.engines import LocalEngine

    engine = LocalEngine(EngineOptions(workers=2, threads=1, start_method="spawn"))
    try:
        engine.groups = {0: [{"run_id": "a", "name": "killed"}], 1: [{"run_id": "b", "name": "fine"}]}
        engine.units.submit(0, os._exit, 9)
        engine.units.submit(1, _fake_run, {"run_id": "b", "name": "fine"})
        outcomes, deadline = [], time.monotonic() + 120
        while engine.pending() and time.monotonic() < deadline:
            outcomes += engine.poll(timeout=1.0)
    finally:
        engine.close()
    by_name = {o["name"]: o for o in outcomes}
    assert by_name["fine"]["status"] == "ok"
    assert by_name["killed"]["status"] == "failed"
    assert by_name["killed"]["reason"] == "ProcessFailed: its process ended with exit code 9 without a result"


FAKE_TRAIN = """
import time
from pydantic import BaseModel

class Config(BaseModel):
    threads: int = 1
    device: str = "cpu"
    seconds: float = 0.0

def train(cfg, run_dir, progress=False):
    time.sleep(cfg.seconds)
    (run_dir / "result.json").write_text('{"status": "ok"}')
    return {"status": "ok"}
"""


def test_a_resumed_run_counts_the_compute_time_of_its_earlier_processes(tmp_path, monkeypatch):
    """A killed process counts from its start to the last file it wrote (its pack share in a pack); one that ended
    (a failed run, retried) with the total it wrote; before, run.json held only the last process's time."""
    from sslbench.runner.worker import execute_run

    (tmp_path / "fake_train_mod.py").write_text(FAKE_TRAIN)
    monkeypatch.syspath_prepend(str(tmp_path))

    def task(name: str, seconds: float = 0.0) -> dict:
        return {"run_id": name, "name": name, "block": "b", "axes": {}, "run_dir": str(tmp_path / name),
                "config": {"seconds": seconds}, "train_fn": "fake_train_mod:train",
                "config_model": "fake_train_mod:Config"}

    def started(run_dir: Path, ago: float, **meta) -> None:  # the run.json a process wrote as it started
        run_dir.mkdir()
        (run_dir / "run.json").write_text(json.dumps({"compute_time_s": None, **meta}))
        os.utime(run_dir / "run.json", (now - ago, now - ago))

    now = time.time()
    killed = tmp_path / "killed"  # started 100 s ago, its last checkpoint 40 s ago, then killed
    started(killed, 100, processes=1, earlier_compute_s=0.0)
    (killed / "checkpoint.pt").write_bytes(b"x")
    os.utime(killed / "checkpoint.pt", (now - 40, now - 40))
    assert execute_run(task("killed", 0.2))["status"] == "ok"
    meta = read_json(killed / "run.json")
    assert meta["processes"] == 2 and meta["earlier_compute_s"] == pytest.approx(60, abs=1)
    assert meta["compute_time_s"] == pytest.approx(60.2, abs=1) and meta["compute_time_s"] > meta["earlier_compute_s"]

    packed = tmp_path / "packed"  # the same, in a pack of 4: a quarter of the process's time is this run's
    started(packed, 100, pack_size=4, processes=2, earlier_compute_s=5.0)
    (packed / "metrics.jsonl").write_text("{}\n")
    os.utime(packed / "metrics.jsonl", (now - 20, now - 20))
    execute_run(task("packed"))
    meta = read_json(packed / "run.json")
    assert meta["processes"] == 3 and meta["earlier_compute_s"] == pytest.approx(5 + 80 / 4, abs=1)

    retried = tmp_path / "retried"  # a failed process wrote its total (its earlier processes' included)
    retried.mkdir()
    (retried / "run.json").write_text(json.dumps({"compute_time_s": 12.5, "processes": 2}))
    execute_run(task("retried"))
    meta = read_json(retried / "run.json")
    assert meta["earlier_compute_s"] == 12.5 and meta["processes"] == 3
    quiet = tmp_path / "quiet"  # killed before it wrote anything else: nothing to count
    started(quiet, 100)
    execute_run(task("quiet"))
    meta = read_json(quiet / "run.json")
    assert meta["earlier_compute_s"] == 0 and meta["processes"] == 2

    execute_run(task("fresh"))
    meta = read_json(tmp_path / "fresh" / "run.json")
    assert meta["processes"] == 1 and meta["earlier_compute_s"] == 0 and meta["compute_time_s"] < 5


def test_ray_engine_on_a_local_cluster(tmp_path, local_grid):
    pytest.importorskip("ray")
    recipe, local_runs, _, _ = local_grid
    runs = tmp_path / "runs"
    plan = plan_for(recipe, runs, only="variant=on|flexmatch,topk=full")
    summary = execute(plan, EngineOptions(engine="ray", workers=2, threads=1), runs)
    assert summary.ok and summary.count("ok", "diverged") == len(plan.runs) == 3
    local = results(local_runs)
    assert results(runs) == {name: local[name] for name in results(runs)}


def test_slurm_engine_through_submitit(tmp_path, local_grid):
    """submitit's debug executor runs the job array in this process: the same tasks, the same results."""
    pytest.importorskip("submitit")
    from sslbench.runner.engines import CheckpointableRun

    recipe, local_runs, _, _ = local_grid
    runs = tmp_path / "runs"
    plan = plan_for(recipe, runs, only="variant=on,train_size=12")
    summary = execute(plan, EngineOptions(engine="slurm", workers=2, threads=1, cluster="debug", time_min=5), runs)
    assert summary.ok and summary.count("ok") == 1
    assert results(runs) == {name: results(local_runs)[name] for name in results(runs)}
    job = CheckpointableRun()
    task = {"run_id": "x"}
    requeued = job.checkpoint(task)  # on preemption: the same callable and task, resumed from checkpoint.pt
    assert requeued.function is job and requeued.args == (task,)


# -- packs: many runs in one process (sslbench.train.packed) ------------------------------------------------


def assert_close_results(a: dict, b: dict, rtol=1e-4, atol=1e-6) -> None:
    """The packed engine's tolerance (tests/test_train_packed.py): floats within rtol/atol, the rest equal."""
    import math

    assert a.keys() == b.keys()
    for name in a:
        for x, y in [(a[name]["result"], b[name]["result"]), *zip(a[name]["metrics"], b[name]["metrics"])]:
            assert x.keys() == y.keys()
            for k in x:
                if isinstance(x[k], float) and isinstance(y[k], float):
                    tol = 0.05 if k == "actor_angle_deg_median" else atol
                    assert math.isclose(x[k], y[k], rel_tol=rtol, abs_tol=tol), (name, k, x[k], y[k])
                else:
                    assert x[k] == y[k], (name, k)


def test_packed_engine_gives_the_local_engines_runs(tmp_path, local_grid):
    recipe, local_runs, _, _ = local_grid
    runs = tmp_path / "runs"
    plan = plan_for(recipe, runs, only="topk=full")
    summary = execute(plan, EngineOptions(engine="packed", pack=4, workers=1, threads=1), runs)
    assert summary.ok and summary.count("ok", "diverged") == len(plan.runs) == 5
    sizes = []
    for run in plan.runs:
        d = Path(run.run_dir)
        meta = read_json(d / "run.json")
        assert RUN_JSON_KEYS <= set(meta) and meta["compute_time_s"] > 0 and (d / "DONE").exists()
        sizes.append(meta["pack_size"])
    assert sorted(sizes) == [1, 4, 4, 4, 4]  # 5 runs in packs of up to 4
    assert_close_results(results(runs), results(local_runs))
    again = execute(plan_for(recipe, runs, only="topk=full"), EngineOptions(engine="packed", pack=4), runs)
    assert again.outcomes == [] and again.skipped_done == 5
    from sslbench.report import write_report

    summary = write_report(runs, tmp_path / "report", recipe_path=recipe, formats="markdown", figures=False)
    assert (tmp_path / "report" / "table1.md").exists(), summary


def test_pack_groups_runs_that_can_train_together(tmp_path, dataset):
    from sslbench.runner.ablate import task_of
    from sslbench.runner.engines import make_groups

    recipe = ci_recipe(tmp_path, dataset)
    plan = plan_for(recipe, tmp_path / "runs")  # 7 runs: ON n12 / n24, FixMatch, 4 adaptive, all n12 but one
    tasks = [task_of(r, 1, None) for r in plan.runs]
    groups = make_groups(tasks, pack=3)
    assert [len(g) for g in groups] == [3, 3, 1]
    assert groups[0][0]["axes"]["train_size"] == 24  # the longest run first: runs of a pack end together
    assert [len(g) for g in make_groups(tasks, pack=None, runs_per_job=3)] == [3, 3, 1]


def test_ray_and_slurm_tasks_train_packs(tmp_path, local_grid):
    pytest.importorskip("ray")
    pytest.importorskip("submitit")
    recipe, local_runs, _, _ = local_grid
    for engine, extra in (("ray", {"pack": 2}), ("slurm", {"pack": 2, "cluster": "debug", "time_min": 5}),
                          ("slurm", {"runs_per_job": 2, "cluster": "debug", "time_min": 5})):
        runs = tmp_path / f"{engine}-{'pack' if 'pack' in extra else 'batch'}"
        plan = plan_for(recipe, runs, only="variant=on|fixmatch")
        summary = execute(plan, EngineOptions(engine=engine, workers=2, threads=1, **extra), runs)
        assert summary.ok and summary.count("ok") == 3, (engine, summary.outcomes)
        mine = results(runs)
        assert_close_results(mine, {name: results(local_runs)[name] for name in mine})
        sizes = sorted(str(read_json(Path(r.run_dir) / "run.json").get("pack_size")) for r in plan.runs)
        assert sizes == (["None"] * 3 if "runs_per_job" in extra else ["1", "2", "2"]), engine


def test_fractional_gpus_on_slurm_and_pack_on_local_are_one_line_errors(tmp_path, dataset):
    from sslbench.errors import UserError
    from sslbench.runner.engines import SlurmEngine

    pytest.importorskip("submitit")
    with pytest.raises(UserError, match="whole GPUs.*--pack"):
        SlurmEngine(EngineOptions(engine="slurm", gpus_per_run=0.5, cluster="debug"), tmp_path)
    recipe = ci_recipe(tmp_path, dataset)
    for args, words in ((["--engine", "local", "--pack", "4"], "--engine packed"),
                        (["--engine", "slurm", "--gpus-per-run", "0.5"], "whole GPUs"),
                        (["--engine", "packed", "--runs-per-job", "2"], "--runs-per-job")):
        proc = _cli("ablate", "--grid", str(recipe), "--runs-dir", str(tmp_path / "runs"), *args)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 2 and words in err and len(err.strip().splitlines()) == 1, (args, err)
    assert not (tmp_path / "runs").exists()
