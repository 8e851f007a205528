"""sslbench.online.Agent: the API a physical cell drives (the simulator is one client of it).

Frames come from the simulated cell (SimCell, 32x32 heightmaps, a 160x120 camera, 4-5 objects)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from sslbench.errors import UserError

NET = {"widths": [4, 8], "embed_dim": 8, "head_hidden": 8}
SETTINGS = dict(seed=0, threads=1, max_attempts_per_bin=3, train_steps_per_attempt=1, replay_capacity=4,
                exploration={"epsilon": 0.3}, augment={"weak_shift_px": 2.5, "strong_shift_px": 7.5},
                ssl={"variant": "flexmatch", "tau": 0.95, "tau_lb": 0.9, "soft": True, "contextual": True})


@pytest.fixture(scope="module")
def warm_start(tmp_path_factory):
    from sslbench.dataset import make_synthetic_dataset
    from sslbench.train.pretrain import PretrainConfig, pretrain

    root = tmp_path_factory.mktemp("warm")
    data = make_synthetic_dataset(root / "offline", episodes=2, attempts_per_episode=2, resolution=32, seed=0,
                                  with_gt=True)
    ckpt = root / "pretrain.pt"
    pretrain(PretrainConfig(data=str(data), out=str(ckpt), epochs=1, network=NET), progress=False)
    return ckpt


@pytest.fixture(scope="module")
def reference(warm_start, tmp_path_factory):
    """Two bins played through without interruption."""
    out = tmp_path_factory.mktemp("ref") / "run"
    with new_agent(warm_start, out) as agent:
        play(agent, 2)
    return out


def sim(robot: str = "floating", **kw):
    from sslbench.sim.collect import CollectConfig

    base = dict(out="unused", attempts=1, scene_set="online", objects="4-5", resolution=32, camera_width=160,
                camera_height=120, seed=0, ground_truth=False, robot=robot)
    base.update(kw)
    return CollectConfig(**base)


def new_agent(ckpt, out, **kw):
    from sslbench.online import Agent
    from sslbench.sim import camera as cam_mod
    from sslbench.sim import cell as cell_mod

    return Agent.from_checkpoint(ckpt, out=out, camera=cam_mod.make_camera(160, 120), bounds=cell_mod.bin_bounds(),
                                 resolution=32, **{**SETTINGS, **kw})


def play(agent, bins: int, settings=None, stop=None):
    """Bins ``agent.bins_done .. bins - 1`` as a cell driver would; ``stop(agent)`` True ends early."""
    from sslbench.online.loop import run_bin

    settings = settings or sim()
    for index in range(agent.bins_done, bins):
        run_bin(settings, index, agent.cfg.max_attempts_per_bin, agent, lambda *_: agent.train())


def rows(run_dir) -> list[dict]:
    out = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
    for r in out:
        r.pop("wall_time_s")
    return out


def weights(run_dir) -> dict:
    return torch.load(run_dir / "checkpoint.pt", weights_only=True)["model"]


def same_weights(a, b) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_agent_logs_every_attempt_for_ingest_and_writes_a_policy_checkpoint(warm_start, tmp_path):
    from sslbench.dataset import DatasetStore
    from sslbench.ingest import ingest_logs
    from sslbench.model import load_policy
    from sslbench.online.simcell import SimCell

    out = tmp_path / "run"
    agent = new_agent(warm_start, out)
    with agent, SimCell(sim(), 0) as cell:
        eid = agent.begin_bin(*cell.capture())
        cell.fill()
        assert agent.bin_open and agent.attempts_left == 3 and eid.startswith("robot-cell-")
        grasps = []
        while agent.attempts_left and not cell.is_clear():
            g = agent.act(*cell.capture())
            assert agent.bounds[0, 0] <= g.point[0] <= agent.bounds[0, 1] and g.orientation.shape == (3,)
            assert 0 <= g.pixel[0] < 32 and 0 <= g.pixel[1] < 32 and 0.0 <= g.q <= 1.0
            ok = cell.execute(g)
            agent.observe(ok, **cell.extras())
            assert agent.train() == 1
            grasps.append((g, ok))
        assert [(a.pixel, s) for a, s in agent.bin_attempts] == [(g.pixel, s) for g, s in grasps]
        line = agent.end_bin(cleared=cell.is_clear(), objects=cell.objects)
    assert line["bin_attempts"] == len(grasps) and line["bin_objects"] == cell.objects and line["train_steps"] == 3
    assert agent.bins_done == 1 and not agent.bin_open and rows(out)[0]["bin"] == 0
    assert not (out / "journal" / "bin_00000").exists()  # saved: the journal of a finished bin is dropped
    report = ingest_logs([out / "logs" / "episode_00000.mcap"], tmp_path / "data", resolution=32)
    assert report.complete
    store = DatasetStore.open(tmp_path / "data")
    assert store.num_attempts == len(grasps) and store.meta.source.kind == "robot" and store.meta.source.cell == "robot-cell"
    for i, (g, ok) in enumerate(grasps):
        a = store.attempt(i)
        assert a.pixel == g.pixel and a.reward == int(ok)
        np.testing.assert_allclose(a.euler, g.orientation, atol=1e-6)
        assert a.extras["score"] == round(g.q, 6) and "reason" in a.extras
    q, euler = load_policy(out / "checkpoint.pt")(store.attempt(0).color, store.attempt(0).height,
                                                  store.attempt(0).normals)
    assert q.shape == (32, 32) and euler.shape == (32, 32, 3)
    assert torch.load(out / "checkpoint.pt", weights_only=True)["resolution"] == [32, 32]


def test_bad_input_is_one_clear_error_and_changes_nothing(warm_start, tmp_path):
    from sslbench.online import Agent
    from sslbench.online.simcell import SimCell

    out = tmp_path / "run"
    agent = new_agent(warm_start, out)
    with agent, SimCell(sim(), 0) as cell:
        color, depth = cell.capture()
        with pytest.raises(UserError, match=r"act\(\) outside a bin"):
            agent.act(color, depth)
        with pytest.raises(UserError, match=r"begin_bin: color must be uint8 \(120, 160, 3\) \(the camera's size\)"):
            agent.begin_bin(color[:100], depth[:100])
        agent.begin_bin(color, depth)
        cell.fill()
        color, depth = cell.capture()
        with pytest.raises(UserError, match=r"observe\(\) without a pending act\(\)"):
            agent.observe(True)
        with pytest.raises(UserError, match=r"act: color must be uint8 \(120, 160, 3\).*got uint8 \(240, 320, 3\)"):
            agent.act(np.zeros((240, 320, 3), np.uint8), np.zeros((240, 320), np.float32))
        with pytest.raises(UserError, match=r"act: depth must be float metres \(120, 160\)"):
            agent.act(color, (depth * 1000).astype(np.uint16))
        g = agent.act(color, depth)
        with pytest.raises(UserError, match="an act.. is pending"):
            agent.act(color, depth)
        with pytest.raises(UserError, match="pending"):
            agent.end_bin(cleared=False)
        with pytest.raises(UserError, match="extra field 'pixel' is reserved"):
            agent.observe(False, pixel=[1, 2])
        with pytest.raises(UserError, match="JSON-able"):
            agent.observe(False, thing=object())
        for bad in ("yes", np.array([True]), 2):
            with pytest.raises(UserError, match="takes a bool"):
                agent.observe(bad)
        assert agent.bin_attempts == [] and len(agent.buffer) == 0  # nothing happened
        agent.observe(cell.execute(g))
        with pytest.raises(UserError, match=r"observe\(\) without a pending act\(\)"):
            agent.observe(True)  # the same outcome twice
        assert len(agent.bin_attempts) == 1 and len(agent.buffer) == 1
        with pytest.raises(UserError, match="cancel.. without a pending"):
            agent.cancel()
        with pytest.raises(UserError, match="is open; call end_bin"):
            agent.begin_bin(color, depth)
        agent.end_bin(cleared=False)
        with pytest.raises(UserError, match="end_bin.. without begin_bin"):
            agent.end_bin(cleared=False)
    with pytest.raises(UserError, match="already holds an agent run; continue it with Agent.resume"):
        new_agent(warm_start, out)
    with pytest.raises(UserError, match="unknown key 'replay'; did you mean 'replay_capacity'"):
        new_agent(warm_start, tmp_path / "other", replay=3)
    with pytest.raises(UserError, match="no agent run here"):
        Agent.resume(tmp_path / "nothing")
    with pytest.raises(UserError, match="checkpoint not found"):
        new_agent(tmp_path / "missing.pt", tmp_path / "third")


def test_a_reused_replay_slot_starts_with_an_empty_flexmatch_memory(warm_start, tmp_path):
    from sslbench.online.simcell import SimCell
    from sslbench.ssl.thresholds import _histogram

    # tau 0.5: every candidate pixel of a trained-on sample is confident, so the memory fills up
    agent = new_agent(warm_start, tmp_path / "run", replay_capacity=2, max_attempts_per_bin=4,
                      ssl={"variant": "flexmatch", "tau": 0.5, "contextual": True})
    memory = agent.learner.labeler.thresholder
    with agent, SimCell(sim(objects="6"), 0) as cell:
        agent.begin_bin(*cell.capture())
        cell.fill()
        for k in range(3):
            g = agent.act(*cell.capture())
            if k == 2:
                assert (memory.memory[0] >= 0).any()  # what attempt 0 left in slot 0
            agent.observe(cell.execute(g))
            if k == 2:  # attempt 2 took over slot 0: none of attempt 0's classes are left
                assert (memory.memory[0] == -1).all()
                assert torch.equal(memory.counts, _histogram(memory.memory, torch.ones(2, dtype=torch.int64)))
            agent.train(3)
        agent.end_bin(cleared=False)


def test_failure_taboo_and_greedy_choice_as_in_the_online_policy(warm_start, tmp_path):
    from sslbench.online.simcell import SimCell

    agent = new_agent(warm_start, tmp_path / "run", max_attempts_per_bin=15,
                      exploration={"epsilon": 0.0, "taboo_radius_m": 0.03})
    with agent, SimCell(sim(), 0) as cell:
        agent.begin_bin(*cell.capture())
        cell.fill()
        frame = cell.capture()
        first = agent.act(*frame)
        assert not first.explored
        agent.observe(False)  # reported as failed: the agent does not retry near it on the same scene
        second = agent.act(*frame)
        r = 0.03 / agent.pixel_size
        assert np.hypot(second.pixel[0] - first.pixel[0], second.pixel[1] - first.pixel[1]) > r
        assert second.q <= first.q
        agent.observe(True)  # a success clears the taboo
        assert agent.act(*frame).pixel == first.pixel
        agent.cancel()
        agent.end_bin(cleared=False)


@pytest.mark.parametrize("how", ["closed", "saved", "in_training"])
def test_resume_inside_a_bin_continues_exactly(warm_start, reference, tmp_path, monkeypatch, how):
    """Stopped inside bin 1 after its first attempt -- closed without saving (only the journal is kept, as
    after a crash), after a mid-bin save(), or interrupted inside that attempt's training step -- and
    resumed, the run ends with the numbers of an uninterrupted one."""
    from sslbench.online import Agent
    from sslbench.online.loop import run_bin
    from sslbench.train import step

    out = tmp_path / how
    agent = new_agent(warm_start, out)
    calls = [0]
    real_step = step.train_step

    def interrupted_step(*args):
        calls[0] += 1
        if calls[0] == 4:
            raise KeyboardInterrupt  # before the step changes anything
        return real_step(*args)

    if how == "in_training":
        monkeypatch.setattr(step, "train_step", interrupted_step)

    def hook(*_):
        agent.train()
        if agent.bins_done == 1 and how != "in_training":
            if how == "saved":
                agent.save()
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        with agent:
            for index in range(2):
                run_bin(sim(), index, 3, agent, hook)
    monkeypatch.setattr(step, "train_step", real_step)
    resumed = Agent.resume(out)
    assert resumed.bin_open and len(resumed.bin_attempts) == 1 and resumed.bins_done == 1
    assert resumed.train_steps == 4  # bin 0's three and the one after bin 1's first attempt
    with resumed:
        play(resumed, 2)
    assert rows(out) == rows(reference)
    assert same_weights(weights(out), weights(reference))
    assert sorted(p.name for p in (out / "logs").iterdir()) == sorted(p.name for p in (reference / "logs").iterdir())


def test_a_resumed_bins_time_leaves_out_the_time_the_run_was_down(warm_start, tmp_path, monkeypatch):
    """Stopped inside bin 1, resumed 1000 s later, stopped again after one more attempt and resumed 1000 s after
    that: bin 1's wall time is its time while a process ran it (before, it ran from the bin's start, the
    down time included; a second stop counted the first down time again)."""
    import os
    import time as real_time

    from sslbench.online import Agent
    from sslbench.online import agent as agent_module
    from sslbench.online.loop import run_bin
    from sslbench.online.simcell import SimCell

    out = tmp_path / "run"
    agent = new_agent(warm_start, out)

    def hook(*_):
        agent.train()
        if agent.bins_done == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        with agent:
            for index in range(2):
                run_bin(sim(), index, 3, agent, hook)

    class Later:  # the clock of a process started `down` seconds after the first stop
        down = 0.0

        def __getattr__(self, name):
            return getattr(real_time, name)

        def time(self):
            return real_time.time() + self.down

    def files() -> dict:
        return {f: f.stat().st_mtime for f in out.rglob("*") if f.is_file()}

    clock = Later()
    monkeypatch.setattr(agent_module, "time", clock)
    clock.down = 1000.0
    before = files()
    resumed = Agent.resume(out)
    with pytest.raises(KeyboardInterrupt):
        with resumed, SimCell(sim(), 1) as cell:  # one more attempt of bin 1, then stopped again, unsaved
            cell.restore(resumed.bin_attempts)
            resumed.observe(cell.execute(resumed.act(*cell.capture())))
            raise KeyboardInterrupt
    for f, t in files().items():  # what that process wrote carries its clock's time, as on a real machine
        if before.get(f) != t:
            os.utime(f, (t + clock.down, t + clock.down))
    clock.down = 2000.0
    again = Agent.resume(out)
    with again:
        play(again, 2)
    bin1 = json.loads((out / "logs" / "episode_00001.json").read_text())
    assert len(again.history) == 2 and 0 < bin1["wall_time_s"] < 500


def test_resume_refuses_another_setup(warm_start, tmp_path):
    from sslbench.online import Agent
    from sslbench.online.agent import AGENT_FILE, AgentSetup

    out = tmp_path / "run"
    new_agent(warm_start, out).close()
    setup = AgentSetup.model_validate_json((out / AGENT_FILE).read_text())
    other = setup.model_copy(update={"config": setup.config.model_copy(update={"replay_capacity": 9})})
    with pytest.raises(UserError, match="different 'replay_capacity'"):
        Agent.open(out, other)
    moved = setup.model_copy(update={"cell": setup.cell.model_copy(update={"pixel_size": 0.001})})
    with pytest.raises(UserError, match="different 'pixel_size'"):
        Agent.open(out, moved)
    assert Agent.resume(out, device="cpu").bins_done == 0


def test_background_training_keeps_its_ratio(warm_start, tmp_path):
    from sslbench.online.simcell import SimCell

    agent = new_agent(warm_start, tmp_path / "run", max_attempts_per_bin=4)
    with agent, SimCell(sim(objects="6"), 0) as cell:
        agent.begin_bin(*cell.capture())
        cell.fill()
        agent.start_training(ratio=3)
        with pytest.raises(UserError, match="background training is running"):
            agent.train()
        with pytest.raises(UserError, match="already running"):
            agent.start_training()
        for _ in range(4):
            g = agent.act(*cell.capture())  # acts while the thread trains (the network is locked per step)
            agent.observe(cell.execute(g))
        assert agent.stop_training() == 12 and agent.train_steps == 12
        line = agent.end_bin(cleared=cell.is_clear())
    assert line["train_steps"] == 12 and line["critic_loss"] is not None


def test_policy_stream_is_the_simulators():
    from sslbench.online.agent import policy_rng
    from sslbench.sim.collect import episode_rng

    for seed, index in ((0, 0), (3, 7), (2**33 + 5, 41)):
        assert policy_rng(seed, index).random(4).tolist() == episode_rng(seed, index).spawn(3)[1].random(4).tolist()


@pytest.mark.parametrize("robot", ["floating", "panda"])
def test_simcell_plays_the_bins_of_play_episode(robot):
    """A SimCell driven with a policy gives play_episode's attempts one by one (same scene, noise, physics)."""
    from sslbench.online.agent import policy_rng
    from sslbench.sim import panda
    from sslbench.sim.collect import observe, play_episode
    from sslbench.sim.policies import HeuristicPolicy
    from sslbench.online.simcell import SimCell

    settings = sim(robot, objects="6", seed=3, noise=True)
    ref = play_episode(settings, 0, 12, HeuristicPolicy(), with_gt=False)
    got, rng = [], policy_rng(3, 0)
    with SimCell(settings, 0) as cell:
        cell.capture()
        cell.fill()
        policy = HeuristicPolicy()
        while len(got) < 12 and not cell.is_clear():
            color, depth = cell.capture()
            choice = policy(observe(color, depth, cell.camera, cell.bounds, cell.pixel_size), rng)
            from sslbench.online.agent import Grasp
            from sslbench.geometry import pixel_to_world

            xy = pixel_to_world(np.asarray(choice.pixel), cell.bounds, cell.pixel_size)
            obs = observe(color, depth, cell.camera, cell.bounds, cell.pixel_size)
            point = np.array([xy[0], xy[1], cell.bounds[2, 0] + obs.height[choice.pixel]])
            cell.execute(Grasp(point, np.asarray(choice.euler), choice.pixel, choice.score, choice.explored))
            got.append({"success": bool(cell.last.success), "reason": cell.last.reason, "pixel": choice.pixel})
        assert cell.is_clear() == ref.cleared and cell.objects == ref.objects
    assert got == ref.outcomes
    if robot == "panda":  # the arm took part: some grasps failed on reachability
        assert any(o["reason"] in panda.REACH_REASONS for o in got)


