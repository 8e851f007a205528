"""Issue 17: crash-safe creation, one writer at a time, a reproducible fingerprint, corrupt values
refused where they are read, validation gaps, safe HDF5 import, leftovers cleaned, and every bad
input a one-line error. Kill windows are hit by injecting the kill at the exact point."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from sslbench.dataset import DatasetStore, make_split, make_synthetic_dataset
from sslbench.dataset import store as store_module
from sslbench.dataset.synthetic import synthetic_meta
from sslbench.dataset.validate import validate_store
from sslbench.errors import UserError

SAMPLE_LOGS = Path(__file__).parents[1] / "datasets" / "sample" / "logs"


def _python(code: str, *args: str, **kwargs) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", textwrap.dedent(code), *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kwargs)


def _listing(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("rel")
    path = make_synthetic_dataset(root / "ds", episodes=4, attempts_per_episode=4, resolution=16, seed=0)
    make_split(path, train=8, eval=4, seed=0, negatives_per_image=2)
    return path


def _copy_float(tmp_path: Path, name: str = "f") -> Path:
    """A small dataset with float32 height (which, unlike uint16 steps, can hold NaN)."""
    from sslbench.dataset.schema import StorageMeta
    from sslbench.dataset.synthetic import synthetic_episode

    meta = synthetic_meta((16, 16), 0, None).model_copy(update={"storage": StorageMeta(height="float32")})
    with DatasetStore.create(tmp_path / name, meta) as store:
        for e in range(3):
            store.append_episode(synthetic_episode(meta, e, 4, 0, False, None))
    make_split(tmp_path / name, train=8, eval=4, seed=0, negatives_per_image=2, by="attempt")  # every attempt
    return tmp_path / name


# ------------------------------------------------------------------------------- 1. creation

def test_a_kill_while_creating_leaves_no_dataset_and_the_rerun_works(tmp_path):
    """SIGKILL at the exact point where the old code broke datasets for good: zarr.json written, the
    arrays made, the rename into place not yet done."""
    target = tmp_path / "new.zarr"
    proc = _python("""
        import os, signal, sys
        from sslbench.dataset import store
        from sslbench.dataset.synthetic import synthetic_meta
        def killed(tmp, path):
            assert (tmp / "zarr.json").is_file()
            os.kill(os.getpid(), signal.SIGKILL)
        store._publish = killed
        store.DatasetStore.create(sys.argv[1], synthetic_meta((8, 8), 0, None))
    """, str(target))
    proc.communicate(timeout=120)
    assert proc.returncode == -signal.SIGKILL
    assert not target.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".create.partial")]  # the killed copy
    make_synthetic_dataset(target, episodes=1, attempts_per_episode=2, resolution=8, seed=0)
    assert DatasetStore.open(target).num_attempts == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["new.zarr"]  # the dead process's copy removed


def test_ctrl_c_while_creating_leaves_nothing(tmp_path, monkeypatch):
    def interrupted(tmp, path):
        raise KeyboardInterrupt

    monkeypatch.setattr(store_module, "_publish", interrupted)
    with pytest.raises(KeyboardInterrupt):
        DatasetStore.create(tmp_path / "new.zarr", synthetic_meta((8, 8), 0, None))
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------- 2. one writer

HOLD = """
    import sys, time
    from sslbench.dataset import DatasetStore
    store = DatasetStore.open(sys.argv[1], mode="a")
    print("holding", flush=True)
    time.sleep(120)
