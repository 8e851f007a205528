"""Tests of sslbench.report: Table I in every format (CIs, marks, bold rule), findings judged by tests, Spearman,
Table II, provenance, the CLI."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sslbench.errors import UserError
from sslbench.report import build_report, write_report
from sslbench.report.findings import finding_best_ssl_beats_on, finding_lower_bound, finding_soft_contextual_best
from sslbench.report.paper import match, paper_table1, spearman
from sslbench.report.runs import CellKey, Run, cell_key, load_runs
from sslbench.report.tables import aggregate

# ----------------------------------------------------------------------------------------------- helpers


def ssl(variant="on", tau=0.95, tau_lb=None, soft=False, contextual=False, topk=None):
    return {"variant": variant, "tau": tau, "tau_lb": tau_lb, "soft": soft, "contextual": contextual, "topk": topk,
            "freematch_momentum": 0.95, "pseudo_label_net": "train", "unlabeled_weight": 1.0}


def make_run(root: Path, name: str, s: dict, seed: int, mse: float | None, *, status="ok", train_size=500,
             epochs=4, pl=(0.2, 0.6), run_json=True, done=True) -> Path:
    d = root / name
    d.mkdir(parents=True)
    (d / "config.json").write_text(json.dumps({"data": "data/x", "train_size": train_size, "epochs": epochs,
                                               "seed": seed, "device": "cpu", "ssl": s}))
    final = mse if mse is not None else float("nan")
    lines = [{"epoch": e, "eval_mse": (final * (epochs + 1 - e)) if mse is not None else None,
              "pseudo_label_fraction": pl[1]} for e in range(1, epochs + 1)]
    (d / "metrics.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    (d / "result.json").write_text(json.dumps({
        "eval_mse": mse, "status": status, "epochs": epochs, "train_size": train_size, "wall_time_s": 10.0,
        "device": "cpu", "pseudo_label_fraction_first": None if s["variant"] == "on" else pl[0],
        "pseudo_label_fraction_last": None if s["variant"] == "on" else pl[1],
    }))
    if run_json:
        (d / "run.json").write_text(json.dumps({
            "run_id": name, "recipe": "recipes/t.yaml", "recipe_hash": "abc123", "dataset_fingerprint": "fp-42",
            "sslbench_version": "0.1.0", "git_commit": "deadbeef", "device": "cpu", "compute_time_s": 30.0}))
    if done:
        (d / "DONE").write_text("")
    return d


def grid(root: Path) -> Path:
    """A small Table I grid: ON 500/3000, FixMatch, FlexMatch tau_lb {0.9, 0.5} x S x C x top-k {5, full}.

    Three seeds each, except one cell with a missing seed; the tau_lb 0.5 Full cells diverge (one seed
    marked diverged, the others far above); FL L0.9 S C Full is best (values 0.1, 0.2, 0.3 x 1e-3).
    """
    runs = root / "runs"
    for seed in range(3):
        make_run(runs, f"on500-s{seed}", ssl(), seed, (0.40 + 0.01 * seed) * 1e-3)
        make_run(runs, f"on3000-s{seed}", ssl(), seed, (0.30 + 0.01 * seed) * 1e-3, train_size=3000)
        make_run(runs, f"fi-s{seed}", ssl("fixmatch"), seed, (0.35 + 0.01 * seed) * 1e-3)
    for lb in (0.9, 0.5):
        for soft in (False, True):
            for ctx in (False, True):
                for topk in (5, None):
                    for seed in range(3):
                        if lb == 0.9 and soft and not ctx and topk == 5 and seed == 2:
                            continue  # the missing seed
                        name = f"fl-{lb}-{int(soft)}{int(ctx)}-{topk or 'full'}-s{seed}"
                        status = "ok"
                        mse = (0.5 + 0.01 * seed + 0.02 * soft + 0.04 * ctx + 0.1 * (lb == 0.5)) * 1e-3
                        if topk is None and lb == 0.9:
                            mse = (0.25 + 0.01 * seed) * 1e-3
                            if soft and ctx:
                                mse = (0.1 + 0.1 * seed) * 1e-3
                        if topk is None and lb == 0.5:
                            mse = 50e-3 * (seed + 1)
                            if seed == 0:
                                status = "diverged"
                        make_run(runs, name, ssl("flexmatch", 0.95, lb, soft, ctx, topk), seed, mse, status=status)
    return runs


def run_obj(s: dict, seed: int, mse: float | None, status="ok", train_size=500) -> Run:
    return Run(path=Path(f"/x/{s['variant']}-{seed}"), run_id="r", kind="offline", key=cell_key(s, train_size),
               seed=seed, status=status, config={}, result={"eval_mse": mse, "status": status}, run_info={})


def cells_of(runs: list[Run]) -> pd.DataFrame:
    return aggregate(runs, {})


# ------------------------------------------------------------------------------------------ Table I render


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    root = tmp_path_factory.mktemp("rep")
    runs = grid(root)
    # an incomplete run (a lock and a config, no result) is counted, not reported
    inc = runs / "fl-incomplete"
    inc.mkdir()
    (inc / "config.json").write_text(json.dumps({"ssl": ssl("flexmatch"), "seed": 9}))
    (inc / "lock").write_text("123")
    # the online warm start: a checkpoint under a lock, not a run (neither counted nor reported)
    warm = runs / "online-pretrain"
    (warm / "offline").mkdir(parents=True)
    (warm / ".lock").write_text("")
    (warm / "pretrain.pt").write_bytes(b"\0")
    out = root / "out"
    summary = write_report(runs, out, formats=("markdown", "latex", "csv"))
    return root, out, summary


def test_markdown_table1_marks(rendered):
    _, out, summary = rendered
    md = (out / "table1.md").read_text()
    lines = {ln.split("|")[1].strip() + "|" + ln.split("|")[2].strip() + ln.split("|")[3].strip(): ln
             for ln in md.splitlines() if ln.startswith("| ") and not ln.startswith("| Method")}
    # mean [95% t-interval] of 0.1, 0.2, 0.3: 0.2 +- 4.303 * 0.1 / sqrt(3), clipped at 0 (an MSE)
    full_sc = lines["FL L0.9|YY"].split("|")[5]
    assert "0.200 [0.000, 0.448]" in full_sc and "t-interval (n < 5)" in md and "n = 3 seeds" in md
    # the lowest Full mean is not bold: its paired test against the next best (0.25, 0.26, 0.27) is not significant
    assert "**" not in lines["FL L0.9|YY"].split("|")[5]
    # top-5: FL L0.9 S=N C=N (0.51) is lower than the next best on both common seeds by the same ratio: bold
    col5 = [ln.split("|")[4] for ln in lines.values()]
    assert sum("**" in c for c in col5) == 1 and "**0.510 [0.485, 0.535]**" in lines["FL L0.9|NN"]
    # marks against ON 500 (paired by seed, Holm): top-5 cells are worse, L0.9 Full non-S+C better
    assert "<sup>−</sup>" in lines["FL L0.9|NN"].split("|")[4]
    assert "<sup>+ ≡A</sup>" in lines["FL L0.9|NN"].split("|")[5]  # better, and identical to two other cells
    assert "<sup>" not in full_sc  # 0.1/0.2/0.3 against 0.40/0.41/0.42: not significant after Holm
    assert "<sup>" not in lines["ON 500|"] and "<sup>" not in lines["ON 3000|"]  # no ON of its own size to beat
    # the missing seed: only 2 of 3 seeds in FL L0.9 S=Y C=N top-5
    assert "(n=2)" in lines["FL L0.9|YN"].split("|")[4]
    # the diverged seed is marked and counted; the cell is shown, not hidden
    full_05 = lines["FL L0.5|NN"].split("|")[5]
    assert "†1/3" in full_05 and "100 [0, 224]" in full_05
    # ON rows are labelled by their train size and hold their value in the Full column
    assert "0.410 [0.385, 0.435]" in lines["ON 500|"].split("|")[5]
    assert "ON 3000|" in lines and "FI C0.95|NN" in lines
    assert summary["runs_found"] == 9 + 16 * 3 - 1 and summary["runs_incomplete"] == 1
    deg = (out / "degenerate.md").read_text()
    assert "| ≡A | FL L0.9, soft off, contextual off, top-k Full; FL L0.9, soft on, contextual off" in deg


def test_report_md_has_provenance_findings_and_figures(rendered):
    _, out, summary = rendered
    report = (out / "report.md").read_text()
    for text in ("none given", "fp-42", "deadbeef", "cpu (56 runs)", "abc123",
                 "56 of 57 expected", "1 incomplete", "Total compute time", "28 min 00 s",
                 "figures/fig3_center_contextual.png", "figures/fig3_right_soft.png", "reproduced"):
        assert text in report, text
    for stem in ("fig3_center_contextual", "fig3_right_soft"):
        assert (out / "figures" / f"{stem}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert (out / "figures" / f"{stem}.pdf").read_bytes()[:5] == b"%PDF-"
    assert not (out / "figures" / "fig3_left_online.png").exists()  # no online runs here
    assert (out / "figures" / "rank_stability.png").exists()
    assert [f["status"] for f in summary["findings"]] == ["reproduced", "reproduced", "inconclusive"]
    assert "seeds a paired test needs for 80% power" in report and "p = " in report


def test_pseudo_label_table(rendered):
    _, out, _ = rendered
    md = (out / "pseudo_labels.md").read_text()
    rows = [ln for ln in md.splitlines() if ln.startswith("| F")]
    assert len(rows) == 1 + 8 and not any(ln.startswith("| ON") for ln in md.splitlines())  # no pseudo-labels in ON
    assert "| 20.0% → 60.0% | 20.0% → 60.0% |" in rows[1] and "pseudo_label_fraction_first/last" in md


def test_csv_one_row_per_cell(rendered):
    _, out, _ = rendered
    df = pd.read_csv(out / "table1.csv")
    assert len(df) == 3 + 16
    cell = df[(df.method == "flexmatch") & (df.tau_lb == 0.9) & df.soft & df.contextual & (df.topk == "full")].iloc[0]
    assert cell.n_values == 3 and cell.mse_e3_mean == pytest.approx(0.2) and cell.mse_e3_std == pytest.approx(0.1)
    assert cell.value_mean == pytest.approx(0.2) and cell.value_ci_low == 0.0 and cell.ci_method == "t"
    assert cell.value_ci_high == pytest.approx(0.2 + 4.302653 * 0.1 / np.sqrt(3), abs=1e-6)
    missing = df[(df.method == "flexmatch") & (df.tau_lb == 0.9) & df.soft & ~df.contextual & (df.topk == "5")].iloc[0]
    assert missing.n_values == 2 and missing.n_expected == 3
    assert df.n_diverged.sum() == 4
    runs = pd.read_csv(out / "runs.csv")
    assert len(runs) == 56 and set(runs.status) == {"ok", "diverged"} and "eval_mse" in runs
    comps = pd.read_csv(out / "comparisons.csv")
    assert set(comps.family) == {"vs ON", "tau_lb", "soft", "contextual", "topk"}
    assert (comps.family == "vs ON").sum() == 17 and comps.p_holm.max() <= 1.0
    comp = pd.read_csv(out / "paper_comparison.csv")
    assert len(comp) == 3 + 16  # every measured cell has a paper cell


def test_latex_structure(rendered):
    _, out, _ = rendered
    tex = (out / "table1.tex").read_text()
    for s in (r"\toprule", r"\midrule", r"\bottomrule", r"\textbf{0.510 [0.485, 0.535]}", r"$^{\dagger\,1/3}$",
              r"\textsuperscript{$-$}", r"\textsuperscript{+ $\equiv$A}",
              r"\,(n=2)", r"\begin{tabular}{lccrr}"):
        assert s in tex, s
    assert all(ord(ch) < 128 for ch in tex)  # pdflatex-safe
    comp = (out / "paper_comparison.tex").read_text()  # long: breaks across pages
    assert r"\begin{longtable}" in comp and r"\endhead" in comp and "0.06 $\\pm$ 0.01" in comp
    doc = (out / "report.tex").read_text()
    assert r"\usepackage{booktabs}" in doc and r"\input{table1}" in doc and r"\input{findings}" in doc
    assert r"\input{main_effects}" in doc and r"\input{comparisons}" in doc
    body_rows = [ln for ln in tex.splitlines() if ln.endswith(r"\\")]
    assert all(ln.count(" & ") == 4 for ln in body_rows)


def _tex_engine():
    for eng in ("pdflatex", "lualatex", "tectonic"):
        if shutil.which(eng):
            return eng
    return None


@pytest.mark.skipif(_tex_engine() is None, reason="no TeX engine (pdflatex, lualatex, tectonic) on PATH")
def test_latex_compiles(rendered, tmp_path):
    _, out, _ = rendered
    for f in out.glob("*.tex"):
        shutil.copy(f, tmp_path / f.name)
    eng = _tex_engine()
    cmd = [eng, "report.tex"] if eng == "tectonic" else [eng, "-interaction=nonstopmode", "-halt-on-error", "report.tex"]
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout[-3000:]
    assert (tmp_path / "report.pdf").stat().st_size > 1000


def test_recipe_seeds_and_hash(tmp_path):
    """A recipe the runner refuses (no dataset, a grid of another shape) is read as plain YAML: its grid's seeds."""
    runs = tmp_path / "runs"
    for seed in range(2):
        make_run(runs, f"on-s{seed}", ssl(), seed, 0.4e-3, run_json=False, done=False)
        make_run(runs, f"fl-s{seed}", ssl("flexmatch", 0.95, 0.9, True, True, None), seed, 0.2e-3,
                 run_json=False, done=False)
    recipe = tmp_path / "r.yaml"
    recipe.write_text("name: t\ngrid:\n  variant: [on, flexmatch]\n  seed: [0, 1, 2]\n")
    rep = build_report(runs, recipe, figures=False)
    md = "\n".join(c.n_note or "" for row in rep.table("table1").rows for c in row)
    assert md.count("n=2") == 2  # the recipe asks 3 seeds, each cell has 2
    p = rep.provenance
    assert p["runs_expected"] == 6 and p["runs_found"] == 4 and len(p["recipe_sha256"]) == 64
    assert "current" in p["git_commit"][0]  # no run.json: the report says the commit is today's
    rep2 = build_report(runs, None, figures=False)
    assert not any(c.n_note for row in rep2.table("table1").rows for c in row)  # no recipe: 2 seeds expected


