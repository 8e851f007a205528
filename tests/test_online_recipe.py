"""Online recipes: the shipped recipes plan the paper's variants x 2 seeds; errors; `sslbench online` end to end."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", ["online.yaml", "online_paper.yaml"])
def test_shipped_recipes_plan_four_variants_by_two_seeds(name, tmp_path):
    from sslbench.online.recipe import load_online_recipe, plan_online, relative_cost

    recipe = load_online_recipe(ROOT / "recipes" / name)
    runs, all_specs, total = plan_online(recipe, name, tmp_path, "fp")
    controls = [r for r in runs if r.block == "control"]
    # online.yaml also runs the control: the warm start acting alone on each seed's bins (0 training steps)
    assert len(controls) == (2 if name == "online.yaml" else 0)
    assert total == len(runs) == 8 + len(controls) and len(set(r.run_id for r in runs)) == len(runs)
    specs = {r.run_id: all_specs[r.run_id] for r in runs if r.block != "control"}
    for c in controls:
        cfg = all_specs[c.run_id].model_dump()
        assert cfg["train_steps_per_attempt"] == 0 and cfg["ssl"]["variant"] == "on"
        twin = next(all_specs[r.run_id].model_dump() for r in runs
                    if r.block == "on" and r.axes["seed"] == c.axes["seed"])  # ON's run of the same seed
        assert {k: v for k, v in cfg.items() if k != "train_steps_per_attempt"} == \
            {k: v for k, v in twin.items() if k != "train_steps_per_attempt"}
    cells = {(s.ssl.variant, s.ssl.tau_lb, s.ssl.soft, s.ssl.contextual, s.ssl.topk) for s in specs.values()}
    assert cells == {("on", None, False, False, None), ("fixmatch", None, False, False, None),
                     ("flexmatch", 0.9, False, False, None), ("flexmatch", 0.9, True, True, None)}
    for s in specs.values():
        if name == "online_paper.yaml":  # the paper's online rate, actor and critic
            assert s.optim.lr == 1e-5 and s.optim.actor_lr is None
        else:  # the critic learns, the warm start's actor is kept (docs/learning.md)
            assert s.optim.lr == 1e-4 and s.optim.actor_lr == 0.0
        # the paper's 10:1; the quick recipe 3:1 over 80 bins, the paper-scale recipe's length (docs/learning.md)
        assert s.train_steps_per_attempt == (10 if name == "online_paper.yaml" else 3) and s.bins == 80
        assert s.max_attempts_per_bin == 15
        assert s.sim.objects == "10-12" and s.sim.scene_set == "online" and s.window == 15
        assert s.replay_capacity == 500
        # online.yaml plays every final policy on 600 held-out attempts; online_paper.yaml measures nothing more
        assert (s.evaluation.sim.attempts if s.evaluation.sim else None) == (600 if name == "online.yaml" else None)
    assert sorted(s.seed for s in specs.values()) == [0, 0, 0, 0, 1, 1, 1, 1]
    per_seed = 4 + len(controls) // 2
    assert [r.axes["seed"] for r in runs] == [0] * per_seed + [1] * per_seed  # seed-major
    costs = [relative_cost(all_specs[r.run_id]) for r in runs]
    assert all(costs[i] >= costs[i + 1] for i in range(per_seed - 1))  # the longest first within a seed
    assert runs[0].block != "on" and runs[per_seed - 1].block == ("control" if controls else "on")
    again, _, _ = plan_online(recipe, name, tmp_path, "fp")
    assert [r.run_id for r in again] == [r.run_id for r in runs]  # ids come from the recipe alone
    other, _, _ = plan_online(recipe, name, tmp_path, "another-checkpoint")
    assert not set(r.run_id for r in other) & set(r.run_id for r in runs)
    only, _, _ = plan_online(recipe, name, tmp_path, "fp", only="variant=flexmatch,soft=yes")
    assert len(only) == 2 and all(specs[r.run_id].ssl.soft for r in only)


def _write(tmp_path, data) -> Path:
    path = tmp_path / "r.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _recipe(tmp_path) -> dict:
    return yaml.safe_load((ROOT / "recipes" / "online.yaml").read_text())


def _shrink(data: dict) -> None:
    """The shipped recipe at a test's size: a tiny warm start, chosen on 3 validation attempts (the recipe's 600
    took over 2 min of a test's time), and 2 bins of 2 attempts per run."""
    data["pretrain"]["collect"].update(attempts=4, workers=1, resolution=16)
    data["pretrain"]["train"].update(epochs=1, network={"widths": [4, 8], "embed_dim": 8, "head_hidden": 8})
    data["pretrain"]["select"]["sim"].update(attempts=3, objects="4-5")
    data["online"].update(bins=2, max_attempts_per_bin=2, train_steps_per_attempt=1, replay_capacity=4)
    data["online"]["sim"].update(objects="4-5", resolution=16)


