"""Model checkpoints and the deterministic grasp policy used by collection and online learning.

Checkpoint format (a plain dict, loadable with ``torch.load(path, weights_only=True)``):

- ``format``: ``"sslbench.convsac"``, ``format_version``: 1
- ``network``: the :class:`NetworkConfig` as a JSON-able dict
- ``model``: the training network's ``state_dict``; ``ema``: the EMA network's (optional; preferred by
  :func:`load_policy`, since the EMA weights are what the paper evaluates)
- training checkpoints (``RUN_DIR/checkpoint.pt``) add ``epoch``, optimizers, PseudoLabeler state,
  metrics history; pretraining checkpoints add ``pretrain`` (epochs, data).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sslbench.errors import UserError
from sslbench.model.convsac import ConvSAC
from sslbench.train.config import NetworkConfig

FORMAT = "sslbench.convsac"
FORMAT_VERSION = 1


def model_payload(net: ConvSAC, ema: ConvSAC | None = None, **extra: Any) -> dict:
    """The checkpoint dict for ``net`` (and its EMA), plus ``extra`` entries."""
    out = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "network": net.cfg.model_dump(mode="json"),
        "model": net.state_dict(),
    }
    if ema is not None:
        out["ema"] = ema.state_dict()
    out.update(extra)
    return out


def read_checkpoint(path: str | os.PathLike, device: str | torch.device = "cpu") -> dict:
    """Load and check a checkpoint; a missing or foreign file is a :class:`UserError`."""
    path = Path(path)
    if path.is_dir():
        inside = path / "checkpoint.pt"  # a run directory's checkpoint
        hint = inside if inside.is_file() else "RUN/checkpoint.pt"
        raise UserError(f"{path} is a directory, not a checkpoint; give {hint}")
    if not path.is_file():
        raise UserError(f"checkpoint not found: {path}")
    try:
        ckpt = torch.load(path, map_location=device, weights_only=True)
    except PermissionError:
        raise UserError(f"cannot read checkpoint {path}: permission denied") from None
    except Exception:  # corrupt, truncated, empty, or not a torch file: torch's own message says nothing useful
        why = "the file is empty" if not path.stat().st_size else "truncated, or not a .pt file saved by sslbench"
        raise UserError(f"cannot read checkpoint {path}: {why}") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise UserError(f"{path} is not an sslbench ConvSAC checkpoint")
    if ckpt.get("format_version") != FORMAT_VERSION:
        raise UserError(f"{path}: checkpoint format version {ckpt.get('format_version')} is not supported "
                        f"(this sslbench reads version {FORMAT_VERSION})")
    return ckpt


def build_model(ckpt: dict, which: str = "ema", device: str | torch.device = "cpu") -> ConvSAC:
    """The network stored in ``ckpt`` (``which`` = "ema" falls back to "model" when there is no EMA)."""
    from sslbench.config import validate

    if not isinstance(ckpt.get("network"), dict) or not isinstance(ckpt.get("model"), dict):
        raise UserError("checkpoint lacks its 'network' settings or 'model' weights")
    cfg = validate(NetworkConfig, ckpt["network"], "checkpoint network")
    net = ConvSAC(cfg).to(device)
    key = which if which in ckpt else "model"
    try:
        net.load_state_dict(ckpt[key])
    except (RuntimeError, TypeError, AttributeError) as exc:
        first = (str(exc).splitlines() or [""])[0][:160]
        raise UserError(f"checkpoint {key!r} weights do not fit its network settings ({first})") from None
    return net


def state_from_arrays(color: np.ndarray, height: np.ndarray, normals: np.ndarray) -> torch.Tensor:
    """The (1, 7, H, W) float32 state of one heightmap: rgb / 255, normals, height in metres."""
    color = np.asarray(color)
    height = np.asarray(height, dtype=np.float32)
    normals = np.asarray(normals, dtype=np.float32)
    h, w = height.shape
    if color.shape != (h, w, 3) or normals.shape != (h, w, 3):
        raise UserError(f"policy input shapes disagree: color {color.shape}, height {height.shape}, "
                        f"normals {normals.shape}")
    rgb = color.astype(np.float32) / 255.0
    s = np.concatenate([rgb, normals, height[..., None]], axis=-1).transpose(2, 0, 1)
    return torch.from_numpy(np.ascontiguousarray(s))[None]


class Policy:
    """Deterministic ConvSAC policy: ``policy(color, height, normals) -> (q (H, W), euler (H, W, 3))``.

    ``q`` is ``Q(s, pi(s))`` per pixel and ``euler`` the deterministic (mean) action, both float32 numpy.
    The grasp to execute is ``argmax q`` with ``euler`` at that pixel.
    """

    def __init__(self, net: ConvSAC, device: str | torch.device = "cpu"):
        self.device = torch.device(device)
        self.net = net.to(self.device).eval()

    @torch.no_grad()
    def __call__(self, color: np.ndarray, height: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = state_from_arrays(color, height, normals).to(self.device)
        q, a = self.net(s)
        return (q[0].float().cpu().numpy().astype(np.float32),
                a[0].permute(1, 2, 0).float().cpu().numpy().astype(np.float32))


def load_policy(path: str | os.PathLike, device: str = "cpu") -> Policy:
    """The deterministic policy of a checkpoint from ``sslbench pretrain`` or ``sslbench train``."""
    ckpt = read_checkpoint(path, device)
    return Policy(build_model(ckpt, "ema", device), device)