def test_online_recipe_seeds_are_the_grids_not_the_warm_starts(tmp_path):
    """An online recipe is read as plain YAML: the seeds a cell expects are its grid's, not the pretraining
    seeds its warm start is chosen among (``pretrain.select.seeds``), which the recipe names first."""
    from sslbench.report.runs import read_recipe

    recipe = tmp_path / "online.yaml"
    recipe.write_text("description: t\npretrain:\n  checkpoint: ws.pt\n  train: {seed: 0}\n"
                      "  select: {seeds: [0, 1, 2]}\nonline: {bins: 2}\n"
                      "grid:\n  axes: {seed: [0, 1]}\n  blocks: [{name: a, axes: {variant: ['on']}}]\n")
    assert read_recipe(recipe).seeds == 2
    recipe.write_text("pretrain:\n  select: {seeds: [0, 1, 2]}\nonline: {bins: 2}\n")
    assert read_recipe(recipe).seeds is None  # no grid seeds: the report falls back to the runs found


def test_user_errors_write_nothing(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(UserError, match="does not exist"):
        write_report(tmp_path / "nope", out)
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="no finished runs"):
        write_report(tmp_path / "empty", out)
    make_run(tmp_path / "runs", "on-s0", ssl(), 0, 1e-3)
    with pytest.raises(UserError, match="unknown report format"):
        write_report(tmp_path / "runs", out, formats=("html",))
    with pytest.raises(UserError, match="recipe"):
        write_report(tmp_path / "runs", out, recipe_path=tmp_path / "missing.yaml")
    assert not out.exists()


