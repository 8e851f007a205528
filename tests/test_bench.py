"""``sslbench bench``: figures as JSON keyed by name, exit 1 when a target is missed, one-line errors."""

from __future__ import annotations

import json
import sys

import pytest
import torch

from sslbench.cli import main

FIELDS = {"name", "value", "unit", "target", "ok", "detail"}


def run(monkeypatch, capsys, *args: str) -> tuple[int, str, str]:
    monkeypatch.setattr(sys, "argv", ["sslbench", *args])
    try:
        main()
        code = 0
    except SystemExit as exc:
        code = int(exc.code or 0)
    out = capsys.readouterr()
    return code, out.out, out.err


def check_figures(code: int, out: str) -> dict:
    figures = json.loads(out)
    for name, fig in figures.items():
        assert set(fig) == FIELDS and fig["name"] == name
        assert isinstance(fig["value"], float) and fig["value"] == fig["value"]  # a number, not NaN
        assert fig["ok"] in (True, False, None) and fig["unit"] and fig["target"] and fig["detail"]
    assert code == (1 if any(f["ok"] is False for f in figures.values()) else 0)
    return figures


def test_ssl_quick_json(monkeypatch, capsys):
    torch.set_num_threads(2)
    try:
        code, out, _ = run(monkeypatch, capsys, "bench", "--quick", "--only", "ssl", "--json")
        assert torch.get_num_threads() == 2  # the one-thread measurement gives the thread count back
    finally:
        torch.set_num_threads(1)
    figures = check_figures(code, out)
    assert set(figures) == {"ssl.step_ratio", "ssl.contextual_overhead", "ssl.soft_overhead", "ssl.topk_overhead"}
    ratio = figures["ssl.step_ratio"]
    assert ratio["ok"] == (ratio["value"] <= 2.2)
    assert 1.0 < ratio["value"] < 10.0  # an SSL step does more than an ON step
    assert "1 thread(s)" in ratio["detail"] and "two forward-backward passes" in ratio["detail"]


def test_unknown_stage_is_one_line(monkeypatch, capsys):
    code, out, err = run(monkeypatch, capsys, "bench", "--only", "gpu")
    assert code == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "'gpu'" in lines[0] and "ssl" in lines[0]


@pytest.mark.slow
def test_whole_quick_bench(monkeypatch, capsys):
    code, out, _ = run(monkeypatch, capsys, "bench", "--quick", "--json")
    figures = check_figures(code, out)
    stages = {name.split(".")[0] for name in figures}
    assert stages == {"dataset", "ingest", "sim", "train", "ssl", "runner"}
