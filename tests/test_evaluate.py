"""The three evaluations: sparse MSEs with per-subset constants, dense ground truth, closed-loop success."""

import json

import numpy as np
import pytest
import torch

from sslbench.dataset import load_split, make_split, make_synthetic_dataset
from sslbench.model.convsac import ConvSAC, approach_angle_deg, cup_axis
from sslbench.geometry import euler_to_matrix, normal_to_euler
from sslbench.train.config import NetworkConfig, TrainConfig
from sslbench.train.evaluate import constant_mse, dense_gt_metrics

TINY = NetworkConfig(widths=[8, 16], embed_dim=8, head_hidden=8)


@pytest.fixture(scope="module")
def gt_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("ev")
    ds = root / "gt.zarr"
    make_synthetic_dataset(ds, episodes=6, attempts_per_episode=3, resolution=16, seed=2, with_gt=True)
    make_split(ds, train=6, eval=6, seed=0, negatives_per_image=2, val=6)
    return ds


def test_cup_axis_is_the_third_column_of_the_rotation():
    e = torch.tensor([[0.3, -0.2, 1.1], [0.0, 0.0, 0.0], [-0.7, 0.4, -2.0]])
    want = euler_to_matrix(e.numpy())[:, :, 2]
    np.testing.assert_allclose(cup_axis(e[:, :, None])[:, :, 0].numpy(), want, atol=1e-6)
    # a head-on action's axis is the surface normal, and the angle between two actions is geodesic
    n = np.array([0.2, -0.3, 0.93])
    n /= np.linalg.norm(n)
    a = torch.tensor(normal_to_euler(n), dtype=torch.float32)[None, :, None]
    np.testing.assert_allclose(cup_axis(a)[0, :, 0].numpy(), n, atol=1e-6)
    up = torch.zeros(1, 3, 1)
    assert abs(float(approach_angle_deg(a, up)) - np.degrees(np.arccos(n[2]))) < 1e-3


def test_constant_mse_per_subset(gt_data):
    ev = load_split(gt_data, "eval")
    c = constant_mse(0.25, ev)
    r = ev.rewards.numpy()
    assert c["constant_mse_attempts"] == pytest.approx(float(((r - 0.25) ** 2).mean()))
    assert c["constant_mse_negatives"] == pytest.approx(0.25 ** 2)  # negatives have reward 0
    both = np.concatenate([r, np.zeros(len(ev.neg_image))])
    assert c["constant_mse"] == pytest.approx(float(((both - 0.25) ** 2).mean()))


def test_dense_gt_metrics_of_a_constant_critic_and_a_vertical_actor(gt_data):
    """Zero last layers: Q = sigmoid(bias) everywhere and pi(s) = the mid action (straight down), so every
    figure has a closed form: the constant's MSE, and the angle of each true normal to vertical."""
    ev = load_split(gt_data, "eval")
    gq = ev.gt_q.clamp(0, 1)
    mean = float(gq.mean())
    net = ConvSAC(TINY)
    with torch.no_grad():
        last_c, last_a = net.critic_head[-1], net.actor_head[-1]
        last_c.weight.zero_()
        last_c.bias.fill_(float(torch.logit(torch.tensor(mean))))
        last_a.weight.zero_()
        last_a.bias.zero_()
    m = dense_gt_metrics(net, ev, "cpu")
    assert m["dense_gt_mse"] == pytest.approx(float(((gq - mean) ** 2).mean()), rel=1e-4)
    assert m["dense_gt_mse"] == pytest.approx(m["dense_gt_constant_mse"], rel=1e-4)
    ga = ev.gt_action
    tilt = approach_angle_deg(ga, torch.zeros_like(ga))
    pos = gq > 0.5
    assert m["actor_angle_deg_median"] == pytest.approx(float(tilt[pos].median()), abs=1e-3)
    # the ground truth at pi(s) keeps a graspable pixel only where straight down is inside the seal cone
    gq_pi = gq * (tilt < 25.0).float()
    assert m["dense_gt_mse_policy"] == pytest.approx(float(((mean - gq_pi) ** 2).mean()), rel=1e-4)