def test_a_rewritten_report_leaves_no_stale_files(tmp_path):
    """Writing a report over an older one removes what the older wrote and the newer does not (here Table II,
    once its online runs are gone), and keeps what it did not write (a metric report beside it, a note)."""
    runs, out = tmp_path / "runs", tmp_path / "out"
    make_run(runs, "on-s0", ssl(), 0, 1e-3, run_json=False)
    make_run(runs, "on-s1", ssl(), 1, 2e-3, run_json=False)
    make_online(runs, "online-on-0", ssl(), 0, 0.6, 0.5)
    first = {Path(f) for f in write_report(runs, out, figures=False)["files"]}
    assert any(f.name == "table2.md" for f in first) and any(f.name == "table1.md" for f in first)
    (out / "metric-x").mkdir()
    (out / "metric-x" / "report.md").write_text("another report")
    (out / "notes.txt").write_text("mine")
    shutil.rmtree(runs / "online-on-0")
    second = {Path(f) for f in write_report(runs, out, figures=False)["files"]}
    assert not any(f.name == "table2.md" for f in second) and any(f.name == "table1.md" for f in second)
    assert all(p.is_file() or any(p.iterdir()) for p in out.rglob("*"))  # no empty folder left behind
    left = {p for p in out.rglob("*") if p.is_file()}
    assert left == second | {out / "metric-x" / "report.md", out / "notes.txt", out / ".report-files"}
    assert len((out / ".report-files").read_text().splitlines()) == len(second)