"""


def test_a_second_writer_is_refused_naming_the_holder_and_a_dead_holders_lock_is_taken_over(tmp_path, cli):
    path = make_synthetic_dataset(tmp_path / "ds", episodes=2, attempts_per_episode=3, resolution=8, seed=0)
    holder = _python(HOLD, str(path))
    try:
        assert holder.stdout.readline().strip() == "holding"
        with pytest.raises(UserError, match=rf"another writer is using this dataset: pid {holder.pid} on "):
            DatasetStore.open(path, mode="a")
        before = _listing(path)
        code, _, err = cli("dataset", "split", str(path), "--train", "3", "--eval", "3")
        assert code == 2 and f"pid {holder.pid}" in err and len(err.strip().splitlines()) == 1
        assert _listing(path) == before and "train" not in DatasetStore.open(path).splits
        DatasetStore.open(path)  # readers are not blocked
    finally:
        holder.kill()
        holder.communicate()
    store = DatasetStore.open(path, mode="a")  # the kernel dropped the dead holder's lock: taken over
    lock = json.loads((path / ".sslbench-writer.lock").read_text())
    assert lock["pid"] == os.getpid()
    store.set_attr("after", 1)
    store.close()


def test_two_ingests_into_one_store_lose_nothing(tmp_path, cli):
    """The issue's race: a second ingest while the first is running is refused (exit 2), and
    every attempt the first one committed is there."""
    out = tmp_path / "s.zarr"
    holder = _python(HOLD, str(make_synthetic_dataset(out, episodes=1, attempts_per_episode=2, resolution=64,
                                                       seed=0)))
    try:
        assert holder.stdout.readline().strip() == "holding"
        code, _, err = cli("ingest", str(SAMPLE_LOGS / "episode_00000.mcap"), "--out", str(out), "--resolution", "64")
        assert code == 2 and "another writer" in err and "Traceback" not in err
    finally:
        holder.kill()
        holder.communicate()
    assert DatasetStore.open(out).num_attempts == 2


def test_a_second_collect_on_the_same_logs_is_refused(tmp_path, cli):
    logs = tmp_path / "logs"
    logs.mkdir()
    holder = _python("""
        import sys, time
        from sslbench.dataset.lock import WriterLock
        lock = WriterLock(sys.argv[1]).acquire()
        print("holding", flush=True)
        time.sleep(120)
    """, str(logs))
    try:
        assert holder.stdout.readline().strip() == "holding"
        code, _, err = cli("collect", "--out", str(tmp_path / "c.zarr"), "--logs", str(logs), "--attempts", "2",
                           "--resolution", "16")
        assert code == 2 and f"pid {holder.pid}" in err and len(err.strip().splitlines()) == 1
        assert sorted(p.name for p in logs.iterdir()) == [".sslbench-writer.lock"]
        assert not (tmp_path / "c.zarr").exists()
    finally:
        holder.kill()
        holder.communicate()


# ------------------------------------------------------------------------------- 3. fingerprint

def test_the_fingerprint_ignores_wall_clocks_and_paths_and_shows_in_info(tmp_path, cli):
    """Two ingests of the same logs from different folders (ingest records each attempt's log time and
    the absolute log path) give the same fingerprint; the content that training sees changes it."""
    a_logs, b_logs = tmp_path / "a" / "logs", tmp_path / "elsewhere" / "b"
    for d in (a_logs, b_logs):
        d.mkdir(parents=True)
        shutil.copy(SAMPLE_LOGS / "episode_00000.mcap", d)
    code_a, _, _ = cli("ingest", str(a_logs), "--out", str(tmp_path / "a.zarr"), "--resolution", "32")
    code_b, _, _ = cli("ingest", str(b_logs), "--out", str(tmp_path / "b.zarr"), "--resolution", "32")
    assert code_a == code_b == 0
    a, b = DatasetStore.open(tmp_path / "a.zarr"), DatasetStore.open(tmp_path / "b.zarr")
    assert a.episode_record(0)["source_log"] != b.episode_record(0)["source_log"]
    assert a.fingerprint() == b.fingerprint()
    code, out, _ = cli("dataset", "info", str(tmp_path / "a.zarr"), "--json")
    assert code == 0 and json.loads(out)["fingerprint"] == a.fingerprint()
    # the same content with other extras (a wall clock), ids and log paths still matches; a reward does not
    import zarr

    for name in ("c", "d"):
        shutil.copytree(tmp_path / "a.zarr", tmp_path / f"{name}.zarr")
        root = zarr.open_group(str(tmp_path / f"{name}.zarr"), mode="r+")
        n = root["attempts/extras"].shape[0]
        root["attempts/extras"][:] = np.array([json.dumps({"time_ns": time.time_ns()})] * n, dtype=object)
        root["episodes/id"][:] = np.array(["renamed"], dtype=object)
        root["episodes/source_log"][:] = np.array(["/somewhere/else.mcap"], dtype=object)
    root["attempts/reward"][0] = 1 - root["attempts/reward"][0]
    assert DatasetStore.open(tmp_path / "c.zarr").fingerprint() == a.fingerprint()
    assert DatasetStore.open(tmp_path / "d.zarr").fingerprint() != a.fingerprint()


def test_two_identical_collections_have_one_fingerprint(tmp_path):
    """The issue's case: two `collect --seed 0` runs into different folders (their extras hold wall
    clocks, their episodes absolute log paths) give the same fingerprint, so run ids stay the same."""
    from sslbench.sim.collect import CollectConfig, collect

    prints, clocks, logs = [], [], []
    for name in ("a", "elsewhere/b"):
        cfg = CollectConfig(out=tmp_path / name / "d.zarr", attempts=6, scene_set="offline", objects="3",
                            resolution=16, camera_width=80, camera_height=60, seed=0, workers=1)
        collect(cfg, progress=False)
        store = DatasetStore.open(cfg.out)
        clocks.append(store.attempt(0).extras["time_ns"])
        logs.append(store.episode_record(0)["source_log"])
        prints.append(store.fingerprint())
    assert clocks[0] != clocks[1] and logs[0] != logs[1]  # what made the old fingerprint differ
    assert prints[0] == prints[1]


# ------------------------------------------------------------------------------- 4. corrupt values

@pytest.mark.parametrize("array,row,value,expected", [
    ("attempts/height", (2, 3, 3), np.nan, r"attempt 2: height has 1 non-finite"),
    ("attempts/height", (5, 0, 0), 6.5, r"attempt 5: height reaches 6\.5000 m, above the bounds' top"),
    ("attempts/euler", (1, 0), np.inf, r"attempt 1: euler has non-finite values"),
])
def test_corrupt_values_are_refused_by_training_split_export_and_show(tmp_path, cli, array, row, value, expected):
    import zarr

    path = _copy_float(tmp_path)
    root = zarr.open_group(str(path), mode="r+")
    root[array][row] = value
    from sslbench.dataset.reader import load_split

    split = "train" if int(DatasetStore.open(path).split_arrays("train")["indices"].tolist().count(row[0])) else "eval"
    with pytest.raises(UserError, match=expected):
        load_split(path, split)
    before = _listing(tmp_path)
    for args in (["train", str(path), "--epochs", "1", "--out", str(tmp_path / "run"), "--quiet"],
                 ["dataset", "split", str(path), "--train", "8", "--eval", "4", "--by", "attempt"],
                 ["dataset", "export", str(path), "--out", str(tmp_path / "x.h5")],
                 ["dataset", "show", str(path), "--index", str(row[0]), "--out", str(tmp_path / "x.png")],
                 ["dataset", "validate", str(path)]):
        code, _, err = cli(*args)
        assert code == 2, args
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
        assert f"attempt {row[0]}" in err, (args, err)
    assert _listing(tmp_path) == before


# ------------------------------------------------------------------------------- 5. validation gaps

def test_validation_gaps(tmp_path, cli):
    empty = tmp_path / "empty.zarr"
    DatasetStore.create(empty, synthetic_meta((8, 8), 0, None)).close()  # the state a kill after creation leaves
    code, out, _ = cli("dataset", "validate", str(empty))
    assert code == 0 and "0 attempts" in out
    code, out, _ = cli("dataset", "info", str(empty), "--json")
    assert code == 0 and json.loads(out)["attempts"] == 0
    path = make_synthetic_dataset(tmp_path / "ds", episodes=2, attempts_per_episode=10, resolution=8, seed=0)
    junk, gone = tmp_path / "junk", tmp_path / "gone"
    shutil.copytree(path, junk)
    shutil.copytree(path, gone)
    (junk / "attempts" / "color" / "c" / "1" / "0" / "0" / "0").write_bytes(os.urandom(200))
    for command in ("info", "validate"):
        code, _, err = cli("dataset", command, str(junk))
        assert code == 2 and "attempts/color is unreadable" in err and len(err.strip().splitlines()) == 1
    (gone / "attempts" / "reward" / "c" / "0").unlink()
    code, _, err = cli("dataset", "validate", str(gone))
    assert code == 2 and "attempts/reward is missing 1 of the 1 chunk files" in err


# ------------------------------------------------------------------------------- 6. HDF5 import safety

def _h5_external_storage(f, tmp):
    secret = tmp / "secret.bin"
    secret.write_bytes(np.arange(12 * 2, dtype=np.int32).tobytes())
    del f["attempts/pixel"]
    f["attempts"].create_dataset("pixel", shape=(12, 2), dtype=np.int32, external=[(str(secret), 0, 96)])


def _h5_external_link(f, tmp):
    import h5py

    with h5py.File(tmp / "other.h5", "w") as g:
        g["pixel"] = np.zeros((12, 2), np.int32)
    del f["attempts/pixel"]
    f["attempts/pixel"] = h5py.ExternalLink(str(tmp / "other.h5"), "/pixel")


def _h5_virtual(f, tmp):
    import h5py

    with h5py.File(tmp / "src.h5", "w") as g:
        g["pixel"] = np.zeros((12, 2), np.int32)
    layout = h5py.VirtualLayout(shape=(12, 2), dtype=np.int32)
    layout[:] = h5py.VirtualSource(str(tmp / "src.h5"), "pixel", shape=(12, 2))
    del f["attempts/pixel"]
    f["attempts"].create_virtual_dataset("pixel", layout)


def _h5_group_for_array(f, tmp):
    del f["attempts/euler"]
    f["attempts"].create_group("euler")


@pytest.mark.parametrize("edit,expected", [
    (_h5_external_storage, "attempts/pixel keeps its data in external files"),
    (_h5_external_link, "attempts/pixel is an external link"),
    (_h5_virtual, "attempts/pixel is a virtual dataset"),
    (_h5_group_for_array, "attempts/euler is a group, expected an array"),
])
def test_hdf5_import_reads_nothing_but_the_file(data, tmp_path, cli, edit, expected):
    import h5py

    from sslbench.dataset.hdf5 import export_hdf5

    src = tmp_path / "src"
    src.mkdir()
    h5 = export_hdf5(data, src / "ds.h5")
    with h5py.File(h5, "r+") as f:
        edit(f, src)
    before = _listing(tmp_path)
    code, _, err = cli("dataset", "import", str(h5), "--out", str(tmp_path / "back"))
    assert code == 2 and expected in err and len(err.strip().splitlines()) == 1, err
    assert _listing(tmp_path) == before


# ------------------------------------------------------------------------------- 7./8. leftovers

def test_leftovers_of_killed_imports_and_exports_are_removed(data, tmp_path):
    from sslbench.dataset.hdf5 import export_hdf5, import_hdf5

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # a pid that no longer runs
    (tmp_path / f".x.h5.{dead.pid}-0badf00d.tmp").write_bytes(b"half")
    (tmp_path / f".back.{dead.pid}-0badf00d.import.partial").mkdir()
    live = tmp_path / f".x.h5.{os.getpid()}-0000live.tmp"  # a running writer's file stays
    live.write_bytes(b"busy")
    export_hdf5(data, tmp_path / "x.h5")
    import_hdf5(tmp_path / "x.h5", tmp_path / "back")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["x.h5", "back", live.name])


def _disk_full_after(monkeypatch, writes: int) -> dict:
    """Make every store write after the first ``writes`` fail with ENOSPC; returns the write counter."""
    import errno

    from sslbench.dataset import zarrio

    real = zarrio._write_atomic
    calls = {"n": 0}

    def full(path, data, exclusive=False):
        calls["n"] += 1
        if calls["n"] > writes:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        real(path, data, exclusive)

    monkeypatch.setattr(zarrio, "_write_atomic", full)
    return calls


def test_disk_full_while_ingesting_is_one_line_and_keeps_what_was_committed(tmp_path, cli, monkeypatch):
    out = tmp_path / "s.zarr"
    code, _, _ = cli("ingest", str(SAMPLE_LOGS / "episode_00000.mcap"), "--out", str(out), "--resolution", "16")
    assert code == 0
    committed = DatasetStore.open(out).fingerprint()
    _disk_full_after(monkeypatch, 5)
    code, _, err = cli("ingest", str(SAMPLE_LOGS / "episode_00001.mcap"), "--out", str(out), "--resolution", "16")
    monkeypatch.undo()
    assert code == 2 and "no space left on the device" in err and len(err.strip().splitlines()) == 1
    assert DatasetStore.open(out).fingerprint() == committed
    validate_store(out)


def test_disk_full_while_collecting_is_one_line_and_keeps_what_was_committed(tmp_path, cli, monkeypatch):
    """`collect` (one worker: the simulator and the store in this process) meets a full disk mid-episode:
    one line, exit 2, every episode committed before stays as it was."""
    out = tmp_path / "c.zarr"
    args = ["collect", "--out", str(out), "--scene-set", "offline", "--objects", "2", "--resolution", "16",
            "--camera", "64x48", "--workers", "1", "--seed", "3"]
    code, _, err = cli(*args, "--attempts", "2")
    assert code == 0, err
    committed = DatasetStore.open(out).fingerprint()
    calls = _disk_full_after(monkeypatch, 3)
    code, _, err = cli(*args, "--attempts", "6")
    monkeypatch.undo()
    assert calls["n"] > 3  # the full disk was met
    assert code == 2 and "no space left on the device" in err and len(err.strip().splitlines()) == 1
    assert "Traceback" not in err
    assert DatasetStore.open(out).fingerprint() == committed
    validate_store(out)


# ------------------------------------------------------------------------------- the table

def _files(root: Path) -> dict:
    """What the table's commands need: datasets, checkpoints, configs, a file and a folder."""
    import h5py
    import torch

    out = {"root": root}
    out["ds"] = make_synthetic_dataset(root / "ds", episodes=4, attempts_per_episode=4, resolution=16, seed=0)
    make_split(out["ds"], train=8, eval=4, seed=0, negatives_per_image=2)
    out["gt"] = make_synthetic_dataset(root / "gt", episodes=2, attempts_per_episode=4, resolution=16, seed=0,
                                       with_gt=True)
    (root / "random.bin").write_bytes(bytes(range(256)) * 8)
    (root / "empty.pt").write_bytes(b"")
    torch.save({"x": torch.zeros(2)}, root / "foreign.pt")
    from sslbench.model.checkpoint import FORMAT, FORMAT_VERSION

    torch.save({"format": FORMAT, "format_version": FORMAT_VERSION, "network": {}, "model": {"w": torch.zeros(3)}},
               root / "wrong.pt")
    (root / "afile").write_text("x")
    (root / "adir").mkdir()
    (root / "typo.yaml").write_text((Path(__file__).parents[1] / "recipes" / "quick.yaml").read_text()
                                    .replace("dataset:", "datset:", 1))
    (root / "badcollect.yaml").write_text(textwrap.dedent(f"""
        dataset: {{path: {root / 'new.zarr'}, train_size: 4, eval_size: 4, collect: {{attempts: 8, bogus_key: 1}}}}
        train: {{epochs: 1}}
        grid: {{axes: {{variant: ["on"], seed: [0]}}}}
    """))
    with h5py.File(root / "notexport.h5", "w") as f:
        f["x"] = np.zeros(3)
    return out