def test_the_warm_start_anchor_survives_resume(warm_start, tmp_path):
    """With optim.anchor_weight the anchor is the warm start, kept in the checkpoint: a run stopped after its
    first bin and resumed (the network then starts from the checkpoint, not the warm start) ends like one
    played through."""
    from sslbench.model.checkpoint import build_model, read_checkpoint
    from sslbench.online import Agent

    anchored = {"optim": {"lr": 1e-3, "actor_lr": 0.0, "anchor_weight": 10.0}}
    through, stopped = tmp_path / "through", tmp_path / "stopped"
    with new_agent(warm_start, through, **anchored) as agent:
        play(agent, 2)
    with new_agent(warm_start, stopped, **anchored) as agent:
        play(agent, 1)
    with Agent.resume(stopped) as resumed:
        assert resumed.bins_done == 1
        play(resumed, 2)
    assert rows(stopped) == rows(through)
    assert same_weights(weights(stopped), weights(through))
    anchor = torch.load(stopped / "checkpoint.pt", weights_only=True)["anchor"]
    assert same_weights(anchor, build_model(read_checkpoint(warm_start), "ema").state_dict())
    assert not same_weights(weights(stopped), anchor)  # the network learned; its anchor did not move
    lines = rows(through)  # each bin's line has the anchor term's mean over the bin's steps
    assert all(line["anchor_loss"] is not None and 0.0 < line["anchor_loss"] < 10.0 for line in lines)
    assert lines[1]["anchor_loss"] != lines[0]["anchor_loss"]


def test_a_run_without_the_anchor_logs_no_anchor_term(warm_start, tmp_path):
    with new_agent(warm_start, tmp_path / "run") as agent:
        play(agent, 1)
    (line,) = rows(tmp_path / "run")
    assert "anchor_loss" not in line and line["critic_loss"] is not None
