"""HDF5 export and import: a lossless round trip, and bad files refused with nothing written."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sslbench.dataset import DatasetStore, StorageMeta, make_split, make_synthetic_dataset
from sslbench.dataset.hdf5 import export_hdf5, import_hdf5
from sslbench.errors import UserError


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("h5")
    data = make_synthetic_dataset(root / "ds", episodes=4, attempts_per_episode=3, resolution=16, seed=0, with_gt=True)
    make_split(data, train=6, eval=6, seed=1, negatives_per_image=4)
    store = DatasetStore.open(data, mode="a")
    store.set_attr("ingest", {"hashes": ["abc"]})
    return data, export_hdf5(data, root / "ds.h5")


def test_round_trip_is_lossless(exported, tmp_path):
    data, h5 = exported
    back = import_hdf5(h5, tmp_path / "back")
    a, b = DatasetStore.open(data), DatasetStore.open(back)
    assert a.fingerprint() == b.fingerprint()
    assert a.meta == b.meta and a.splits == b.splits and b.get_attr("ingest") == {"hashes": ["abc"]}
    for group, names in (("attempts", a.attempt_array_names()), ("episodes", ("id", "background_height"))):
        for name in names:
            n = a.num_attempts if group == "attempts" else a.num_episodes
            np.testing.assert_array_equal(np.asarray(a.raw_array(group, name)[:n]),
                                          np.asarray(b.raw_array(group, name)[:n]))
    for key, values in a.split_arrays("eval").items():
        np.testing.assert_array_equal(values, b.split_arrays("eval")[key])
    x, y = a.attempt(5), b.attempt(5)
    np.testing.assert_array_equal(x.height, y.height)
    assert x.extras == y.extras and x.pixel == y.pixel
    with pytest.raises(UserError, match="already exists"):
        import_hdf5(h5, tmp_path / "back")
    with pytest.raises(UserError, match="already exists"):
        export_hdf5(data, h5)


def _edit(src, dst, edit):
    import shutil

    import h5py

    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        edit(f)
    return dst


def _newer(f):
    info = json.loads(f.attrs["sslbench"])
    info["meta"]["schema_version"] = 3
    f.attrs["sslbench"] = json.dumps(info)


def _bad_pixel(f):
    f["attempts/pixel"][4] = [0, 16]


def _bad_shape(f):
    del f["attempts/height"]
    f["attempts"].create_dataset("height", data=np.zeros((12, 15, 16), np.uint16))


@pytest.mark.parametrize("edit,expected", [
    (_newer, "schema version 3 is newer than this sslbench's version 2"),
    (_bad_pixel, r"attempt 4 \(episode 'synthetic-0-00001', step 1\): pixel \(row 0, col 16\) is outside"),
    (_bad_shape, r"attempts/height has rows of shape \(15, 16\), expected \(16, 16\)"),
])
def test_bad_hdf5_is_refused_and_nothing_is_written(exported, tmp_path, edit, expected):
    _, h5 = exported
    bad = _edit(h5, tmp_path / "bad.h5", edit)
    with pytest.raises(UserError, match=expected):
        import_hdf5(bad, tmp_path / "out")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.h5"]


def test_nan_heights_in_a_float_store_are_refused(tmp_path):
    from sslbench.dataset.synthetic import synthetic_episode, synthetic_meta

    meta = synthetic_meta((8, 8), seed=0, noise=None).model_copy(update={"storage": StorageMeta(height="float32")})
    store = DatasetStore.create(tmp_path / "ds", meta)
    store.append_episode(synthetic_episode(meta, 0, 2, seed=0, with_gt=False, noise=None))
    h5 = export_hdf5(tmp_path / "ds", tmp_path / "ds.h5")
    bad = _edit(h5, tmp_path / "nan.h5", lambda f: f["attempts/height"].__setitem__((1, 2, 2), np.nan))
    with pytest.raises(UserError, match=r"attempt 1 \(episode 'synthetic-0-00000', step 1\): height has 1 non-finite"):
        import_hdf5(bad, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_missing_or_foreign_files_are_refused(tmp_path):
    with pytest.raises(UserError, match="no such file"):
        import_hdf5(tmp_path / "nope.h5", tmp_path / "out")
    (tmp_path / "text.h5").write_text("hello")
    with pytest.raises(UserError, match="not an HDF5 file"):
        import_hdf5(tmp_path / "text.h5", tmp_path / "out")
    import h5py

    with h5py.File(tmp_path / "other.h5", "w") as f:
        f["x"] = np.zeros(3)
    with pytest.raises(UserError, match="not an sslbench HDF5 export"):
        import_hdf5(tmp_path / "other.h5", tmp_path / "out")
    assert not (tmp_path / "out").exists()