def test_dense_gt_interior_and_boundary_split(gt_data):
    """A critic that equals the ground truth except at label-boundary pixels has zero interior error and
    the whole of its error at the boundary; the interior constant is the maps' variance there."""
    import torch.nn.functional as F

    ev = load_split(gt_data, "eval")
    gq = ev.gt_q.clamp(0, 1)
    g4 = gq[:, None]
    boundary = (F.max_pool2d(g4, 3, 1, 1) != -F.max_pool2d(-g4, 3, 1, 1))[:, 0]
    assert boundary.any() and (~boundary).any()

    class Oracle(torch.nn.Module):  # Q = gt_q, flipped at boundary pixels; pi = straight down
        cfg = TINY

        def encode(self, s):
            return s

        def deterministic(self, emb):
            return torch.zeros(emb.shape[0], 3, *emb.shape[2:])

        def critic(self, emb, a):
            idx = [i for i in range(ev.states.shape[0]) if torch.equal(ev.states[i], emb[0])][0]
            g, b = gq[idx:idx + emb.shape[0]], boundary[idx:idx + emb.shape[0]]
            return torch.where(b, 1.0 - g, g)

    m = dense_gt_metrics(Oracle(), ev, "cpu", batch_size=len(gq))
    assert m["dense_gt_mse_interior"] == pytest.approx(0.0, abs=1e-9)
    assert m["dense_gt_boundary_share"] == pytest.approx(1.0)
    assert m["dense_gt_mse"] == pytest.approx(float(boundary.float().mean()), rel=1e-5)
    inner = gq[~boundary]
    assert m["dense_gt_interior_constant_mse"] == pytest.approx(float(inner.var(unbiased=False)), rel=1e-4)


def test_dense_gt_absent_without_ground_truth(tmp_path):
    ds = tmp_path / "plain.zarr"
    make_synthetic_dataset(ds, episodes=3, attempts_per_episode=3, resolution=16, seed=0)
    make_split(ds, train=3, eval=3, seed=0, negatives_per_image=1)
    assert dense_gt_metrics(ConvSAC(TINY), load_split(ds, "eval"), "cpu") is None


def test_val_split_is_disjoint_and_leaves_train_and_eval_as_without_it(tmp_path):
    a, b = tmp_path / "a.zarr", tmp_path / "b.zarr"
    for p in (a, b):
        make_synthetic_dataset(p, episodes=8, attempts_per_episode=3, resolution=16, seed=4)
    make_split(a, train=6, eval=6, seed=1, negatives_per_image=1)
    s = make_split(b, train=6, eval=6, seed=1, negatives_per_image=1, val=6)
    assert s["val"] == 6
    tr, ev, va = (set(load_split(b, n).indices.tolist()) for n in ("train", "eval", "val"))
    assert not (tr & va) and not (ev & va) and not (tr & ev)
    assert tr == set(load_split(a, "train").indices.tolist())
    assert len(load_split(b, "val").neg_image) > 0  # val has negatives like eval, so val_mse compares


def test_train_records_val_mse_dense_figures_and_constants(gt_data, tmp_path):
    from sslbench.train import train

    cfg = TrainConfig(data=str(gt_data), epochs=2, network=TINY, evaluation={"val_split": "val"},
                      ssl={"variant": "flexmatch", "tau_lb": 0.7})
    res = train(cfg, tmp_path / "run", progress=False)
    assert res["status"] == "ok"
    lines = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert all(isinstance(line["val_mse"], float) for line in lines)
    assert all(0.0 <= line["threshold_above_lb_pixels"] <= 1.0 for line in lines)
    assert all(line["threshold_above_lb_steps"] in (0.0, 0.5, 1.0) or 0 <= line["threshold_above_lb_steps"] <= 1
               for line in lines)
    for key in ("dense_gt_mse", "dense_gt_constant_mse", "constant_mse_attempts", "constant_mse_negatives",
                "val_mse"):
        assert isinstance(res[key], float), key
    assert res["sim_success_rate"] is None  # no evaluation.sim
    ckpt = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)
    assert ckpt["resolution"] == [16, 16]


def test_on_runs_have_no_threshold_fractions(gt_data, tmp_path):
    from sslbench.train import train

    train(TrainConfig(data=str(gt_data), epochs=1, network=TINY), tmp_path / "on", progress=False)
    line = json.loads((tmp_path / "on" / "metrics.jsonl").read_text().splitlines()[0])
    assert line["threshold_above_lb_pixels"] is None and line["val_mse"] is None


