"""User errors at the command line (audit items 1, 7, 8, 10, 11): outputs under a plain file or in a
folder that cannot be written, ROS-only ingest flags, a non-finite synthetic noise, unreadable
checkpoints and asyncio noise after the error. Each is one ``error: ...`` line, exit 2, no
traceback, and nothing new on disk."""

from __future__ import annotations

import asyncio
import errno
import gc
import logging
from pathlib import Path

import pytest
import torch

from sslbench.dataset import make_split, make_synthetic_dataset
from sslbench.errors import UserError

SAMPLE_LOG = Path(__file__).parents[1] / "datasets" / "sample" / "logs" / "episode_00000.mcap"
TOPICS = "color=/c,depth=/d,info=/i,grasp=/g"
TINY = "epochs: 1\ndevice: cpu\nthreads: 1\nnetwork: {widths: [4, 8], embed_dim: 8, head_hidden: 8}\n" \
       "optim: {batch_size: 4}\n"


def _listing(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A split dataset with GT, its HDF5 export, a tiny config, one training run, a plain file, bad checkpoints."""
    import yaml

    from sslbench.dataset.hdf5 import export_hdf5
    from sslbench.train.config import TrainConfig
    from sslbench.train.loop import train

    root = tmp_path_factory.mktemp("ue")
    ds = make_synthetic_dataset(root / "ds", episodes=2, attempts_per_episode=4, resolution=16, seed=0, with_gt=True)
    make_split(ds, train=4, eval=4, seed=0, negatives_per_image=2)
    export_hdf5(ds, root / "ds.h5")
    (root / "tiny.yaml").write_text(TINY)
    train(TrainConfig(data=str(ds), **yaml.safe_load(TINY)), root / "runs" / "r1", progress=False)
    (root / "afile").write_text("x")
    ckpt = (root / "runs" / "r1" / "checkpoint.pt").read_bytes()
    (root / "half.pt").write_bytes(ckpt[: len(ckpt) // 2])
    (root / "notes.txt").write_text("these are not weights\n")
    (root / "emptydir").mkdir()
    return {"root": root, "ds": ds, "h5": root / "ds.h5", "cfg": root / "tiny.yaml", "runs": root / "runs",
            "run": root / "runs" / "r1", "file": root / "afile"}


def _one_line_error(cli, files, command: str, *expected: str) -> str:
    """Run ``command`` (formatted with ``files``): exit 2, one ``error:`` line holding ``expected``, no new files."""
    root = files["root"]
    before = _listing(root)
    code, _, err = cli(*command.format(**{k: str(v) for k, v in files.items()}).split())
    lines = err.strip().splitlines()
    assert code == 2, (command, err)
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, (command, err)
    assert all(e.format(**files) in lines[0] for e in expected), (command, lines[0])
    assert _listing(root) == before, (command, _listing(root) ^ before)
    return lines[0]


# ------------------------------------------------------------------ 1. outputs under a plain file

UNDER_A_FILE = [  # every output a command writes, placed under the plain file {file}
    "dataset show {ds} --index 0 --out {file}/a.png",
    "dataset show {ds} --index 0 --out {file}/sub/a.png",
    "dataset export {ds} --out {file}/s.h5",
    "dataset import {h5} --out {file}/i.zarr",
    "dataset synthetic {file}/s.zarr --episodes 1 --attempts 2 --resolution 8",
    "train {ds} --config {cfg} --out {file}/run --quiet",
    "pretrain {ds} --config {cfg} --out {file}/p.pt --quiet",
    "pretrain {ds} --config {cfg} --out {file}/sub/p.pt --quiet",
    "report {runs} --out {file}/rep --no-figures",
    "ingest " + str(SAMPLE_LOG) + " --out {file}/i.zarr --resolution 16",
]


@pytest.mark.parametrize("command", UNDER_A_FILE, ids=[c.split(" {")[0] + ":" + c.split("{file}")[1].split()[0]
                                                      for c in UNDER_A_FILE])
def test_an_output_under_a_plain_file_is_one_line(files, cli, command):
    _one_line_error(cli, files, command, "{file}")


def test_an_output_folder_that_cannot_be_written_is_one_line(files, cli, monkeypatch):
    """What a non-root user meets in a read-only folder (root is never refused, so the refusal is injected
    where the atomic write opens its temporary file): the folder is named, not the temporary name."""
    from sslbench import atomic

    def refused(path):
        raise PermissionError(errno.EACCES, "Permission denied", str(path))

    monkeypatch.setattr(atomic, "create_exclusive", refused)
    line = _one_line_error(cli, files, "dataset show {ds} --index 0 --out {root}/a.png", "Permission denied")
    assert line == f"error: cannot write in {files['root']}: Permission denied"


def test_an_os_error_naming_no_path_is_still_a_traceback(files, cli, monkeypatch):
    """Only errors about a path become one line; anything else is a bug and keeps its traceback."""
    from sslbench.dataset import store

    def broken(*args, **kwargs):
        raise OSError("something inside broke")

    monkeypatch.setattr(store.DatasetStore, "open", broken)
    with pytest.raises(OSError, match="something inside broke"):
        cli("dataset", "info", str(files["ds"]))


# ------------------------------------------------------------------ 7. ingest's ROS 2 flags

@pytest.mark.parametrize("flags,expected", [
    (f"--ros2 --topics {TOPICS} --tolerance nan", "--tolerance nan"),
    (f"--ros2 --topics {TOPICS} --tolerance inf", "--tolerance inf"),
    (f"--ros2 --topics {TOPICS} --tolerance -0.5", "--tolerance -0.5"),
    ("--tolerance 0.1", "--tolerance is for ROS 2 bags; add --ros2"),
    ("--rectified yes", "--rectified is for ROS 2 bags; add --ros2"),
    ("--topics " + TOPICS, "--topics is for ROS 2 bags; add --ros2"),
])
def test_ingest_refuses_a_bad_tolerance_and_ros2_flags_without_ros2(files, cli, flags, expected):
    _one_line_error(cli, files, f"ingest {SAMPLE_LOG} --out {{root}}/i.zarr --resolution 16 {flags}", expected)


# ------------------------------------------------------------------ 8. synthetic noise

@pytest.mark.parametrize("noise", ["inf", "-inf", "nan"])
def test_synthetic_refuses_a_non_finite_noise_and_makes_no_store(files, cli, noise):
    _one_line_error(cli, files, f"dataset synthetic {{root}}/s.zarr --episodes 1 --attempts 2 --resolution 8 "
                    f"--noise {noise}", f"--noise {noise}")


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # numpy on the infinite heights
@pytest.mark.parametrize("empty_folder", [False, True])
def test_a_failed_synthetic_generation_leaves_no_half_made_store(tmp_path, empty_folder):
    """A generation that fails after the store was created removes it (an empty folder given as the
    path stays an empty folder), so the rerun with good settings works."""
    out = tmp_path / "s.zarr"
    if empty_folder:
        out.mkdir()
    with pytest.raises(UserError, match="non-finite"):
        make_synthetic_dataset(out, 1, 2, 8, 0, noise={"height_std_m": float("inf")})
    assert _listing(tmp_path) == ({"s.zarr"} if empty_folder else set())
    make_synthetic_dataset(out, 1, 2, 8, 0)


# ------------------------------------------------------------------ 10. checkpoints

@pytest.mark.parametrize("init,expected", [
    ("{root}/half.pt", "cannot read checkpoint {root}/half.pt: truncated, or not a .pt file"),
    ("{root}/notes.txt", "cannot read checkpoint {root}/notes.txt: truncated, or not a .pt file"),
    ("{run}", "{run} is a directory, not a checkpoint; give {run}/checkpoint.pt"),
    ("{root}/emptydir", "{root}/emptydir is a directory, not a checkpoint; give RUN/checkpoint.pt"),
])
def test_an_unreadable_checkpoint_is_one_clear_line(files, cli, init, expected):
    line = _one_line_error(cli, files, f"train {{ds}} --config {{cfg}} --out {{root}}/r --init {init} --quiet",
                           expected)
    assert "Error" not in line and "KeyError" not in line  # no exception names from inside torch


# ------------------------------------------------------------------ 11. asyncio noise after the error

def test_the_cli_silences_asyncio_pending_task_noise(files, cli, caplog):
    """zarr can leave pending tasks behind when a chunk fails to decode; at exit asyncio would log
    "Task was destroyed but it is pending!" after the error line. The CLI quiets asyncio's logger."""
    logger = logging.getLogger("asyncio")
    level = logger.level
    logger.setLevel(logging.NOTSET)
    try:
        code, _, _ = cli("dataset", "info", str(files["root"] / "missing"))
        assert code == 2
        loop = asyncio.new_event_loop()
        task = loop.create_task(asyncio.sleep(60))
        loop.run_until_complete(asyncio.sleep(0))  # the task starts, then waits: pending
        loop.close()
        del task
        gc.collect()
    finally:
        logger.setLevel(level)
    assert "Task was destroyed" not in caplog.text