BAD = [  # (command, what the one line must name)
    ("dataset info {root}/missing", "no such dataset"),
    ("dataset info {root}/afile", "not an sslbench dataset"),
    ("dataset info {root}/adir", "no zarr.json"),
    ("dataset validate {root}/random.bin", "not an sslbench dataset"),
    ("dataset show {ds} --index 99 --out {root}/a.png", "attempt index 99 is outside"),
    ("dataset show {ds} --index 0 --out {root}/adir", "is a directory"),
    ("dataset split {ds} --train 999 --eval 4", "too small"),
    ("dataset split {ds} --train 4 --eval 4 --by bin", "--by must be"),
    ("dataset export {ds} --format csv --out {root}/x.csv", "--format 'csv' is not supported"),
    ("dataset export {ds} --out {root}/adir", "is a directory"),
    ("dataset import {root}/random.bin --out {root}/imp", "not an HDF5 file"),
    ("dataset import {root}/notexport.h5 --out {root}/imp", "not an sslbench HDF5 export"),
    ("dataset upgrade {root}/adir", "no zarr.json"),
    ("dataset synthetic {root}/s --resolution 100000 --episodes 1 --attempts 1", "--resolution 100000"),
    ("dataset synthetic {root}/s --noise -1 --episodes 1 --attempts 1 --resolution 8", "--noise -1"),
    ("dataset synthetic {root}/s --episodes 0", "--episodes"),
    ("dataset info {ds} --bogus", ("No such option", "--bogus")),  # click words it "No such option '--bogus'."
    ("ingest {root}/random.bin --out {root}/i", "not an MCAP file"),
    ("ingest {root}/random.bin --out {root}/i --resolution 100000", "--resolution 100000"),
    ("ingest {root}/missing.mcap --out {root}/i", "missing.mcap"),
    ("collect --out {root}/c --attempts 2 --policy model:{root}/empty.pt", "the file is empty"),
    ("collect --out {root}/c --attempts 2 --policy model:{root}/foreign.pt", "not an sslbench ConvSAC checkpoint"),
    ("collect --out {root}/c --attempts 2 --policy model:{root}/wrong.pt", "checkpoint"),
    ("collect --out {root}/c --attempts 2 --resolution 100000", "resolution"),
    ("collect --out {ds} --attempts 2", "was not made by this collection"),
    ("train {ds} --epochs 1 --out {root}/r --init {root}/empty.pt", "the file is empty"),
    ("train {ds} --epochs 1 --out {root}/r --init {root}/wrong.pt", "checkpoint"),
    ("train {ds} --epochs 1 --out {root}/r --config {root}/random.bin", "not a text file"),
    ("train {ds} --epochs 1 --out {root}/afile", "is a file"),
    ("train {root}/missing --epochs 1 --out {root}/r", "missing"),
    ("pretrain {gt} --epochs 1 --out {root}/adir", "is a directory"),
    ("pretrain {gt} --epochs 1 --lr -1 --out {root}/p.pt", "--lr -1"),
    ("pretrain {ds} --epochs 1 --out {root}/p.pt", "gt"),
    ("ablate --grid {root}/random.bin --dry-run", "not a text file"),
    ("ablate --grid {root}/typo.yaml --dry-run", "dataset"),
    ("ablate --grid {root}/badcollect.yaml --runs-dir {root}/runs", "bogus_key"),
    ("report {root}/adir --recipe {root}/random.bin --format csv --out {root}/rep", "not a text file"),
    ("report {root}/adir --recipe {root}/typo.yaml --format csv --out {root}/rep", "dataset"),
    ("online --recipe {root}/random.bin", "not a text file"),
]