def test_evaluate_cli_data_json_and_absent_dense(gt_data, tmp_path, cli):
    from sslbench.train import train

    train(TrainConfig(data=str(gt_data), epochs=1, network=TINY), tmp_path / "run", progress=False)
    code, out, err = cli("evaluate", str(tmp_path / "run"), "--data", str(gt_data), "--json")
    assert code == 0, err
    d = json.loads(out)
    for key in ("eval_mse", "eval_mse_attempts", "eval_mse_negatives", "constant_mse_attempts", "dense_gt_mse",
                "dense_gt_constant_mse"):
        assert isinstance(d[key], float), key
    plain = tmp_path / "plain.zarr"
    make_synthetic_dataset(plain, episodes=3, attempts_per_episode=3, resolution=16, seed=0)
    make_split(plain, train=3, eval=3, seed=0, negatives_per_image=1)
    code, out, err = cli("evaluate", str(tmp_path / "run"), "--data", str(plain), "--json")
    d = json.loads(out)
    assert code == 0 and d["dense_gt_mse"] is None and "no ground-truth" in d["dense_gt_absent"]


@pytest.mark.parametrize("args,message", [
    ([], "nothing to evaluate"),
    (["--sim", "--resolution", "32"], "trained on 16x16"),
    (["--data", "MISSING"], "no such dataset"),
    (["--sim", "--camera", "big"], "--camera"),
    (["--ceiling"], "--ceiling plays simulated bins"),
])
def test_evaluate_bad_input_is_one_line(gt_data, tmp_path, cli, args, message):
    from sslbench.train import train

    train(TrainConfig(data=str(gt_data), epochs=1, network=TINY), tmp_path / "run", progress=False)
    args = [str(tmp_path / "missing.zarr") if a == "MISSING" else a for a in args]
    code, out, err = cli("evaluate", str(tmp_path / "run"), *args)
    assert code == 2 and message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_evaluate_bad_checkpoint(tmp_path, cli):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    code, out, err = cli("evaluate", str(bad), "--sim")
    assert code == 2 and "checkpoint" in err and "Traceback" not in err
    code, out, err = cli("evaluate", str(tmp_path), "--sim")
    assert code == 2 and "not a run directory" in err


def test_closed_loop_evaluation_plays_the_same_bins_for_every_policy(tmp_path):
    """A few attempts at 16x16: the heuristic and random baselines are cached, the model's rate is its own."""
    from sslbench.model.checkpoint import Policy
    from sslbench.sim.evaluate import SimEvalConfig, baseline_rates, evaluate_model, run_policy, baseline_policy

    cfg = SimEvalConfig(resolution=16, attempts=4, camera_width=80, camera_height=60, objects="3")
    res = evaluate_model(Policy(ConvSAC(TINY)), cfg, cache_dir=tmp_path)
    assert res["attempts"] == 4 and 0.0 <= res["success_rate"] <= 1.0
    assert res["heuristic"]["attempts"] == 4 and res["random"]["attempts"] == 4
    cached = list(tmp_path.glob("sim-baselines-*.json"))
    assert len(cached) == 1
    assert baseline_rates(cfg, tmp_path) == json.loads(cached[0].read_text())["results"]
    again = run_policy(cfg, baseline_policy("heuristic", cfg))
    assert again["successes"] == res["heuristic"]["successes"]  # deterministic for the scene seed


def _gt_observation(graspable: list[tuple[int, int]], size: int = 16):
    """A 16x16 state: one object (height 5 cm) over the centre, ground truth graspable at ``graspable``."""
    from sslbench.sim.policies import Observation

    height = np.zeros((size, size), np.float32)
    height[5:11, 5:11] = 0.05
    gt_q = np.zeros((size, size), np.float32)
    for rc in graspable:
        gt_q[rc] = 1.0
    gt_action = np.random.default_rng(0).uniform(-0.5, 0.5, (size, size, 3)).astype(np.float32)
    return Observation(np.zeros((size, size, 3), np.uint8), height, np.zeros((size, size, 3), np.float32), 0.01,
                       gt_q=gt_q, gt_action=gt_action)


def _quality_peaked_at(rc, size: int = 16):
    """A model whose Q rises towards ``rc`` and whose actor says (0.1, 0.2, 0.3) everywhere."""
    rows, cols = np.mgrid[:size, :size]
    q = (1.0 / (1.0 + (rows - rc[0]) ** 2 + (cols - rc[1]) ** 2)).astype(np.float32)
    euler = np.broadcast_to(np.float32([0.1, 0.2, 0.3]), (size, size, 3)).copy()
    return lambda color, height, normals: (q, euler)