def test_runs_of_two_settings_in_one_cell_are_refused(tmp_path):
    """Two grid blocks that differ only in ``train:`` (here the epochs) have the same cell key; averaging them
    as seeds of one cell would be wrong, so the report names the key they differ in and writes nothing."""
    runs, out = tmp_path / "runs", tmp_path / "out"
    make_run(runs, "on-e4-s0", ssl(), 0, 1e-3, epochs=4)
    make_run(runs, "on-e4-s1", ssl(), 1, 1e-3, epochs=4)
    assert len(build_report(runs, figures=False).runs.runs) == 2  # seeds and devices may differ within a cell
    make_run(runs, "on-e8-s2", ssl(), 2, 1e-3, epochs=8)
    with pytest.raises(UserError, match=r"mix settings in one cell: .*differ in epochs \(4 vs 8\)"):
        write_report(runs, out)
    assert not out.exists()
    other = tmp_path / "ssl"  # an SSL option outside the cell key (FixMatch's unlabeled weight) is a setting too
    make_run(other, "fi-s0", ssl("fixmatch"), 0, 1e-3)
    make_run(other, "fi-s1", {**ssl("fixmatch"), "unlabeled_weight": 0.5}, 1, 1e-3)
    with pytest.raises(UserError, match="differ in ssl.unlabeled_weight"):
        build_report(other, figures=False)
    on = tmp_path / "on"  # ON ignores every SSL option: its runs may differ there
    make_run(on, "on-s0", ssl(), 0, 1e-3)
    make_run(on, "on-s1", {**ssl(), "unlabeled_weight": 0.5}, 1, 1e-3)
    assert len(build_report(on, figures=False).runs.runs) == 2
    moved = tmp_path / "moved"  # the same run made in another checkout: other absolute paths, one setting
    make_run(moved, "on-s0", ssl(), 0, 1e-3)
    make_run(moved, "on-s1", ssl(), 1, 1e-3)
    cfg = json.loads((moved / "on-s1" / "config.json").read_text())
    (moved / "on-s1" / "config.json").write_text(json.dumps({**cfg, "data": "/elsewhere/x", "init": "/elsewhere/w.pt"}))
    assert len(build_report(moved, figures=False).runs.runs) == 2