@pytest.fixture(scope="module")
def table_files(tmp_path_factory):
    return _files(tmp_path_factory.mktemp("table"))


@pytest.mark.parametrize("command,expected", BAD, ids=[c.split()[0] + ":" + (e if isinstance(e, str) else " ".join(e))[:24] for c, e in BAD])
def test_every_command_refuses_bad_input_in_one_line_and_writes_nothing(table_files, cli, command, expected):
    root = table_files["root"]
    args = command.format(**{k: str(v) for k, v in table_files.items()}).split()
    before = _listing(root)
    code, _, err = cli(*args)
    assert code == 2, (command, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, (command, err)
    assert all(part in lines[0] for part in ((expected,) if isinstance(expected, str) else expected)), (command, lines[0])
    assert _listing(root) == before, (command, _listing(root) ^ before)


@pytest.mark.parametrize("damage,expected", [
    (lambda p: (p / "attempts" / "color" / "zarr.json").write_text("{not json"), "attempts/color is unreadable"),
    (lambda p: (p / "attempts" / "height" / "zarr.json").write_text(
        (p / "attempts" / "height" / "zarr.json").read_text().replace("numcodecs.fixedscaleoffset", "acme.codec")),
     "attempts/height is unreadable"),
    (lambda p: (p / "zarr.json").write_text((p / "zarr.json").read_text().replace('"schema_version": 2',
                                                                                  '"schema_version": 9')),
     "schema version 9 is newer"),
])
def test_a_layout_the_store_cannot_read_is_one_line(tmp_path, cli, damage, expected):
    path = make_synthetic_dataset(tmp_path / "ds", episodes=1, attempts_per_episode=2, resolution=8, seed=0)
    damage(path)
    for command in ("info", "validate"):
        code, _, err = cli("dataset", command, str(path))
        assert code == 2 and expected in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
