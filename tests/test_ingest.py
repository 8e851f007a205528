"""Logger -> ingest -> store: exact actions and rewards, heightmaps within tolerance, idempotence,
truncated and corrupt logs, bad inputs, and the ``sslbench ingest`` command."""

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from sslbench import logger as L
from sslbench.cli import app
from sslbench.dataset import DatasetStore
from sslbench.errors import UserError
from sslbench.geometry import world_to_pixel
from sslbench.ingest import IngestReport, ingest_logs
from sslbench.ingest.heightmap import normals_from_height, project
from sslbench.ingest.synthetic import look_down_camera, random_boxes, render

BOUNDS = np.array([[0.0, 0.32], [0.0, 0.32], [0.0, 0.3]])
RES = 32
PS = 0.32 / RES


def camera():
    intr, ext = look_down_camera(64, 48, 60.0, (0.16, 0.16, 0.6))
    return intr, ext, L.CameraInfo(**intr, extrinsics=ext)


def make_log(path, episodes=3, attempts=3, seed=0, close=True, gt=False):
    """Write a log; returns (expected attempts per episode, file size after each end_episode, logger)."""
    intr, ext, cam = camera()
    rng = np.random.default_rng(seed)
    log = L.GraspLogger(path, camera=cam, cell="c1", source={"kind": "robot"}, object_set=["box"],
                        bounds=BOUNDS, pixel_size=PS)
    expected, ends = [], []
    for e in range(episodes):
        log.begin_episode(*render(intr, ext, []), episode_id=f"s{seed}-e{e}", scene_seed=e)
        eps = []
        for k in range(attempts):
            color, depth = render(intr, ext, random_boxes(rng, 3, BOUNDS))
            point = np.array([rng.uniform(0.01, 0.31), rng.uniform(0.01, 0.31), 0.02])
            euler = rng.uniform(-0.5, 0.5, 3)
            pixel = (3, 5) if k == 0 else None  # a logged pixel is kept as given
            maps = dict(gt_q=rng.random((RES, RES)).astype(np.float32),
                        gt_action=rng.uniform(-1, 1, (RES, RES, 3)).astype(np.float32)) if gt else {}
            log.attempt(color, depth, point, euler, bool(k % 2), pixel=pixel, k=k, **maps)
            eps.append(dict(color=color, depth=depth, point=point, euler=euler, success=bool(k % 2),
                            pixel=pixel, **maps))
        log.end_episode()
        expected.append(eps)
        ends.append(os.path.getsize(path))
    if close:
        log.close()
    return expected, ends, log


def test_roundtrip_exact_actions_and_rewards(tmp_path):
    path = tmp_path / "cell.mcap"
    expected, _, _ = make_log(path, episodes=2, attempts=3, gt=True)
    report = ingest_logs([path], tmp_path / "data", resolution=RES)
    assert isinstance(report, IngestReport) and report.complete and report.exit_code == 0
    assert report.attempts_added == 6 and report.episodes_added == 2
    store = DatasetStore.open(tmp_path / "data")
    assert store.shape == (RES, RES) and store.meta.source.cell == "c1" and store.meta.source.kind == "robot"
    assert store.meta.camera.intrinsics.width == 64
    assert store.meta.projection.normal_smoothing == "bilateral"  # the default for a robot source
    intr, ext, _ = camera()
    i = 0
    for eps in expected:
        for exp in eps:
            att = store.attempt(i)
            want_pixel = exp["pixel"] or tuple(int(v) for v in world_to_pixel(exp["point"][:2], BOUNDS, PS))
            assert att.pixel == want_pixel
            assert np.array_equal(att.euler, exp["euler"].astype(np.float32))
            assert att.reward == int(exp["success"])
            color_hm, height_hm = project(exp["color"], exp["depth"], intr, ext, BOUNDS, PS)
            assert np.array_equal(att.color, color_hm)
            assert np.abs(att.height - height_hm).max() < 1e-4
            assert np.abs(att.normals - normals_from_height(height_hm, PS, store.meta.projection)).max() < 0.02
            assert np.allclose(att.gt_q, exp["gt_q"]) and np.allclose(att.gt_action, exp["gt_action"])
            assert att.extras["k"] == exp_index(exp, eps)
            i += 1
    bg_color, bg_height = store.background(0)
    assert np.abs(bg_height).max() < 1e-4
    assert store.episode_record(1)["episode_id"] == "s0-e1" and store.episode_record(1)["scene_seed"] == 1