def _block(data: dict, name: str) -> dict:
    return next(b for b in data["grid"]["blocks"] if b["name"] == name)


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["online"].update(bisn=3), "did you mean 'bins'"),
    (lambda d: _block(d, "on").update(axs={}), "did you mean 'axes'"),
    (lambda d: d["online"]["sim"].update(resolutoin=32), "did you mean 'sim.resolution'"),
    (lambda d: d["grid"]["axes"].update(train_size=[10]), "train_size does not apply"),
    (lambda d: d["online"].update(init="x.pt"), "online.init is set from pretrain.checkpoint"),
    (lambda d: d["online"].update(exploration={"rule": "boltzmann"}), "exploration.rule"),
    (lambda d: _block(d, "on").update(train={"optim": {"lrr": 1}}), "grid block 'on'.*lrr"),
    (lambda d: _block(d, "on").update(train={"init": "x.pt"}), "init is set from pretrain.checkpoint"),
    (lambda d: d["online"]["evaluation"]["sim"].update(atempts=5), "did you mean 'evaluation.sim.attempts'"),
    (lambda d: d["pretrain"]["select"].update(seeds=[0, 1, 1]), "pretrain.select.seeds.*names seed 1 more than once"),
])
def test_recipe_errors_are_one_line(tmp_path, edit, message):
    from sslbench.errors import UserError
    from sslbench.online.recipe import load_online_recipe

    data = _recipe(tmp_path)
    edit(data)
    with pytest.raises(UserError, match=message) as err:
        load_online_recipe(_write(tmp_path, data))
    assert "\n" not in str(err.value)


