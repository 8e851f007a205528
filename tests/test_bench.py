"""``sslbench bench``: figures as JSON keyed by name, exit 1 when a target is missed, one-line errors."""

from __future__ import annotations

import json

import pytest
import torch

FIELDS = {"name", "value", "unit", "target", "ok", "detail"}


def check_figures(code: int, out: str) -> dict:
    figures = json.loads(out)
    for name, fig in figures.items():
        assert set(fig) == FIELDS and fig["name"] == name
        assert isinstance(fig["value"], float) and fig["value"] == fig["value"]  # a number, not NaN
        assert fig["ok"] in (True, False, None) and fig["unit"] and fig["target"] and fig["detail"]
    assert code == (1 if any(f["ok"] is False for f in figures.values()) else 0)
    return figures


def test_ssl_quick_json(cli):
    torch.set_num_threads(2)
    try:
        code, out, _ = cli("bench", "--quick", "--only", "ssl", "--json")
        assert torch.get_num_threads() == 2  # the one-thread measurement gives the thread count back
    finally:
        torch.set_num_threads(1)
    figures = check_figures(code, out)
    assert set(figures) == {"ssl.eq2_added", "ssl.step_ratio", "ssl.contextual_overhead", "ssl.soft_overhead",
                            "ssl.topk_overhead"}
    ratio, added = figures["ssl.step_ratio"], figures["ssl.eq2_added"]
    assert ratio["ok"] is None and added["ok"] == (added["value"] <= 0.5) and added["target"] == "<= 0.5"
    assert 1.0 < ratio["value"] < 10.0  # an SSL step does more than an ON step
    assert -1.0 < added["value"] < ratio["value"] - 1.0  # the step minus two passes, in ON steps
    assert "1 thread(s)" in ratio["detail"] and "two forward-backward passes" in ratio["detail"]


def test_unknown_stage_is_one_line(cli):
    code, out, err = cli("bench", "--only", "gpu")
    assert code == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "'gpu'" in lines[0] and "ssl" in lines[0]


@pytest.mark.slow
def test_whole_quick_bench(cli):
    code, out, _ = cli("bench", "--quick", "--json")
    figures = check_figures(code, out)
    stages = {name.split(".")[0] for name in figures}
    assert stages == {"dataset", "ingest", "sim", "train", "ssl", "runner"}


def test_bench_device_is_checked_in_one_line(cli):
    if torch.cuda.is_available():
        pytest.skip("a CUDA machine accepts --device cuda")
    code, out, err = cli("bench", "--only", "ssl", "--device", "cuda")
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1 and "CUDA" in err