def test_runner_recipe_expansion(tmp_path):
    """With the runner's recipe module, the expected seeds come per cell from the expanded grid."""
    pytest.importorskip("sslbench.runner.recipe")
    recipe = tmp_path / "r.yaml"
    recipe.write_text(
        "dataset: {path: data/x, train_size: 500, eval_size: 10}\n"
        "train: {epochs: 4}\n"
        "grid:\n"
        "  axes: {seed: [0, 1, 2], train_size: [500]}\n"
        "  blocks:\n"
        "    - {name: 'on', axes: {variant: ['on']}}\n"
        "    - {name: fl, axes: {variant: [flexmatch], tau_lb: [0.9], soft: [true, false], contextual: [true, false],"
        " topk: [full]}}\n"
        "  exclude: [{soft: [true], contextual: [false]}, {soft: [false], contextual: [true]}]\n")
    runs = tmp_path / "runs"
    for seed in range(3):
        make_run(runs, f"on-s{seed}", ssl(), seed, 0.4e-3)
    make_run(runs, "fl-s0", _sc(True, True), 0, 0.2e-3)
    rep = build_report(runs, recipe, figures=False)
    assert rep.provenance["recipe_read_as"] == "runner"
    assert rep.provenance["runs_expected"] == 9 and rep.provenance["runs_found"] == 4
    assert len(rep.provenance["recipe_hash"]) == 12
    rows = {r[0].text + r[1].text + r[2].text: r[-1] for r in rep.table("table1").rows}
    assert rows["ON 500"].n_note is None and rows["FL L0.9YY"].n_note == "n=1"
    assert rows["FL L0.9NN"].text == "—" and rows["FL L0.9NN"].n_note == "n=0"  # expected, never run
    # a recipe the runner's schema rejects (an online recipe, say) is still hashed and its seeds counted
    other = tmp_path / "online.yaml"
    other.write_text("variants: [on]\nseeds: [0, 1, 2]\n")
    rep = build_report(runs, other, figures=False)
    assert rep.provenance["recipe_read_as"].startswith("yaml") and rep.provenance["runs_expected"] == 6