def test_online_command_end_to_end_resumes_and_reports(tmp_path, monkeypatch):
    """Warm start made from a tiny offline collection, one tiny online run through the runner's local
    engine, DONE skipped on a rerun, and `sslbench report` renders Table II from the run directory."""
    from typer.testing import CliRunner

    from sslbench.cli import app

    monkeypatch.chdir(tmp_path)
    data = _recipe(tmp_path)
    _shrink(data)
    del data["online"]["evaluation"]  # measured by test_control_runs_and_the_final_evaluation_reach_table_ii
    recipe = _write(tmp_path, data)
    runner = CliRunner()
    args = ["online", "--recipe", str(recipe), "--runs-dir", "runs/online", "--workers", "1",
            "--only", "variant=flexmatch,soft=yes,seed=0"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    assert (tmp_path / data["pretrain"]["checkpoint"]).is_file()
    (run_dir,) = list((tmp_path / "runs/online").iterdir())
    assert (run_dir / "DONE").exists()
    result = json.loads((run_dir / "result.json").read_text())
    assert result["kind"] == "online" and result["status"] == "ok" and result["bins"] == 2
    info = json.loads((run_dir / "run.json").read_text())
    assert info["run_id"] in run_dir.name and info["axes"]["variant"] == "flexmatch"
    assert json.loads((run_dir / "config.json").read_text())["ssl"]["contextual"] is True
    again = runner.invoke(app, args)
    assert again.exit_code == 0 and "1 already done" in again.output
    rep = runner.invoke(app, ["report", "runs/online", "--out", "report"])
    assert rep.exit_code == 0, rep.output
    table = (tmp_path / "report" / "table2.csv").read_text()
    assert "flexmatch" in table


def test_a_block_with_its_own_online_settings(tmp_path):
    """A block's train: is a partial OnlineConfig over online: (another learning rate), named by its block."""
    from sslbench.online.recipe import load_online_recipe, plan_online

    data = _recipe(tmp_path)
    block = dict(_block(data, "on"), name="on-lr", train={"optim": {"lr": 3.0e-4}})
    data["grid"]["blocks"].append(block)
    recipe = load_online_recipe(_write(tmp_path, data))
    runs, specs, total = plan_online(recipe, "r.yaml", tmp_path, "fp")
    assert total == len(runs) == 12
    lr = {r.name: specs[r.run_id].optim.lr for r in runs}
    ours = [n for n in lr if n.startswith("online-on-lr-")]
    assert len(ours) == 2 and all(lr[n] == 3.0e-4 for n in ours)
    base = data["online"]["optim"]["lr"]
    assert all(v == base for n, v in lr.items() if n not in ours)
    assert all(specs[r.run_id].optim.batch_size == data["online"]["optim"]["batch_size"] for r in runs)


def _blocks(reference: dict) -> dict:
    """The changes each shipped study of recipes/online.yaml's ON makes to the recipe's settings."""
    return {
        "online-on-pilots": {"lr3e-4": {"optim": {**reference["optim"], "lr": 3.0e-4}}, "bins60": {"bins": 60},
                             "bins120": {"bins": 120}},
        "online-anchor-pilots": {"anchor1": {"optim": {**reference["optim"], "anchor_weight": 1.0}},
                                 "anchor10": {"optim": {**reference["optim"], "anchor_weight": 10.0}}},
        # the same bins with no training steps: as the recipe, with epsilon 0, with the greedy rule, over 120 bins
        "online-no-learning": {
            "no-training": {"train_steps_per_attempt": 0},
            "no-training-eps0": {"train_steps_per_attempt": 0,
                                 "exploration": {**reference["exploration"], "epsilon": 0.0}},
            "no-training-greedy": {"train_steps_per_attempt": 0,
                                   "exploration": {**reference["exploration"], "rule": "greedy"}},
            "no-training-bins120": {"train_steps_per_attempt": 0, "bins": 120}},
        # the schedule: as it was, 80 bins at 3 steps per attempt (the recipe now), and those bins' control
        "online-steps-pilots": {"steps10": {}, "steps3-bins80": {"bins": 80, "train_steps_per_attempt": 3},
                                "no-training-bins80": {"bins": 80, "train_steps_per_attempt": 0}},
    }


def _assert_on_blocks(runs, specs, reference: dict, blocks: dict) -> None:
    """Every block ran at seeds 0 and 1, all ON, each run's settings the reference's with its block's changes."""
    assert sorted((r.block, r.axes["seed"]) for r in runs) == sorted((b, s) for b in blocks for s in (0, 1))
    for r in runs:
        got = specs[r.run_id].model_dump()
        assert got["ssl"]["variant"] == "on"
        expected = {**reference, **blocks[r.block]}
        assert {k: v for k, v in got.items() if k not in ("seed", "ssl")} == \
            {k: v for k, v in expected.items() if k not in ("seed", "ssl")}


@pytest.mark.parametrize("study", ["online-on-pilots", "online-no-learning", "online-anchor-pilots",
                                   "online-steps-pilots"])
def test_online_studies_differ_from_the_online_recipes_on_in_their_blocks_change_only(tmp_path, study):
    """docs/studies/online-on-pilots.yaml (ON at critic lr 3e-4, 60 and 120 bins), online-no-learning.yaml (the
    control: ON's bins without training) and online-anchor-pilots.yaml (the warm-start anchor at 1 and 10) start
    from the recipe's warm start, 2 seeds per block, and change only what their block names, against the recipe as
    it was before its anchor (all three were run then); online-steps-pilots.yaml against the recipe as it was
    before its 80 bins at 3 steps per attempt (30 bins at 10), anchor included."""
    from sslbench.online.recipe import base_config, load_online_recipe, plan_online

    online = load_online_recipe(ROOT / "recipes" / "online.yaml")
    assert (online.online.pop("bins"), online.online.pop("train_steps_per_attempt")) == (80, 3)
    online.online.update(bins=30, train_steps_per_attempt=10)  # the recipe before its schedule change
    assert online.online.pop("evaluation") == {"sim": {"attempts": 600}}  # added after every study was run
    if study != "online-steps-pilots":
        assert online.online["optim"].pop("anchor_weight") == 10.0  # the recipe before its anchor
    other = load_online_recipe(ROOT / "docs" / "studies" / f"{study}.yaml")
    # run from the shared warm start, before the recipe chose its own among pretraining seeds
    shared = online.pretrain.model_copy(update={"checkpoint": "runs/warm-start-64/pretrain.pt", "select": None})
    assert other.pretrain == shared and other.online == online.online
    online = online.model_copy(update={"pretrain": shared})
    runs, specs, _ = plan_online(other, study, tmp_path, "fp")
    reference = base_config(online).model_dump()
    blocks = _blocks(reference)[study]
    _assert_on_blocks(runs, specs, reference, blocks)


def test_the_exploration_pilots_differ_from_the_online_recipe_in_their_blocks_only(tmp_path):
    """docs/studies/online-exploration-pilots.yaml is recipes/online.yaml as it is (its warm start chosen among
    pretraining seeds 0-2, its 80 bins at 3 steps, its held-out evaluation) except, per block: epsilon 0 for a
    control and for ON, and epsilon 0 with the critic at 2e-4; 2 seeds each, all ON."""
    from sslbench.online.recipe import base_config, load_online_recipe, plan_online

    online = load_online_recipe(ROOT / "recipes" / "online.yaml")
    other = load_online_recipe(ROOT / "docs" / "studies" / "online-exploration-pilots.yaml")
    assert other.pretrain == online.pretrain and other.online == online.online
    runs, specs, _ = plan_online(other, "pilots", tmp_path, "fp")
    reference = base_config(online).model_dump()
    eps0 = {"exploration": {**reference["exploration"], "epsilon": 0.0}}
    blocks = {"eps0-control": {**eps0, "train_steps_per_attempt": 0}, "eps0": eps0,
              "eps0-lr2e-4": {**eps0, "optim": {**reference["optim"], "lr": 2.0e-4}}}
    _assert_on_blocks(runs, specs, reference, blocks)


def _study(name):
    """A script of docs/studies/ as a module."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name.replace("-", "_"), ROOT / "docs" / "studies" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _study_run(folder, name, successes, attempts=10, greedy=0.6, objects=12, seconds_per_bin=1.0, overhead=10.0):
    """A finished online run folder as the study scripts read it; attempts and objects per bin or one for all, the
    loop's wall time ``seconds_per_bin`` a bin and the run's compute time ``overhead`` seconds more."""
    d = folder / f"online-{name}-0123456789"
    d.mkdir(parents=True)
    n = len(successes)
    attempts = [attempts] * n if isinstance(attempts, int) else attempts
    objects = [objects] * n if isinstance(objects, int) else objects
    steps = [sum(attempts[:i + 1]) for i in range(n)]
    lines = [{"step": steps[i], "bin": i, "bin_successes": int(successes[i]), "bin_attempts": attempts[i],
              "bin_objects": objects[i], "bin_cleared": successes[i] == objects[i],
              "trailing_success_rate": successes[i] / attempts[i], "wall_time_s": seconds_per_bin * (i + 1)}
             for i in range(n)]
    (d / "metrics.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    (d / "result.json").write_text(json.dumps({"status": "ok", "sim_success_rate": greedy}))
    (d / "run.json").write_text(json.dumps({"compute_time_s": lines[-1]["wall_time_s"] + overhead}))
    (d / "config.json").write_text(json.dumps({"window": 15, "max_attempts_per_bin": 15}))
    return d


def test_never_below_reads_each_run_against_the_warm_start_and_its_control(tmp_path, capsys):
    """docs/studies/online-never-below.py: the trailing windows after the first 100 attempts, counted below the
    control's greedy held-out figure and below the control's window on the same bins, the largest deficit."""
    never = _study("online-never-below")
    _study_run(tmp_path, "control-on-seed0", [6] * 30, greedy=0.6)
    # bin 10 fails: windows 10-24 hold it
    _study_run(tmp_path, "on-seed0", [6] * 10 + [2] + [6] * 4 + [9] * 15, greedy=0.8)
    windows = never.windows(never.load(str(tmp_path))["on-seed0"][0])
    assert [w[0] for w in windows] == list(range(10, 30))  # ending after attempt 100
    assert windows[0] == (10, 62, 110) and windows[5] == (15, 9 * 6 + 2 + 4 * 6 + 9, 150)
    never.main(str(tmp_path))
    row = capsys.readouterr().out.splitlines()[1].split()
    assert row[0] == "on-seed0" and row[1] == "20"  # 20 windows after the first 100 attempts
    assert row[2:5] == ["6", "<60.0", f"{100 * 62 / 110:.1f}"]  # below the control's greedy 60%: windows 10-15
    assert row[5:9] == ["(10)", "|", "0", "|"]  # the control's windows are all 60%: none below its own figure
    assert row[9:12] == ["6", f"{100 * 62 / 110 - 60:+.1f}", "(10,"]  # 6 below the control, at most 3.6 points


def test_target_noise_plays_a_constant_gain_on_the_controls_bins(tmp_path, capsys):
    """docs/studies/online-target-noise.py: its windows are online-never-below.py's, the intra-bin correlation
    it fits is the one a Beta-spread simulation was made with, a simulated bin ends when its objects are picked,
    and the chance of never dipping below the warm start's figure rises with the gain from ~0 at no gain to 1
    far ahead, while the chance of the last window reaching +10 is ~1/2 at +10."""
    import numpy as np

    noise, never = _study("online-target-noise"), _study("online-never-below")
    rng = np.random.default_rng(0)
    attempts = [int(a) for a in rng.integers(11, 16, size=80)]
    _study_run(tmp_path, "control-on-seed0", [int(rng.binomial(a, 0.6)) for a in attempts], attempts=attempts)
    control = noise.load_controls(str(tmp_path))["0"]
    assert control.ref == 0.6 and len(control.attempts) == 80 and (control.objects == 12).all()
    assert (control.window, control.max_attempts) == (15, 15)
    rates, after = noise.trailing(control.attempts, control.successes, control.window)
    expected = [100 * s / a for _, s, a in never.windows(never.load(str(tmp_path))["control-on-seed0"][0])]
    assert np.allclose(rates[after], expected)  # pooled over the window's attempts, not a mean of bin rates

    many = np.full(3000, 99)  # bins that are never cleared: 15 attempts each
    for rho in (0.0, 0.05, 0.2):
        tries, got = noise.simulate(many, 15, 0.6, rho, 1, np.random.default_rng(1))
        assert (tries == 15).all() and abs(got.mean() / 15 - 0.6) < 0.01
        assert abs(noise.intra_bin_correlation(tries[0], got[0]) - rho) < 0.015, rho
    assert noise.intra_bin_correlation(np.full(80, 10), np.full(80, 6)) == 0.0  # no spread at all: clipped at 0
    assert noise.intra_bin_correlation(np.full(80, 10), np.array([0, 10] * 40)) == 0.99  # all or nothing
    tries, got = noise.simulate(np.array([10, 12]), 15, 1.0, 0.0, 3, np.random.default_rng(2))
    assert (tries == [10, 12]).all() and (got == [10, 12]).all()  # cleared on the last object
    tries, got = noise.simulate(np.array([10, 12]), 15, 0.0, 0.0, 3, np.random.default_rng(2))
    assert (tries == 15).all() and (got == 0).all()

    noise.main(str(tmp_path), replicates=4000)
    out = capsys.readouterr().out.splitlines()
    rows = {r.split()[0]: r.replace("|", " ").split() for r in out if r.strip().startswith(("+", "-")) and "|" in r}
    for never_col, last_col in ((5, 6), (10, 11)):  # the binomial model's columns, then the bins model's
        chance = [float(rows[g][never_col]) for g in ("+0.0", "+5.0", "+10.0", "+20.0")]
        assert chance == sorted(chance) and chance[0] < 0.05 and chance[-1] > 0.99
        assert 0.35 < float(rows["+10.0"][last_col]) < 0.65
    control_row = next(r for r in out if r.strip().startswith("the control")).replace("|", " ").split()
    assert int(control_row[2]) == sum(r < 60.0 for r in expected)
    assert out[-2].startswith("under 60% on 600 held-out attempts, the chance of a policy at 60.0%: 0.48,")
    assert out[-1].startswith("under 60% on 1000 held-out attempts, the chance of a policy at 60.0%: 0.49,")


def test_the_study_scripts_name_a_missing_run_or_a_bad_argument_in_one_line(tmp_path):
    """A runs folder without finished runs, a run without its seed's control or ON run, or a number argument
    that is not one: one line naming what is wrong, exit 1, no traceback. A failed run counts as missing."""
    import subprocess
    import sys

    def fails(name, *args):
        script = ROOT / "docs" / "studies" / f"{name}.py"
        res = subprocess.run([sys.executable, str(script), *map(str, args)], capture_output=True, text=True)
        assert res.returncode == 1 and res.stdout == "" and len(res.stderr.strip().splitlines()) == 1, res.stderr
        assert res.stderr.startswith(f"{name}: ")
        return res.stderr

    for name in ("online-never-below", "online-bins-cut", "online-target-noise"):
        assert str(tmp_path / "nothing") in fails(name, tmp_path / "nothing")
    lone = tmp_path / "no-control"
    _study_run(lone, "on-seed0", [6] * 20)
    _study_run(lone, "fixmatch-tau0.95-seed3", [6] * 20)
    failed = _study_run(lone, "control-on-seed0", [6] * 20)
    (failed / "result.json").write_text(json.dumps({"status": "failed"}))
    assert "on-seed0" in fails("online-never-below", lone)
    assert "control-on-seed0, control-on-seed3, on-seed3" in fails("online-bins-cut", lone)
    assert "no finished control run" in fails("online-target-noise", lone)
    assert "'x'" in fails("online-never-below", lone, "x") and "'x'" in fails("online-bins-cut", lone, "x")
    assert "'0'" in fails("online-target-noise", lone, "0")


def test_control_runs_and_the_final_evaluation_reach_table_ii(tmp_path, monkeypatch):
    """The recipe's control block (the warm start acting alone) and evaluation.sim through `sslbench online`:
    each run's result holds its final policy's greedy held-out success, the control's equals `sslbench
    evaluate` of the warm start on the same bins, and the report shows the control row, the SR - WS column,
    the greedy column and finding T2-learn."""
    from typer.testing import CliRunner

    from sslbench.cli import app

    monkeypatch.chdir(tmp_path)
    data = _recipe(tmp_path)
    _shrink(data)
    data["online"]["evaluation"]["sim"].update(attempts=3, objects="4-5")
    recipe = _write(tmp_path, data)
    runner = CliRunner()
    res = runner.invoke(app, ["online", "--recipe", str(recipe), "--runs-dir", "runs/online", "--workers", "1",
                              "--only", "variant=on", "--report", "report"])
    assert res.exit_code == 0, res.output
    results = {p.name: json.loads((p / "result.json").read_text()) for p in (tmp_path / "runs/online").iterdir()
               if not p.name.startswith(".")}
    assert len(results) == 4 and sum(n.startswith("online-control-") for n in results) == 2
    for name, r in results.items():
        assert r["sim_attempts"] == 3 and 0.0 <= r["sim_success_rate"] <= 1.0, name
        assert r["train_steps"] == (0 if name.startswith("online-control-") else 4), name
    warm = runner.invoke(app, ["evaluate", data["pretrain"]["checkpoint"], "--sim", "--attempts", "3", "--objects",
                               "4-5", "--json"])
    assert warm.exit_code == 0, warm.output
    warm_rate = json.loads(warm.output.strip().splitlines()[-1])["success_rate"]
    for name, r in results.items():
        if name.startswith("online-control-"):
            assert r["sim_success_rate"] == warm_rate and r["sim"]["reasons"] == \
                json.loads(warm.output.strip().splitlines()[-1])["reasons"]
    table = (tmp_path / "report" / "table2.md").read_text()
    assert "Warm start (no training)" in table and "SR − WS (pp)" in table and "Greedy held-out (%)" in table
    findings = (tmp_path / "report" / "report.md").read_text()
    assert "T2-learn" in findings and "T2-final" in findings
    comps = (tmp_path / "report" / "table2_comparisons.csv").read_text()
    assert "vs control" in comps and "sim_success_rate" in comps


def test_evaluation_is_left_out_of_the_dump_while_it_measures_nothing():
    """A run made before ``evaluation`` existed keeps its config and run id; a run that sets it differs."""
    from sslbench.online.config import OnlineConfig

    plain = OnlineConfig(init="w.pt")
    assert "evaluation" not in plain.model_dump() and "evaluation" not in plain.model_dump_json()
    measured = OnlineConfig(init="w.pt", evaluation={"sim": {"attempts": 50}})
    assert measured.model_dump()["evaluation"]["sim"]["attempts"] == 50
    assert OnlineConfig.model_validate(measured.model_dump()) == measured  # the dump reads back
    assert OnlineConfig.model_validate(plain.model_dump()) == plain


def test_the_bins_cut_reads_shorter_runs_off_a_finished_one(tmp_path, capsys):
    """docs/studies/online-bins-cut.py: the window at N bins is bins N-15 .. N-1 of the run, the gain is ON's
    minus the control's on those bins, the budget adds the selection to half the runs' compute to bin N."""
    cut = _study("online-bins-cut")
    _study_run(tmp_path, "on-seed0", [5] * 30 + [8] * 10 + [10] * 5, objects=10, seconds_per_bin=6.0, overhead=60.0)
    _study_run(tmp_path, "control-on-seed0", [5] * 45, objects=10, seconds_per_bin=1.0, overhead=60.0)
    runs = cut.load(str(tmp_path))
    assert set(runs) == {"on-seed0", "control-on-seed0"} and runs["on-seed0"][1] == 60.0
    assert cut.window(runs["on-seed0"][0], 40) == (100 * (5 * 5 + 8 * 10) / 150, 0.0)
    assert cut.window(runs["on-seed0"][0], 45) == (100 * (8 * 10 + 10 * 5) / 150, 100 * 5 / 15)
    assert cut.lowest(runs["on-seed0"][0], 45) == 50.0  # after the first 100 attempts
    cut.main(str(tmp_path))
    rows = capsys.readouterr().out.splitlines()[1:]
    assert [r.split()[0] for r in rows] == ["40", "45"]
    budget = cut.SELECTION_MIN + (6.0 * 40 + 60 + 1.0 * 40 + 60) / 2 / 60
    assert rows[0].split()[1] == f"{budget:.1f}" and f"{100 * 105 / 150 - 50:+.1f}" in rows[0]


def test_learning_curves_play_a_learner_on_the_controls_bins(tmp_path, capsys):
    """docs/studies/online-learning-curves.py: a ramp's gain, a simulated rate that follows the curve over the
    attempts played, a constant curve that meets the targets as online-target-noise.py's constant gain does, the
    windows read at the bin that holds an attempt, and the rows it prints."""
    import numpy as np

    curves, noise = _study("online-learning-curves"), _study("online-target-noise")
    assert list(curves.ramp(10.0, 100)(np.array([0, 50, 100, 400]))) == [0.0, 5.0, 10.0, 10.0]
    assert list(curves.ramp(7.5, 0)(np.array([0, 900]))) == [7.5, 7.5]

    never_cleared = np.full(40, 99)  # 15 attempts a bin: bin k starts after 15 k attempts
    tries, got = curves.simulate_curve(never_cleared, 15, 0.5, curves.ramp(40.0, 300), 0.0, 4000,
                                       np.random.default_rng(0))
    assert (tries == 15).all()
    expected = 0.5 + 0.4 * np.minimum(1.0, 15 * np.arange(40) / 300)
    assert np.abs(got.mean(axis=0) / 15 - expected).max() < 0.012  # each bin at the curve's rate when it starts
    tries, got = curves.simulate_curve(np.array([10, 12]), 15, 1.0, curves.ramp(0.0, 0), 0.0, 3,
                                       np.random.default_rng(2))
    assert (tries == [10, 12]).all() and (got == [10, 12]).all()  # cleared on the last object, as before

    rng = np.random.default_rng(3)
    attempts = [int(a) for a in rng.integers(11, 16, size=80)]
    _study_run(tmp_path, "control-on-seed0", [int(rng.binomial(a, 0.6)) for a in attempts], attempts=attempts)
    control = noise.load_controls(str(tmp_path))["0"]
    for rho in (0.0, 0.04):  # a constant curve is the other script's policy
        mine = curves.play(control, curves.ramp(8.0, 0), rho, 6000, np.random.default_rng(4))
        theirs = noise.play(control, 0.68, rho, 6000, np.random.default_rng(5))
        assert abs(mine["never"].mean() - (theirs["below"] == 0).mean()) < 0.04, rho
        assert abs(mine["last"].mean() - (theirs["last"] >= 70.0).mean()) < 0.04, rho
    slow = curves.play(control, curves.ramp(8.0, 600), 0.0, 6000, np.random.default_rng(6))
    assert slow["never"].mean() < mine["never"].mean() - 0.2  # a learner dips more often than a constant lead
    # the window at attempt m is the one that ends with the bin holding attempt m, as the runs' own are read
    curve = curves.ramp(20.0, 400)
    played, won = curves.simulate_curve(control.objects, 15, 0.6, curve, 0.03, 50, np.random.default_rng(7))
    marks = curves.play(control, curve, 0.03, 50, np.random.default_rng(7))["marks"]
    for r in range(50):
        for m in curves.MARKS:
            k = next(i for i, total in enumerate(np.cumsum(played[r])) if total >= m)
            window = slice(max(0, k + 1 - control.window), k + 1)
            assert marks[m][r] == 100 * won[r, window].sum() / played[r, window].sum()

    t = np.arange(0, 1200, 15.0)
    gain, reach, se = curves.fitted_ramp(t, 12.0 * np.minimum(1.0, t / 300), np.full(len(t), 15.0), 1200)
    assert (round(gain, 6), reach) == (12.0, 300) and se < 1e-6  # a noiseless ramp comes back exactly


def test_learning_curves_fit_each_variant_against_its_control(tmp_path, capsys):
    """The fitted ramp and straight line with their standard errors (those of a weighted least-squares fit at the
    ramp's T), each run's windows against the control's at the marks and at both runs' last bins, the paper's
    ramps, and the rows printed."""
    import numpy as np
    import statsmodels.api as sm

    curves = _study("online-learning-curves")
    rng = np.random.default_rng(8)
    t = np.sort(rng.uniform(0, 1200, 160))
    w = rng.integers(10, 16, 160).astype(float)
    g = 12.0 * np.minimum(1.0, t / 500) + rng.normal(0, 20, 160) / np.sqrt(w / 12)
    gain, reach, se = curves.fitted_ramp(t, g, w, 1200)
    x = np.minimum(1.0, t / reach)
    wls = sm.WLS(g, x, weights=w).fit()
    assert np.isclose(gain, wls.params[0]) and np.isclose(se * np.sqrt(158 / 159), wls.bse[0])  # T is a parameter too
    slope, slope_se = curves.fitted_slope(t, g, w)
    line = sm.WLS(g, t / 100, weights=w).fit()
    assert np.isclose(slope, line.params[0]) and np.isclose(slope_se, line.bse[0])

    # ON: 10 attempts a bin, from the control's 60% to 100% (+40 points) by attempt 200; the control plays 12 a bin
    ons = [6 + round(4 * min(1.0, 10 * k / 200)) for k in range(30)]
    _study_run(tmp_path, "control-on-seed0", [7] * 29 + [12], attempts=12)
    _study_run(tmp_path, "on-seed0", ons)
    runs = curves.never.load(str(tmp_path))
    assert curves.window_at(runs["on-seed0"][0], 200) == 100 * sum(ons[5:20]) / 150  # bins 5-19: attempts 51-200
    assert curves.window_at(runs["on-seed0"][0], 201) == 100 * sum(ons[6:21]) / 150
    fit = curves.fitted_gains(runs, {"0": runs["control-on-seed0"]})["on"]
    controls = [7] * 29 + [12]
    gains = [100 * (on / 10 - c / 12) for on, c in zip(ons, controls)]  # bin by bin, at the attempts before it
    by_hand = curves.fitted_ramp(np.arange(0, 300, 10.0), np.array(gains), np.full(30, 10.0), 300)
    assert fit["runs"] == 1 and (fit["gain"], fit["reach"], fit["se"]) == by_hand and fit["reach"] in range(180, 230)
    control_last = 100 * (7 * 14 + 12) / (12 * 15)  # its last 15 bins, not its window at ON's 300 attempts
    assert np.isclose(fit["observed"][-1], 100 * sum(ons[-15:]) / 150 - control_last)
    assert np.isclose(fit["observed"][0], curves.window_at(runs["on-seed0"][0], 200) - 100 * 7 / 12)

    # the paper's ON: +18.5, its trailing window +16 at attempt 600 over a ~217-attempt window
    reach = curves.ramp_through(18.5, 600, 16.0, 217)
    assert abs(curves.ramp(18.5, reach)(np.arange(383, 600)).mean() - 16.0) < 0.05
    assert curves.ramp_through(18.5, 60, 16.0, 217) < 20  # 60 attempts: the window is every attempt so far

    curves.main(str(tmp_path), replicates=500)
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("on (1 runs): its fit over the control is a ramp to")
    rows = [r for r in out if r.startswith(("constant", "ramp", "on's fit", "paper"))]
    assert len(rows) == len(curves.GAINS) * len(curves.RAMPS) + 1 + 2 * len(curves.PAPER)
    assert rows[len(curves.GAINS) * len(curves.RAMPS)].startswith("on's fit") and rows[-1].startswith("paper")
    never, last, both = map(float, rows[0].split("|")[1].split())  # constant +10 over the control's REF 60%
    assert never > 0.9 and 0.35 < last < 0.65 and both <= min(never, last)
    assert round(float(rows[0].split("|")[2]), 2) == both  # one seed: all seeds is that seed


def test_learning_curves_name_a_missing_run_or_a_bad_argument_in_one_line(tmp_path):
    """online-learning-curves.py: an empty folder, a run without its seed's control, a bad REPLICATES: one line
    under the script's own name, exit 1."""
    import subprocess
    import sys

    script = ROOT / "docs" / "studies" / "online-learning-curves.py"

    def fails(*args):
        res = subprocess.run([sys.executable, str(script), *map(str, args)], capture_output=True, text=True)
        assert res.returncode == 1 and res.stdout == "" and len(res.stderr.strip().splitlines()) == 1, res.stderr
        assert res.stderr.startswith("online-learning-curves: ")
        return res.stderr

    assert str(tmp_path / "nothing") in fails(tmp_path / "nothing")
    _study_run(tmp_path / "runs", "control-on-seed0", [6] * 20)
    _study_run(tmp_path / "runs", "on-seed1", [6] * 20)
    assert "on-seed1" in fails(tmp_path / "runs")
    assert "'0'" in fails(tmp_path / "runs", "0")
