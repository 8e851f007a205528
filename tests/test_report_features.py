"""sslbench.report on fabricated run directories: mixed groups, --metric, the validation-selected epoch,
degenerate cells, the side-by-side metrics summary, figures and the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from sslbench.errors import UserError
from sslbench.report import build_report, write_report
from sslbench.report.runs import CellKey

NOISE = (1.0, 1.3, 0.8)


def ssl(variant="on", tau=0.95, tau_lb=None, soft=False, contextual=False, topk=None):
    return {"variant": variant, "tau": tau, "tau_lb": tau_lb, "soft": soft, "contextual": contextual, "topk": topk}


def run(root: Path, name: str, s: dict, seed: int, mse: float, *, train_size=500, recipe="r1", data="fp-1",
        extra: dict | None = None, epochs=3, val=None, lines: list[dict] | None = None) -> Path:
    """A run directory; eval MSE per epoch falls to ``mse``; ``val`` (per epoch) adds val_mse."""
    d = root / name
    d.mkdir(parents=True)
    (d / "config.json").write_text(json.dumps({"data": "d", "train_size": train_size, "seed": seed, "ssl": s,
                                               "epochs": epochs}))
    rows = lines or [{"epoch": e, "eval_mse": mse * (epochs + 1 - e), "eval_mse_attempts": 2 * mse * (epochs + 1 - e)}
                     for e in range(1, epochs + 1)]
    if val is not None:
        for row, v in zip(rows, val):
            row["val_mse"] = v
    (d / "metrics.jsonl").write_text("".join(json.dumps(x) + "\n" for x in rows))
    (d / "result.json").write_text(json.dumps({"eval_mse": rows[-1]["eval_mse"], "status": "ok", "epochs": epochs,
                                               "eval_mse_attempts": rows[-1].get("eval_mse_attempts"),
                                               "train_size": train_size, **(extra or {})}))
    (d / "run.json").write_text(json.dumps({"run_id": name, "recipe_hash": recipe, "dataset_fingerprint": data,
                                            "git_commit": "a" * 40, "compute_time_s": 1.0}))
    return d


def grid(root: Path, recipe="r1", data="fp-1", scale=1.0, **kw) -> None:
    for seed in range(3):
        f = NOISE[seed] * scale
        run(root, f"{recipe}-on-{seed}", ssl(), seed, 0.4e-3 * f, recipe=recipe, data=data, **kw)
        for lb in (0.9, 0.5):
            for soft in (False, True):
                run(root, f"{recipe}-fl-{lb}-{soft}-{seed}", ssl("flexmatch", 0.95, lb, soft, True), seed,
                    (0.2 + 0.1 * (lb == 0.5) + 0.01 * soft * seed) * 1e-3 * f, recipe=recipe, data=data, **kw)


def test_mixed_recipes_are_reported_per_group(tmp_path):
    runs = tmp_path / "runs"
    grid(runs / "a", recipe="r1")
    grid(runs / "b", recipe="r2", scale=10.0, epochs=5)  # another recipe: ten times the MSE, other epochs
    out = tmp_path / "out"
    summary = write_report(runs, out, figures=False)
    assert summary["groups"] == ["recipe-r1_data-fp-1", "recipe-r2_data-fp-1"]
    assert summary["warnings"][0].startswith("warning:") and "mixes 2 recipes/datasets" in summary["warnings"][0]
    top = (out / "report.md").read_text()
    assert "**warning:" in top and "(recipe-r1_data-fp-1/report.md)" in top
    one = pd.read_csv(out / "recipe-r1_data-fp-1" / "table1.csv")
    two = pd.read_csv(out / "recipe-r2_data-fp-1" / "table1.csv")
    on1, on2 = one[one.method == "on"].iloc[0], two[two.method == "on"].iloc[0]
    assert on1.n_values == 3 and on2.n_values == 3  # never six seeds averaged over both recipes
    assert on2.value_mean == pytest.approx(10 * on1.value_mean)
    assert json.loads((out / "report.json").read_text())["groups"].keys() == {"recipe-r1_data-fp-1",
                                                                              "recipe-r2_data-fp-1"}
    grid(runs / "c", recipe="r1", data="fp-2")  # same recipe, another dataset: a third group
    assert len(build_report(runs, figures=False).groups) == 3


def test_metric_option(tmp_path):
    runs = tmp_path / "runs"
    grid(runs, extra={"dense_gt_mse": 0.01, "sim_success_rate": 0.5, "my_score": 3.0})
    rep = build_report(runs, figures=False, metric="eval_mse_attempts")
    assert rep.metric.name == "eval_mse_attempts" and rep.metric.direction == "lower"
    assert "eval MSE, attempts only (x 1e-3)" in rep.table("table1").title
    on = rep.cells[rep.cells.method == "on"].iloc[0]
    assert on.value_mean == pytest.approx(2 * on.mse_e3_mean)  # attempts-only values; eval MSE kept for the paper
    rate = build_report(runs, figures=False, metric="sim_success_rate")
    assert rate.metric.direction == "higher" and rate.metric.unit == "%"
    assert rate.cells.iloc[0].value_mean == pytest.approx(50.0)
    own = build_report(runs, figures=False, metric="my_score")  # recorded but unknown: no better side, no bold
    assert own.metric.direction is None and "no better side" in own.table("table1").caption
    assert not any(c.bold for row in own.table("table1").rows for c in row)
    with pytest.raises(UserError, match="metric 'sim_attempts' is not recorded .* eval_mse, eval_mse_attempts"):
        build_report(runs, figures=False, metric="sim_attempts")
    md = "\n".join(t.name for t in rep.tables)
    assert "metrics_summary" in md
    summary = rep.table("metrics_summary")
    assert summary.header[4:] == ["eval_mse", "eval_mse_attempts", "dense_gt_mse", "sim_success_rate", "my_score"]


def test_validation_selected_epoch(tmp_path):
    runs = tmp_path / "runs"
    for seed in range(3):
        f = NOISE[seed]
        # eval MSE 3, 2, 1 (x base) over epochs; val_mse lowest at epoch 2 for ON, at epoch 3 for FlexMatch
        run(runs, f"on-{seed}", ssl(), seed, 0.4e-3 * f, val=[0.3, 0.1, 0.2])
        run(runs, f"fl-{seed}", ssl("flexmatch", 0.95, 0.9, True, True), seed, 0.2e-3 * f, val=[0.3, 0.2, 0.1])
    rep = build_report(runs, figures=False)
    val = rep.analyses["val"]["cells"]
    on = val[val.method == "on"].iloc[0]
    assert on.value_mean == pytest.approx(2 * rep.cells[rep.cells.method == "on"].iloc[0].value_mean)
    assert rep.table("table1_val") is not None and "lowest validation MSE" in rep.table("table1_val").caption
    out = tmp_path / "out"
    write_report(runs, out)
    runs_csv = pd.read_csv(out / "runs.csv")
    assert sorted(runs_csv.val_epoch) == [2, 2, 2, 3, 3, 3]
    assert (out / "table1_val.csv").exists() and (out / "comparisons_table1_val.csv").exists()
    # no val_mse recorded: Table I at the final epoch only, and the report says why
    plain = tmp_path / "plain"
    grid(plain)
    rep = build_report(plain, figures=False)
    assert "val" not in rep.analyses and "record no val_mse" in rep.notes[0]


def test_degenerate_cells(tmp_path):
    runs = tmp_path / "runs"
    for seed in range(3):
        f = NOISE[seed]
        run(runs, f"on-{seed}", ssl(), seed, 0.4e-3 * f)
        lines = [{"epoch": e, "eval_mse": 0.2e-3 * f / e, "threshold_above_lb_steps": 0.0,
                  "threshold_above_lb_pixels": 0.0} for e in (1, 2)]
        for method in ("flexmatch", "freematch"):  # bitwise identical: the threshold never left tau_lb
            run(runs, f"{method}-{seed}", ssl(method, 0.95 if method == "flexmatch" else None, 0.9), seed, 0,
                lines=[dict(x) for x in lines])
        moving = [{**x, "threshold_above_lb_steps": 0.5 * x["epoch"] - 0.5} for x in lines]
        moving = [{**x, "eval_mse": 1.1 * x["eval_mse"]} for x in moving]
        run(runs, f"fl5-{seed}", ssl("flexmatch", 0.95, 0.5), seed, 0, lines=moving)
    rep = build_report(runs, figures=False)
    marks = rep.analyses["final"]["marks"]
    fl = CellKey("flexmatch", 0.95, 0.9, False, False, None, 500)
    fr = CellKey("freematch", None, 0.9, False, False, None, 500)
    assert marks.identical == {fl: "A", fr: "A"} and marks.at_lb == {fl: (3, 3), fr: (3, 3)}
    assert marks.of(fl, rep.metric).endswith("≡A lb")
    deg = rep.table("degenerate")
    assert deg.rows[0][0].text == "≡A" and [r[0].text for r in deg.rows[1:]] == ["lb", "lb"]
    assert "3 of 3 runs at tau_lb throughout" in deg.rows[1][2].text
    comps = rep.analyses["final"]["neighbours"]["method"]
    assert len(comps) == 1 and comps[0].test.p == 1.0 and comps[0].test.diff == 0.0  # identical: no difference


def test_figures_panels_and_labels(tmp_path):
    from sslbench.report import figures as figs
    from sslbench.report.metrics import METRICS
    from sslbench.report.runs import load_runs

    runs = tmp_path / "runs"
    for seed in range(3):
        run(runs, f"on-{seed}", ssl(), seed, 0.4e-3 * NOISE[seed])
        for method, tau in (("flexmatch", 0.95), ("freematch", None)):
            for soft in (False, True):
                run(runs, f"{method}-{soft}-{seed}", ssl(method, tau, 0.9, soft, True), seed,
                    (0.2 + 0.05 * soft) * 1e-3 * NOISE[seed])
    loaded = load_runs(runs).offline
    curves = figs.epoch_curves(loaded)
    x, mean, lo, hi, n = curves[CellKey("on", None, None, False, False, None, 500)]
    assert list(x) == [1, 2, 3] and n == 3 and (lo < mean).all() and (hi > mean).all()
    fig = figs.mse_figure(curves, "soft", list(curves))
    axes = fig.get_axes()
    assert [a.get_title() for a in axes] == ["FreeMatch", "FlexMatch"]  # one panel per family
    labels = [t.get_text() for t in axes[0].get_legend().get_texts()]
    assert labels == ["soft weighting off (n=3)", "soft weighting on (n=3)", "no SSL, 500 attempts (n=3)"]
    assert "S=" not in " ".join(labels) and axes[0].get_legend().get_title().get_text() == "mean and 95% CI over seeds"
    epochs, rhos, cells = figs.rank_stability(loaded, METRICS["eval_mse"])
    assert epochs == [1, 2, 3] and cells == 5 and rhos[-1] == pytest.approx(1.0)
    assert figs.variant_words(CellKey("flexmatch", 0.95, 0.9, True, False, None, None)) == \
        "FlexMatch (tau_lb 0.9), soft weighting on, contextual curriculum off"


def test_cli_metric_and_warning(tmp_path, cli):
    runs = tmp_path / "runs"
    grid(runs / "a", recipe="r1")
    grid(runs / "b", recipe="r2")
    code, out, err = cli("report", str(runs), "--out", str(tmp_path / "o"), "--no-figures", "--metric",
                         "eval_mse_attempts")
    assert code == 0, err
    assert "warning:" in out and "recipe-r1_data-fp-1" in out and "Finding 1" in out
    code, out, err = cli("report", str(runs / "a"), "--out", str(tmp_path / "p"), "--metric", "nope")
    assert code == 2 and "metric 'nope' is not recorded" in (out + err) and not (tmp_path / "p").exists()
