"""Recipes: schema errors, Table I's grid, axis mapping, run names and the --only language."""

from pathlib import Path

import pytest
import yaml

from sslbench.errors import UserError
from sslbench.runner.ablate import plan_grid
from sslbench.runner.only import parse_only
from sslbench.runner.recipe import apply_point, base_config, expand, load_recipe, recipe_hash, run_words

RECIPES = Path(__file__).resolve().parents[1] / "recipes"


def write(tmp_path, data, name="r.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return path


def minimal(**grid):
    return {"dataset": {"path": "ds", "eval_size": 4, "train_size": 10}, "train": {"epochs": 1}, "grid": grid}


@pytest.mark.parametrize("name", ["paper", "table1"])
def test_shipped_recipes_express_table1_exactly(name):
    recipe = load_recipe(RECIPES / f"{name}.yaml")
    plan = plan_grid(recipe, "r", "runs", "fingerprint")
    assert len(plan.runs) == 225
    configs = {tuple(sorted((k, v) for k, v in r.axes.items() if k != "seed")) for r in plan.runs}
    assert len(configs) == 75
    assert plan.blocks == {"on": 6, "fixmatch": 3, "flexmatch": 108, "freematch": 108}
    on_sizes = sorted({r.axes["train_size"] for r in plan.runs if r.axes["variant"] == "on"})
    ssl_sizes = {r.axes["train_size"] for r in plan.runs if r.axes["variant"] != "on"}
    assert len(on_sizes) == 2 and ssl_sizes == {on_sizes[0]}
    assert plan.train_size == on_sizes[1]
    fix = [r for r in plan.runs if r.axes["variant"] == "fixmatch"]
    assert {(r.axes["tau"], r.axes["topk"]) for r in fix} == {(0.95, "full")}
    flex = [r for r in plan.runs if r.axes["variant"] == "flexmatch"]
    assert {r.axes["tau_lb"] for r in flex} == {0.9, 0.7, 0.5}
    assert {r.axes["topk"] for r in flex} == {5, 100, "full"}
    assert {r.axes["seed"] for r in plan.runs} == {0, 1, 2}
    assert [r.axes["seed"] for r in plan.runs[:75]] == [0] * 75  # seed-major: a partial grid covers every cell
    assert len({r.run_dir for r in plan.runs}) == 225


def test_paper_scale_settings():
    cfg = base_config(load_recipe(RECIPES / "paper.yaml"))
    assert cfg.epochs == 500 and cfg.optim.batch_size == 4 and cfg.optim.lr == 1e-4 and cfg.init is None
    recipe = load_recipe(RECIPES / "paper.yaml")
    # the paper's evaluation data: online scenes, collected by the pretrained ConvSAC
    assert recipe.dataset.collect["resolution"] == 128 and recipe.dataset.collect["scene_set"] == "online"
    assert recipe.dataset.collect["policy"] == f"model:{recipe.pretrain.checkpoint}"
    assert (recipe.dataset.train_size, recipe.dataset.eval_size) == (3000, 400)
    online = yaml.safe_load((RECIPES / "online_paper.yaml").read_text())["pretrain"]
    assert recipe.pretrain.model_dump(exclude_none=True) == online  # one warm start for both


def test_quick_recipe_is_the_findings_cells_from_the_shared_warm_start():
    recipe = load_recipe(RECIPES / "quick.yaml")
    plan = plan_grid(recipe, "r", "runs", "fingerprint")
    assert len(plan.runs) == 45 and plan.blocks == {"on": 10, "fixmatch": 5, "flexmatch": 20, "freematch": 10}
    # the paper's 500 vs 3000 (1:6) at this dataset's scale, SSL at the small size, paired by seed
    assert {r.axes["train_size"] for r in plan.runs if r.axes["variant"] == "on"} == {100, 600}
    assert {r.axes["train_size"] for r in plan.runs if r.axes["variant"] != "on"} == {100}
    assert {r.axes["seed"] for r in plan.runs} == {0, 1, 2, 3, 4}
    cells = {(r.axes["variant"], r.axes.get("tau_lb"), r.axes.get("soft"), r.axes.get("contextual"))
             for r in plan.runs if r.axes["variant"] in ("flexmatch", "freematch")}
    assert cells == {("flexmatch", 0.9, False, False), ("flexmatch", 0.9, True, True), ("flexmatch", 0.5, False, False),
                     ("flexmatch", 0.5, True, True), ("freematch", 0.7, False, False), ("freematch", 0.7, True, True)}
    assert {r.axes["topk"] for r in plan.runs if r.axes["variant"] != "on"} == {"full"}
    assert recipe.dataset.collect["policy"] == f"model:{recipe.pretrain.checkpoint}"
    cfg = base_config(recipe)
    assert cfg.init == recipe.pretrain.checkpoint and cfg.evaluation.sim is not None
    # one warm start for the offline recipes; the online recipe's is the best of its seeds, from the same data and settings
    shared = yaml.safe_load((RECIPES / "quick.yaml").read_text())["pretrain"]
    assert yaml.safe_load((RECIPES / "table1.yaml").read_text())["pretrain"] == shared
    online = yaml.safe_load((RECIPES / "online.yaml").read_text())["pretrain"]
    assert online["collect"] == shared["collect"] and online["train"] == shared["train"]
    assert online["checkpoint"] != shared["checkpoint"] and online["select"]["seeds"][0] == shared["train"]["seed"]
    assert online["select"]["sim"]["seed"] != 4242
    table1 = load_recipe(RECIPES / "table1.yaml")
    assert table1.dataset == recipe.dataset and table1.train == recipe.train


def test_axes_map_onto_train_config_and_every_default_is_resolved():
    recipe = load_recipe(RECIPES / "quick.yaml")
    base = base_config(recipe)
    cfg = apply_point(base, {"variant": "flexmatch", "tau": 0.95, "tau_lb": 0.7, "soft": True, "contextual": True,
                             "topk": "full", "seed": 2, "train_size": 250})
    assert (cfg.ssl.variant, cfg.ssl.tau, cfg.ssl.tau_lb, cfg.ssl.soft, cfg.ssl.contextual) == (
        "flexmatch", 0.95, 0.7, True, True)
    assert cfg.ssl.topk is None and cfg.seed == 2 and cfg.train_size == 250
    assert apply_point(base, {"topk": 5}).ssl.topk == 5
    dump = cfg.model_dump()
    assert dump["optim"]["actor_lr"] == 0.0 and "freematch_momentum" in dump["ssl"]  # defaults filled in
    assert cfg.init == recipe.pretrain.checkpoint == "runs/warm-start-64/pretrain.pt"
    assert Path(cfg.data).is_absolute()


@pytest.mark.parametrize("data, message", [
    ({**minimal(), "datset": {}}, "did you mean 'dataset'"),
    ({**minimal(), "train": {"epoch": 3}}, "did you mean 'epochs'"),
    ({**minimal(), "train": {"network": {"widht": [4]}}}, "did you mean 'network.widths'"),
    (minimal(blocks=[{"name": "a", "axes": {"tau_lbb": [0.5]}}]), "did you mean 'grid.blocks.0.axes.tau_lb'"),
    (minimal(axes={"variant": ["fixmtch"]}), "grid.axes.variant"),
    ({"dataset": {"path": "ds", "eval_size": 4, "colect": {}}}, "did you mean 'dataset.collect'"),
])
def test_unknown_or_bad_keys_name_the_key_and_nearest(tmp_path, data, message):
    with pytest.raises(UserError, match=message.replace(".", r"\.").replace("'", "'")):
        load_recipe(write(tmp_path, data))


def test_bad_files_are_user_errors(tmp_path):
    with pytest.raises(UserError, match="not found"):
        load_recipe(tmp_path / "missing.yaml")
    with pytest.raises(UserError, match="not valid YAML"):
        load_recipe(write(tmp_path, "dataset: [unclosed"))
    with pytest.raises(UserError, match="train.data"):
        load_recipe(write(tmp_path, {**minimal(), "train": {"data": "x"}}))
    recipe = load_recipe(write(tmp_path, minimal(axes={"tau_lb": [1.5], "variant": ["flexmatch"]})))
    with pytest.raises(UserError, match="tau_lb"):
        plan_grid(recipe, "r", "runs", "fp")  # a point TrainConfig refuses fails before anything runs
    with pytest.raises(UserError, match="dataset.path '~no-such-user-xq/ds'"):
        load_recipe(write(tmp_path, {**minimal(), "dataset": {**minimal()["dataset"], "path": "~no-such-user-xq/ds"}}))


def test_include_exclude_and_yaml_on(tmp_path):
    text = """
dataset: {path: ds, eval_size: 4}
grid:
  axes: {seed: [0, 1], train_size: [8]}
  blocks:
    - name: base
      axes: {variant: [on, flexmatch], topk: [5, full]}
      exclude: [{variant: ["on"], topk: [5]}]
  include: [{variant: [fixmatch], tau: 0.9, seed: [7]}]
  exclude: [{seed: [1], variant: [flexmatch]}]
"""
    recipe = load_recipe(write(tmp_path, text))
    points = [(p.block, p.values) for p in expand(recipe)]
    values = [v for _, v in points]
    assert {"variant": "on", "topk": "full", "train_size": 8, "seed": 0} in values  # bare `on` is the variant
    assert not any(v["variant"] == "on" and v["topk"] == 5 for v in values)
    assert not any(v["variant"] == "flexmatch" and v["seed"] == 1 for v in values)
    assert ("include", {"variant": "fixmatch", "tau": 0.9, "train_size": 8, "seed": 7}) in points
    assert len(points) == 2 + 2 + 1
    plan = plan_grid(recipe, "r", "runs", "fp")
    assert plan.train_size == 8  # the largest train_size of the grid


def test_run_ids_depend_on_config_and_dataset_not_on_paths_or_threads(tmp_path):
    recipe = load_recipe(RECIPES / "ci.yaml")
    a = plan_grid(recipe, "r", tmp_path / "a", "fp1")
    b = plan_grid(recipe, "r", tmp_path / "b", "fp1")
    c = plan_grid(recipe, "r", tmp_path / "a", "fp2")
    assert [r.run_id for r in a.runs] == [r.run_id for r in b.runs]
    assert not {r.run_id for r in a.runs} & {r.run_id for r in c.runs}
    d = plan_grid(recipe, "r", tmp_path / "a", "fp1", device="cuda")
    assert not {r.run_id for r in a.runs} & {r.run_id for r in d.runs}
    assert recipe_hash(recipe) == recipe_hash(load_recipe(RECIPES / "ci.yaml"))


def test_run_words():
    assert run_words({"variant": "flexmatch", "tau": 0.95, "tau_lb": 0.7, "soft": True, "contextual": False,
                      "topk": 5, "train_size": 500, "seed": 1}) == "flexmatch-tau0.95-lb0.7-soft-global-top5-n500-seed1"
    assert run_words({"variant": "on", "train_size": 3000, "seed": 0}) == "on-n3000-seed0"


AXES = {"variant": "flexmatch", "tau": 0.95, "tau_lb": 0.7, "soft": True, "contextual": False, "topk": "full",
        "train_size": 500, "seed": 1}


@pytest.mark.parametrize("expr, expected", [
    ("variant=flexmatch,topk=full", True),
    ("variant=freematch|flexmatch", True),
    ("variant=on", False),
    ("variant!=on,soft=yes,contextual=no", True),
    ("tau_lb>=0.7,tau_lb<0.9", True),
    ("tau_lb>0.7", False),
    ("topk=5; seed=1", True),
    ("topk=5;seed=0", False),
    ("train_size=500", True),
    ("", True),
])
def test_only_expressions(expr, expected):
    assert parse_only(expr)(AXES) is expected


@pytest.mark.parametrize("expr, message", [
    ("varient=on", "did you mean 'variant'"),
    ("variant", "cannot read"),
    ("soft=maybe", "not a value of soft"),
    ("topk>=x", "not a value of topk"),
    ("variant>on", "needs one number"),
])
def test_bad_only_expressions(expr, message):
    with pytest.raises(UserError, match=message):
        parse_only(expr)


WARM = """
pretrain:
  checkpoint: ws/pretrain.pt
  collect: {out: ws/offline, attempts: 10, scene_set: offline, resolution: 16}
  train: {epochs: 1}
dataset: {path: ds, eval_size: 4, collect: {attempts: 20, policy: "model:ws/pretrain.pt"}}
train: {epochs: 2, init: ws/pretrain.pt}
grid:
  axes: {seed: [0], train_size: [8]}
  blocks:
    - {name: base, axes: {variant: [on]}}
    - {name: frozen, axes: {variant: [on]}, train: {optim: {actor_lr: 0.0}}}
"""


def test_block_train_settings_and_a_warm_start(tmp_path):
    recipe = load_recipe(write(tmp_path, WARM))
    assert recipe.pretrain.checkpoint == "ws/pretrain.pt" and recipe.pretrain.train == {"epochs": 1}
    plan = plan_grid(recipe, "r", tmp_path / "runs", "fp")
    assert len(plan.runs) == 2
    base, frozen = sorted(plan.runs, key=lambda r: r.block)
    assert frozen.name.startswith("frozen-") and not base.name.startswith("base-")
    assert base.config["optim"]["actor_lr"] is None and frozen.config["optim"]["actor_lr"] == 0.0
    assert base.config["init"] == frozen.config["init"] == "ws/pretrain.pt"
    assert base.run_id != frozen.run_id


@pytest.mark.parametrize("old, new, message", [
    ("train: {epochs: 1}", "train: {epochs: 1, data: x}", "pretrain.train.data is set from pretrain.collect.out"),
    ("train: {epochs: 1}", "train: {epochs: 1, bogus: 2}", "bogus"),
    ("collect: {out: ws/offline,", "collect: {", "pretrain.collect needs out"),
    ("train: {optim: {actor_lr: 0.0}}", "train: {optim: {actor_rate: 0.0}}", "actor_rate"),
    ("train: {optim: {actor_lr: 0.0}}", "train: {data: elsewhere}", "grid block 'frozen': train.data is set"),
])
def test_bad_warm_start_or_block_settings_are_one_line(tmp_path, old, new, message):
    assert old in WARM
    with pytest.raises(UserError, match=message) as err:
        load_recipe(write(tmp_path, WARM.replace(old, new, 1)))
    assert "\n" not in str(err.value)
