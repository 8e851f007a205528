"""``sslbench evaluate``: the evaluations of any checkpoint (a run directory, ``sslbench pretrain``'s file,
an online run) on a dataset and in closed loop in the simulator.

- :func:`evaluate_on_data`: the sparse eval MSEs (all, attempts only, negatives only) with the constant
  predictor's (the success rate of the dataset's ``train`` split when it has one, else of the evaluated
  attempts), and the dense ground-truth figures of :func:`sslbench.train.evaluate.dense_gt_metrics` where
  the data has ``gt_q`` (absent otherwise: reported as ``None`` with the reason, never as 0).
- :func:`evaluate_in_sim`: :func:`sslbench.sim.evaluate.evaluate_model` of the checkpoint's greedy policy,
  after checking that its input matches the simulated state (channels, and the resolution it was trained at
  when the checkpoint records it).
"""

from __future__ import annotations

from pathlib import Path

from sslbench.errors import UserError


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint file, or a run directory's ``checkpoint.pt``."""
    p = Path(path)
    if p.is_dir():
        ckpt = p / "checkpoint.pt"
        if not ckpt.is_file():
            raise UserError(f"{p}: a directory without checkpoint.pt (not a run directory)")
        return ckpt
    if not p.exists():
        raise UserError(f"{p}: no such checkpoint or run directory")
    return p


def load(path: str | Path, device: str = "cpu"):
    """``(network (EMA weights), checkpoint dict)``; a foreign or mismatching file is a one-line error."""
    from sslbench.model.checkpoint import build_model, read_checkpoint

    ckpt_path = resolve_checkpoint(path)
    ckpt = read_checkpoint(ckpt_path, device)
    return build_model(ckpt, "ema", device).eval(), ckpt


def trained_resolution(ckpt: dict) -> int | None:
    """The heightmap size the checkpoint was trained on, when it records it (square maps)."""
    res = ckpt.get("resolution")
    if isinstance(res, (list, tuple)) and len(res) == 2 and res[0] == res[1]:
        return int(res[0])
    return None


def evaluate_on_data(net, data: str | Path, split: str = "eval", device: str = "cpu") -> dict:
    """Sparse and dense figures of ``net`` on split ``split`` of dataset ``data``."""
    import torch

    from sslbench.dataset import DatasetStore, load_split
    from sslbench.train.evaluate import constant_mse, dense_gt_metrics, evaluate

    store = DatasetStore.open(data)
    if split not in store.splits:
        have = ", ".join(sorted(store.splits)) or "none"
        raise UserError(f"{data}: no split {split!r} (it has: {have}); make one with 'sslbench dataset split' "
                        "or pass --split")
    h, w = store.shape
    first = net.encoder.down[0][0].weight
    if first.shape[1] != 7:
        raise UserError(f"the network reads {first.shape[1]} channels; sslbench states have 7")
    ev_split = load_split(store, split)
    if "train" in store.splits and split != "train":
        c = float(load_split(store, "train").rewards.float().mean())
        source = "success rate of the train split"
    else:
        c = float(ev_split.rewards.float().mean())
        source = f"success rate of split {split!r}"
    out: dict = {"data": str(data), "split": split, "images": len(ev_split), "resolution": [h, w]}
    out.update(evaluate(net, ev_split, torch.device(device)))
    out.update(constant=c, constant_source=source, **constant_mse(c, ev_split))
    dense = dense_gt_metrics(net, ev_split, torch.device(device))
    if dense is None:
        out.update(dense_gt_mse=None, dense_gt_constant_mse=None,
                   dense_gt_absent=f"{data} has no ground-truth maps (gt_q): the dense figures are not measured")
    else:
        out.update(dense)
    return out


def evaluate_in_sim(net, ckpt: dict, cfg, cache_dir: str | Path | None = None, progress: bool = False,
                    ceiling: bool = False) -> dict:
    """Closed-loop greedy success of ``net`` on the bins of ``cfg`` (:class:`SimEvalConfig`); with ``ceiling``
    also the ground-truth policies of :func:`sslbench.sim.evaluate.evaluate_model`."""
    from sslbench.model.checkpoint import Policy
    from sslbench.sim.evaluate import check_scenes_match, evaluate_model

    trained = trained_resolution(ckpt)
    resolution = cfg.resolution if cfg.resolution is not None else trained
    if resolution is None:
        raise UserError("the checkpoint does not record the heightmap size it was trained on; pass --resolution")
    check_scenes_match(int(net.encoder.down[0][0].weight.shape[1]), resolution, trained, "evaluate --sim")
    cfg = cfg.model_copy(update={"resolution": resolution})
    return evaluate_model(Policy(net), cfg, cache_dir=cache_dir, progress=progress, ceiling=ceiling)
