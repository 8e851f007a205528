"""Tests of sslbench.report: Table I in every format, findings, Spearman, Table II, provenance, the CLI."""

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
from sslbench.report.paper import (
    finding_best_ssl_beats_on,
    finding_lower_bound,
    finding_soft_contextual_best,
    match,
    paper_table1,
    spearman,
)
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
    # sample std (ddof=1) of 0.1, 0.2, 0.3 is 0.10 (ddof=0 would give 0.08); bold as the column's best
    assert "**0.20 ± 0.10**" in lines["FL L0.9|YY"]
    assert "ddof=1" in md
    # the missing seed: only 2 of 3 seeds in FL L0.9 S=Y C=N top-5
    assert "(n=2)" in lines["FL L0.9|YN"].split("|")[4]
    # the diverged seed is marked and counted; the cell is shown, not hidden
    full_05 = lines["FL L0.5|NN"].split("|")[5]
    assert "†1/3" in full_05 and "100.00 ± 50.00" in full_05
    # ON rows are labelled by their train size and hold their value in the Full column
    assert "0.41 ± 0.01" in lines["ON 500|"].split("|")[5]
    assert "ON 3000|" in lines and "FI C0.95|NN" in lines
    # top-5 best: FL L0.9 S=N C=N (0.51); no other bold in that column
    col5 = [ln.split("|")[4] for ln in lines.values()]
    assert sum("**" in c for c in col5) == 1 and "**0.51 ± 0.01**" in lines["FL L0.9|NN"]
    assert summary["runs_found"] == 9 + 16 * 3 - 1 and summary["runs_incomplete"] == 1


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
    assert [f["status"] for f in summary["findings"]] == ["reproduced", "reproduced", "reproduced"]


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
    missing = df[(df.method == "flexmatch") & (df.tau_lb == 0.9) & df.soft & ~df.contextual & (df.topk == "5")].iloc[0]
    assert missing.n_values == 2 and missing.n_expected == 3
    assert df.n_diverged.sum() == 4
    runs = pd.read_csv(out / "runs.csv")
    assert len(runs) == 56 and set(runs.status) == {"ok", "diverged"}
    comp = pd.read_csv(out / "paper_comparison.csv")
    assert len(comp) == 3 + 16  # every measured cell has a paper cell


def test_latex_structure(rendered):
    _, out, _ = rendered
    tex = (out / "table1.tex").read_text()
    for s in (r"\toprule", r"\midrule", r"\bottomrule", r"\textbf{0.20 $\pm$ 0.10}", r"$^{\dagger\,1/3}$",
              r"\,(n=2)", r"\begin{tabular}{lccrr}"):
        assert s in tex, s
    assert all(ord(ch) < 128 for ch in tex)  # pdflatex-safe
    comp = (out / "paper_comparison.tex").read_text()  # long: breaks across pages
    assert r"\begin{longtable}" in comp and r"\endhead" in comp and "0.06 $\\pm$ 0.01" in comp
    doc = (out / "report.tex").read_text()
    assert r"\usepackage{booktabs}" in doc and r"\input{table1}" in doc and r"\input{findings}" in doc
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


def test_recipe_seeds_and_hash(tmp_path, monkeypatch):
    monkeypatch.setattr("sslbench.report.runs._expand_with_runner", lambda path: None)  # read as plain YAML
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
    assert "ON 500" in res.output and "1.50 ± 0.71" in res.output and "Wrote" in res.output
    assert (tmp_path / "o" / "table1.md").exists() and not (tmp_path / "o" / "table1.tex").exists()
    bad = CliRunner().invoke(app, ["report", str(tmp_path / "missing")])
    assert isinstance(bad.exception, UserError) and "does not exist" in str(bad.exception)
    bad = CliRunner().invoke(app, ["report", str(tmp_path / "runs"), "--format", "pdf", "--out", str(tmp_path / "p")])
    assert isinstance(bad.exception, UserError) and not (tmp_path / "p").exists()


# ---------------------------------------------------------------------------------------------- findings


def _sc(soft, ctx, lb=0.9, topk=None):
    return ssl("flexmatch", 0.95, lb, soft, ctx, topk)


def test_finding_best_ssl_beats_on():
    base = [run_obj(ssl(), s, 0.4e-3) for s in range(2)] + [run_obj(ssl(), s, 0.1e-3, train_size=3000) for s in range(2)]
    good = cells_of(base + [run_obj(_sc(True, True), s, 0.3e-3) for s in range(2)])
    f = finding_best_ssl_beats_on(good)
    assert f.status == "reproduced" and "0.30" in f.detail and "ON 500" in f.detail
    assert "25.0% lower, more than one std" in f.detail
    noisy = cells_of(base + [run_obj(_sc(True, True), s, v) for s, v in ((0, 0.1e-3), (1, 0.6e-3))])
    f = finding_best_ssl_beats_on(noisy)  # 0.35 vs 0.40, but the SSL seeds spread by 0.35
    assert f.status == "reproduced" and "within one std" in f.detail
    bad = cells_of(base + [run_obj(_sc(True, True), s, 0.5e-3) for s in range(2)])
    assert finding_best_ssl_beats_on(bad).status == "not reproduced"
    assert finding_best_ssl_beats_on(cells_of(base)).status == "not checked"