def test_cli_command(tmp_path):
    import typer
    from typer.testing import CliRunner

    from sslbench.cli.report import register

    app = typer.Typer()
    register(app)

    @app.command("other")
    def _other() -> None:  # a second command, so typer keeps "report" as a subcommand name
        pass

    make_run(tmp_path / "runs", "on-s0", ssl(), 0, 1e-3)
    make_run(tmp_path / "runs", "on-s1", ssl(), 1, 2e-3)
    res = CliRunner().invoke(app, ["report", str(tmp_path / "runs"), "--format", "markdown", "--out",
                                   str(tmp_path / "o"), "--no-figures"], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert "ON 500" in res.output and "1.50 [0.00, 7.85]" in res.output and "Wrote" in res.output
    assert (tmp_path / "o" / "table1.md").exists() and not (tmp_path / "o" / "table1.tex").exists()
    bad = CliRunner().invoke(app, ["report", str(tmp_path / "missing")])
    assert isinstance(bad.exception, UserError) and "does not exist" in str(bad.exception)
    bad = CliRunner().invoke(app, ["report", str(tmp_path / "runs"), "--format", "pdf", "--out", str(tmp_path / "p")])
    assert isinstance(bad.exception, UserError) and not (tmp_path / "p").exists()


# ---------------------------------------------------------------------------------------------- findings


def _sc(soft, ctx, lb=0.9, topk=None):
    return ssl("flexmatch", 0.95, lb, soft, ctx, topk)


NOISE = (1.0, 1.3, 0.8)  # a seed's factor, shared by every cell (runs of one seed are correlated)


def _seeded(s, base, spread=(1.0, 1.0, 1.0), **kw):
    """Three seeds of cell ``s``: base x the seed's shared factor x this cell's own factor."""
    return [run_obj(s, seed, base * NOISE[seed] * spread[seed], **kw) for seed in range(3)]


def test_finding_best_ssl_beats_on():
    base = _seeded(ssl(), 0.4e-3) + _seeded(ssl(), 0.1e-3, train_size=3000)
    good = cells_of(base + _seeded(_sc(True, True), 0.3e-3, (1.0, 1.02, 0.99)) + _seeded(_sc(False, False), 0.5e-3))
    f = finding_best_ssl_beats_on(good)
    assert f.status == "reproduced" and "1 of 2 SSL cells" in f.detail and "ON 500" in f.detail
    assert "Holm" in f.test and f.p < 0.05 and f.ci.startswith("-2") and f.seeds_needed == 3
    # the seed effect is shared, so pairing sees a consistent 25% drop that an unpaired comparison would not:
    # the same SSL values with the seeds shuffled are inconclusive
    shuffled = cells_of(base + [run_obj(_sc(True, True), seed, v) for seed, v in
                                zip(range(3), (0.3e-3 * 0.8, 0.3e-3 * 1.0, 0.3e-3 * 1.3))])
    f = finding_best_ssl_beats_on(shuffled)
    assert f.status == "inconclusive" and f.p > 0.05 and f.seeds_needed > 3
    bad = cells_of(base + _seeded(_sc(True, True), 0.5e-3, (1.0, 1.01, 0.98)))
    f = finding_best_ssl_beats_on(bad)
    assert f.status == "contradicted" and f.p < 0.05
    assert finding_best_ssl_beats_on(cells_of(base)).status == "not checked"


def test_finding_lower_bound():
    wobble = [(1.0, 1.1, 0.9), (1.05, 0.95, 1.0), (0.97, 1.0, 1.04), (1.0, 0.92, 1.06)]
    stable = [r for lb in (0.7, 0.9) for i, (a, b) in enumerate([(0, 0), (1, 0), (0, 1), (1, 1)])
              for r in _seeded(_sc(a, b, lb), 0.1e-3, wobble[i])]
    own = (1.0, 1.08, 0.95)  # tau_lb 0.5's own noise per seed (a permutation of the wobbles averages out)
    noisy = lambda w: tuple(x * o for x, o in zip(w, own))  # noqa: E731
    diverging = [r for i, (a, b) in enumerate([(0, 0), (1, 0), (0, 1), (1, 1)])
                 for r in _seeded(_sc(a, b, 0.5), 5e-3, noisy(wobble[3 - i]))]
    f = finding_lower_bound(cells_of(stable + diverging))
    assert f.status == "reproduced" and f.p < 0.05 and "over 3 seeds" in f.test and "4 such groups" in f.test
    assert "diverged runs: 0 of 12 at tau_lb 0.5, 0 of 24 at 0.7/0.9" in f.detail
    # 0.5 lower than 0.7/0.9 on every seed (by a ratio that varies a little): contradicted
    lower = [r for i, (a, b) in enumerate([(0, 0), (1, 0), (0, 1), (1, 1)])
             for r in _seeded(_sc(a, b, 0.5), 0.05e-3, noisy(wobble[i]))]
    assert finding_lower_bound(cells_of(stable + lower)).status == "contradicted"
    # the same ratio on every seed leaves a t-test no spread: 3 seeds of one sign are p = 0.25, not 0
    exact = [r for i, (a, b) in enumerate([(0, 0), (1, 0), (0, 1), (1, 1)])
             for r in _seeded(_sc(a, b, 0.5), 0.05e-3, wobble[i])]
    f = finding_lower_bound(cells_of(stable + exact))
    assert f.status == "inconclusive" and f.p == pytest.approx(0.25)
    # 0.5 the same as 0.7/0.9 up to noise: inconclusive
    same = [r for i, (a, b) in enumerate([(0, 0), (1, 0), (0, 1), (1, 1)])
            for r in _seeded(_sc(a, b, 0.5), 0.1e-3, wobble[(i + 1) % 4])]
    f = finding_lower_bound(cells_of(stable + same))
    assert f.status == "inconclusive" and f.p > 0.05
    assert finding_lower_bound(cells_of(stable)).status == "not checked"


def test_finding_soft_contextual_best():
    others = [r for i, (a, b) in enumerate(((0, 0), (1, 0), (0, 1)))
              for r in _seeded(_sc(a, b), 0.2e-3, ((1.0, 1.03, 0.98), (0.99, 1.0, 1.02), (1.01, 0.98, 1.0))[i])]
    on = _seeded(ssl(), 0.4e-3, (1.0, 0.97, 1.02))
    best = cells_of(on + others + _seeded(_sc(1, 1), 0.1e-3))
    f = finding_soft_contextual_best(best)
    assert f.status == "reproduced" and "intersection-union" in f.test and "4 other Full cells" in f.test
    # top-5 values do not count: only the Full column; one other cell significantly lower: contradicted
    worse = cells_of(on + others + _seeded(_sc(1, 1), 0.3e-3) + _seeded(_sc(1, 1, topk=5), 0.01e-3))
    f = finding_soft_contextual_best(worse)
    assert f.status == "contradicted" and "Holm" in f.test and f.p < 0.05
    # S+C lowest by mean but within the noise of the others: inconclusive, never "best" on the mean alone
    close = cells_of(on + others + _seeded(_sc(1, 1), 0.19e-3, (1.1, 0.9, 1.05)))
    f = finding_soft_contextual_best(close)
    assert f.status == "inconclusive" and f.p > 0.05 and f.seeds_needed and f.seeds_needed > 3
    assert finding_soft_contextual_best(cells_of(on + others)).status == "not checked"


# ---------------------------------------------------------------------------------------------- Spearman


def test_spearman_known_cases():
    assert spearman([1, 2, 3, 4, 5], [2, 1, 4, 3, 5]) == pytest.approx(0.8)  # 1 - 6*4/(5*24)
    assert spearman([1, 2, 3, 4], [40, 30, 20, 10]) == pytest.approx(-1.0)
    assert spearman([0.1, 0.5, 0.2], [10.0, 900.0, 11.0]) == pytest.approx(1.0)  # ranks, not values
    # ties get average ranks: x ranks 1,2,3,4; y ranks 1.5,1.5,3,4 -> Pearson of the ranks
    ry = np.array([1.5, 1.5, 3, 4])
    assert spearman([1, 2, 3, 4], [5, 5, 6, 7]) == pytest.approx(np.corrcoef([1, 2, 3, 4], ry)[0, 1])
    assert spearman([1, 2], [1, 2]) is None and spearman([1, 1, 1], [1, 2, 3]) is None
    assert spearman([1, 2, None, 4], [1, 2, 3, 4]) == pytest.approx(1.0)  # unmatched cells drop out


def test_paper_copy_and_matching():
    paper = paper_table1()
    assert len(paper) == 75
    best = paper.loc[paper.mse_e3_mean.idxmin()]
    assert best.method == "flexmatch" and best.mse_e3_mean == 0.06
    # measured ON sizes 100 and 600 with SSL at 100 stand for the paper's ON 500 and ON 3000
    runs = [run_obj(ssl(), 0, 1e-3, train_size=100), run_obj(ssl(), 0, 2e-3, train_size=600),
            run_obj(_sc(1, 1), 0, 3e-3, train_size=100)]
    m = match(cells_of(runs))
    got = {(r.cell, r.paper_train_size): r.paper_mse_e3_mean for r in m.itertuples()}
    assert got == {("ON 100", 500): 0.34, ("ON 600", 3000): 0.11, ("FL L0.9", 500): 0.06}


# ------------------------------------------------------------------------------------------------ online


def make_online(root: Path, name: str, s: dict, seed: int, sr: float, bcr: float, steps=(15, 30, 45),
                status="ok", window=1) -> None:
    d = root / name
    d.mkdir(parents=True)
    (d / "config.json").write_text(json.dumps({"data": "x", "seed": seed, "ssl": s}))
    (d / "result.json").write_text(json.dumps({"kind": "online", "status": status, "success_rate": sr,
                                               "bin_completion_rate": bcr, "attempts": steps[-1], "bins": 3,
                                               "window": window, "wall_time_s": 5.0}))
    (d / "metrics.jsonl").write_text("".join(json.dumps({
        "step": st, "trailing_success_rate": sr * (i + 1) / len(steps), "trailing_bin_completion_rate": bcr,
        "bins_done": i + 1}) + "\n" for i, st in enumerate(steps)))


def test_table2_bookkeeping(tmp_path):
    runs = tmp_path / "runs"
    make_online(runs, "on-a", ssl(), 0, 0.80, 0.60)
    make_online(runs, "on-b", ssl(), 1, 0.85, 0.40, steps=(10, 30, 50))
    make_online(runs, "fl-a", _sc(True, True), 0, 0.90, 1.0)
    make_online(runs, "fx-a", ssl("fixmatch"), 0, 0.5, 0.0, status="diverged")
    out = tmp_path / "out"
    summary = write_report(runs, out)
    t2 = pd.read_csv(out / "table2.csv")
    on = t2[t2.method == "on"].iloc[0]
    assert on.n_runs == 2 and on.sr_pct_mean == pytest.approx(82.5) and on.bcr_pct_mean == pytest.approx(50.0)
    assert on.sr_pct_std == pytest.approx(np.std([80, 85], ddof=1)) and on.attempts == 95
    # t-interval with 1 df: 82.5 +- 12.706 * 3.536 / sqrt(2), clipped to [0, 100]
    assert on.sr_pct_ci_low == pytest.approx(82.5 - 12.7062047 * 2.5) and on.sr_pct_ci_high == 100.0
    md = (out / "table2.md").read_text()
    assert "82.5 [50.7, 100.0]" in md and "50.0 [0.0, 100.0]" in md
    fl_line = next(ln for ln in md.splitlines() if ln.startswith("| FL L0.9"))
    # the highest SR, but one seed: no paired test against the next, so no bold
    assert "**" not in fl_line and "90.0 (n=1)" in fl_line and "| 90 | 93.3 |" in fl_line  # beside the paper's
    assert "| 82.5 | 60 |" in next(ln for ln in md.splitlines() if ln.startswith("| ON |"))
    assert (out / "figures" / "fig3_left_online.png").exists() and (out / "figures" / "fig3_left_online.pdf").exists()
    fx_line = next(ln for ln in md.splitlines() if ln.startswith("| FI C0.95"))
    assert "50.0 (n=1) †1/1" in fx_line and "| 83 | 70 |" in fx_line
    assert summary["online_variants"] == 3 and summary["runs_found"] == 4
    # the paper's ordering is judged by a test: two seeds of ON, one of the others: not checked
    assert [f["number"] for f in summary["findings"]] == ["T2-SR", "T2-BCR"]
    assert {f["status"] for f in summary["findings"]} == {"not checked"}
    assert not (out / "table1.csv").exists()  # no offline runs


def test_table2_windows_reads_each_run_against_the_warm_start_and_the_control(tmp_path):
    """table2_windows: per seed, the trailing windows (15 bins) that end after the first 100 attempts, below the
    control's greedy held-out figure, their lowest, below the control's window on the same bins, and the lowest
    difference from it; the control's own row counts its windows below its own figure."""
    runs = tmp_path / "runs"

    def make(name, s, seed, successes, greedy, steps_per_attempt=3):
        d = runs / name
        d.mkdir(parents=True)
        (d / "config.json").write_text(json.dumps({"seed": seed, "ssl": s, "window": 15,
                                                   "train_steps_per_attempt": steps_per_attempt}))
        (d / "result.json").write_text(json.dumps({
            "kind": "online", "status": "ok", "success_rate": sum(successes[-15:]) / 150, "window": 15,
            "bin_completion_rate": 0.0, "attempts": 10 * len(successes), "bins": len(successes),
            "sim_success_rate": greedy, "sim_attempts": 100, "wall_time_s": 5.0}))
        (d / "metrics.jsonl").write_text("".join(json.dumps({
            "step": 10 * (i + 1), "bin": i, "bin_successes": k, "bin_attempts": 10, "bins_done": i + 1,
            "trailing_success_rate": 0.5, "trailing_bin_completion_rate": 0.0}) + "\n"
            for i, k in enumerate(successes)))

    for seed in (0, 1):
        make(f"control-{seed}", ssl(), seed, [6] * 30, 0.6, steps_per_attempt=0)
    make("on-0", ssl(), 0, [6] * 10 + [2] + [6] * 4 + [9] * 15, 0.8)  # bin 10 fails: windows 10-15 below 60%
    make("on-1", ssl(), 1, [7] * 30, 0.8)
    write_report(runs, tmp_path / "out", figures=False)
    md = (tmp_path / "out" / "table2_windows.md").read_text()
    rows = {ln.split("|")[1].strip(): [c.strip() for c in ln.split("|")[2:-1]] for ln in md.splitlines()
            if ln.startswith("| ") and not ln.startswith("| Method")}
    low = f"{100 * 62 / 110:.1f}"  # the window of bins 0-10, the first to end after attempt 100
    assert rows["ON"] == ["", "", "60.0 / 60.0", "6 of 20 / 0 of 20", f"{low} / 70.0", "6 of 20 / 0 of 20",
                          f"{100 * 62 / 110 - 60:+.1f} / +10.0"]
    assert rows["Warm start (no training)"] == ["", "", "60.0 / 60.0", "0 of 20 / 0 of 20", "60.0 / 60.0", "—", "—"]
    assert "Per seed (0 / 1)" in md and (tmp_path / "out" / "table2_windows.tex").exists()
    # without the control's held-out figure there is no warm start to read against: no table
    for seed in (0, 1):
        result = runs / f"control-{seed}" / "result.json"
        data = json.loads(result.read_text())
        del data["sim_success_rate"]
        result.write_text(json.dumps(data))
    write_report(runs, tmp_path / "none", figures=False)
    assert not (tmp_path / "none" / "table2_windows.md").exists()


def test_online_order_finding_and_marks(tmp_path):
    runs = tmp_path / "runs"
    variants = [("on", ssl(), 0.50), ("fi", ssl("fixmatch"), 0.60), ("fl", _sc(False, False), 0.70),
                ("flsc", _sc(True, True), 0.80)]
    wobble = (0.0, 0.02, -0.01, 0.015)
    for i, (name, s, sr) in enumerate(variants):
        for seed in range(3):
            # the seed shifts every variant alike; a little own noise per variant
            make_online(runs, f"{name}-{seed}", s, seed, sr + (0.05, -0.04, 0.0)[seed] + 0.003 * wobble[i] * seed,
                        0.4 + 0.1 * i + wobble[i] * seed)
    summary = write_report(runs, tmp_path / "out", figures=False)
    sr = next(f for f in summary["findings"] if f["number"] == "T2-SR")
    assert sr["status"] == "reproduced" and sr["p"] < 0.05 and "intersection-union" in sr["test"]
    md = (tmp_path / "out" / "table2.md").read_text()
    fl = next(ln for ln in md.splitlines() if ln.startswith("| FL L0.9 | Y | Y"))
    assert "<sup>+</sup>" in fl and "**80.3 [69.1, 91.5]**" in fl  # better than ON; best and significantly above FlexMatch
    comps = pd.read_csv(tmp_path / "out" / "table2_comparisons.csv")
    assert set(comps.metric) == {"success_rate", "bin_completion_rate"} and (comps.verdict == "better").all()
    # a BCR that is higher by the same amount on every seed leaves a t-test no spread: 3 seeds are p = 0.25
    shutil.rmtree(runs)
    for i, (name, s, sr) in enumerate(variants):
        for seed in range(3):
            make_online(runs, f"{name}-{seed}", s, seed, sr + (0.05, -0.04, 0.0)[seed] + 0.003 * wobble[i] * seed,
                        0.4 + 0.1 * i)
    write_report(runs, tmp_path / "exact", figures=False)
    comps = pd.read_csv(tmp_path / "exact" / "table2_comparisons.csv")
    bcr = comps[comps.metric == "bin_completion_rate"]
    assert np.allclose(bcr.p, 0.25) and bcr.verdict.isna().all()


def test_online_curves_start_at_a_full_window(tmp_path):
    from sslbench.report.online import online_curves

    make_online(tmp_path, "a", ssl(), 0, 0.6, 0.5, steps=(10, 20, 30, 40), window=3)
    x, m, lo, hi, n, window = online_curves(load_runs(tmp_path).online)[CellKey("on", None, None, False, False, None, None)]
    assert list(x) == [30, 40] and window == 3 and n == 1  # bins_done 1 and 2 are before the window is full


def test_online_curves_interpolate_over_common_steps(tmp_path):
    from sslbench.report.online import online_curves

    make_online(tmp_path, "a", ssl(), 0, 0.6, 0.5, steps=(10, 20, 30))
    make_online(tmp_path, "b", ssl(), 1, 0.9, 0.5, steps=(15, 25, 35))
    curves = online_curves(load_runs(tmp_path).online)
    x, m, lo, hi, n, _ = curves[CellKey("on", None, None, False, False, None, None)]
    assert n == 2 and x[0] == 15 and x[-1] == 30
    # at step 20: a = 40 %, b interpolated between 30 % (15) and 60 % (25) = 45 %; a t-interval of 2 seeds
    i = list(x).index(20)
    assert m[i] == pytest.approx(42.5) and hi[i] - m[i] == pytest.approx(12.7062047 * np.std([40, 45], ddof=1) / np.sqrt(2))