def test_the_oracle_takes_a_graspable_pixel_and_the_true_action():
    from sslbench.sim.ceiling import OraclePolicy

    rng = np.random.default_rng(0)
    obs = _gt_observation([(6, 7), (9, 9), (0, 0)])  # (0, 0) is outside the inner bin: never taken
    picks = {OraclePolicy()(obs, rng).pixel for _ in range(40)}
    assert picks == {(6, 7), (9, 9)}
    choice = OraclePolicy()(obs, rng)
    np.testing.assert_allclose(choice.euler, obs.gt_action[choice.pixel])
    nothing = _gt_observation([])  # nothing graspable: some object pixel
    assert all(nothing.height[OraclePolicy()(nothing, rng).pixel] > 0 for _ in range(10))


def test_each_half_of_the_ceiling_replaces_one_head_by_the_ground_truth():
    from sslbench.sim.ceiling import GroundTruthHalf

    rng = np.random.default_rng(0)
    obs = _gt_observation([(6, 6), (10, 10)])
    model = _quality_peaked_at((9, 9))  # its argmax (9, 9) is not graspable; (10, 10) is nearest among those
    action = GroundTruthHalf(model, "action", taboo_radius_m=0.02)(obs, rng)
    assert action.pixel == (9, 9)
    np.testing.assert_allclose(action.euler, obs.gt_action[9, 9])
    pixels = GroundTruthHalf(model, "pixels", taboo_radius_m=0.02)
    choice = pixels(obs, rng)
    assert choice.pixel == (10, 10)
    np.testing.assert_allclose(choice.euler, [0.1, 0.2, 0.3])
    pixels.record(choice.pixel, False)  # the taboo still applies: the next graspable pixel by Q
    assert pixels(obs, rng).pixel == (6, 6)
    pixels.record((6, 6), False)  # every graspable pixel taboo: the model's own choice among the rest
    assert pixels(obs, rng).pixel == (8, 9)  # (8, 9) and (9, 8) tie: the first in row-major order
    pixels.reset()  # a new bin: no taboo
    assert pixels(obs, rng).pixel == (10, 10)
    lowest = _gt_observation([(4, 4)])  # the graspable pixel is where the model's Q is lowest
    assert GroundTruthHalf(model, "pixels", taboo_radius_m=0.02)(lowest, rng).pixel == (4, 4)


def test_a_ceiling_evaluation_gives_its_policies_the_ground_truth_of_each_scene(tmp_path):
    from sslbench.model.checkpoint import Policy
    from sslbench.sim.ceiling import CEILING_POLICIES, OraclePolicy
    from sslbench.sim.evaluate import SimEvalConfig, evaluate_model, run_policy

    cfg = SimEvalConfig(resolution=16, attempts=4, camera_width=80, camera_height=60, objects="3")
    torch.manual_seed(0)
    model = Policy(ConvSAC(TINY))
    res = evaluate_model(model, cfg, cache_dir=tmp_path, ceiling=True)
    assert tuple(res["ceiling"]) == tuple(CEILING_POLICIES)
    assert all(r["attempts"] == 4 for r in res["ceiling"].values())
    plain = evaluate_model(model, cfg, cache_dir=tmp_path)
    assert "ceiling" not in plain
    assert (plain["successes"], plain["reasons"]) == (res["successes"], res["reasons"])

    seen = []

    class Spy(OraclePolicy):
        def __call__(self, obs, rng):
            seen.append((obs.gt_q.shape, obs.gt_action.shape, float(obs.gt_q.max())))
            return super().__call__(obs, rng)

    assert run_policy(cfg, Spy())["successes"] == res["ceiling"]["oracle"]["successes"]
    assert len(seen) == 4 and all(s[:2] == ((16, 16), (16, 16, 3)) for s in seen)
    assert any(s[2] == 1.0 for s in seen)  # the bins have graspable pixels


def test_computing_the_ground_truth_leaves_the_bins_and_the_draws_as_they_were():
    from sslbench.sim.evaluate import SimEvalConfig, run_policy
    from sslbench.sim.policies import HeuristicPolicy

    class WithGroundTruth(HeuristicPolicy):
        needs_ground_truth = True

    cfg = SimEvalConfig(resolution=16, attempts=6, camera_width=80, camera_height=60, objects="3")
    plain, with_gt = run_policy(cfg, HeuristicPolicy(epsilon=0.3)), run_policy(cfg, WithGroundTruth(epsilon=0.3))
    for k in ("successes", "bins", "bins_cleared", "reasons"):
        assert plain[k] == with_gt[k]
