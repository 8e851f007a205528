"""sslbench.runner.warmstart: a warm start made when missing, optionally the best of several pretraining seeds."""

from __future__ import annotations

import json

import pytest

from sslbench.errors import UserError
from sslbench.runner.warmstart import PretrainSpec, WarmStartSelection, check_spec, checkpoint_fingerprint, select_best

NET = {"widths": [8, 16], "embed_dim": 8, "head_hidden": 8}
TINY_SIM = {"attempts": 2, "seed": 777, "objects": "4-5", "camera_width": 160, "camera_height": 120}


@pytest.fixture(scope="module")
def offline(tmp_path_factory):
    from sslbench.dataset import make_synthetic_dataset

    root = tmp_path_factory.mktemp("offline")
    return make_synthetic_dataset(root / "offline", episodes=2, attempts_per_episode=2, resolution=32, seed=0,
                                  with_gt=True)


def _pcfg(data, out):
    from sslbench.train.pretrain import PretrainConfig

    return PretrainConfig(data=str(data), out=str(out), epochs=1, network=NET)


def test_the_best_seed_on_the_validation_bins_is_kept_and_candidates_are_not_made_twice(offline, tmp_path, monkeypatch):
    import sslbench.train.checkpoint_eval as ce

    rates = iter([0.40, 0.60, 0.50, 0.40, 0.60, 0.50])
    played = []

    def fake_eval(net, info, cfg, cache_dir=None, **kw):
        played.append(cfg.seed)
        return {"success_rate": next(rates)}

    monkeypatch.setattr(ce, "evaluate_in_sim", fake_eval)
    ckpt = tmp_path / "ws" / "pretrain.pt"
    select = WarmStartSelection(seeds=[0, 1, 2], sim=TINY_SIM)
    record = select_best(select, _pcfg(offline, ckpt), ckpt, progress=False, log=lambda m: None)
    assert record["chosen_seed"] == 1 and record["success_rate"] == {"0": 0.4, "1": 0.6, "2": 0.5}
    assert played == [777, 777, 777]
    assert ckpt.read_bytes() == (tmp_path / "ws" / "candidates" / "seed1.pt").read_bytes()
    assert json.loads((tmp_path / "ws" / "selection.json").read_text()) == record
    seeds_differ = {(tmp_path / "ws" / "candidates" / f"seed{s}.pt").read_bytes() for s in (0, 1, 2)}
    assert len(seeds_differ) == 3  # each candidate is its own seed's pretraining
    made = {s: (tmp_path / "ws" / "candidates" / f"seed{s}.pt").stat().st_mtime_ns for s in (0, 1, 2)}
    select_best(select, _pcfg(offline, ckpt), ckpt, progress=False, log=lambda m: None)  # resumed: scored again only
    assert made == {s: (tmp_path / "ws" / "candidates" / f"seed{s}.pt").stat().st_mtime_ns for s in (0, 1, 2)}


def test_selection_plays_the_candidates_in_the_simulator(offline, tmp_path):
    ckpt = tmp_path / "ws" / "pretrain.pt"
    record = select_best(WarmStartSelection(seeds=[0, 1], sim=TINY_SIM), _pcfg(offline, ckpt), ckpt,
                         progress=False, log=lambda m: None)
    rates = record["success_rate"]
    assert set(rates) == {"0", "1"} and all(0.0 <= r <= 1.0 for r in rates.values())
    assert rates[str(record["chosen_seed"])] == max(rates.values())
    assert record["validation"] == {"scene_seed": 777, "attempts": 2}


@pytest.mark.parametrize("select, message", [
    ({"seeds": [0, 1], "sim": {"seed": 4242}}, "4242 is the held-out scene seed"),
    ({"seeds": [0]}, "seeds"),
    ({"seeds": [0, 1], "sim": {"atempts": 10}}, "atempts"),
    ({"seeds": [0, 1], "best_of": 2}, "best_of"),
    ({"seeds": [0, 1, 0, 2, 2]}, "names seed 0, 2 more than once"),
])
def test_a_bad_selection_is_a_one_line_error_naming_it(select, message):
    with pytest.raises((UserError, ValueError), match=message):
        check_spec(PretrainSpec(checkpoint="ws.pt", collect={"out": "off", "attempts": 10}, select=select), "r.yaml")


def test_the_same_warm_start_made_again_elsewhere_has_the_same_fingerprint_and_other_weights_another(offline, tmp_path):
    """A warm start's fingerprint (part of its runs' ids) is its weights and settings: made again from nothing,
    in another folder and with another wall time, it is the same; another seed's, or one changed weight, is not."""
    import torch

    from sslbench.train.pretrain import pretrain

    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        pretrain(_pcfg(offline, tmp_path / name / "pretrain.pt").model_copy(update={"seed": seed}), progress=False)
    a, b, c = (tmp_path / n / "pretrain.pt" for n in "abc")
    assert a.read_bytes() != b.read_bytes()  # the file differs (wall time, out path): its sha256 would
    assert checkpoint_fingerprint(a) == checkpoint_fingerprint(b) != checkpoint_fingerprint(c)
    ckpt = torch.load(a, weights_only=True)
    name = next(iter(ckpt["model"]))
    ckpt["model"][name] = ckpt["model"][name].clone()
    ckpt["model"][name].view(-1)[0] += 1e-6
    torch.save(ckpt, tmp_path / "d.pt")
    assert checkpoint_fingerprint(tmp_path / "d.pt") != checkpoint_fingerprint(a)
    with pytest.raises(UserError, match="not an sslbench ConvSAC checkpoint"):
        torch.save({"x": 1}, tmp_path / "e.pt")
        checkpoint_fingerprint(tmp_path / "e.pt")
