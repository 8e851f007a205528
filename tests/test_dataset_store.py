"""The zarr store: round trips, reduced precision, crash safety, bad input, validation."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from sslbench.dataset import Attempt, DatasetStore, Episode, StorageMeta, make_synthetic_dataset
from sslbench.dataset import store as store_module
from sslbench.dataset.synthetic import normals_from_height, synthetic_meta
from sslbench.dataset.validate import validate_store
from sslbench.errors import UserError

HW = (12, 16)


def random_episode(rng: np.random.Generator, eid: str, attempts: int = 3, gt: bool = False) -> Episode:
    h, w = HW
    records = []
    for _ in range(attempts):
        height = rng.uniform(0.0, 0.3, HW).astype(np.float32)
        records.append(Attempt(
            color=rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
            height=height,
            normals=normals_from_height(height, 0.01),
            pixel=(int(rng.integers(h)), int(rng.integers(w))),
            euler=rng.uniform(-1, 1, 3).astype(np.float32),
            reward=int(rng.integers(2)),
            gt_q=rng.random(HW).astype(np.float32) if gt else None,
            gt_action=rng.uniform(-1, 1, (h, w, 3)).astype(np.float32) if gt else None,
            extras={"note": eid},
        ))
    return Episode(episode_id=eid, scene_seed=int(rng.integers(1000)), background_color=np.zeros((h, w, 3), np.uint8),
                   background_height=np.zeros(HW, np.float32), attempts=records, source_log="log.mcap")


def new_store(tmp_path, storage: StorageMeta | None = None, name: str = "ds") -> DatasetStore:
    meta = synthetic_meta(HW, seed=0, noise=None)
    if storage is not None:
        meta = meta.model_copy(update={"storage": storage})
    return DatasetStore.create(tmp_path / name, meta)


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cos = np.clip(np.einsum("...i,...i->...", a, b), -1.0, 1.0)
    return np.degrees(np.arccos(cos))


def test_round_trip_within_the_precision_budget(tmp_path):
    rng = np.random.default_rng(0)
    store = new_store(tmp_path)
    episodes = [random_episode(rng, f"ep{k}", gt=True) for k in range(2)]
    for ep in episodes:
        store.append_episode(ep)
    store.set_attr("log_hashes", {"a.mcap": "123"})
    back = DatasetStore.open(tmp_path / "ds")
    assert (back.num_attempts, back.num_episodes) == (6, 2)
    assert back.has_episode("ep1") and not back.has_episode("ep9")
    assert back.get_attr("log_hashes") == {"a.mcap": "123"} and back.get_attr("missing", 7) == 7
    assert back.meta == store.meta
    for i, att in enumerate(a for ep in episodes for a in ep.attempts):
        got = back.attempt(i)
        np.testing.assert_array_equal(got.color, att.color)
        assert np.abs(got.height - att.height).max() < 0.5e-3  # below 0.5 mm
        assert angle_deg(got.normals, att.normals).max() < 0.5  # below 0.5 degree
        assert got.pixel == att.pixel and got.reward == att.reward and got.extras == att.extras
        np.testing.assert_array_equal(got.euler, att.euler)
        np.testing.assert_array_equal(got.gt_q, att.gt_q)
        np.testing.assert_array_equal(got.gt_action, att.gt_action)
    assert back.episode_record(1) == {"episode_id": "ep1", "scene_seed": episodes[1].scene_seed,
                                      "source_log": "log.mcap", "first": 3, "count": 3}
    assert back.episode_of(4) == (1, 1)


def test_reduced_precision_error_is_below_half_a_millimetre_and_half_a_degree(tmp_path):
    rng = np.random.default_rng(1)
    store = new_store(tmp_path)
    ep = random_episode(rng, "ep0", attempts=2)
    n = rng.normal(size=(*HW, 3))
    n[..., 2] = np.abs(n[..., 2]) + 0.05  # any direction with z up, steep ones included
    ep.attempts[0].normals = (n / np.linalg.norm(n, axis=-1, keepdims=True)).astype(np.float32)
    store.append_episode(ep)
    got = store.attempt(0)
    assert np.abs(got.height - ep.attempts[0].height).max() <= StorageMeta().height_step_m / 2 + 1e-7
    assert angle_deg(got.normals, ep.attempts[0].normals).max() < 0.5
    lossless = new_store(tmp_path, StorageMeta(height="float32", normals="float32"), name="exact")
    lossless.append_episode(ep)
    np.testing.assert_array_equal(lossless.attempt(0).height, ep.attempts[0].height)
    np.testing.assert_array_equal(lossless.attempt(0).normals, ep.attempts[0].normals)


@pytest.mark.parametrize("fail_at", ["columns", "commit"])
def test_interrupted_append_leaves_earlier_episodes_valid(tmp_path, monkeypatch, fail_at):
    rng = np.random.default_rng(2)
    store = new_store(tmp_path)
    first = random_episode(rng, "ep0")
    store.append_episode(first)
    fingerprint = store.fingerprint()
    calls = {"n": 0}
    real_write = store_module._write_column

    def write_then_die(arr, start, values):
        calls["n"] += 1
        if calls["n"] == 6:  # some arrays of the second episode grown and written, others not
            raise KeyboardInterrupt("killed mid-episode")
        real_write(arr, start, values)

    def die(self, **changes):
        raise KeyboardInterrupt("killed before the commit")

    if fail_at == "columns":
        monkeypatch.setattr(store_module, "_write_column", write_then_die)
    else:
        monkeypatch.setattr(DatasetStore, "_commit", die)
    with pytest.raises(KeyboardInterrupt):
        store.append_episode(random_episode(rng, "ep1"))
    monkeypatch.undo()

    assert any("rows past the committed" in line for line in validate_store(tmp_path / "ds"))
    back = DatasetStore.open(tmp_path / "ds", mode="a")  # the writer trims the arrays back
    assert (back.num_attempts, back.num_episodes) == (3, 1)
    assert not back.has_episode("ep1")
    assert back.fingerprint() == fingerprint
    assert not any("rows past" in line for line in validate_store(back))
    assert back.raw_array("attempts", "color").shape[0] == 3
    second = random_episode(rng, "ep1", attempts=2)
    assert back.append_episode(second) == range(3, 5)
    validate_store(tmp_path / "ds")
    again = DatasetStore.open(tmp_path / "ds")
    np.testing.assert_array_equal(again.attempt(4).color, second.attempts[1].color)
    np.testing.assert_array_equal(again.attempt(0).color, first.attempts[0].color)


def test_a_write_killed_mid_file_leaves_the_old_file(tmp_path, monkeypatch):
    """Every file is replaced by a rename: a kill before the rename leaves the committed chunk as it
    was (and a hidden temporary file, which the next writer removes)."""
    from sslbench.dataset import zarrio

    rng = np.random.default_rng(3)
    store = new_store(tmp_path)
    first = random_episode(rng, "ep0")
    store.append_episode(first)
    fingerprint = store.fingerprint()

    def no_rename(tmp, path, exclusive):
        raise RuntimeError("killed before the rename")

    monkeypatch.setattr(zarrio, "_rename", no_rename)
    monkeypatch.setattr(zarrio, "_discard", lambda tmp: None)  # a kill leaves the temporary file behind
    with pytest.raises(RuntimeError, match="killed before the rename"):
        store.append_episode(random_episode(rng, "ep1"))
    monkeypatch.undo()
    root = tmp_path / "ds"
    assert list(root.rglob("*.partial"))
    back = DatasetStore.open(root, mode="a")
    assert back.num_attempts == 3 and back.fingerprint() == fingerprint
    assert not list(root.rglob("*.partial"))
    validate_store(back)
    second = random_episode(rng, "ep1", attempts=2)
    assert back.append_episode(second) == range(3, 5)
    validate_store(root)
    again = DatasetStore.open(root)
    np.testing.assert_array_equal(again.attempt(4).color, second.attempts[1].color)
    np.testing.assert_array_equal(again.attempt(0).color, first.attempts[0].color)


def test_files_follow_the_umask(tmp_path):
    import os

    old = os.umask(0o027)
    try:
        store = new_store(tmp_path)
        store.append_episode(random_episode(np.random.default_rng(0), "ep0"))
    finally:
        os.umask(old)
    modes = {oct(p.stat().st_mode & 0o777) for p in (tmp_path / "ds").rglob("*") if p.is_file()}
    assert modes == {oct(0o640)}


def test_plain_zarr_reads_real_rows_in_metres(tmp_path):
    import zarr

    rng = np.random.default_rng(8)
    store = new_store(tmp_path)
    ep = random_episode(rng, "ep0", attempts=5)
    store.append_episode(ep)
    root = zarr.open_group(str(tmp_path / "ds"), mode="r")
    height = root["attempts/height"]
    assert height.shape == (5, *HW) and height.dtype == np.float32 and root["attempts/reward"].shape == (5,)
    assert np.abs(height[:] - np.stack([a.height for a in ep.attempts])).max() <= 0.5e-4 + 1e-7
    normals = np.asarray(root["attempts/normals"][:]).transpose(0, 2, 3, 1) * root["attempts/normals"].attrs["scale_factor"]
    assert angle_deg(normals / np.linalg.norm(normals, axis=-1, keepdims=True),
                     np.stack([a.normals for a in ep.attempts])).max() < 0.5
    assert root.attrs["sslbench"]["committed"] == {"attempts": 5, "episodes": 1}


@pytest.mark.parametrize("field,mutate,expected", [
    ("height", lambda a: a.height.__setitem__((2, 3), np.nan), "attempt 1: height has 1 non-finite"),
    ("pixel", lambda a: setattr(a, "pixel", (HW[0], 0)), "attempt 1: pixel (row 12, col 0) is outside"),
    ("color", lambda a: setattr(a, "color", np.zeros((5, 5, 3), np.uint8)), "attempt 1: color has shape (5, 5, 3)"),
    ("normals", lambda a: setattr(a, "normals", a.normals * 2), "attempt 1: normals are not unit"),
    ("reward", lambda a: setattr(a, "reward", 2), "attempt 1: reward is 2"),
])
def test_bad_attempt_is_refused_before_anything_is_written(tmp_path, field, mutate, expected):
    rng = np.random.default_rng(3)
    store = new_store(tmp_path)
    store.append_episode(random_episode(rng, "ep0"))
    before = store.fingerprint()
    bad = random_episode(rng, "ep1")
    mutate(bad.attempts[1])
    with pytest.raises(UserError, match=expected.replace("(", r"\(").replace(")", r"\)")) as info:
        store.append_episode(bad)
    assert "episode 'ep1'" in str(info.value) and "\n" not in str(info.value)
    back = DatasetStore.open(tmp_path / "ds")
    assert back.num_attempts == 3 and back.fingerprint() == before
    assert back.raw_array("attempts", "color").shape[0] == 3  # no map row of the bad episode


def test_duplicate_episode_and_read_only_store_are_refused(tmp_path):
    rng = np.random.default_rng(4)
    store = new_store(tmp_path)
    store.append_episode(random_episode(rng, "ep0"))
    with pytest.raises(UserError, match="already in"):
        store.append_episode(random_episode(rng, "ep0"))
    with pytest.raises(UserError, match="read-only"):
        DatasetStore.open(tmp_path / "ds").append_episode(random_episode(rng, "ep1"))
    with pytest.raises(UserError, match="already exists"):
        new_store(tmp_path)
    with pytest.raises(UserError, match=r"attempt index 3 is outside 0\.\.2"):
        store.attempt(3)


def test_open_errors_name_the_problem(tmp_path):
    with pytest.raises(UserError, match="no such dataset"):
        DatasetStore.open(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="not an sslbench dataset"):
        DatasetStore.open(tmp_path / "empty")
    (tmp_path / "file.txt").write_text("x")
    with pytest.raises(UserError, match="not an sslbench dataset"):
        DatasetStore.open(tmp_path / "file.txt")
    store = new_store(tmp_path)
    store.append_episode(random_episode(np.random.default_rng(5), "ep0"))
    meta_file = tmp_path / "ds" / "zarr.json"
    root = json.loads(meta_file.read_text())
    root["attributes"]["sslbench"]["meta"]["schema_version"] = 7
    meta_file.write_text(json.dumps(root))
    with pytest.raises(UserError, match="schema version 7 is newer than this sslbench's version 2"):
        DatasetStore.open(tmp_path / "ds")


def test_validate_finds_corrupt_values_by_attempt(tmp_path):
    import zarr

    rng = np.random.default_rng(6)
    store = new_store(tmp_path, StorageMeta(height="float32"))
    for k in range(2):
        store.append_episode(random_episode(rng, f"ep{k}"))
    lines = validate_store(tmp_path / "ds")
    assert any("values" in line for line in lines)
    root = zarr.open_group(str(tmp_path / "ds"), mode="r+")
    root["attempts/height"][4, 1, 1] = np.nan
    with pytest.raises(UserError, match=r"attempt 4 \(episode 'ep1', step 1\): height has 1 non-finite"):
        validate_store(tmp_path / "ds")
    root["attempts/height"][4, 1, 1] = 0.1
    root["attempts/pixel"][2] = [0, 99]
    with pytest.raises(UserError, match=r"attempt 2 \(episode 'ep0', step 2\): pixel \(row 0, col 99\) is outside"):
        validate_store(tmp_path / "ds")


def test_synthetic_dataset_is_deterministic_and_learnable(tmp_path):
    a = make_synthetic_dataset(tmp_path / "a", episodes=3, attempts_per_episode=8, resolution=32, seed=3, with_gt=True)
    b = make_synthetic_dataset(tmp_path / "b", episodes=3, attempts_per_episode=8, resolution=32, seed=3, with_gt=True)
    sa, sb = DatasetStore.open(a), DatasetStore.open(b)
    assert sa.fingerprint() == sb.fingerprint()
    validate_store(sa)
    rewards = sa.column("reward")
    assert 0 < rewards.sum() < len(rewards)
    for i in range(sa.num_attempts):
        att = sa.attempt(i)
        r, c = att.pixel
        if att.reward:  # a success needs a graspable top face and a near head-on approach
            assert att.gt_q[r, c] == 1.0
            from sslbench.geometry import approach_direction

            assert -approach_direction(att.euler) @ att.normals[r, c] > math.cos(math.radians(21))
    assert sa.meta.source.kind == "simulation" and sa.meta.resolution == [32, 32]


def test_damaged_files_are_user_errors(tmp_path):
    import shutil

    data = make_synthetic_dataset(tmp_path / "ds", episodes=2, attempts_per_episode=2, resolution=8, seed=0)
    missing, truncated = tmp_path / "missing", tmp_path / "truncated"
    shutil.copytree(data, missing)
    shutil.rmtree(missing / "attempts" / "normals")
    with pytest.raises(UserError, match="array attempts/normals is missing"):
        DatasetStore.open(missing)
    shutil.copytree(data, truncated)
    chunk = truncated / "attempts" / "color" / "c" / "0" / "0" / "0" / "0"
    chunk.write_bytes(chunk.read_bytes()[:10])
    with pytest.raises(UserError, match="attempts/color is unreadable"):
        validate_store(truncated)


def test_attributes_of_two_handles_do_not_overwrite_each_other(tmp_path):
    rng = np.random.default_rng(7)
    first = new_store(tmp_path)
    first.append_episode(random_episode(rng, "ep0"))
    DatasetStore.open(tmp_path / "ds", mode="a").set_attr("ingest", [1])
    first.append_episode(random_episode(rng, "ep1"))  # commits through the older handle
    first.set_attr("runner", True)
    back = DatasetStore.open(tmp_path / "ds")
    assert back.get_attr("ingest") == [1] and back.get_attr("runner") is True and back.num_episodes == 2


def test_append_episodes_equals_appending_one_at_a_time(tmp_path):
    rng = np.random.default_rng(7)
    episodes = [random_episode(rng, f"ep{k}", attempts=k + 1, gt=True) for k in range(3)]
    one = new_store(tmp_path, name="one")
    for ep in episodes:
        one.append_episode(ep)
    batch = new_store(tmp_path, name="batch")
    assert batch.append_episodes(episodes[:2], user_attrs={"x": 1}) == range(0, 3)
    assert batch.append_episodes(episodes[2:]) == range(3, 6)
    assert batch.fingerprint() == one.fingerprint()
    back = DatasetStore.open(tmp_path / "batch")
    assert back.get_attr("x") == 1 and back.num_episodes == 3
    assert list(back.column("first", "episodes")) == [0, 1, 3]
    assert list(back.column("episode")) == [0, 1, 1, 2, 2, 2]
    np.testing.assert_array_equal(back.attempt(5).gt_q, episodes[2].attempts[2].gt_q)


@pytest.mark.parametrize("bad, match", [
    ("duplicate", "already in"),
    ("gt", "lacks gt_q but the dataset's earlier attempts have it"),
    ("shape", "attempt 0"),
])
def test_a_bad_episode_in_a_batch_writes_none_of_it(tmp_path, bad, match):
    rng = np.random.default_rng(8)
    store = new_store(tmp_path)
    store.append_episode(random_episode(rng, "ep0", gt=True))
    fingerprint = store.fingerprint()
    second = random_episode(rng, "ep1", gt=True)
    third = {"duplicate": random_episode(rng, "ep1", gt=True), "gt": random_episode(rng, "ep2"),
             "shape": random_episode(rng, "ep2", gt=True)}[bad]
    if bad == "shape":
        third.attempts[0] = dataclasses.replace(third.attempts[0], color=np.zeros((3, 3, 3), np.uint8))
    with pytest.raises(UserError, match=match):
        store.append_episodes([second, third])
    back = DatasetStore.open(tmp_path / "ds")
    assert back.fingerprint() == fingerprint and not back.has_episode("ep1")
    assert not any("rows past" in line for line in validate_store(back))


def test_a_batch_into_an_empty_store_must_agree_on_ground_truth(tmp_path):
    rng = np.random.default_rng(9)
    store = new_store(tmp_path)
    with pytest.raises(UserError, match="ep1.*lacks gt_q"):
        store.append_episodes([random_episode(rng, "ep0", gt=True), random_episode(rng, "ep1")])
    assert DatasetStore.open(tmp_path / "ds").num_attempts == 0