def test_finding_lower_bound():
    stable = [run_obj(_sc(a, b, lb), s, 0.1e-3) for lb in (0.7, 0.9) for a in (0, 1) for b in (0, 1) for s in range(2)]
    diverging = [run_obj(_sc(a, b, 0.5), s, 5e-3) for a in (0, 1) for b in (0, 1) for s in range(2)]  # 50x above
    f = finding_lower_bound(cells_of(stable + diverging))
    assert f.status == "reproduced" and "4 of 4 cells diverged" in f.detail and "8 of 8 cells stable" in f.detail
    # 0.5 stays close to 0.7/0.9: not reproduced
    calm = [run_obj(_sc(a, b, 0.5), s, 0.2e-3) for a in (0, 1) for b in (0, 1) for s in range(2)]
    f = finding_lower_bound(cells_of(stable + calm))
    assert f.status == "not reproduced" and "0 of 4 cells diverged" in f.detail
    assert "did not diverge: FL L0.5 S=N C=N, FL L0.5 S=Y C=N, FL L0.5 S=N C=Y, FL L0.5 S=Y C=Y" in f.detail
    # a diverged seed counts even when the MSE is not far above; an unstable 0.9 cell breaks the claim
    flagged = [run_obj(_sc(a, b, 0.5), s, 0.2e-3, status="diverged" if s == 0 else "ok")
               for a in (0, 1) for b in (0, 1) for s in range(2)]
    assert finding_lower_bound(cells_of(stable + flagged)).status == "reproduced"
    broken = stable + diverging + [run_obj(_sc(0, 0, 0.9), 5, None, status="diverged")]
    f = finding_lower_bound(cells_of(broken))
    assert f.status == "not reproduced" and "7 of 8 cells stable" in f.detail
    assert f.detail.endswith("not stable: FL L0.9 S=N C=N")
    assert finding_lower_bound(cells_of(stable)).status == "not checked"


def test_finding_soft_contextual_best():
    others = [run_obj(_sc(a, b), s, 0.2e-3) for a, b in ((0, 0), (1, 0), (0, 1)) for s in range(2)]
    on = [run_obj(ssl(), s, 0.4e-3) for s in range(2)]
    best = cells_of(on + others + [run_obj(_sc(1, 1), s, 0.1e-3) for s in range(2)])
    assert finding_soft_contextual_best(best).status == "reproduced"
    # top-5 values do not count: only the Full column
    worse = cells_of(on + others + [run_obj(_sc(1, 1), s, 0.3e-3) for s in range(2)]
                     + [run_obj(_sc(1, 1, topk=5), s, 0.01e-3) for s in range(2)])
    f = finding_soft_contextual_best(worse)
    assert f.status == "not reproduced" and "0.30" in f.detail and "0.20" in f.detail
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
                status="ok") -> None:
    d = root / name
    d.mkdir(parents=True)
    (d / "config.json").write_text(json.dumps({"data": "x", "seed": seed, "ssl": s}))
    (d / "result.json").write_text(json.dumps({"kind": "online", "status": status, "success_rate": sr,
                                               "bin_completion_rate": bcr, "attempts": steps[-1], "bins": 3,
                                               "wall_time_s": 5.0}))
    (d / "metrics.jsonl").write_text("".join(json.dumps({
        "step": st, "trailing_success_rate": sr * (i + 1) / len(steps), "trailing_bin_completion_rate": bcr,
        "bins_done": i + 1}) + "\n" for i, st in enumerate(steps)))


def test_table2_bookkeeping(tmp_path):
    runs = tmp_path / "runs"
    make_run(runs, "on-s0", ssl(), 0, 0.4e-3)  # an offline run: Table I only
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
    md = (out / "table2.md").read_text()
    assert "82.5 ± 3.5" in md and "50.0 ± 14.1" in md
    fl_line = next(ln for ln in md.splitlines() if ln.startswith("| FL L0.9"))
    assert "**90.0**" in fl_line and "(n=1)" in fl_line and "| 90 | 93.3 |" in fl_line  # beside the paper's
    assert "| 82.5 | 60 |" in next(ln for ln in md.splitlines() if ln.startswith("| ON |"))
    t1 = pd.read_csv(out / "table1.csv")
    assert len(t1) == 1 and t1.n_runs.iloc[0] == 1  # online runs stay out of Table I
    assert (out / "figures" / "fig3_left_online.png").exists() and (out / "figures" / "fig3_left_online.pdf").exists()
    fx_line = next(ln for ln in md.splitlines() if ln.startswith("| FI C0.95"))
    assert "50.0 (n=1) †1/1" in fx_line and "| 83 | 70 |" in fx_line
    assert summary["online_variants"] == 3 and summary["runs_found"] == 5


def test_online_curves_interpolate_over_common_steps(tmp_path):
    from sslbench.report.online import online_curves

    make_online(tmp_path, "a", ssl(), 0, 0.6, 0.5, steps=(10, 20, 30))
    make_online(tmp_path, "b", ssl(), 1, 0.9, 0.5, steps=(15, 25, 35))
    curves = online_curves(load_runs(tmp_path).online)
    x, m, s, n = curves[CellKey("on", None, None, False, False, None, None)]
    assert n == 2 and x[0] == 15 and x[-1] == 30
    # at step 20: a = 40 %, b interpolated between 30 % (15) and 60 % (25) = 45 %
    i = list(x).index(20)
    assert m[i] == pytest.approx(42.5) and s[i] == pytest.approx(np.std([40, 45], ddof=1))
