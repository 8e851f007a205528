"""Schema version 1 stores: refused with the upgrade command named, then upgraded in place losslessly."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from sslbench.dataset import DatasetStore
from sslbench.dataset.upgrade import _names, upgrade_store
from sslbench.dataset.validate import validate_store
from sslbench.errors import UserError

V1 = Path(__file__).parent / "data" / "v1_store.zarr"  # made by sslbench before schema version 2


def _v1_values():
    """The v1 store's committed values, read with zarr alone (rows past the committed count are scratch)."""
    import json

    import zarr

    root = zarr.open_group(str(V1), mode="r")
    info = json.loads((V1 / "zarr.json").read_text())["attributes"]["sslbench"]
    n = info["committed"]["attempts"]
    return root, info, n


def test_an_old_store_names_the_upgrade_command(tmp_path, cli):
    data = tmp_path / "old.zarr"
    shutil.copytree(V1, data)
    with pytest.raises(UserError, match=r"schema version 1 is older .* 'sslbench dataset upgrade .*old\.zarr'"):
        DatasetStore.open(data)
    for command in (["dataset", "info"], ["dataset", "validate"], ["dataset", "split", "--train", "3", "--eval", "3"]):
        code, _, err = cli(*command[:2], str(data), *command[2:])
        assert code == 2 and "sslbench dataset upgrade" in err and "Traceback" not in err
        assert len(err.strip().splitlines()) == 1
    code, out, _ = cli("dataset", "upgrade", str(data))
    assert code == 0 and "upgraded from schema version 1 to 2 (9 attempts in 3 episodes)" in out


def test_upgrade_keeps_every_value_split_and_attribute(tmp_path):
    data = tmp_path / "old.zarr"
    shutil.copytree(V1, data)
    root, info, n = _v1_values()
    summary = upgrade_store(data)
    assert summary["from"] == 1 and summary["to"] == 2 and summary["attempts"] == n == 9
    assert not _names(data)[0].exists() and not _names(data)[1].exists()
    store = DatasetStore.open(data)
    validate_store(store)
    assert store.num_attempts == n and store.meta.schema_version == 2
    assert store.get_attr("ingest") == {"logs": ["a.mcap"]}
    assert {k: v["size"] for k, v in store.splits.items()} == {k: v["size"] for k, v in info["splits"].items()}
    np.testing.assert_array_equal(store.split_arrays("eval")["neg_pixels"], root["splits/eval/neg_pixels"][:])
    st = store.meta.storage
    np.testing.assert_array_equal(store.column("pixel"), root["attempts/pixel"][:n])
    np.testing.assert_array_equal(store.read_rows("color", np.arange(n)), root["attempts/color"][:n])
    np.testing.assert_array_equal(store.read_rows("normals", np.arange(n)), root["attempts/normals"][:n])
    np.testing.assert_array_equal(store.read_rows("gt_q", np.arange(n)), root["attempts/gt_q"][:n])
    # the uint16 height steps are kept exactly: the new float32 metres quantize back to them
    steps = np.rint((store.read_rows("height", np.arange(n)).astype(np.float64) + st.height_offset_m)
                    / st.height_step_m)
    np.testing.assert_array_equal(steps, root["attempts/height"][:n])
    assert [str(s) for s in store.column("extras")] == [str(s) for s in root["attempts/extras"][:n]]
    again = upgrade_store(data)
    assert again["from"] == again["to"] == 2 and not again["changed"]


def test_a_kill_between_the_two_renames_is_finished_by_the_next_upgrade(tmp_path, monkeypatch):
    from sslbench.dataset import upgrade as upgrade_module

    data = tmp_path / "old.zarr"
    shutil.copytree(V1, data)
    real = upgrade_module._move
    calls = {"n": 0}

    def replace_then_die(src, dst):
        calls["n"] += 1
        real(src, dst)
        if calls["n"] == 1:  # the old store moved aside, the new one not yet in place
            raise KeyboardInterrupt("killed between the renames")

    monkeypatch.setattr(upgrade_module, "_move", replace_then_die)
    with pytest.raises(KeyboardInterrupt):
        upgrade_store(data)
    monkeypatch.undo()
    assert not data.exists() and _names(data)[0].exists() and _names(data)[1].exists()
    summary = upgrade_store(data)
    assert summary["changed"] and DatasetStore.open(data).num_attempts == 9
    assert not _names(data)[1].exists()


def test_the_sample_dataset_is_current():
    sample = Path(__file__).parents[1] / "datasets" / "sample" / "sample.zarr"
    store = DatasetStore.open(sample)
    assert store.meta.schema_version == 2 and store.num_attempts == 60
    validate_store(store)


def test_an_hdf5_export_of_version_1_imports_as_the_upgraded_store(tmp_path):
    """v1 exports held the uint16 height steps; import decodes them into the same store the upgrade makes."""
    from sslbench.dataset.hdf5 import import_hdf5

    data = tmp_path / "old.zarr"
    shutil.copytree(V1, data)
    upgrade_store(data)
    back = import_hdf5(V1.parent / "v1_export.h5", tmp_path / "imported.zarr")
    a, b = DatasetStore.open(data), DatasetStore.open(back)
    assert b.meta.schema_version == 2 and a.fingerprint() == b.fingerprint()
    np.testing.assert_array_equal(a.read_rows("height", np.arange(9)), b.read_rows("height", np.arange(9)))
    assert b.get_attr("ingest") == {"logs": ["a.mcap"]}