def test_other_resolution_recomputes_pixels_and_resamples_gt(tmp_path):
    path = tmp_path / "gt.mcap"
    expected, _, _ = make_log(path, episodes=1, attempts=2, gt=True)
    ingest_logs([path], tmp_path / "data", resolution=2 * RES)
    store = DatasetStore.open(tmp_path / "data")
    under = np.arange(2 * RES) // 2  # the log cell under each store cell's centre
    for i, exp in enumerate(expected[0]):
        att = store.attempt(i)
        assert att.pixel == tuple(int(v) for v in world_to_pixel(exp["point"][:2], BOUNDS, PS / 2))
        assert att.gt_q.shape == (2 * RES, 2 * RES)
        assert np.array_equal(att.gt_q, exp["gt_q"][under][:, under])
        assert np.allclose(att.gt_action, exp["gt_action"][under][:, under])


def exp_index(exp, eps):
    return next(k for k, e in enumerate(eps) if e is exp)


def test_reingest_adds_nothing(tmp_path):
    path = tmp_path / "a.mcap"
    make_log(path, episodes=2, attempts=2)
    out = tmp_path / "data"
    first = ingest_logs([path], out, resolution=RES)
    fp = DatasetStore.open(out).fingerprint()
    again = ingest_logs([path], out, resolution=RES)
    assert again.attempts_added == 0 and again.logs[0].already_ingested and again.exit_code == 0
    copy = tmp_path / "copy.mcap"  # a truncated copy shares the episode ids: nothing new either
    data = path.read_bytes()
    copy.write_bytes(data[: len(data) * 2 // 3])
    third = ingest_logs([copy], out, resolution=RES, allow_partial=True)
    assert third.attempts_added == 0
    store = DatasetStore.open(out)
    assert store.num_attempts == first.attempts_added == 4 and store.fingerprint() == fp
    assert store.get_attr("ingest")[first.logs[0].sha256]["episodes"] == ["s0-e0", "s0-e1"]


def test_truncated_at_several_offsets_recovers_complete_episodes(tmp_path):
    path = tmp_path / "t.mcap"
    _, ends, _ = make_log(path, episodes=3, attempts=2)
    data = path.read_bytes()
    cuts = [ends[0] // 2, ends[0], ends[0] + 100, (ends[0] + ends[1]) // 2, ends[1] + 3, ends[2], len(data) - 5]
    for cut in cuts:
        bad = tmp_path / f"cut{cut}.mcap"
        bad.write_bytes(data[:cut])
        out = tmp_path / f"d{cut}"
        report = ingest_logs([bad], out, resolution=RES)
        complete = sum(e <= cut for e in ends)
        assert report.episodes_added == complete, (cut, report.logs[0])
        lost = report.dropped
        if ends[0] <= cut < ends[-1] and cut not in ends:
            assert lost and all("truncated" in d.reason for d in lost)
            assert report.exit_code == 1 and IngestReport(out, report.logs, allow_partial=True).exit_code == 0
        if complete:
            assert DatasetStore.open(out).num_episodes == complete
        else:
            assert not out.exists()  # nothing half-written


KILLED_WRITER = """
import os, signal, sys
import numpy as np
sys.path.insert(0, {tests!r})
from test_ingest import BOUNDS, PS, camera
from sslbench.ingest.synthetic import render
from sslbench.logger import GraspLogger
intr, ext, cam = camera()
color, depth = render(intr, ext, [])
rng = np.random.default_rng(0)
noisy = lambda: rng.integers(0, 255, color.shape, dtype=np.uint8)  # incompressible: chunks reach the disk
log = GraspLogger({path!r}, camera=cam, bounds=BOUNDS, pixel_size=PS, chunk_size=2048)
for e in range(3):
    log.begin_episode(noisy(), depth)
    for k in range(2):
        log.attempt(noisy(), depth, [0.1, 0.1, 0.0], [0.0, 0.0, 0.0], True)
    if e < 2:
        log.end_episode()
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_killed_process_leaves_ingestible_log(tmp_path):
    import subprocess
    import sys

    path = tmp_path / "killed.mcap"
    code = KILLED_WRITER.format(tests=str(Path(__file__).parent), path=str(path))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=120)
    assert proc.returncode == -9, proc.stderr.decode()[-500:]
    report = ingest_logs([path], tmp_path / "data", resolution=RES)
    assert report.episodes_added == 2 and report.attempts_added == 4
    assert report.dropped and "mid-episode" in report.dropped[0].reason and report.exit_code == 1


def test_corrupt_chunk_in_the_middle_keeps_the_other_episodes(tmp_path):
    path = tmp_path / "c.mcap"
    _, ends, _ = make_log(path, episodes=3, attempts=2)
    data = bytearray(path.read_bytes())
    mid = (ends[0] + ends[1]) // 2
    data[mid:mid + 16] = bytes(16)  # zero bytes inside episode 1's chunk data
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    report = ingest_logs([bad], tmp_path / "data", resolution=RES, allow_partial=True)
    assert report.episodes_added >= 1 and report.dropped
    ids = DatasetStore.open(tmp_path / "data").episode_ids
    assert "s0-e0" in ids and "s0-e1" not in ids


def _inject(path, what):
    """A log whose second episode has one bad message of kind ``what``."""
    intr, ext, cam = camera()
    color, depth = render(intr, ext, [])
    with L.GraspLogger(path, camera=cam, bounds=BOUNDS, pixel_size=PS) as log:
        log.begin_episode(color, depth, episode_id="good")
        log.attempt(color, depth, [0.1, 0.1, 0], [0, 0, 0], True)
        log.end_episode()
        log.begin_episode(color, depth, episode_id="bad")
        ns = log._now()
        if what == "size":
            log._put(L.TOPIC_COLOR, L.encode_raw_image(color[:20], "rgb8", ns), ns)
        elif what == "encoding":
            log._put(L.TOPIC_COLOR, L.encode_raw_image(color, "yuv422", ns), ns)
        elif what == "schema":
            sid = log._writer.register_schema("acme.Gripper", "jsonschema", b"{}")
            cid = log._writer.register_channel("/gripper", "json", sid)
            log._writer.add_message(cid, log_time=ns, data=b"{}", publish_time=ns)
        if what in ("size", "encoding"):
            log._put(L.TOPIC_DEPTH, L.encode_raw_image(depth, "32FC1", ns), ns)
        record = {"timestamp": L.stamp(ns), "episode_id": "bad", "index": 0, "frame_time_ns": ns,
                  "grasp_point": [0.1, 0.1, 0.0], "orientation": [0, 0, 0], "success": True}
        log._put(L.TOPIC_ATTEMPT, json.dumps(record).encode(), ns)
        log.end_episode()


@pytest.mark.parametrize("what,match", [
    ("size", r"/camera/color at t=\d+\.\d+ s: frame size 64x20 disagrees with the intrinsics"),
    ("encoding", r"/camera/color at t=.*unsupported color image encoding 'yuv422'"),
    ("schema", r"/gripper at t=.*unknown schema 'acme.Gripper'"),
    ("noframe", r"/sslbench/attempt at t=.*no frame on /camera/color, /camera/depth"),
])
def test_bad_inputs_name_file_topic_and_time(tmp_path, what, match):
    path = tmp_path / f"{what}.mcap"
    _inject(path, what)
    out = tmp_path / "data"
    with pytest.raises(UserError, match=match) as err:
        ingest_logs([path], out, resolution=RES)
    assert str(path) in str(err.value)
    store = DatasetStore.open(out)  # the good episode before is kept, nothing of the bad one
    assert store.episode_ids == ["good"] and store.num_attempts == 1


def test_not_mcap_and_cli_exit_codes(tmp_path):
    runner = CliRunner()
    text = tmp_path / "notes.mcap"
    text.write_text("hello")
    res = runner.invoke(app, ["ingest", str(text), "--out", str(tmp_path / "x")])
    assert res.exit_code != 0 and isinstance(res.exception, UserError) and "not an MCAP file" in str(res.exception)
    assert not (tmp_path / "x").exists()
    path = tmp_path / "ok.mcap"
    _, ends, _ = make_log(path, episodes=2, attempts=1)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: (ends[0] + ends[1]) // 2])
    ok = runner.invoke(app, ["ingest", str(path), "--out", str(tmp_path / "d1"), "--resolution", str(RES)])
    assert ok.exit_code == 0, ok.output
    assert "ok.mcap" in ok.output
    partial = runner.invoke(app, ["ingest", str(cut), "--out", str(tmp_path / "d2"), "--resolution", str(RES)])
    assert partial.exit_code == 1 and "dropped" in partial.output
    allowed = runner.invoke(app, ["ingest", str(cut), "--out", str(tmp_path / "d3"), "--resolution", str(RES),
                                  "--allow-partial"])
    assert allowed.exit_code == 0
    logs_dir = tmp_path / "logs"
    logs_dir.mkdir()
    shutil.copy(path, logs_dir / "a.mcap")
    folder = runner.invoke(app, ["ingest", str(logs_dir), "--out", str(tmp_path / "d6"), "--resolution", str(RES)])
    assert folder.exit_code == 0 and DatasetStore.open(tmp_path / "d6").num_attempts == 2
    wide = runner.invoke(app, ["ingest", str(path), "--out", str(tmp_path / "d4"), "--resolution", "16",
                               "--bounds", "0,0.32,0,0.32,0,0.3"])
    assert wide.exit_code == 0 and DatasetStore.open(tmp_path / "d4").shape == (16, 16)
    bad = runner.invoke(app, ["ingest", str(path), "--out", str(tmp_path / "d5"), "--bounds", "1,0,0,1,0,1"])
    assert isinstance(bad.exception, UserError) and "--bounds" in str(bad.exception)


def test_read_ahead_keeps_order_and_raises_where_the_item_failed():
    from sslbench.ingest.core import read_ahead

    def items():
        yield 1
        yield 2
        raise UserError("bad third item")

    got = []
    with pytest.raises(UserError, match="bad third item"):
        for x in read_ahead(items()):
            got.append(x)
    assert got == [1, 2]

    made = []

    def many():
        for i in range(1000):
            made.append(i)
            yield i

    it = read_ahead(many(), depth=2)
    assert next(it) == 0
    it.close()  # stops the worker: it makes at most a few items ahead
    assert len(made) < 10


SAMPLE = Path(__file__).resolve().parents[1] / "datasets" / "sample"


def test_sample_logs_of_the_simulator_still_ingest_to_the_same_data(tmp_path):
    """The logs in datasets/sample/logs (written by the GraspLogger of format version 1) ingest to the
    arrays of datasets/sample/sample.zarr, normals included: simulated data is not smoothed, and its
    metadata has no projection entry."""
    logs = sorted((SAMPLE / "logs").glob("episode_*.mcap"))
    report = ingest_logs(logs, tmp_path / "again", resolution=64)
    ref, new = DatasetStore.open(SAMPLE / "sample.zarr"), DatasetStore.open(tmp_path / "again")
    assert report.complete and new.num_attempts == ref.num_attempts == 60
    assert new.meta.projection is None and "projection" not in new.meta.model_dump(mode="json")
    for i in range(ref.num_attempts):
        a, b = ref.attempt(i), new.attempt(i)
        for key in ("color", "height", "normals", "euler"):
            assert np.array_equal(getattr(a, key), getattr(b, key)), (i, key)
        assert a.pixel == b.pixel and a.reward == b.reward


def test_truncation_counts_the_attempts_it_saw(tmp_path):
    """Cut anywhere, the ingest reports as lost every attempt record it could still read, the readable
    part of the cut-off chunk included (a 320x240 log has a few chunks per episode): the attempts
    added and reported lost grow with the cut, never fall below what mcap's own reader sees of the
    cut file, never exceed what was logged, and inside a chunk they count more than whole chunks hold."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    from sslbench.ingest.synthetic import look_down_camera as ldc

    intr, ext = ldc(320, 240, 60.0, (0.16, 0.16, 0.6))
    rng = np.random.default_rng(0)
    path = tmp_path / "big.mcap"
    with L.GraspLogger(path, camera=L.CameraInfo(**intr, extrinsics=ext), bounds=BOUNDS, pixel_size=0.01) as log:
        for _ in range(2):
            log.begin_episode(*render(intr, ext, []))
            for _ in range(5):
                color, depth = render(intr, ext, random_boxes(rng, 3, BOUNDS))
                log.attempt(color, depth + rng.normal(0, 1e-3, depth.shape).astype(np.float32),
                            [0.1, 0.1, 0.0], [0.0, 0.0, 0.0], True)
            log.end_episode()
    data = path.read_bytes()

    def whole_chunk_attempts(p):
        n, topics = 0, {}
        try:
            with open(p, "rb") as f:
                for r in StreamReader(f).records:
                    if isinstance(r, Channel):
                        topics[r.id] = r.topic
                    elif isinstance(r, Message) and topics.get(r.channel_id) == L.TOPIC_ATTEMPT:
                        n += 1
        except Exception:  # the cut: mcap's reader stops there
            pass
        return n

    seen, more = [], 0
    for frac in (0.2, 0.3, 0.45, 0.6, 0.75, 0.95):
        cut = tmp_path / f"cut{frac}.mcap"
        cut.write_bytes(data[: int(len(data) * frac)])
        report = ingest_logs([cut], tmp_path / f"d{frac}", resolution=RES)
        total = report.attempts_added + report.attempts_dropped
        assert whole_chunk_attempts(cut) <= total <= 10 and report.exit_code == 1
        assert all("truncated" in d.reason for d in report.dropped)
        more += total > whole_chunk_attempts(cut)
        seen.append(total)
    assert seen == sorted(seen) and seen[-1] >= 9 and more >= 3, seen


def test_attempt_without_its_frame_is_counted_as_lost(tmp_path):
    """A damaged chunk that held an attempt's frame, then a cut: the attempt record still counts."""
    intr, ext, cam = camera()
    path = tmp_path / "c.mcap"
    log = L.GraspLogger(path, camera=cam, bounds=BOUNDS, pixel_size=PS, chunk_size=1)  # a chunk per message
    log.begin_episode(*render(intr, ext, []))
    offsets = []
    for k in range(4):
        before = log._file.tell()
        log.attempt(*render(intr, ext, []), [0.1, 0.1, 0.0], [0.0, 0.0, 0.0], True)
        offsets.append((before, log._file.tell()))
    log._file.flush()
    data = bytearray(path.read_bytes())
    start = offsets[1][0]
    data[start + 60:start + 80] = b"\xff" * 20  # inside attempt 1's colour frame chunk
    (tmp_path / "bad.mcap").write_bytes(bytes(data[: offsets[3][1] + 5]))
    report = ingest_logs([tmp_path / "bad.mcap"], tmp_path / "d", resolution=RES)
    assert report.attempts_dropped == 4, report.dropped
    log.close()


def test_batches_of_any_size_give_the_same_store(tmp_path, monkeypatch):
    from sslbench.ingest import core

    path = tmp_path / "a.mcap"
    make_log(path, episodes=5, attempts=3, gt=True)
    whole = ingest_logs([path], tmp_path / "whole", resolution=RES)  # one append for the log
    monkeypatch.setattr(core, "BATCH_BYTES", 1)  # one append per episode, written while the next is read
    calls = []
    real = DatasetStore.append_episodes
    monkeypatch.setattr(DatasetStore, "append_episodes", lambda self, eps, **kw: calls.append(len(eps)) or real(self, eps, **kw))
    each = ingest_logs([path], tmp_path / "each", resolution=RES)
    assert calls == [1] * 5 and whole.attempts_added == each.attempts_added == 15
    a, b = DatasetStore.open(tmp_path / "whole"), DatasetStore.open(tmp_path / "each")
    assert a.fingerprint() == b.fingerprint()
    assert a.get_attr("ingest") == b.get_attr("ingest")


def test_an_episode_that_fails_keeps_the_episodes_before_it(tmp_path, monkeypatch):
    from sslbench.ingest import core

    path = tmp_path / "a.mcap"
    make_log(path, episodes=4, attempts=2)
    real = core.to_episode

    def fail_third(raw, *args, **kw):
        if raw.episode_id == "s0-e2":
            raise UserError("s0-e2: cannot project")
        return real(raw, *args, **kw)

    monkeypatch.setattr(core, "to_episode", fail_third)
    with pytest.raises(UserError, match="s0-e2"):
        ingest_logs([path], tmp_path / "data", resolution=RES)
    store = DatasetStore.open(tmp_path / "data")
    assert [store.has_episode(f"s0-e{k}") for k in range(4)] == [True, True, False, False]
    monkeypatch.undo()
    again = ingest_logs([path], tmp_path / "data", resolution=RES)  # not recorded complete: the rest go in
    assert again.attempts_added == 4 and again.logs[0].episodes_skipped == 2
    assert DatasetStore.open(tmp_path / "data").num_episodes == 4


@pytest.mark.parametrize("batch_bytes", [1, None])
def test_a_refused_batch_stops_the_log_there(tmp_path, monkeypatch, batch_bytes):
    """An append the store refuses (found in the writer thread while later episodes are read) keeps the
    episodes before the bad one and none after it, whichever batch they were waiting in: with one episode
    a batch (later ones wait while the bad one is written) and with the whole log in one batch (appended
    again one at a time up to the bad one)."""
    from sslbench.ingest import core

    path = tmp_path / "a.mcap"
    make_log(path, episodes=5, attempts=2)
    if batch_bytes is not None:
        monkeypatch.setattr(core, "BATCH_BYTES", batch_bytes)
    real = DatasetStore.append_episodes

    def refuse_third(self, eps, **kw):
        if any(ep.episode_id == "s0-e2" for ep in eps):
            raise UserError("episode 's0-e2': refused")
        return real(self, eps, **kw)

    monkeypatch.setattr(DatasetStore, "append_episodes", refuse_third)
    with pytest.raises(UserError, match="s0-e2"):
        ingest_logs([path], tmp_path / "data", resolution=RES)
    store = DatasetStore.open(tmp_path / "data")
    assert [store.has_episode(f"s0-e{k}") for k in range(5)] == [True, True, False, False, False]


def log_of_episodes(path, ids):
    """A log of one-attempt episodes with these ids (an id may repeat)."""
    intr, ext, cam = camera()
    rng = np.random.default_rng(0)
    with L.GraspLogger(path, camera=cam, source={"kind": "robot"}, bounds=BOUNDS, pixel_size=PS) as log:
        for e, episode_id in enumerate(ids):
            log.begin_episode(*render(intr, ext, []), episode_id=episode_id, scene_seed=e)
            log.attempt(*render(intr, ext, random_boxes(rng, 3, BOUNDS)), [0.1, 0.1, 0.02], [0.0, 0.0, 0.0], True)
            log.end_episode()


@pytest.mark.parametrize("batch_bytes", [1, None])
def test_the_ingest_record_lists_a_logs_episodes_in_its_order(tmp_path, monkeypatch, batch_bytes):
    """Episodes already in the store and repeats inside the log are recorded where the log has them, in
    whatever batches the rest are appended."""
    from sslbench.ingest import core

    if batch_bytes is not None:
        monkeypatch.setattr(core, "BATCH_BYTES", batch_bytes)
    log_of_episodes(tmp_path / "first.mcap", ["b"])
    log_of_episodes(tmp_path / "second.mcap", ["a", "b", "a", "c"])
    ingest_logs([tmp_path / "first.mcap"], tmp_path / "data", resolution=RES)
    report = ingest_logs([tmp_path / "second.mcap"], tmp_path / "data", resolution=RES)
    assert report.episodes_added == 2 and report.logs[0].episodes_skipped == 2
    record = DatasetStore.open(tmp_path / "data").get_attr("ingest")[report.logs[0].sha256]
    assert record["episodes"] == ["a", "b", "a", "c"] and record["complete"]


def test_ctrl_c_is_not_replaced_by_a_refused_batch(tmp_path, monkeypatch):
    """Ctrl-C while a batch the store refuses is being written: the interrupt is what comes out."""
    from sslbench.ingest import core

    path = tmp_path / "a.mcap"
    make_log(path, episodes=4, attempts=2)
    monkeypatch.setattr(core, "BATCH_BYTES", 1)
    real = core.to_episode

    def refuse_second(self, eps, **kw):  # written while the third episode is projected
        if any(ep.episode_id == "s0-e1" for ep in eps):
            raise UserError("episode 's0-e1': refused")
        return real_append(self, eps, **kw)

    def interrupt_third(raw, *args, **kw):
        if raw.episode_id == "s0-e2":
            raise KeyboardInterrupt
        return real(raw, *args, **kw)

    real_append = DatasetStore.append_episodes
    monkeypatch.setattr(DatasetStore, "append_episodes", refuse_second)
    monkeypatch.setattr(core, "to_episode", interrupt_third)
    with pytest.raises(KeyboardInterrupt):
        ingest_logs([path], tmp_path / "data", resolution=RES)
    assert DatasetStore.open(tmp_path / "data").episode_ids == ["s0-e0"]


def test_a_store_that_cannot_be_created_is_tried_once(tmp_path, monkeypatch):
    from sslbench.ingest import core

    path = tmp_path / "a.mcap"
    make_log(path, episodes=3, attempts=2)
    monkeypatch.setattr(core, "BATCH_BYTES", 1)
    calls = []

    def cannot_create(self, *args):
        calls.append(1)
        raise UserError(f"cannot create the store (try {len(calls)})")

    monkeypatch.setattr(core._Store, "ensure", cannot_create)
    with pytest.raises(UserError, match=r"try 1\)"):
        ingest_logs([path], tmp_path / "data", resolution=RES)
    assert calls == [1]
