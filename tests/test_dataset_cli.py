"""The ``sslbench dataset`` commands, through the real entry point (exit code 2 on user errors)."""

from __future__ import annotations

import json

import pytest

from sslbench.dataset import DatasetStore


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    from sslbench.dataset import make_synthetic_dataset

    return make_synthetic_dataset(tmp_path_factory.mktemp("cli") / "ds", episodes=5, attempts_per_episode=4,
                                  resolution=20, seed=0)


def test_split_info_validate_show_export_import(data, tmp_path, cli):
    code, out, _ = cli("dataset", "split", str(data), "--train", "8", "--eval", "8",
                       "--negatives", "3")
    assert code == 0 and "train 8, eval 8 (+24 negatives)" in out
    code, out, _ = cli("dataset", "info", str(data), "--json")
    info = json.loads(out)
    assert code == 0 and {"attempts", "episodes", "successes", "resolution", "splits", "schema_version"} <= set(info)
    assert info["attempts"] == 20 and info["resolution"] == [20, 20] and info["splits"]["eval"]["size"] == 8
    code, out, _ = cli("dataset", "info", str(data))
    assert code == 0 and "attempts" in out and "schema version" in out
    code, out, _ = cli("dataset", "validate", str(data))
    assert code == 0 and "valid" in out and "splits disjoint" in out
    index = int(DatasetStore.open(data).split_arrays("eval")["indices"][0])
    png = tmp_path / "a.png"
    code, out, _ = cli("dataset", "show", str(data), "--index", str(index), "--out", str(png))
    assert code == 0 and "3 negatives" in out and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    h5 = tmp_path / "ds.h5"
    code, _, _ = cli("dataset", "export", str(data), "--format", "hdf5", "--out", str(h5))
    assert code == 0 and h5.exists()
    code, _, _ = cli("dataset", "import", str(h5), "--out", str(tmp_path / "back"))
    assert code == 0 and DatasetStore.open(tmp_path / "back").fingerprint() == DatasetStore.open(data).fingerprint()


@pytest.mark.parametrize("args,expected", [
    (["info", "{tmp}/missing"], "no such dataset"),
    (["validate", "{tmp}"], "not an sslbench dataset"),
    (["split", "{data}", "--train", "3000"], "too small for --train 3000 --eval 400: it has 20 attempts"),
    (["show", "{data}", "--index", "99", "--out", "{tmp}/x.png"], "attempt index 99 is outside 0..19"),
    (["export", "{data}", "--format", "csv", "--out", "{tmp}/x.csv"], "--format 'csv' is not supported"),
    (["import", "{tmp}/missing.h5", "--out", "{tmp}/new"], "no such file"),
])
def test_user_errors_exit_2_with_one_line(data, tmp_path, cli, args, expected):
    args = [a.format(tmp=tmp_path, data=data) for a in args]
    before = sorted(p.name for p in tmp_path.iterdir())
    code, out, err = cli("dataset", *args)
    assert code == 2 and expected in err and err.count("\n") == 1 and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == before
